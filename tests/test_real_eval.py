"""Bridge readers, the restricted unpickler, conversion and action replay on the simulated arm."""

import json
import os
import pickle

import numpy as np
import pytest
from PIL import Image

from crl.data.format import open_dataset
from real_eval import safe_pickle
from real_eval.bridge import TrajectoryError, find_raw, read_numpy, read_raw
from real_eval.convert import convert
from real_eval.convert import main as convert_main
from real_eval.replay import replay
from real_eval.synth import synth

T = 3  # actions per hand-made trajectory


def _states(n):
    return np.column_stack([np.linspace(0.25, 0.3, n), np.zeros(n), np.full(n, 0.1), np.zeros((n, 3)), np.ones(n)])


def _actions():
    return [np.array([0.01 * (t + 1), 0, 0, 0, 0, 0, 1.0]) for t in range(T)]


def make_raw(folder, policy_out_form="dict", frames=T + 1, actions=T):
    (folder / "images0").mkdir(parents=True)
    for t in range(frames):
        Image.fromarray(np.full((12, 16, 3), 40 * t, np.uint8)).save(folder / "images0" / f"im_{t}.jpg")
    with open(folder / "obs_dict.pkl", "wb") as f:
        pickle.dump({"full_state": _states(T + 1), "qpos": np.zeros((T + 1, 6))}, f)
    acts = _actions()[:actions] + [np.zeros(7)] * max(0, actions - T)
    out = [{"actions": a, "policy_type": "scripted"} for a in acts] if policy_out_form == "dict" else acts
    with open(folder / "policy_out.pkl", "wb") as f:
        pickle.dump(out, f)
    (folder / "lang.txt").write_text("put the cup in the sink\nconfidence: 0.9\n")
    return folder


@pytest.mark.parametrize("form", ["dict", "list"])
def test_both_policy_out_forms_read_the_same(tmp_path, form):
    traj = read_raw(make_raw(tmp_path / "2023-05-01_10-00-00" / "traj0", form), image_size=8)
    assert traj.images.shape == (T + 1, 8, 8, 3) and traj.images.dtype == np.uint8
    np.testing.assert_allclose(traj.actions, np.array(_actions(), np.float32))
    np.testing.assert_allclose(traj.states, _states(T + 1).astype(np.float32))
    assert traj.language == "put the cup in the sink"


def test_old_data_gets_the_one_step_latency_shift(tmp_path):
    traj = read_raw(make_raw(tmp_path / "2021-03-01_10-00-00" / "traj0"), image_size=8)  # before 2021-07-23
    assert len(traj.images) == T and len(traj.actions) == T - 1
    np.testing.assert_allclose(traj.states[0], _states(T + 1)[1].astype(np.float32))
    np.testing.assert_allclose(traj.actions[-1], _actions()[-2].astype(np.float32))


def test_numpy_layout(tmp_path):
    obs = [{"images0": np.full((128, 128, 3), t, np.uint8), "state": s, "time_stamp": t}
           for t, s in enumerate(_states(T + 1))]
    trajs = [{"observations": obs[:-1], "next_observations": obs[1:], "actions": _actions(),
              "terminals": [0] * T, "language": ["wipe the table"]}] * 2
    (tmp_path / "train").mkdir()
    np.save(tmp_path / "train" / "out.npy", np.array(trajs, dtype=object), allow_pickle=True)
    read = list(read_numpy(tmp_path / "train" / "out.npy"))
    assert len(read) == 2 and read[0].language == "wipe the table"
    assert read[0].images.shape == (T + 1, 128, 128, 3) and read[0].images[-1, 0, 0, 0] == T
    report = convert(tmp_path, tmp_path / "ds", fmt="numpy", progress=False)
    assert report["converted"] == 2 and open_dataset(tmp_path / "ds").num_frames == 2 * (T + 1)


class _Exploit:
    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_pickle_that_runs_code_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    exploit = _Exploit()
    exploit.marker = marker
    bad = make_raw(tmp_path / "2023-05-01_10-00-00" / "bad")
    (bad / "obs_dict.pkl").write_bytes(pickle.dumps({"full_state": exploit}))
    with pytest.raises(safe_pickle.UnsafePickleError, match=r"obs_dict.pkl: refused to load .*system"):
        safe_pickle.load(bad / "obs_dict.pkl")
    with pytest.raises(TrajectoryError, match="refused"):
        read_raw(bad)
    assert not marker.exists()
    np.save(tmp_path / "out.npy", np.array([exploit], dtype=object), allow_pickle=True)
    with pytest.raises(safe_pickle.UnsafePickleError):
        safe_pickle.load_object_npy(tmp_path / "out.npy")
    assert not marker.exists()


