"""Fuzzing the readers of untrusted bytes: Bridge pickles (through the restricted unpickler), the robot server's
replies, dataset `meta.json` files, raw Bridge trajectory folders, Bridge numpy files, TFRecord files (BridgeData V2's
own and RLDS shards) and policy checkpoints. Each case is a valid input with random byte edits (flips, truncation,
insertion) or one field deleted or replaced; every case must end in a correct read or the reader's one documented
error, never another exception or a hang (hypothesis' deadline). The default tier runs a short campaign; the slow tier
(`tox -e slow`) a long one. Figures in docs/reliability.md."""

from __future__ import annotations

import collections
import json
import pickle
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crl.data.format import DatasetError, open_dataset
from real_eval import safe_pickle
from real_eval.bridge import TrajectoryError, read_numpy, read_raw, read_rlds, read_tfrecord
from real_eval.widowx_remote import decode, encode

OUTCOMES: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
SHORT, LONG = 150, 3000


@st.composite
def edited(draw, data: bytes) -> bytes:
    """`data` with up to 8 random edits: overwrite a byte, delete a span, insert bytes, or truncate."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 8))):
        kind = draw(st.sampled_from(["flip", "delete", "insert", "truncate"]))
        if not out:
            break
        i = draw(st.integers(0, len(out) - 1))
        if kind == "flip":
            out[i] = draw(st.integers(0, 255))
        elif kind == "delete":
            del out[i:i + draw(st.integers(1, 16))]
        elif kind == "insert":
            out[i:i] = draw(st.binary(min_size=1, max_size=16))
        else:
            del out[i:]
    return bytes(out)


JSON_VALUES = st.recursive(st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True) |
                           st.text(max_size=8), lambda inner: st.lists(inner, max_size=4) |
                           st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=8)
PICKLED_VALUES = st.one_of(st.none(), st.integers(), st.text(max_size=8), st.lists(st.floats(), max_size=6),
                           st.builds(lambda shape, dtype: np.zeros(shape, dtype),
                                     st.lists(st.integers(0, 9), max_size=3).map(tuple),
                                     st.sampled_from([np.float32, np.float64, np.int64, np.uint8, np.bool_])))


@st.composite
def replaced_field(draw, container: dict, values) -> dict:
    """`container` (a dict, possibly nested in lists) with one field deleted or given another value."""
    out = json.loads(json.dumps(container)) if values is JSON_VALUES else dict(container)
    key = draw(st.sampled_from(sorted(out)))
    if draw(st.booleans()):
        del out[key]
    else:
        out[key] = draw(values)
    return out


def _obs_dict() -> dict:
    rng = np.random.default_rng(0)
    return {"full_state": rng.normal(size=(4, 7)), "qpos": rng.normal(size=(4, 6)), "time_stamp": [0.0, 0.2, 0.4, 0.6],
            "eef_transform": [np.eye(4)] * 4, "desired_state": rng.normal(size=(4, 7))}


def _reply() -> dict:
    return {"image": np.zeros((3 * 8 * 8,), np.float32), "state": np.zeros(7), "status": "ok", "env_obs": {"x": 1}}


PICKLE = pickle.dumps(_obs_dict(), protocol=4)
REPLY = encode(_reply())


def _campaign(examples: int):
    return settings(max_examples=examples, deadline=2000, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                           HealthCheck.data_too_large])


def _pickle_case(data: bytes) -> None:
    try:
        safe_pickle.loads(data, "obs_dict.pkl")
        OUTCOMES["restricted unpickler"]["read"] += 1
    except safe_pickle.UnsafePickleError:
        OUTCOMES["restricted unpickler"]["refused (unsafe global)"] += 1
    except pickle.UnpicklingError as exc:
        assert str(exc).startswith("obs_dict.pkl")
        OUTCOMES["restricted unpickler"]["one error"] += 1


def _reply_case(data: bytes) -> None:
    try:
        decode(data, "reply to obs")
        OUTCOMES["robot replies"]["read"] += 1
    except pickle.UnpicklingError as exc:
        assert str(exc).startswith("reply to obs")
        OUTCOMES["robot replies"]["one error"] += 1


@pytest.fixture(scope="module")
def dataset_and_folder(tmp_path_factory, reach_dataset):
    """A dataset folder whose arrays link to the session's reach dataset: each case rewrites only meta.json."""
    copy = tmp_path_factory.mktemp("fuzz") / "ds"
    copy.mkdir()
    for f in reach_dataset.iterdir():
        if f.name != "meta.json":
            (copy / f.name).symlink_to(f)
    return reach_dataset, copy


