"""OGBench datasets (`.npz`) into the project's dataset format, streamed.

    python -m crl.data.importers.ogbench src=cube-single-play-v0.npz out=~/data/cube-single

OGBench (Park et al., 2024; github.com/seohongpark/ogbench, `ogbench/utils.py: load_dataset`) stores one `.npz`
per dataset with `observations` (N, D) floats for state-based environments or (N, 64, 64, 3) uint8 for the
`visual-*` ones, `actions` (N, A) in [-1, 1], and `terminals` (N,), 1 at the last frame of each trajectory;
optionally `qpos` and `qvel`, the simulator state. Trajectories become episodes. State-based datasets keep their
observations as the `state` field and carry no images (train them with `task.obs=state`); visual ones keep the
images, with `qpos` (and `qvel`) as the state when present.

The arrays are read from the archive member by member in chunks of frames, so a visual dataset of millions of
frames is never loaded whole; the dataset appears under `out` only when complete (`DatasetWriter`), a second run
with the same source and settings does nothing, and an existing `out` is never replaced without `overwrite=true`.
"""

from __future__ import annotations

import hashlib
import sys
import zipfile
from pathlib import Path

import numpy as np

from crl.cli import Arg, Tool
from crl.data.format import DatasetError, DatasetWriter
from crl.data.importers import existing_import, print_report

REQUIRED = ("observations", "actions", "terminals")
CLI = Tool("python -m crl.data.importers.ogbench", "An OGBench .npz dataset (state or visual) into the project's "
           "dataset format: streamed, atomic, idempotent, with a report of what was skipped and why.", {
    "src": Arg(Path, help="the OGBench .npz file"),
    "out": Arg(Path, help="the dataset folder to write"),
    "task": Arg(str, "ogbench", help="the task name recorded in the dataset"),
    "chunk": Arg(int, 4096, min=1, help="frames read at a time"),
    "overwrite": Arg(bool, False, help="replace an existing out dataset"),
})


class _MemberReader:
    """One .npy member of an .npz archive, read in row chunks from its (possibly compressed) stream."""

    def __init__(self, archive: zipfile.ZipFile, name: str, src: Path):
        self.name, self.src = name, src
        self.stream = archive.open(f"{name}.npy")
        try:
            version = np.lib.format.read_magic(self.stream)
            readers = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
            if version not in readers:
                raise ValueError(f"unsupported .npy format version {version}")
            shape, fortran, dtype = readers[version](self.stream)
        except ValueError as exc:
            raise DatasetError(f"{src}: member '{name}' is not a .npy array ({exc})") from exc
        if fortran or dtype.hasobject:
            raise DatasetError(f"{src}: member '{name}' is {'Fortran-ordered' if fortran else 'an object array'}; "
                               "expected a C-ordered numeric array")
        self.shape, self.dtype = tuple(shape), dtype
        self.row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
        self.done = 0

    def read(self, rows: int) -> np.ndarray:
        rows = min(rows, self.shape[0] - self.done)
        data = self.stream.read(rows * self.row_bytes)
        if len(data) < rows * self.row_bytes:
            raise DatasetError(f"{self.src}: member '{self.name}' is truncated at frame "
                               f"{self.done + len(data) // max(self.row_bytes, 1)} of {self.shape[0]}")
        self.done += rows
        return np.frombuffer(data, self.dtype).reshape(rows, *self.shape[1:])


def _open_members(src: Path) -> tuple[zipfile.ZipFile, dict[str, _MemberReader]]:
    try:
        archive = zipfile.ZipFile(src)
    except (zipfile.BadZipFile, OSError) as exc:
        raise DatasetError(f"src: {src} is not an .npz archive ({exc})") from exc
    names = {n.removesuffix(".npy") for n in archive.namelist()}
    missing = [k for k in REQUIRED if k not in names]
    if missing:
        raise DatasetError(f"src: {src} has no {', '.join(repr(k) for k in missing)} (an OGBench dataset holds "
                           f"{', '.join(REQUIRED)}, optionally qpos and qvel); it holds {', '.join(sorted(names))}")
    members = {k: _MemberReader(archive, k, src) for k in (*REQUIRED, "qpos", "qvel") if k in names}
    n = members["observations"].shape[0]
    for key, member in members.items():
        if member.shape[0] != n:
            raise DatasetError(f"src: {src}: '{key}' has {member.shape[0]} frames, 'observations' {n}")
    obs = members["observations"]
    visual = len(obs.shape) == 4
    if visual and (obs.dtype != np.uint8 or obs.shape[3] != 3):
        raise DatasetError(f"src: {src}: 'observations' is {obs.dtype} {obs.shape}; expected (N, D) states or "
                           "(N, H, W, 3) uint8 images")
    if not visual and len(obs.shape) != 2:
        raise DatasetError(f"src: {src}: 'observations' has shape {obs.shape}; expected (N, D) or (N, H, W, 3)")
    if len(members["actions"].shape) != 2:
        raise DatasetError(f"src: {src}: 'actions' has shape {members['actions'].shape}; expected (N, A)")
    return archive, members


