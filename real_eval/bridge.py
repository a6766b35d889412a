"""Readers for Bridge data (docs/bridge.md): the raw robot layout, the numpy layout and RLDS TFRecord shards.

Both yield `Trajectory` records: frames resized to a square image size (128 by default; the numpy layout is
already 128x128), the 7-D `full_state` per frame, the 7-D actions between frames and the language instruction.
Pickles go through `real_eval.safe_pickle`; every problem raises a `TrajectoryError` naming the file.
"""

from __future__ import annotations

import datetime as _dt
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from real_eval import safe_pickle

LATENCY_FIX_DATE = _dt.date(2021, 7, 23)  # data recorded before this needs obs[1:], actions[:-1]
_DATE = re.compile(r"(\d{4})-(\d{2})-(\d{2})_\d{2}-\d{2}-\d{2}")


class TrajectoryError(ValueError):
    """A trajectory that cannot be read; the message names the file and what was wrong."""


@dataclass
class Trajectory:
    name: str  # where it came from (folder, or file and index)
    images: np.ndarray  # (T + 1, S, S, 3) uint8
    states: np.ndarray  # (T + 1, 7) float32: x, y, z, roll, pitch, yaw, gripper
    actions: np.ndarray  # (T, 7) float32
    language: str = ""

    def __post_init__(self):
        if not len(self.images) == len(self.states) == len(self.actions) + 1:
            raise TrajectoryError(f"{self.name}: {len(self.images)} frames, {len(self.states)} states and "
                                  f"{len(self.actions)} actions (expected T + 1, T + 1, T)")
        if len(self.actions) < 1:
            raise TrajectoryError(f"{self.name}: no actions")


def resize(image: np.ndarray, size: int) -> np.ndarray:
    """Full frame to size x size (no crop, as Bridge's own 128x128 conversion), bilinear."""
    if image.shape[0] == image.shape[1] == size:
        return image
    return np.asarray(Image.fromarray(image).resize((size, size), Image.BILINEAR))


def _recorded_on(folder: Path) -> _dt.date | None:
    for part in reversed(folder.parts):
        m = _DATE.fullmatch(part)
        if m:
            return _dt.date(*map(int, m.groups()))
    return None


def _language(folder: Path) -> str:
    file = folder / "lang.txt"
    if not file.is_file():
        return ""
    lines = [line.strip() for line in file.read_text(errors="replace").splitlines()]
    return next((line for line in lines if line and "confidence" not in line), "")


def _actions(policy_out, file: Path) -> np.ndarray:
    """Both forms of policy_out.pkl: a list of dicts with 'actions', or (older data) a list of arrays."""
    if not isinstance(policy_out, list | tuple):
        raise TrajectoryError(f"{file}: expected a list of per-step entries, got {type(policy_out).__name__}")
    rows = []
    for t, entry in enumerate(policy_out):
        value = entry.get("actions") if isinstance(entry, dict) else entry
        try:
            row = np.asarray(value, dtype=np.float64).reshape(-1) if value is not None else np.zeros(0)
        except (ValueError, TypeError) as exc:
            raise TrajectoryError(f"{file}: step {t}: the action is not numeric ({exc})") from exc
        if row.shape != (7,):
            raise TrajectoryError(f"{file}: step {t}: expected a 7-D action, got shape {row.shape}")
        rows.append(row)
    return np.array(rows, np.float32).reshape(-1, 7)


def read_raw(folder: str | Path, image_size: int = 128, latency_shift: bool | None = None) -> Trajectory:
    """One raw trajectory folder (`images0/im_{t}.jpg`, `obs_dict.pkl`, `policy_out.pkl`, optional `lang.txt`).

    `latency_shift=None` applies Bridge's one-step shift when the folder's date is before 2021-07-23.
    """
    folder = Path(folder)
    for name in ("obs_dict.pkl", "policy_out.pkl"):
        if not (folder / name).is_file():
            raise TrajectoryError(f"{folder / name}: missing")
    try:
        obs = safe_pickle.load(folder / "obs_dict.pkl")
        policy_out = safe_pickle.load(folder / "policy_out.pkl")
    except safe_pickle.pickle.UnpicklingError as exc:
        raise TrajectoryError(str(exc)) from exc
    if not isinstance(obs, dict) or "full_state" not in obs:
        raise TrajectoryError(f"{folder / 'obs_dict.pkl'}: expected a dict with 'full_state'")
    try:
        states = np.asarray(obs["full_state"], np.float64)
    except (ValueError, TypeError) as exc:  # e.g. a string or ragged lists where numbers belong
        raise TrajectoryError(f"{folder / 'obs_dict.pkl'}: full_state is not numeric ({exc})") from exc
    if states.ndim != 2 or states.shape[1] != 7:
        raise TrajectoryError(f"{folder / 'obs_dict.pkl'}: full_state has shape {states.shape}, expected (T+1, 7)")
    actions = _actions(policy_out, folder / "policy_out.pkl")
    frames = sorted((folder / "images0").glob("im_*.jpg"), key=lambda p: int(p.stem.split("_")[1]))
    if len(frames) != len(states):
        raise TrajectoryError(f"{folder / 'images0'}: {len(frames)} frames for {len(states)} states")
    images = []
    for file in frames:
        try:
            with Image.open(file) as im:
                images.append(resize(np.asarray(im.convert("RGB")), image_size))
        except (OSError, ValueError) as exc:
            raise TrajectoryError(f"{file}: unreadable JPEG ({exc})") from exc
    images = np.stack(images)
    shift = latency_shift if latency_shift is not None else (
        (_recorded_on(folder) or LATENCY_FIX_DATE) < LATENCY_FIX_DATE)
    if shift:  # the recorded observation lagged the action by one step
        images, states, actions = images[1:], states[1:], actions[:-1]
    return Trajectory(str(folder), images, states.astype(np.float32), actions, _language(folder))