def _outcome(campaign: str, read, error: type[Exception], named) -> None:
    """Run one case: a correct read, or `error` naming the input (the reader's one documented error)."""
    try:
        read()
        OUTCOMES[campaign]["read"] += 1
    except error as exc:
        assert str(named) in str(exc)
        OUTCOMES[campaign]["one error"] += 1


def _meta_case(text: bytes, copy) -> None:
    (copy / "meta.json").write_bytes(text)
    _outcome("dataset meta.json", lambda: open_dataset(copy), DatasetError, copy)


@pytest.fixture(scope="module")
def raw_trajectory(tmp_path_factory):
    from real_eval.synth import synth

    return next((synth(tmp_path_factory.mktemp("raw") / "raw", episodes=1, steps=3, image_size=32)).rglob(
        "obs_dict.pkl")).parent


def _raw_case(data: bytes, name: str, folder, root) -> None:
    copy = root / "traj"
    if copy.exists():
        shutil.rmtree(copy)
    shutil.copytree(folder, copy)
    (copy / name).write_bytes(data)
    _outcome("Bridge raw trajectory", lambda: read_raw(copy, image_size=32), TrajectoryError, copy)


def _numpy_file() -> bytes:
    import io

    rng = np.random.default_rng(0)
    obs = [{"images0": rng.integers(0, 255, (8, 8, 3), dtype=np.uint8), "state": rng.normal(size=7), "time_stamp": t}
           for t in range(4)]
    traj = {"observations": obs[:-1], "next_observations": obs[1:], "actions": [rng.normal(size=7)] * 3,
            "terminals": [0] * 3, "language": ["wipe the table"]}
    buf = io.BytesIO()
    np.save(buf, np.array([traj, traj], dtype=object), allow_pickle=True)
    return buf.getvalue()


def _tfrecord_files() -> dict[str, bytes]:
    """A BridgeData V2 `out.tfrecord` and an RLDS shard, two records each."""
    import io

    from PIL import Image

    from real_eval.tfrecord import encode_example, encode_tensor, frame_records

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (4, 8, 8, 3), dtype=np.uint8)
    states, actions = rng.normal(size=(4, 7)).astype(np.float32), rng.normal(size=(3, 7)).astype(np.float32)
    v2 = {"observations/images0": frames[:-1], "observations/state": states[:-1], "next_observations/images0":
          frames[1:], "next_observations/state": states[1:], "actions": actions, "language": np.array(["stack"])}
    jpeg = io.BytesIO()
    Image.fromarray(frames[0]).save(jpeg, format="JPEG")
    rlds = {"steps/observation/image_0": [jpeg.getvalue()] * 4, "steps/observation/state": states.ravel(),
            "steps/action": np.concatenate([actions, actions[:1]]).ravel(),
            "steps/language_instruction": [b"stack"] * 4}
    v2_record = encode_example({k: [encode_tensor(v)] for k, v in v2.items()})
    return {"tfrecord": frame_records([v2_record] * 2), "rlds": frame_records([encode_example(rlds)] * 2)}


NUMPY_FILE, TFRECORDS = _numpy_file(), _tfrecord_files()


def _numpy_case(data: bytes, root) -> None:
    (root / "out.npy").write_bytes(data)
    _outcome("Bridge numpy file", lambda: list(read_numpy(root / "out.npy", image_size=8)), TrajectoryError,
             root / "out.npy")


def _tfrecord_case(data: bytes, layout: str, root) -> None:
    """The record checksums would catch almost every byte edit: the decoders are fuzzed unverified."""
    file = root / f"{layout}.tfrecord"
    file.write_bytes(data)
    read = read_tfrecord if layout == "tfrecord" else read_rlds
    _outcome(f"TFRecord ({layout})", lambda: list(read(file, image_size=8, verify=False)), TrajectoryError, file)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, reach_dataset):
    """A policy checkpoint of a two-step smoke run."""
    from crl.train import main

    run = tmp_path_factory.mktemp("ckpt") / "run"
    assert main(["experiment=smoke", f"data.path={reach_dataset}", f"run_dir={run}", "logger=none",
                 "trainer.max_steps=2", "eval.num_goals=1", "eval.videos=0", "eval.random_baseline=false"]) == 0
    return run / "checkpoints" / "last.ckpt"


