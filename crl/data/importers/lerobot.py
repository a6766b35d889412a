"""LeRobot datasets (parquet, with image frames or mp4 videos) into the project's dataset format, file by file.

    python -m crl.data.importers.lerobot src=~/data/lerobot/pusht out=~/data/pusht image=observation.image

A LeRobot dataset (github.com/huggingface/lerobot, `LeRobotDataset`, layouts v2.x and v3.0) is a folder with
`meta/info.json` (its `features`: name -> dtype and shape; `fps`; the `video_path` template) and parquet files under
`data/` whose rows are frames: `episode_index`, `frame_index`, `timestamp`, `observation.state`, `action`, and for
image features either the encoded frame in the parquet file itself (dtype `image`: a struct of PNG/JPEG `bytes`) or
an mp4 under `videos/` (dtype `video`). Rows are grouped into episodes by `episode_index` and ordered by
`frame_index`.

Video frames are found as LeRobot finds them: v2.x keeps one mp4 per episode and camera
(`videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4`, chunk = episode // chunks_size) and
a frame at its row's `timestamp`; v3.0 concatenates episodes into shared files
(`videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4`) whose chunk, file and start time
(`from_timestamp`) per episode are in `meta/episodes/*/*.parquet`, a frame then sitting at from_timestamp + timestamp.
The decoded frame whose presentation time is nearest is taken, and one further than `tolerance_s` (LeRobot's
default, 1e-4 s) away is an error naming the file and time. Decoding uses PyAV (`pip install -e '.[importers]'`).

Every frame carries the action taken at it, as in this project's format. The action bounds are the data's own
range, reported.
"""

from __future__ import annotations

import hashlib
import io
import json
import sys
from pathlib import Path

import numpy as np

from crl.cli import Arg, Tool
from crl.data.format import DatasetError
from crl.data.importers import EpisodeImport, existing_import, print_report

CLI = Tool("python -m crl.data.importers.lerobot", "A LeRobot dataset folder (parquet frames, embedded images or "
           "mp4 videos) into "
           "the project's dataset format: atomic, idempotent, with a report of what was skipped and why.", {
    "src": Arg(Path, help="the LeRobot dataset folder (holding meta/info.json and data/)"),
    "out": Arg(Path, help="the dataset folder to write"),
    "state": Arg(str, "observation.state", help="the feature used as the state"),
    "action": Arg(str, "action", help="the feature used as the action"),
    "image": Arg(str, "", help="an image feature to keep as frames (e.g. observation.image); empty: none"),
    "image_size": Arg(int, 0, min=0, help="resize frames to this square size; 0: keep theirs (must be square)"),
    "tolerance_s": Arg(float, 1e-4, min=0.0, help="video features: the largest distance in seconds between a "
                       "frame's timestamp and the decoded frame taken for it"),
    "task": Arg(str, "lerobot", help="the task name recorded in the dataset"),
    "overwrite": Arg(bool, False, help="replace an existing out dataset"),
})