def _fingerprint(src: Path) -> str:
    st = src.stat()
    return hashlib.sha1(f"{src.resolve()}:{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()[:16]


def import_ogbench(src: str | Path, out: str | Path, task: str = "ogbench", chunk: int = 4096,
                   overwrite: bool = False, progress: bool = True) -> dict:
    """Import; returns the report (episodes, frames, skipped trajectories with reasons, the data's action range)."""
    src, out = Path(src).expanduser(), Path(out).expanduser()
    if not src.is_file():
        raise FileNotFoundError(f"src: {src} does not exist")
    settings = {"source": str(src.resolve()), "format": "ogbench", "task": task, "fingerprint": _fingerprint(src)}
    previous = existing_import(out, settings, overwrite)
    if previous is not None:
        return previous
    archive, members = _open_members(src)
    obs, actions = members["observations"], members["actions"]
    visual = len(obs.shape) == 4
    states = [members[k] for k in ("qpos", "qvel") if k in members] if visual else [obs]
    state_dim = sum(int(np.prod(m.shape[1:])) for m in states)
    report = {"episodes": 0, "frames": 0, "skipped": [], "visual": visual,
              "action_min": None, "action_max": None}
    writer = DatasetWriter(out, task=task, image_size=obs.shape[1:3] if visual else 0, state_dim=state_dim,
                           action_low=-np.ones(actions.shape[1]), action_high=np.ones(actions.shape[1]),
                           collection=settings, overwrite=overwrite)  # published only if the block below ends well
    pending: dict[str, list[np.ndarray]] = {"image": [], "state": [], "action": []}

    def flush_episode(start_frame: int) -> None:
        frames = sum(len(a) for a in pending["action"])
        if frames >= 2:
            image = np.concatenate(pending["image"]) if visual else np.zeros((frames, 0, 0, 3), np.uint8)
            writer.add_episode(image=image, state=np.concatenate(pending["state"]),
                               action=np.concatenate(pending["action"]))
            report["episodes"] += 1
            report["frames"] += frames
        elif frames:
            report["skipped"].append({"trajectory": f"frames {start_frame}..{start_frame + frames - 1}",
                                      "reason": f"{frames} frame (an episode needs at least 2)"})
        for v in pending.values():
            v.clear()

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn("importing"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with writer:
        with archive, Progress(*columns, disable=not progress, transient=True) as bar:
            job = bar.add_task("import", total=obs.shape[0])
            start = 0
            while obs.done < obs.shape[0]:
                first = obs.done
                o, a, ends = obs.read(chunk), actions.read(chunk), members["terminals"].read(chunk)
                if not visual:
                    s = o.astype(np.float32).reshape(len(o), -1)
                elif states:
                    s = np.concatenate([m.read(chunk).reshape(len(o), -1) for m in states], axis=1).astype(np.float32)
                else:
                    s = np.zeros((len(o), 0), np.float32)
                lo, hi = a.min(initial=np.inf), a.max(initial=-np.inf)
                report["action_min"] = float(lo if report["action_min"] is None else min(lo, report["action_min"]))
                report["action_max"] = float(hi if report["action_max"] is None else max(hi, report["action_max"]))
                cuts = [0, *(np.flatnonzero(np.asarray(ends).reshape(-1) > 0) + 1).tolist()]
                for begin, stop in zip(cuts, [*cuts[1:], len(o)], strict=True):
                    if stop > begin:
                        if visual:
                            pending["image"].append(o[begin:stop])
                        pending["state"].append(s[begin:stop])
                        pending["action"].append(np.clip(a[begin:stop], -1.0, 1.0).astype(np.float32))
                    if stop in cuts[1:]:  # a terminal ends the episode at frame first + stop - 1
                        flush_episode(start)
                        start = first + stop
                bar.update(job, completed=obs.done)
            flush_episode(start)  # a last trajectory without a terminal flag
        if report["episodes"] == 0:
            raise DatasetError(f"src: {src}: no trajectory of at least 2 frames")
        writer.meta["collection"]["import"] = report
    return report


def main(argv: list[str] | None = None) -> int:
    def run(args: dict) -> int:
        report = import_ogbench(args["src"], args["out"], args["task"], args["chunk"], args["overwrite"])
        kind = "images and states" if report.get("visual") else "states (no images: train with task.obs=state)"
        summary = (f"{report['episodes']} episodes, {report['frames']} frames of {kind}; actions in "
                   f"[{report['action_min']:.3f}, {report['action_max']:.3f}]")
        return print_report(args["out"], args["src"], report, summary, name="trajectory")

    return CLI.main(argv, run, errors=(DatasetError, FileNotFoundError, FileExistsError))


if __name__ == "__main__":
    sys.exit(main())
