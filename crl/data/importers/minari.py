"""Minari datasets (HDF5) into the project's dataset format, episode by episode.

    python -m crl.data.importers.minari src=~/.minari/datasets/D4RL/pointmaze/umaze-v2 out=~/data/umaze

A Minari dataset (minari.farama.org, "Dataset Standards") is a folder whose `data/main_data.hdf5` holds one group
per episode, `episode_<id>`, with `actions` (T, A), `rewards`, `terminations`, `truncations` (T,), `infos`, and
`observations`: T + 1 rows (the first and the final observation included), a dataset for a Box space or a group of
datasets for a Dict space (goal-conditioned ones: `observation`, `achieved_goal`, `desired_goal`). Each episode
becomes one of T + 1 frames whose last action is a zero pad (the format pairs every frame with an action).

`state=` names the observation keys concatenated into the state (default `observation`; for a Box space the
observations themselves); `image=` names a uint8 (T + 1, H, W, 3) key to keep as frames (default: none, a
dataset of states). `desired_goal` is the environment's commanded goal, not something the agent reached, so it is
not part of the state by default. The action bounds are the data's own range, reported.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np

from crl.cli import Arg, Tool
from crl.data.format import DatasetError
from crl.data.importers import EpisodeImport, existing_import, print_report

CLI = Tool("python -m crl.data.importers.minari", "A Minari dataset (its folder or its main_data.hdf5) into the "
           "project's dataset format: atomic, idempotent, with a report of what was skipped and why.", {
    "src": Arg(Path, help="the Minari dataset folder, or its data/main_data.hdf5"),
    "out": Arg(Path, help="the dataset folder to write"),
    "state": Arg(str, "observation", help="observation keys concatenated into the state (comma-separated)"),
    "image": Arg(str, "", help="an observation key holding uint8 (H, W, 3) frames to keep; empty: none"),
    "task": Arg(str, "minari", help="the task name recorded in the dataset"),
    "overwrite": Arg(bool, False, help="replace an existing out dataset"),
})


def _data_file(src: Path) -> Path:
    if src.is_file():
        return src
    for candidate in (src / "data" / "main_data.hdf5", src / "main_data.hdf5"):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"src: no data/main_data.hdf5 under {src} (a Minari dataset folder holds one)")


def _observation(group, name: str, keys: list[str], file: Path):
    """The (T + 1, ...) arrays of `keys` under an episode's `observations` (a dataset or a group of datasets)."""
    obs = group.get("observations")
    if obs is None:
        raise DatasetError(f"{file}: {name} has no 'observations'")
    import h5py

    if isinstance(obs, h5py.Dataset):
        return [np.asarray(obs)]
    missing = [k for k in keys if k not in obs]
    if missing:
        raise DatasetError(f"{file}: {name}/observations has no {', '.join(repr(k) for k in missing)}; it holds "
                           f"{', '.join(sorted(obs))}")
    return [np.asarray(obs[k]) for k in keys]


def import_minari(src: str | Path, out: str | Path, state: str = "observation", image: str = "",
                  task: str = "minari", overwrite: bool = False) -> dict:
    """Import; returns the report (episodes, frames, skipped episodes with reasons, the action range)."""
    import h5py

    src, out = Path(src).expanduser(), Path(out).expanduser()
    if not src.exists():
        raise FileNotFoundError(f"src: {src} does not exist")
    file = _data_file(src)
    st = file.stat()
    settings = {"source": str(file.resolve()), "format": "minari", "state": state, "image": image, "task": task,
                "fingerprint": hashlib.sha1(f"{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()[:16]}
    previous = existing_import(out, settings, overwrite)
    if previous is not None:
        return previous
    keys = [k for k in state.split(",") if k]
    try:
        h5 = h5py.File(file, "r")
    except OSError as exc:
        raise DatasetError(f"src: {file} is not a readable HDF5 file ({exc})") from exc
    with h5:
        names = sorted((n for n in h5 if n.startswith("episode_")), key=lambda n: int(n.split("_")[1])
                       if n.split("_")[1].isdigit() else -1)
        if not names:
            raise DatasetError(f"src: {file} holds no episode_<id> groups (a Minari main_data.hdf5 does)")
        with EpisodeImport(out, task, settings, overwrite) as dataset:
            for name in names:
                group = h5[name]
                if "actions" not in group:
                    raise DatasetError(f"{file}: {name} has no 'actions'")
                actions = np.asarray(group["actions"], np.float32).reshape(len(group["actions"]), -1)
                states = np.concatenate([a.reshape(len(a), -1) for a in _observation(group, name, keys, file)], 1)
                frames = _observation(group, name, [image], file)[0] if image else None
                steps = len(actions)
                if len(states) != steps + 1 or (frames is not None and len(frames) != steps + 1):
                    dataset.skip(episode=name, reason=f"{len(states)} observations for {steps} actions (expected "
                                                      "one more)")
                    continue
                if frames is not None and (frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[3] != 3):
                    raise DatasetError(f"{file}: {name}/observations/{image} is {frames.dtype} {frames.shape}; "
                                       "expected uint8 (T + 1, H, W, 3) frames")
                if steps < 1:
                    dataset.skip(episode=name, reason="no steps")
                    continue
                dataset.add(frames if image else np.zeros((len(states), 0, 0, 3), np.uint8), states, actions)
            dataset.finish(if_empty=f"src: {file}: no episode could be read: "
                           + "; ".join(s["reason"] for s in dataset.report["skipped"][:3]))
    return dataset.report


def main(argv: list[str] | None = None) -> int:
    def run(args: dict) -> int:
        report = import_minari(args["src"], args["out"], args["state"], args["image"], args["task"],
                               args["overwrite"])
        return print_report(args["out"], args["src"], report, f"{report.get('episodes')} episodes, "
                            f"{report.get('frames')} frames")

    return CLI.main(argv, run, errors=(DatasetError, FileNotFoundError, FileExistsError))


if __name__ == "__main__":
    sys.exit(main())
