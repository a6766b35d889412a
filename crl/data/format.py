"""The project's one on-disk format for offline episodes.

A dataset is a folder:

    meta.json            schema version, task, image size, action space, collection settings, field shapes
    image.npy            (N, H, W, 3) uint8   every frame of every episode, episodes back to back
    state.npy            (N, S) float32       low-dimensional state of each frame
    action.npy           (N, A) float32       action taken at each frame
    episode_bounds.npy   (E + 1,) int64       episode e is the frame range [bounds[e], bounds[e + 1])

meta.json also records each field's SHA-256 (of its array bytes, in C order, not of the .npy header) and
`content_sha256`, one digest of them all: two datasets with the same digest hold the same numbers, so runs on two
machines can be checked to have trained on the same data (`verify_dataset` recomputes them).

The action of an episode's last frame has no recorded outcome and is never sampled as a transition. Arrays are
.npy files opened memory-mapped, so a dataset larger than RAM trains. `DatasetWriter` streams episodes into a
temporary folder and renames it into place only when complete, so a half-written dataset never exists under the
final name and an existing dataset is never overwritten unless asked.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import re
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

SCHEMA_VERSION = 1
FORMAT_NAME = "crl-episodes"
META_FILE = "meta.json"
FRAME_FIELDS = ("image", "state", "action")
DTYPES = {"image": np.uint8, "state": np.float32, "action": np.float32, "episode_bounds": np.int64}
_HEADER_BYTES = 256  # reserved .npy header, filled in when the final shape is known


class DatasetError(ValueError):
    """A dataset problem; the message names the file and the field."""


@dataclass(frozen=True)
class EpisodeDataset:
    """A read-only, memory-mapped dataset. Index frames with `image[i]`, episodes with `episode_bounds`."""

    path: Path
    meta: dict[str, Any]
    image: np.ndarray
    state: np.ndarray
    action: np.ndarray
    episode_bounds: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.episode_bounds[-1])

    @property
    def num_episodes(self) -> int:
        return len(self.episode_bounds) - 1

    @property
    def image_shape(self) -> tuple[int, int, int]:
        return tuple(self.image.shape[1:])  # type: ignore[return-value]

    @property
    def action_dim(self) -> int:
        return int(self.action.shape[1])

    def episode(self, e: int) -> dict[str, np.ndarray]:
        lo, hi = int(self.episode_bounds[e]), int(self.episode_bounds[e + 1])
        return {"image": self.image[lo:hi], "state": self.state[lo:hi], "action": self.action[lo:hi]}


def open_dataset(path: str | os.PathLike) -> EpisodeDataset:
    """Open and validate a dataset; any problem raises one DatasetError naming the file and field."""
    path = Path(path).expanduser()
    meta_path = path / META_FILE
    if not path.is_dir():
        raise DatasetError(f"{path}: no dataset folder here (expected a folder holding {META_FILE} and .npy files)")
    if not meta_path.is_file():
        raise DatasetError(f"{meta_path}: missing; {path} is not a {FORMAT_NAME} dataset")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{meta_path}: not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise DatasetError(f"{meta_path}: expected a JSON object at the top level, got {type(meta).__name__}")
    if meta.get("format") != FORMAT_NAME:
        raise DatasetError(f"{meta_path}: field 'format' is {meta.get('format')!r}, expected {FORMAT_NAME!r}")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(
            f"{meta_path}: field 'schema_version' is {meta.get('schema_version')!r}, this code reads {SCHEMA_VERSION}"
        )
    _check_meta_fields(meta_path, meta)
    arrays = {name: _load_array(path, name, meta) for name in (*FRAME_FIELDS, "episode_bounds")}
    bounds = arrays["episode_bounds"]
    num_frames = arrays["image"].shape[0]
    _check_bounds(path / "episode_bounds.npy", bounds, num_frames)
    for name in FRAME_FIELDS:
        if arrays[name].shape[0] != num_frames:
            raise DatasetError(
                f"{path / (name + '.npy')}: field '{name}' has {arrays[name].shape[0]} frames, "
                f"image.npy has {num_frames}"
            )
    if arrays["image"].ndim != 4 or arrays["image"].shape[-1] != 3:
        raise DatasetError(
            f"{path / 'image.npy'}: field 'image' has shape {arrays['image'].shape}, expected (N, H, W, 3)"
        )
    h, w = meta["image_size"]  # checked by _check_meta_fields
    if tuple(arrays["image"].shape[1:3]) != (h, w):
        raise DatasetError(
            f"{path / 'image.npy'}: field 'image' is {arrays['image'].shape[1:3]} pixels, "
            f"meta.json says image_size={[h, w]}"
        )
    space = meta["action_space"]
    for bound in ("low", "high"):
        if len(space[bound]) != arrays["action"].shape[1]:
            raise DatasetError(f"{meta_path}: field 'action_space.{bound}' has {len(space[bound])} values, "
                               f"action.npy has {arrays['action'].shape[1]} dimensions")
    return EpisodeDataset(path=path, meta=meta, **arrays)


ALL_FIELDS = (*FRAME_FIELDS, "episode_bounds")


def content_digest(field_digests: dict[str, str]) -> str:
    """One SHA-256 for a whole dataset, from its fields' digests: what `content_sha256` in meta.json records."""
    return hashlib.sha256("".join(f"{name}:{field_digests[name]}\n" for name in ALL_FIELDS).encode()).hexdigest()