def _checkpoint_case(data: bytes, root) -> None:
    from crl.policy import CheckpointError, load_policy

    file = root / "case.ckpt"
    file.write_bytes(data)
    _outcome("policy checkpoint", lambda: load_policy(file), CheckpointError, file)


def _tests(examples: int, mark=None):
    """The campaigns at one size."""

    @_campaign(examples)
    @given(data=edited(PICKLE))
    def pickles(data):
        _pickle_case(data)

    @_campaign(examples)
    @given(data=edited(REPLY))
    def replies(data):
        _reply_case(data)

    @_campaign(examples // 3)
    @given(data=st.data())
    def meta_files(dataset_and_folder, data):
        reach_dataset, copy = dataset_and_folder
        original = (reach_dataset / "meta.json").read_bytes()
        _meta_case(data.draw(edited(original)), copy)

    @_campaign(examples // 3)
    @given(data=st.data(), name=st.sampled_from(["obs_dict.pkl", "policy_out.pkl"]))
    def raw_folders(raw_trajectory, tmp_path_factory, data, name):
        original = (raw_trajectory / name).read_bytes()
        _raw_case(data.draw(edited(original)), name, raw_trajectory, tmp_path_factory.getbasetemp())

    @_campaign(examples // 3)
    @given(data=st.data())
    def meta_fields(dataset_and_folder, data):
        reach_dataset, copy = dataset_and_folder
        meta = json.loads((reach_dataset / "meta.json").read_text())
        _meta_case(json.dumps(data.draw(replaced_field(meta, JSON_VALUES))).encode(), copy)

    @_campaign(examples // 3)
    @given(data=st.data())
    def raw_fields(raw_trajectory, tmp_path_factory, data):
        obs = safe_pickle.load(raw_trajectory / "obs_dict.pkl")
        mutated = pickle.dumps(data.draw(replaced_field(obs, PICKLED_VALUES)))
        _raw_case(mutated, "obs_dict.pkl", raw_trajectory, tmp_path_factory.getbasetemp())

    @_campaign(examples // 3)
    @given(data=st.data())
    def numpy_files(tmp_path_factory, data):
        _numpy_case(data.draw(edited(NUMPY_FILE)), tmp_path_factory.getbasetemp())

    @_campaign(examples // 3)
    @given(data=st.data(), layout=st.sampled_from(sorted(TFRECORDS)))
    def tfrecords(tmp_path_factory, data, layout):
        _tfrecord_case(data.draw(edited(TFRECORDS[layout])), layout, tmp_path_factory.getbasetemp())

    @_campaign(examples // 3)
    @given(data=st.data())
    def checkpoints(checkpoint, tmp_path_factory, data):
        _checkpoint_case(data.draw(edited(checkpoint.read_bytes())), tmp_path_factory.getbasetemp())

    @_campaign(examples // 3)
    @given(data=st.data())
    def checkpoint_fields(checkpoint, tmp_path_factory, data):
        import io

        import torch

        ckpt = torch.load(checkpoint, weights_only=True)
        ckpt["hyper_parameters"] = data.draw(replaced_field(ckpt["hyper_parameters"], JSON_VALUES))
        buf = io.BytesIO()
        torch.save(ckpt, buf)
        _checkpoint_case(buf.getvalue(), tmp_path_factory.getbasetemp())

    tests = (pickles, replies, meta_files, raw_folders, meta_fields, raw_fields, numpy_files, tfrecords, checkpoints,
             checkpoint_fields)
    return tuple(mark(t) for t in tests) if mark else tests


(test_fuzz_pickles, test_fuzz_robot_replies, test_fuzz_meta_json, test_fuzz_raw_trajectories,
 test_fuzz_meta_fields, test_fuzz_raw_fields, test_fuzz_numpy_files, test_fuzz_tfrecords, test_fuzz_checkpoints,
 test_fuzz_checkpoint_fields) = _tests(SHORT)
(test_campaign_pickles, test_campaign_robot_replies, test_campaign_meta_json, test_campaign_raw_trajectories,
 test_campaign_meta_fields, test_campaign_raw_fields, test_campaign_numpy_files, test_campaign_tfrecords,
 test_campaign_checkpoints, test_campaign_checkpoint_fields) = _tests(LONG, pytest.mark.slow)


def test_report_outcomes(capsys):
    """Runs last in this module: prints the outcome counts of the campaigns that ran (docs/reliability.md)."""
    with capsys.disabled():
        print("\nfuzz outcomes:", json.dumps({k: dict(v) for k, v in OUTCOMES.items()}))
