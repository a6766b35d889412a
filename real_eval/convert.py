"""Convert Bridge data into the project's dataset format (crl/data/format.py).

    python -m real_eval.convert src=<dir> out=<path> [format=raw|numpy|tfrecord|rlds] [image_size=128]
                                [latency_shift=auto] [overwrite=true]

A trajectory that cannot be read (corrupt JPEG, truncated or unsafe pickle, missing file, mismatched frame and
action counts) is skipped and listed in the conversion report (`meta.json` -> `conversion`, and printed) instead of
aborting the run. Re-running with the same source and settings finds the finished dataset and changes nothing;
other settings are refused unless `overwrite=true`. Each Bridge trajectory of T actions becomes an episode of T + 1
frames; the last frame's action is zero (the format never samples it as a transition).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from crl.cli import Arg, Tool
from crl.data.format import DatasetError, DatasetWriter
from crl.data.importers import existing_import
from real_eval.bridge import (
    Trajectory,
    TrajectoryError,
    find_numpy,
    find_raw,
    find_rlds,
    find_tfrecord,
    read_numpy,
    read_raw,
    read_rlds,
    read_tfrecord,
)

ACTION_LOW = np.array([-0.05, -0.05, -0.05, -0.25, -0.25, -0.25, 0.0], np.float32)  # the robot's own clipping
ACTION_HIGH = np.array([0.05, 0.05, 0.05, 0.25, 0.25, 0.25, 1.0], np.float32)
CLI = Tool("python -m real_eval.convert", "Bridge data (raw folders, numpy exports or RLDS TFRecord shards) into "
           "the project's dataset "
           "format; atomic, idempotent, with a report of what was skipped and why.", {
    "src": Arg(Path, help="the Bridge data folder"),
    "out": Arg(Path, help="the dataset folder to write"),
    "format": Arg(str, "raw", choices=("raw", "numpy", "tfrecord", "rlds"),
               help="the source layout: raw robot folders, numpy out.npy, BridgeData V2 out.tfrecord, RLDS shards"),
    "image_size": Arg(int, 128, min=8, help="square frame size of the output"),
    "latency_shift": Arg(str, "auto", choices=("auto", "true", "false"),
                         help="pair each action with the next frame (Bridge's recording latency); auto decides per "
                              "source"),
    "overwrite": Arg(bool, False, help="replace an existing out dataset"),
})


def _fingerprint(files: list[Path]) -> str:
    """Names, sizes and modification times of the source files: changes when the source does."""
    h = hashlib.sha1()
    for f in files:
        st = f.stat()
        h.update(f"{f}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:16]


def _source_files(src: Path, fmt: str) -> list[Path]:
    if fmt == "numpy":
        return find_numpy(src)
    if fmt == "rlds":
        return find_rlds(src)
    if fmt == "tfrecord":
        return find_tfrecord(src)
    return sorted(f for folder in find_raw(src) for f in folder.rglob("*") if f.is_file())


READERS = {"numpy": (find_numpy, read_numpy), "tfrecord": (find_tfrecord, read_tfrecord),
           "rlds": (find_rlds, read_rlds)}  # the layouts of files holding many trajectories


def _trajectories(src: Path, fmt: str, image_size: int, shift: bool | None):
    """(name, Trajectory or the error that skipped it)."""
    if fmt in READERS:  # files of many trajectories: a broken file skips its remaining ones
        find, read = READERS[fmt]
        for file in find(src):
            try:
                yield from ((t.name, t) for t in read(file, image_size))
            except TrajectoryError as exc:
                yield str(file), exc
    else:
        for folder in find_raw(src):
            try:
                yield str(folder), read_raw(folder, image_size, shift)
            except TrajectoryError as exc:
                yield str(folder), exc


def convert(src: str | Path, out: str | Path, fmt: str = "raw", image_size: int = 128,
            latency_shift: bool | None = None, overwrite: bool = False, progress: bool = True) -> dict:
    """Convert; returns the conversion report (converted count, skipped trajectories with reasons)."""
    src, out = Path(src).expanduser().resolve(), Path(out).expanduser()
    if fmt != "raw" and fmt not in READERS:
        raise ValueError(f"format: expected raw, {', '.join(READERS)}, got {fmt!r}")
    if not src.is_dir() and not (fmt in READERS and src.is_file()):
        raise FileNotFoundError(f"src: {src} does not exist")
    files = _source_files(src, fmt)
    if not files:
        raise FileNotFoundError(f"src: no Bridge {fmt} data under {src} (see docs/bridge.md for the layouts read)")
    settings = {"source": str(src), "format": fmt, "image_size": image_size, "latency_shift": latency_shift,
                "fingerprint": _fingerprint(files)}
    previous = existing_import(out, settings, overwrite, key="conversion", verb="converted")
    if previous is not None:
        return previous
    report = {"converted": 0, "frames": 0, "skipped": []}
    columns = (TextColumn("converting"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    # the writer publishes the dataset only if the block ends without an exception (Ctrl-C included)
    with DatasetWriter(out, task="bridge", image_size=image_size, state_dim=7, action_low=ACTION_LOW,
                       action_high=ACTION_HIGH, collection=settings, overwrite=overwrite) as writer:
        with Progress(*columns, disable=not progress, transient=True) as bar:
            job = bar.add_task("convert", total=len(find_raw(src)) if fmt == "raw" else None)
            for name, traj in _trajectories(src, fmt, image_size, latency_shift):
                bar.advance(job)
                if isinstance(traj, Exception):
                    report["skipped"].append({"trajectory": name, "reason": str(traj)})
                    continue
                _add(writer, traj)
                report["converted"] += 1
                report["frames"] += len(traj.images)
        if report["converted"] == 0:
            raise DatasetError(f"src: none of the trajectories under {src} could be read: "
                               + "; ".join(s["reason"] for s in report["skipped"][:3]))
        writer.meta["collection"]["conversion"] = report
    return report


def _add(writer: DatasetWriter, traj: Trajectory) -> None:
    actions = np.concatenate([traj.actions, np.zeros((1, 7), np.float32)])
    writer.add_episode(image=traj.images, state=traj.states, action=actions)


def main(argv: list[str] | None = None) -> int:
    def run(args: dict) -> int:
        shift = args["latency_shift"]
        report = convert(args["src"], args["out"], args["format"], args["image_size"],
                         None if shift == "auto" else shift == "true", args["overwrite"])
        state = "already converted, unchanged" if report.get("unchanged") else "converted"
        print(f"{args['out']}: {state}: {report['converted']} trajectories, {report['frames']} frames; "
              f"{len(report['skipped'])} skipped")
        for s in report["skipped"]:
            print(f"  skipped {s['trajectory']}: {s['reason']}")
        print(json.dumps({k: v for k, v in report.items() if k != "skipped"}))
        return 0

    return CLI.main(argv, run, errors=(ValueError, FileNotFoundError, FileExistsError, DatasetError))


if __name__ == "__main__":
    sys.exit(main())