def _info(src: Path) -> dict:
    info = src / "meta" / "info.json"
    if not info.is_file():
        raise FileNotFoundError(f"src: {info} does not exist (a LeRobot dataset folder has meta/info.json)")
    try:
        record = json.loads(info.read_text())
        features = record["features"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise DatasetError(f"{info}: expected a JSON object with a 'features' mapping ({exc})") from exc
    if not isinstance(features, dict):
        raise DatasetError(f"{info}: field 'features' is not a mapping")
    return record


class _Videos:
    """Where the frames of a video feature are: the mp4 of an episode and the time its frame 0 sits at."""

    def __init__(self, src: Path, info: dict, key: str):
        self.src, self.key, where = src, key, src / "meta" / "info.json"
        self.template = info.get("video_path")
        if not isinstance(self.template, str):
            raise DatasetError(f"{where}: '{key}' is a video feature but field 'video_path' is missing")
        self.chunks_size = int(info.get("chunks_size", 1000))
        self.per_episode = {}  # v3.0: episode -> (chunk, file, from_timestamp), from meta/episodes
        if "{file_index" in self.template:
            import pyarrow.parquet as pq

            columns = ["episode_index", *(f"videos/{key}/{c}" for c in ("chunk_index", "file_index",
                                                                         "from_timestamp"))]
            files = sorted((src / "meta" / "episodes").rglob("*.parquet"))
            if not files:
                raise DatasetError(f"{src / 'meta' / 'episodes'}: no episode metadata (a v3.0 dataset's video "
                                   f"files and start times per episode)")
            for file in files:
                try:
                    table = pq.read_table(file, columns=columns).to_pydict()
                except Exception as exc:  # pyarrow: ArrowInvalid, KeyError for a missing column
                    raise DatasetError(f"{file}: no columns {', '.join(columns)} "
                                       f"({' '.join(str(exc).split())[:200]})") from exc
                for e, chunk, index, start in zip(*(table[c] for c in columns), strict=True):
                    self.per_episode[int(e)] = (int(chunk), int(index), float(start))

    def source(self, episode: int) -> tuple[Path, float]:
        if self.per_episode:
            if episode not in self.per_episode:
                raise DatasetError(f"{self.src / 'meta' / 'episodes'}: no entry for episode {episode}")
            chunk, index, start = self.per_episode[episode]
            name = self.template.format(video_key=self.key, chunk_index=chunk, file_index=index)
        else:
            name, start = self.template.format(video_key=self.key, episode_chunk=episode // self.chunks_size,
                                               episode_index=episode), 0.0
        return self.src / name, start


def decode_video_frames(path: Path, times: np.ndarray, tolerance_s: float, size: int) -> np.ndarray:
    """The frames of an mp4 nearest to each of `times` (seconds), (len(times), H, W, 3) uint8; one further than
    `tolerance_s` from its time is an error naming the file, as LeRobot's own decoder refuses it."""
    import av
    from PIL import Image

    if not path.is_file():
        raise DatasetError(f"{path}: video file missing")
    first, last = float(times.min()), float(times.max())
    stamps, frames = [], []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            if first > 1.0:  # shared v3.0 files: start at the keyframe before the episode
                container.seek(int((first - 1.0) / stream.time_base), stream=stream, backward=True)
            for frame in container.decode(stream):
                if frame.time is None:
                    continue
                if frame.time > last + tolerance_s:
                    break
                if frame.time >= first - tolerance_s:
                    stamps.append(frame.time)
                    frames.append(frame.to_ndarray(format="rgb24"))
    except av.error.FFmpegError as exc:
        raise DatasetError(f"{path}: not a decodable video ({exc})") from exc
    if not frames:
        raise DatasetError(f"{path}: no frame between {first:.4f} s and {last:.4f} s")
    stamps_array = np.asarray(stamps)
    nearest = np.abs(stamps_array[None, :] - times[:, None]).argmin(axis=1)
    worst = int(np.abs(stamps_array[nearest] - times).argmax())
    if abs(stamps_array[nearest[worst]] - times[worst]) > tolerance_s:
        raise DatasetError(f"{path}: no frame within {tolerance_s} s of {times[worst]:.4f} s (nearest at "
                           f"{stamps_array[nearest[worst]]:.4f} s); raise tolerance_s= if the timestamps are loose")
    picked = [frames[i] for i in nearest]
    if size:
        picked = [np.asarray(Image.fromarray(f).resize((size, size), Image.BILINEAR)) for f in picked]
    return np.stack(picked)


def _decode(cell, name: str, where: str, size: int) -> np.ndarray:
    from PIL import Image

    data = cell.get("bytes") if isinstance(cell, dict) else cell
    if not data:
        raise DatasetError(f"{where}: '{name}' holds no embedded image bytes")
    try:
        image = Image.open(io.BytesIO(data)).convert("RGB")
    except Exception as exc:  # PIL raises several types for undecodable bytes
        raise DatasetError(f"{where}: '{name}' is not a decodable image ({exc})") from exc
    if size:
        image = image.resize((size, size), Image.BILINEAR)
    return np.asarray(image)


def import_lerobot(src: str | Path, out: str | Path, state: str = "observation.state", action: str = "action",
                   image: str = "", image_size: int = 0, task: str = "lerobot", overwrite: bool = False,
                   tolerance_s: float = 1e-4) -> dict:
    """Import; returns the report (episodes, frames, skipped episodes with reasons, the action range)."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    src, out = Path(src).expanduser(), Path(out).expanduser()
    info = _info(src)
    features = info["features"]
    for key in (state, action, *([image] if image else [])):
        if key not in features:
            raise DatasetError(f"{src / 'meta' / 'info.json'}: no feature {key!r}; features: "
                               f"{', '.join(sorted(features))}")
    videos = _Videos(src, info, image) if image and features[image].get("dtype") == "video" else None
    files = sorted((src / "data").rglob("*.parquet"))
    if not files:
        raise FileNotFoundError(f"src: no parquet files under {src / 'data'}")
    fingerprint = hashlib.sha1("".join(f"{f}:{f.stat().st_size}:{f.stat().st_mtime_ns}" for f in files).encode())
    settings = {"source": str(src.resolve()), "format": "lerobot", "state": state, "action": action,
                "image": image, "image_size": image_size, "task": task, "fingerprint": fingerprint.hexdigest()[:16],
                **({"tolerance_s": tolerance_s} if videos else {})}
    previous = existing_import(out, settings, overwrite)
    if previous is not None:
        return previous

    frame_columns = ["timestamp"] if videos else [image] if image else []
    columns = ["episode_index", "frame_index", state, action, *frame_columns]

    def episodes():
        """(episode index, its rows as a dict of columns), file by file; an episode may span consecutive files."""
        current, parts = None, []
        for file in files:
            try:
                table = pq.read_table(file, columns=columns)
            except Exception as exc:  # pyarrow raises ArrowInvalid, OSError, KeyError for missing columns...
                raise DatasetError(f"{file}: not a readable parquet file with columns {', '.join(columns)} "
                                   f"({' '.join(str(exc).split())[:200]})") from exc
            index = np.asarray(table["episode_index"])
            for e in dict.fromkeys(index.tolist()):
                rows = table.filter(pc.equal(table["episode_index"], e))
                if current is not None and e != current:
                    yield current, parts
                    parts = []
                current = e
                parts.append((file, rows))
        if current is not None:
            yield current, parts

    with EpisodeImport(out, task, settings, overwrite) as dataset:
        for e, parts in episodes():
            where = f"{parts[0][0]} (episode {e})"
            order = np.concatenate([np.asarray(rows["frame_index"]) for _, rows in parts]).argsort(kind="stable")
            states = np.concatenate([np.stack(rows[state].to_numpy(zero_copy_only=False)) for _, rows in parts])
            actions = np.concatenate([np.stack(rows[action].to_numpy(zero_copy_only=False)) for _, rows in parts])
            states = states.reshape(len(states), -1).astype(np.float32)[order]
            actions = actions.reshape(len(actions), -1).astype(np.float32)[order]
            if len(states) < 2:
                dataset.skip(episode=int(e), reason=f"{len(states)} frame (need at least 2)")
                continue
            if videos:
                path, start = videos.source(int(e))
                stamps = np.concatenate([np.asarray(rows["timestamp"], np.float64) for _, rows in parts])[order]
                frames = decode_video_frames(path, start + stamps, tolerance_s, image_size)
            elif image:
                cells = [c for _, rows in parts for c in rows[image].to_pylist()]
                frames = np.stack([_decode(cells[i], image, where, image_size) for i in order])
            else:
                frames = np.zeros((len(states), 0, 0, 3), np.uint8)
            if image and frames.shape[1] != frames.shape[2]:
                raise DatasetError(f"{where}: '{image}' frames are {frames.shape[1]}x{frames.shape[2]}; pass "
                                   "image_size= to resize them to a square")
            dataset.add(frames, states, actions)
        dataset.finish(if_empty=f"src: {src}: no episode of at least 2 frames")
    return dataset.report


def main(argv: list[str] | None = None) -> int:
    def run(args: dict) -> int:
        report = import_lerobot(args["src"], args["out"], args["state"], args["action"], args["image"],
                                args["image_size"], args["task"], args["overwrite"], args["tolerance_s"])
        return print_report(args["out"], args["src"], report, f"{report.get('episodes')} episodes, "
                            f"{report.get('frames')} frames")

    return CLI.main(argv, run, errors=(DatasetError, FileNotFoundError, FileExistsError))


if __name__ == "__main__":
    sys.exit(main())