def field_digests(dataset: EpisodeDataset, chunk_bytes: int = 1 << 26) -> dict[str, str]:
    """Each field's SHA-256, recomputed from its array (read in chunks of about `chunk_bytes`, so a dataset larger
    than RAM is hashed without loading it)."""
    digests = {}
    for name in ALL_FIELDS:
        array = getattr(dataset, name)
        digest = hashlib.sha256()
        rows = max(1, chunk_bytes // max(1, array[:1].nbytes))
        for start in range(0, len(array), rows):
            digest.update(np.ascontiguousarray(array[start:start + rows]).tobytes())
        digests[name] = digest.hexdigest()
    return digests


def verify_dataset(path: str | os.PathLike) -> str:
    """Open a dataset, recompute its digests and compare them with those meta.json records (`checked_digests`);
    returns its content digest."""
    return content_digest(checked_digests(open_dataset(path)))


def checked_digests(dataset: EpisodeDataset) -> dict[str, str]:
    """Each field's digest, recomputed and compared with the recorded one: a field whose numbers changed since it
    was written, or a `content_sha256` its fields do not give, raises a DatasetError naming the file. A dataset
    written before digests were recorded has nothing to compare, and its digests are only computed."""
    digests = field_digests(dataset)
    for name, digest in digests.items():
        recorded = dataset.meta.get("fields", {}).get(name, {}).get("sha256")
        if recorded is not None and recorded != digest:
            raise DatasetError(f"{dataset.path / (name + '.npy')}: field '{name}' has SHA-256 {digest[:12]}..., "
                               f"meta.json records {recorded[:12]}...: its numbers changed after it was written")
    total, recorded = content_digest(digests), dataset.meta.get("content_sha256")
    if recorded is not None and recorded != total:
        raise DatasetError(f"{dataset.path / META_FILE}: field 'content_sha256' is {str(recorded)[:12]}..., but the "
                           f"fields' digests give {total[:12]}...")
    return digests


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number_list(x: Any) -> bool:
    return isinstance(x, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in x)


def _check_meta_fields(meta_path: Path, meta: dict) -> None:
    """The fields of meta.json this code reads, with their types: a wrong one is named, not met as a crash later."""
    size = meta.get("image_size")
    if not (isinstance(size, list) and len(size) == 2 and all(_is_int(v) and v >= 0 for v in size)
            and (size[0] > 0) == (size[1] > 0)):
        raise DatasetError(f"{meta_path}: field 'image_size' is {size!r}, expected [height, width] in pixels "
                           "([0, 0]: a dataset without images)")
    fields = meta.get("fields", {})
    shapes = [v.get("shape", []) if isinstance(v, dict) else None for v in fields.values()] \
        if isinstance(fields, dict) else [None]
    if not all(isinstance(shape, list) and all(_is_int(d) for d in shape) for shape in shapes):
        raise DatasetError(f"{meta_path}: field 'fields' is {fields!r}, expected {{name: {{\"shape\": [ints]}}}}")
    for name, field in fields.items():
        digest = field.get("sha256")
        if digest is not None and not (isinstance(digest, str) and re.fullmatch(r"[0-9a-f]{64}", digest)):
            raise DatasetError(f"{meta_path}: field 'fields.{name}.sha256' is {digest!r}, expected 64 hex digits")
    space = meta.get("action_space")
    if not (isinstance(space, dict) and _is_number_list(space.get("low")) and _is_number_list(space.get("high"))):
        raise DatasetError(f"{meta_path}: field 'action_space' is {space!r}, expected {{\"low\": [numbers], "
                           "\"high\": [numbers]}")


def _load_array(folder: Path, name: str, meta: dict) -> np.ndarray:
    file = folder / f"{name}.npy"
    if not file.is_file():
        raise DatasetError(f"{file}: missing (field '{name}')")
    try:
        array = np.load(file, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise DatasetError(f"{file}: field '{name}' cannot be read ({exc}); the file is truncated or corrupt") from exc
    if array.dtype != DTYPES[name]:
        raise DatasetError(f"{file}: field '{name}' has dtype {array.dtype}, expected {np.dtype(DTYPES[name])}")
    expected = meta.get("fields", {}).get(name, {}).get("shape")  # types checked by _check_meta_fields
    if expected is not None and list(array.shape) != list(expected):
        raise DatasetError(f"{file}: field '{name}' has shape {list(array.shape)}, meta.json says {expected}")
    if name in ("state", "action") and array.ndim != 2:
        raise DatasetError(f"{file}: field '{name}' has shape {array.shape}, expected (N, dim)")
    return array


def _check_bounds(file: Path, bounds: np.ndarray, num_frames: int) -> None:
    if bounds.ndim != 1 or len(bounds) < 2:
        raise DatasetError(f"{file}: field 'episode_bounds' must list at least one episode, got shape {bounds.shape}")
    if bounds[0] != 0 or bounds[-1] != num_frames:
        raise DatasetError(
            f"{file}: field 'episode_bounds' must run from 0 to the frame count {num_frames}, "
            f"got {int(bounds[0])}..{int(bounds[-1])}"
        )
    lengths = np.diff(bounds)
    if (lengths < 2).any():
        e = int(np.flatnonzero(lengths < 2)[0])
        kind = "empty" if lengths[e] <= 0 else "of length 1 (no transition)"
        raise DatasetError(f"{file}: field 'episode_bounds': episode {e} is {kind}; every episode needs >= 2 frames")


class _NpyStream:
    """Append rows to a .npy file whose first dimension is known only at the end."""

    def __init__(self, file: Path, dtype: np.dtype, row_shape: tuple[int, ...]):
        self.file, self.dtype, self.row_shape, self.rows = file, np.dtype(dtype), tuple(row_shape), 0
        self.handle = open(file, "wb")
        self.handle.write(b"\0" * _HEADER_BYTES)
        self.digest = hashlib.sha256()

    def append(self, rows: np.ndarray) -> None:
        rows = np.ascontiguousarray(rows, dtype=self.dtype)
        if rows.shape[1:] != self.row_shape:
            raise DatasetError(f"{self.file.name}: rows of shape {rows.shape[1:]}, expected {self.row_shape}")
        data = rows.tobytes()
        self.handle.write(data)
        self.digest.update(data)
        self.rows += rows.shape[0]

    def close(self) -> None:
        header = {"descr": np.lib.format.dtype_to_descr(self.dtype), "fortran_order": False,
                  "shape": (self.rows, *self.row_shape)}
        text = repr(header).encode("latin1")
        # .npy v1.0: magic, version, uint16 header length, then the header padded with spaces and ended by \n
        body = text + b" " * (_HEADER_BYTES - 10 - len(text) - 1) + b"\n"
        self.handle.seek(0)
        self.handle.write(b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body)
        self.handle.close()


class DatasetWriter:
    """Stream episodes into a new dataset; the dataset appears under `path` only when `close()` succeeds.

        with DatasetWriter(path, task="reach", image_size=48, action_low=..., action_high=..., collection={...}) as w:
            w.add_episode(image=..., state=..., action=...)
    """

    def __init__(self, path: str | os.PathLike, *, task: str, image_size: int | tuple[int, int],
                 state_dim: int, action_low: np.ndarray, action_high: np.ndarray,
                 collection: dict[str, Any] | None = None, overwrite: bool = False, extra: dict | None = None):
        self.path = Path(path).expanduser()
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path}: already exists; refusing to overwrite (pass overwrite=True)")
        self.overwrite = overwrite
        hw = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
        action_low, action_high = np.asarray(action_low, np.float32), np.asarray(action_high, np.float32)
        self.meta: dict[str, Any] = {
            "format": FORMAT_NAME,
            "schema_version": SCHEMA_VERSION,
            "task": task,
            "image_size": list(hw),
            "state_dim": int(state_dim),
            "action_space": {"low": action_low.tolist(), "high": action_high.tolist()},
            "collection": collection or {},
            **(extra or {}),
        }
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.parent / f".{self.path.name}.tmp-{uuid.uuid4().hex[:8]}"
        self.tmp.mkdir()
        self.streams = {
            "image": _NpyStream(self.tmp / "image.npy", np.uint8, (*hw, 3)),
            "state": _NpyStream(self.tmp / "state.npy", np.float32, (int(state_dim),)),
            "action": _NpyStream(self.tmp / "action.npy", np.float32, (len(action_low),)),
        }
        self.bounds = [0]

    def add_episode(self, *, image: np.ndarray, state: np.ndarray, action: np.ndarray) -> None:
        n = len(image)
        if n < 2:
            raise DatasetError(f"{self.path}: episode {len(self.bounds) - 1} has {n} frame(s); need >= 2")
        if not len(state) == len(action) == n:
            raise DatasetError(
                f"{self.path}: episode {len(self.bounds) - 1} has {n} images, {len(state)} states, "
                f"{len(action)} actions"
            )
        if np.asarray(image).dtype != np.uint8:
            raise DatasetError(f"{self.path}: field 'image' must be uint8, got {np.asarray(image).dtype}")
        self.streams["image"].append(image)
        self.streams["state"].append(state)
        self.streams["action"].append(action)
        self.bounds.append(self.bounds[-1] + n)

    def close(self) -> Path:
        if len(self.bounds) < 2:
            self.abort()
            raise DatasetError(f"{self.path}: no episodes were written")
        for stream in self.streams.values():
            stream.close()
        bounds = np.asarray(self.bounds, dtype=np.int64)
        np.save(self.tmp / "episode_bounds.npy", bounds)
        self.meta["num_frames"] = self.bounds[-1]
        self.meta["num_episodes"] = len(self.bounds) - 1
        self.meta["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        self.meta["fields"] = {
            name: {"dtype": str(np.dtype(DTYPES[name])), "shape": [s.rows, *s.row_shape],
                   "sha256": s.digest.hexdigest()}
            for name, s in self.streams.items()
        } | {"episode_bounds": {"dtype": "int64", "shape": [len(self.bounds)],
                                "sha256": hashlib.sha256(bounds.tobytes()).hexdigest()}}
        self.meta["content_sha256"] = content_digest({k: v["sha256"] for k, v in self.meta["fields"].items()})
        (self.tmp / META_FILE).write_text(json.dumps(self.meta, indent=2))
        open_dataset(self.tmp)  # never publish something the reader would refuse
        if self.path.exists() and not self.overwrite:  # another process published it while this one wrote
            self.abort()
            raise FileExistsError(f"{self.path}: appeared while this copy was being written (another process?); "
                                  "that one is kept")
        if self.path.exists():  # overwrite=True: swap in the new one, then drop the old one
            old = self.path.parent / f".{self.path.name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(self.path, old)
            os.rename(self.tmp, self.path)
            shutil.rmtree(old)
        else:
            try:
                os.rename(self.tmp, self.path)
            except OSError as exc:  # the same race, lost between the check and the rename
                self.abort()
                raise FileExistsError(f"{self.path}: appeared while this copy was being written (another "
                                      "process?); that one is kept") from exc
        return self.path

    def abort(self) -> None:
        for stream in self.streams.values():
            if not stream.handle.closed:
                stream.handle.close()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