def test_bad_trajectories_are_skipped_and_reported(tmp_path, capsys):
    day = tmp_path / "src" / "2023-05-01_10-00-00" / "raw" / "traj_group0"
    make_raw(day / "good")
    corrupt = make_raw(day / "corrupt_jpeg")
    (corrupt / "images0" / "im_1.jpg").write_bytes(b"\xff\xd8not a jpeg")
    truncated = make_raw(day / "truncated_pickle")
    (truncated / "policy_out.pkl").write_bytes((truncated / "policy_out.pkl").read_bytes()[:20])
    (make_raw(day / "missing_obs") / "obs_dict.pkl").unlink()
    make_raw(day / "mismatched", frames=T + 2)
    out = tmp_path / "ds"
    assert convert_main([f"src={tmp_path / 'src'}", f"out={out}", "image_size=8"]) == 0
    printed = capsys.readouterr().out
    skipped = {s["trajectory"].rsplit("/", 1)[-1]: s["reason"]
               for s in open_dataset(out).meta["collection"]["conversion"]["skipped"]}
    assert set(skipped) == {"corrupt_jpeg", "truncated_pickle", "missing_obs", "mismatched"}
    assert "im_1.jpg: unreadable JPEG" in skipped["corrupt_jpeg"]
    assert "policy_out.pkl: not a readable pickle" in skipped["truncated_pickle"]
    assert "obs_dict.pkl: missing" in skipped["missing_obs"]
    assert "5 frames for 4 states" in skipped["mismatched"]
    assert "1 trajectories" in printed and "4 skipped" in printed
    ds = open_dataset(out)
    assert ds.num_episodes == 1 and ds.image_shape == (8, 8, 3) and ds.action_dim == 7
    np.testing.assert_array_equal(ds.action[-1], np.zeros(7))  # the last frame's action: never a transition


def test_conversion_is_idempotent_and_never_overwrites_other_data(tmp_path, capsys):
    src = tmp_path / "src" / "2023-05-01_10-00-00"
    make_raw(src / "t0")
    out = tmp_path / "ds"
    assert convert_main([f"src={tmp_path / 'src'}", f"out={out}", "image_size=8"]) == 0
    meta = (out / "meta.json").read_text()
    assert convert_main([f"src={tmp_path / 'src'}", f"out={out}", "image_size=8"]) == 0
    assert "unchanged" in capsys.readouterr().out and (out / "meta.json").read_text() == meta
    make_raw(src / "t1")  # the source changed: refuse rather than replace
    assert convert_main([f"src={tmp_path / 'src'}", f"out={out}", "image_size=8"]) == 2
    assert "other data or settings" in capsys.readouterr().err and (out / "meta.json").read_text() == meta
    assert convert_main([f"src={tmp_path / 'src'}", f"out={out}", "image_size=8", "overwrite=true"]) == 0
    assert open_dataset(out).num_episodes == 2
    assert convert_main([f"src={tmp_path / 'nowhere'}", f"out={tmp_path / 'x'}"]) == 2
    assert "does not exist" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_synthetic_episodes_have_the_raw_layout_and_replay_within_millimetres(tmp_path):
    data = synth(tmp_path / "syn", episodes=3, steps=12, image_size=64, seed=1)
    folders = find_raw(data)
    assert len(folders) == 3
    for f in folders:
        assert {p.name for p in f.iterdir()} >= {"images0", "obs_dict.pkl", "policy_out.pkl", "agent_data.pkl",
                                                  "lang.txt"}
        assert len(list((f / "images0").glob("im_*.jpg"))) == 13
        read_raw(f, 64)  # the restricted unpickler reads what synth wrote
    report = replay(data)
    assert report["summary"]["episodes"] == 3
    assert report["summary"]["action_replay_max_error"] < 0.003
    assert json.dumps(report)  # serialisable as the CLI writes it


def test_bridge_experiment_trains_then_offline_report_and_policy_replay(tmp_path):
    """The README's Bridge flow on tiny synthetic data: train (task=bridge), offline report, replay with the policy."""
    from crl.train import main as train_main
    from real_eval.offline import main as offline_main
    from real_eval.replay import main as replay_main

    raw = synth(tmp_path / "raw", episodes=4, steps=10, image_size=64, seed=2)
    data = tmp_path / "bridge"
    convert(raw, data, image_size=64, progress=False)
    run = tmp_path / "run"
    assert train_main(["experiment=bridge", f"data.path={data}", f"run_dir={run}", "task.image_size=64",
                       "trainer.max_steps=4", "trainer.val_every=4", "data.batch_size=8", "data.val_fraction=0.25",
                       "eval.num_goals=2", "task.horizon=4", "eval.batch_envs=2", "logger=none",
                       "trainer.progress_bar=false"]) == 0
    ckpt = run / "checkpoints" / "last.ckpt"
    assert offline_main([f"data={data}", f"ckpt={ckpt}", f"out={tmp_path / 'offline'}"]) == 0
    report = json.loads((tmp_path / "offline" / "offline.json").read_text())
    assert report["episodes"] == 1 and len(report["action_mae_per_dim"]) == 7
    assert 0 <= report["binary_accuracy"] <= 1 and 1 <= report["goal_retrieval_mean_rank"] <= 1
    assert (tmp_path / "offline" / "q_along_episodes.png").is_file() and (tmp_path / "offline" / "offline.md").is_file()
    assert replay_main([f"data={raw}", f"ckpt={ckpt}", "image_size=64", f"out={tmp_path / 'replay.json'}"]) == 0
    summary = json.loads((tmp_path / "replay.json").read_text())["summary"]
    assert {"policy_mean_step_error", "policy_chained_goal_distance", "closed_loop_success"} <= set(summary)
    assert offline_main([f"data={tmp_path / 'nowhere'}", f"ckpt={ckpt}"]) == 2