def find_raw(root: str | Path) -> list[Path]:
    """Every trajectory folder below `root` (a folder holding `images0/` or `obs_dict.pkl`), sorted."""
    root = Path(root)
    found = {p.parent for p in root.rglob("obs_dict.pkl")} | {p.parent for p in root.rglob("images0")}
    return sorted(found)


def read_numpy(file: str | Path, image_size: int = 128) -> Iterator[Trajectory]:
    """Trajectories of a numpy-layout file (`train/out.npy`, `val/out.npy`)."""
    file = Path(file)
    try:
        data = safe_pickle.load_object_npy(file)
    except safe_pickle.pickle.UnpicklingError as exc:
        raise TrajectoryError(str(exc)) from exc
    for i, traj in enumerate(np.asarray(data, dtype=object).reshape(-1)):
        name = f"{file}[{i}]"
        if not isinstance(traj, dict) or not {"observations", "next_observations", "actions"} <= set(traj):
            raise TrajectoryError(f"{name}: expected a dict with observations, next_observations and actions")
        obs, nxt = traj["observations"], traj["next_observations"]
        if not obs or len(obs) != len(nxt) or len(obs) != len(traj["actions"]):
            raise TrajectoryError(f"{name}: {len(obs)} observations, {len(nxt)} next_observations, "
                                  f"{len(traj['actions'])} actions")
        frames = [o["images0"] for o in obs] + [nxt[-1]["images0"]]
        states = [o["state"] for o in obs] + [nxt[-1]["state"]]
        language = traj.get("language") or [""]
        yield Trajectory(name, np.stack([resize(np.asarray(f, np.uint8), image_size) for f in frames]),
                         np.asarray(states, np.float32).reshape(-1, 7),
                         np.asarray(traj["actions"], np.float32).reshape(-1, 7),
                         str(language[0] if isinstance(language, list | tuple) else language))


def find_numpy(root: str | Path) -> list[Path]:
    root = Path(root)
    return sorted(root.rglob("out.npy")) if root.is_dir() else [root]


# ---------------------------------------------------------------------------------- RLDS (Open X-Embodiment)
RLDS_IMAGE, RLDS_STATE, RLDS_ACTION = "steps/observation/image_0", "steps/observation/state", "steps/action"
RLDS_LANGUAGE = "steps/language_instruction"


def find_rlds(root: str | Path) -> list[Path]:
    """The TFRecord shards of an RLDS dataset folder (`bridge_dataset-train.tfrecord-00000-of-01024`, ...), sorted;
    a file is taken as it is."""
    root = Path(root)
    return sorted(p for p in root.rglob("*.tfrecord*") if p.is_file()) if root.is_dir() else [root]


def _rlds_frame(data: bytes, name: str, step: int, image_size: int) -> np.ndarray:
    import io

    try:
        image = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
    except Exception as exc:  # PIL raises several types for undecodable bytes
        raise TrajectoryError(f"{name}: field '{RLDS_IMAGE}' step {step} is not a decodable image ({exc})") from exc
    return resize(image, image_size)


def read_rlds(file: str | Path, image_size: int = 128, verify: bool = True) -> Iterator[Trajectory]:
    """Episodes of one RLDS TFRecord shard, as TFDS writes Bridge V2 for Open X-Embodiment: one tf.train.Example
    per episode with the steps' features flattened (`steps/observation/image_0`: encoded frames,
    `steps/observation/state` and `steps/action`: T x 7 floats, `steps/language_instruction`).

    RLDS step t holds (o_t, a_t); the last step's action has no next frame, so a T-step episode gives T frames and
    the T - 1 actions between them."""
    for name, ex in _examples(Path(file), verify):
        missing = [k for k in (RLDS_IMAGE, RLDS_STATE, RLDS_ACTION) if k not in ex]
        if missing:
            raise TrajectoryError(f"{name}: no field {', '.join(repr(k) for k in missing)} (an RLDS episode "
                                  f"needs {RLDS_IMAGE}, {RLDS_STATE} and {RLDS_ACTION})")
        frames, states, actions = ex[RLDS_IMAGE], ex[RLDS_STATE], ex[RLDS_ACTION]
        steps = len(frames)
        if not isinstance(frames, list) or steps < 2:
            raise TrajectoryError(f"{name}: field '{RLDS_IMAGE}' holds {steps} encoded frames; need >= 2")
        for key, values in ((RLDS_STATE, states), (RLDS_ACTION, actions)):
            if isinstance(values, list) or values.size != 7 * steps:
                raise TrajectoryError(f"{name}: field '{key}' holds {len(values)} values; expected "
                                      f"{steps} steps x 7")
        language = ex.get(RLDS_LANGUAGE) or [b""]
        yield Trajectory(name, np.stack([_rlds_frame(f, name, t, image_size) for t, f in enumerate(frames)]),
                         states.reshape(steps, 7).astype(np.float32),
                         actions.reshape(steps, 7)[:-1].astype(np.float32),
                         language[0].decode("utf-8", "replace") if isinstance(language, list) else "")


def _examples(file: Path, verify: bool) -> Iterator[tuple[str, dict]]:
    """(`file[i]`, the decoded tf.train.Example) of each record; framing and decoding problems as TrajectoryError."""
    from real_eval.tfrecord import RecordError, parse_example, read_records

    try:
        for i, record in enumerate(read_records(file, verify)):
            try:
                yield f"{file}[{i}]", parse_example(record)
            except RecordError as exc:
                raise TrajectoryError(f"{file}[{i}]: not a tf.train.Example ({exc})") from exc
    except RecordError as exc:
        raise TrajectoryError(str(exc)) from exc


# ---------------------------------------------------------------- BridgeData V2's own TFRecords (bridge_data_v2)
TFRECORD_FIELDS = ("observations/images0", "observations/state", "next_observations/images0",
                   "next_observations/state", "actions")


def find_tfrecord(root: str | Path) -> list[Path]:
    """The `out.tfrecord` files (`<scene>/<task>/<k>/train/out.tfrecord`, `.../val/...`) below `root`, sorted; a
    file is taken as it is."""
    root = Path(root)
    return sorted(p for p in root.rglob("*.tfrecord") if p.is_file()) if root.is_dir() else [root]


def read_tfrecord(file: str | Path, image_size: int = 128, verify: bool = True) -> Iterator[Trajectory]:
    """Trajectories of one TFRecord file as BridgeData V2's `bridgedata_numpy_to_tfrecord.py` writes them (the
    layout its JAX training code reads): one tf.train.Example per trajectory, each feature a one-element bytes list
    holding a `tf.io.serialize_tensor` TensorProto: `observations/images0` uint8 (T, 128, 128, 3),
    `observations/state` float32 (T, 7), the same under `next_observations/`, `actions` float32 (T, 7),
    `terminals`, `truncates` and `language` (strings)."""
    from real_eval.tfrecord import RecordError, parse_tensor

    for name, ex in _examples(Path(file), verify):
        missing = [k for k in TFRECORD_FIELDS if k not in ex]
        if missing:
            hint = " (this looks like an RLDS shard: format=rlds)" if RLDS_IMAGE in ex else ""
            raise TrajectoryError(f"{name}: no field {', '.join(repr(k) for k in missing)}{hint}")
        tensors = {}
        for key in (*TFRECORD_FIELDS, "language"):
            value = ex.get(key)
            if value is None:
                continue
            if not isinstance(value, list) or len(value) != 1:
                raise TrajectoryError(f"{name}: field '{key}' is not one serialized tensor (a bytes list of one)")
            try:
                tensors[key] = parse_tensor(value[0])
            except RecordError as exc:
                raise TrajectoryError(f"{name}: field '{key}': {exc}") from exc
        obs, nxt = tensors["observations/images0"], tensors["next_observations/images0"]
        steps = len(tensors["actions"])
        expected = {"observations/images0": (steps, None, None, 3), "next_observations/images0": (steps, None,
                    None, 3), "observations/state": (steps, 7), "next_observations/state": (steps, 7),
                    "actions": (steps, 7)}
        for key, shape in expected.items():
            got = tensors[key].shape
            if len(got) != len(shape) or any(e is not None and g != e for g, e in zip(got, shape, strict=True)):
                shown = "x".join("S" if e is None else str(e) for e in shape)
                raise TrajectoryError(f"{name}: field '{key}' has shape {list(got)}; expected {shown} "
                                      f"({steps} actions)")
        if steps < 1 or obs.dtype != np.uint8 or nxt.dtype != np.uint8:
            raise TrajectoryError(f"{name}: {steps} actions, images of dtype {obs.dtype}; expected >= 1 and uint8")
        frames = np.concatenate([obs, nxt[-1:]])
        states = np.concatenate([tensors["observations/state"], tensors["next_observations/state"][-1:]])
        language = tensors.get("language", np.zeros(0, dtype=object)).reshape(-1)
        text = language[0] if len(language) and isinstance(language[0], bytes) else b""
        yield Trajectory(name, np.stack([resize(np.ascontiguousarray(f), image_size) for f in frames]),
                         states.astype(np.float32), tensors["actions"].astype(np.float32),
                         text.decode("utf-8", "replace"))
