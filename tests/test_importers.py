"""Importers on small files written by the tests in each format's published layout."""

from __future__ import annotations

import numpy as np
import pytest

from crl.data.format import DatasetError, open_dataset
from crl.data.importers.ogbench import import_ogbench, main


def _ogbench(path, visual=False, lengths=(5, 7, 1, 4), qpos=True, compressed=False):
    """An OGBench-layout .npz: observations, actions in [-1, 1], terminals = 1 at each trajectory's last frame."""
    n = sum(lengths)
    rng = np.random.default_rng(0)
    observations = (rng.integers(0, 256, (n, 8, 8, 3), dtype=np.uint8) if visual
                    else rng.normal(size=(n, 6)).astype(np.float32))
    terminals = np.zeros(n, np.float32)
    terminals[np.cumsum(lengths) - 1] = 1
    arrays = {"observations": observations, "actions": rng.uniform(-1, 1, (n, 3)).astype(np.float32),
              "terminals": terminals}
    if qpos:
        arrays |= {"qpos": np.arange(n * 2, dtype=np.float64).reshape(n, 2), "qvel": np.ones((n, 1))}
    (np.savez_compressed if compressed else np.savez)(path, **arrays)
    return arrays


@pytest.mark.parametrize("chunk", [3, 4096])  # chunks that cut trajectories, and one that holds them all
def test_a_state_dataset_round_trips_with_trajectories_as_episodes_and_short_ones_reported(tmp_path, chunk):
    arrays = _ogbench(tmp_path / "data.npz")
    report = import_ogbench(tmp_path / "data.npz", tmp_path / "out", chunk=chunk, progress=False)
    assert (report["episodes"], report["frames"]) == (3, 16)
    assert report["skipped"] == [{"trajectory": "frames 12..12", "reason": "1 frame (an episode needs at least 2)"}]
    ds = open_dataset(tmp_path / "out")
    assert ds.episode_bounds.tolist() == [0, 5, 12, 16] and ds.image.shape == (16, 0, 0, 3)
    keep = np.r_[0:12, 13:17]
    np.testing.assert_array_equal(ds.state, arrays["observations"][keep])
    np.testing.assert_array_equal(ds.action, arrays["actions"][keep])


def test_a_visual_dataset_keeps_its_images_with_qpos_and_qvel_as_the_state(tmp_path):
    arrays = _ogbench(tmp_path / "data.npz", visual=True, lengths=(4, 6), compressed=True)
    import_ogbench(tmp_path / "data.npz", tmp_path / "out", chunk=5, progress=False)
    ds = open_dataset(tmp_path / "out")
    np.testing.assert_array_equal(ds.image, arrays["observations"])
    np.testing.assert_array_equal(ds.state, np.concatenate([arrays["qpos"], arrays["qvel"]], 1).astype(np.float32))


def test_an_import_is_idempotent_and_never_overwrites(tmp_path, capsys):
    _ogbench(tmp_path / "data.npz")
    args = [f"src={tmp_path / 'data.npz'}", f"out={tmp_path / 'out'}"]
    assert main(args) == 0 and "3 episodes, 16 frames of states" in capsys.readouterr().out
    assert main(args) == 0 and "nothing to do" in capsys.readouterr().out
    _ogbench(tmp_path / "other.npz", lengths=(3, 3))
    before = (tmp_path / "out" / "state.npy").read_bytes()
    assert main([f"src={tmp_path / 'other.npz'}", f"out={tmp_path / 'out'}"]) == 2
    assert "holds a dataset imported from other data" in capsys.readouterr().err
    assert (tmp_path / "out" / "state.npy").read_bytes() == before
    assert main([f"src={tmp_path / 'other.npz'}", f"out={tmp_path / 'out'}", "overwrite=true"]) == 0


def test_missing_fields_and_truncated_files_are_one_error_naming_them(tmp_path):
    np.savez(tmp_path / "bad.npz", observations=np.zeros((4, 2)), actions=np.zeros((4, 1)))
    with pytest.raises(DatasetError, match=r"bad\.npz has no 'terminals' \(an OGBench dataset holds observations, "
                                           r"actions, terminals, optionally qpos and qvel\); it holds actions, "
                                           r"observations"):
        import_ogbench(tmp_path / "bad.npz", tmp_path / "out", progress=False)
    _ogbench(tmp_path / "data.npz")
    raw = (tmp_path / "data.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DatasetError, match=r"cut\.npz is not an \.npz archive"):
        import_ogbench(tmp_path / "cut.npz", tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out.tmp-*"))


def test_a_state_only_dataset_refuses_image_training_naming_the_valid_choice(tmp_path):
    from crl.data.datamodule import GoalDataModule

    _ogbench(tmp_path / "data.npz")
    import_ogbench(tmp_path / "data.npz", tmp_path / "out", progress=False)
    with pytest.raises(DatasetError, match=r"image\.npy: this dataset has no images .* valid here: task\.obs=state"):
        GoalDataModule(tmp_path / "out", 4, "geometric", 0.99, 0.0, 1, 0, seed=0, obs="image")
    dm = GoalDataModule(tmp_path / "out", 4, "geometric", 0.99, 0.0, 1, 0, seed=0, obs="state")
    assert dm.obs_shape == (6,)


# ------------------------------------------------------------------------------------------------------- Minari
def _minari(root, lengths=(4, 6), dict_obs=True, image=False, broken=None):
    """A Minari-layout dataset folder: data/main_data.hdf5 with episode_<id> groups of T actions and T + 1
    observations (a Box dataset, or a Dict group with observation / achieved_goal / desired_goal)."""
    import h5py

    (root / "data").mkdir(parents=True)
    rng = np.random.default_rng(1)
    truth = []
    with h5py.File(root / "data" / "main_data.hdf5", "w") as f:
        for i, steps in enumerate(lengths):
            g = f.create_group(f"episode_{i}")
            actions = rng.uniform(-2, 2, (steps, 2)).astype(np.float32)
            g["actions"], g["rewards"] = actions, np.zeros(steps)
            g["terminations"], g["truncations"] = np.zeros(steps, bool), np.zeros(steps, bool)
            n_obs = steps + 1 if broken != i else steps
            observation = rng.normal(size=(n_obs, 4)).astype(np.float32)
            if dict_obs:
                o = g.create_group("observations")
                o["observation"], o["achieved_goal"] = observation, observation[:, :2]
                o["desired_goal"] = np.ones((n_obs, 2), np.float32)
                if image:
                    o["pixels"] = rng.integers(0, 256, (n_obs, 6, 6, 3), dtype=np.uint8)
            else:
                g["observations"] = observation
            truth.append((observation, actions))
    return truth


def test_a_minari_dict_dataset_imports_its_chosen_keys_with_a_padded_last_action(tmp_path):
    from crl.data.importers.minari import import_minari

    truth = _minari(tmp_path / "umaze-v2")
    report = import_minari(tmp_path / "umaze-v2", tmp_path / "out", state="observation,achieved_goal")
    assert (report["episodes"], report["frames"]) == (2, 12)
    ds = open_dataset(tmp_path / "out")
    assert ds.episode_bounds.tolist() == [0, 5, 12] and ds.state.shape == (12, 6)
    observation, actions = truth[1]
    np.testing.assert_array_equal(ds.state[5:], np.concatenate([observation, observation[:, :2]], 1))
    np.testing.assert_array_equal(ds.action[5:11], actions)
    np.testing.assert_array_equal(ds.action[11], [0.0, 0.0])  # the final observation has no action
    low = np.minimum(truth[0][1].min(0), actions.min(0))
    np.testing.assert_allclose(ds.meta["action_space"]["low"], low)  # the data's own range


def test_a_minari_box_dataset_with_frames_and_a_broken_episode(tmp_path):
    from crl.data.importers.minari import import_minari

    _minari(tmp_path / "box", dict_obs=False)
    assert import_minari(tmp_path / "box" / "data" / "main_data.hdf5", tmp_path / "b")["frames"] == 12
    _minari(tmp_path / "px", lengths=(3, 5, 4), image=True, broken=1)
    report = import_minari(tmp_path / "px", tmp_path / "p", image="pixels")
    assert report["episodes"] == 2
    assert report["skipped"] == [{"episode": "episode_1", "reason": "5 observations for 5 actions (expected one "
                                                                     "more)"}]
    assert open_dataset(tmp_path / "p").image.shape == (9, 6, 6, 3)


def test_minari_errors_name_the_file_episode_and_key(tmp_path, capsys):
    from crl.data.importers.minari import main

    _minari(tmp_path / "d")
    assert main([f"src={tmp_path / 'd'}", f"out={tmp_path / 'o'}", "state=velocity"]) == 2
    assert "episode_0/observations has no 'velocity'; it holds achieved_goal, desired_goal, observation" in \
        capsys.readouterr().err
    assert main([f"src={tmp_path}", f"out={tmp_path / 'o'}"]) == 2
    assert "no data/main_data.hdf5 under" in capsys.readouterr().err
    (tmp_path / "junk.hdf5").write_bytes(b"not hdf5")
    assert main([f"src={tmp_path / 'junk.hdf5'}", f"out={tmp_path / 'o'}"]) == 2
    assert "is not a readable HDF5 file" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    assert main([f"src={tmp_path / 'd'}", f"out={tmp_path / 'o'}"]) == 0
    assert main([f"src={tmp_path / 'd'}", f"out={tmp_path / 'o'}"]) == 0 and "nothing to do" in capsys.readouterr().out


# ------------------------------------------------------------------------------------------------------ LeRobot
def _png(value):
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.full((8, 8, 3), value, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _lerobot(root, lengths=(3, 5), video=False, shuffled=False):
    """A LeRobot v2-layout folder: meta/info.json with the features, one parquet file per episode under data/,
    frames embedded as {bytes, path} structs (dtype image)."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    features = {"observation.state": {"dtype": "float32", "shape": [3]}, "action": {"dtype": "float32", "shape": [2]},
                "observation.image": {"dtype": "video" if video else "image", "shape": [8, 8, 3]},
                "episode_index": {"dtype": "int64", "shape": [1]}, "frame_index": {"dtype": "int64", "shape": [1]}}
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v2.1", "fps": 10,
                                                        "features": features}))
    (root / "data" / "chunk-000").mkdir(parents=True)
    truth = []
    for e, n in enumerate(lengths):
        states = np.arange(n * 3, dtype=np.float32).reshape(n, 3) + 100 * e
        actions = np.linspace(-3, 3, n * 2, dtype=np.float32).reshape(n, 2)
        order = np.arange(n)[::-1] if shuffled else np.arange(n)  # rows need not come in frame order
        table = pa.table({"episode_index": [e] * n, "frame_index": order.tolist(),
                          "observation.state": [states[i].tolist() for i in order],
                          "action": [actions[i].tolist() for i in order],
                          "observation.image": [{"bytes": _png(10 * int(i) + e), "path": ""} for i in order]})
        pq.write_table(table, root / "data" / "chunk-000" / f"episode_{e:06d}.parquet")
        truth.append((states, actions))
    return truth


@pytest.mark.parametrize("shuffled", [False, True])
def test_a_lerobot_dataset_imports_states_actions_and_embedded_frames_in_frame_order(tmp_path, shuffled):
    from crl.data.importers.lerobot import import_lerobot

    truth = _lerobot(tmp_path / "pusht", shuffled=shuffled)
    report = import_lerobot(tmp_path / "pusht", tmp_path / "out", image="observation.image")
    assert (report["episodes"], report["frames"]) == (2, 8)
    ds = open_dataset(tmp_path / "out")
    assert ds.episode_bounds.tolist() == [0, 3, 8] and ds.image.shape == (8, 8, 8, 3)
    np.testing.assert_array_equal(ds.state[3:], truth[1][0])
    np.testing.assert_array_equal(ds.action[3:], truth[1][1])  # every frame carries the action taken at it
    assert [int(ds.image[3 + i, 0, 0, 0]) for i in range(5)] == [1, 11, 21, 31, 41]  # frame i of episode 1
    every = np.concatenate([truth[0][1], truth[1][1]])  # the bounds are the data's own range
    np.testing.assert_allclose(ds.meta["action_space"]["low"], every.min(0))
    np.testing.assert_allclose(ds.meta["action_space"]["high"], every.max(0))


def _frame(episode: int, i: int) -> np.ndarray:
    """A 16 x 16 frame whose brightness says which it is, in steps far apart enough to survive lossy coding."""
    return np.full((16, 16, 3), 20 + 40 * episode + 12 * i, np.uint8)


def _mp4(path, frames, fps=10):
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=fps, options={"crf": "0"})
        stream.width, stream.height, stream.pix_fmt = 16, 16, "yuv444p"
        for frame in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())


def _lerobot_videos(root, version, lengths=(3, 5), fps=10):
    """A LeRobot folder whose image feature is mp4 video: v2.1 (one file per episode, timestamps from 0) or v3.0
    (the episodes concatenated into one file, each one's start in meta/episodes)."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    _lerobot(root, lengths, video=True)
    info = json.loads((root / "meta" / "info.json").read_text())
    info.update(codebase_version=version, fps=fps, chunks_size=1000, video_path=(
        "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4" if version == "v2.1" else
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"))
    (root / "meta" / "info.json").write_text(json.dumps(info))
    for e in range(len(lengths)):  # the frames' timestamps, as LeRobot writes them: frame_index / fps
        file = root / "data" / "chunk-000" / f"episode_{e:06d}.parquet"
        table = pq.read_table(file)
        pq.write_table(table.append_column("timestamp", pa.array(np.asarray(table["frame_index"]) / fps,
                                                                 pa.float32())), file)
    key = "observation.image"
    if version == "v2.1":
        for e, n in enumerate(lengths):
            _mp4(root / "videos" / "chunk-000" / key / f"episode_{e:06d}.mp4", [_frame(e, i) for i in range(n)], fps)
        return
    _mp4(root / "videos" / key / "chunk-000" / "file-000.mp4",
         [_frame(e, i) for e, n in enumerate(lengths) for i in range(n)], fps)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]) / fps
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    zeros = [0] * len(lengths)  # every episode in chunk 0, file 0
    pq.write_table(pa.table({"episode_index": list(range(len(lengths))), f"videos/{key}/chunk_index": zeros,
                             f"videos/{key}/file_index": zeros, f"videos/{key}/from_timestamp": starts.tolist(),
                             f"videos/{key}/to_timestamp": (starts + np.asarray(lengths) / fps).tolist()}),
                   root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_a_lerobot_dataset_with_mp4_videos_imports_each_rows_frame(tmp_path, version):
    from crl.data.importers.lerobot import import_lerobot

    _lerobot_videos(tmp_path / "ds", version)
    report = import_lerobot(tmp_path / "ds", tmp_path / "out", image="observation.image")
    assert (report["episodes"], report["frames"]) == (2, 8)
    ds = open_dataset(tmp_path / "out")
    assert ds.image.shape == (8, 16, 16, 3)
    expected = [int(_frame(e, i)[0, 0, 0]) for e, n in enumerate((3, 5)) for i in range(n)]
    assert np.abs(ds.image[:, 8, 8, 0].astype(int) - expected).max() <= 2  # frame by frame, lossless up to colour
    assert open_dataset(tmp_path / "out").meta["collection"]["tolerance_s"] == 1e-4


def test_lerobot_video_problems_are_one_error_naming_the_file(tmp_path):
    import json

    import pyarrow.parquet as pq

    from crl.data.format import DatasetError
    from crl.data.importers.lerobot import import_lerobot

    _lerobot_videos(tmp_path / "ds", "v2.1")
    video = tmp_path / "ds" / "videos" / "chunk-000" / "observation.image" / "episode_000001.mp4"
    info_file = tmp_path / "ds" / "meta" / "info.json"
    info = json.loads(info_file.read_text())
    for file in (tmp_path / "ds" / "data" / "chunk-000").glob("*.parquet"):  # timestamps half a frame off
        table = pq.read_table(file)
        pq.write_table(table.set_column(table.schema.get_field_index("timestamp"), "timestamp",
                                        [np.asarray(table["timestamp"]) + 0.05]), file)
    with pytest.raises(DatasetError, match=r"episode_000000\.mp4: no frame within 0\.0001 s of 0\.\d50\d s \(nearest "
                                           r"at 0\.\d00\d s\); raise tolerance_s="):
        import_lerobot(tmp_path / "ds", tmp_path / "o", image="observation.image")
    assert import_lerobot(tmp_path / "ds", tmp_path / "o", image="observation.image", tolerance_s=0.06)["frames"] == 8
    video.write_bytes(b"not an mp4")
    with pytest.raises(DatasetError, match=r"episode_000001\.mp4: not a decodable video"):
        import_lerobot(tmp_path / "ds", tmp_path / "p", image="observation.image", tolerance_s=0.06)
    video.unlink()
    with pytest.raises(DatasetError, match=r"episode_000001\.mp4: video file missing"):
        import_lerobot(tmp_path / "ds", tmp_path / "p", image="observation.image", tolerance_s=0.06)
    del info["video_path"]
    info_file.write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=r"info\.json: 'observation\.image' is a video feature but field "
                                           r"'video_path' is missing"):
        import_lerobot(tmp_path / "ds", tmp_path / "p", image="observation.image")
    assert not (tmp_path / "p").exists()
    assert not list(tmp_path.glob(".p.tmp-*")), "a failed import leaves its partial copy behind"


def test_lerobot_states_alone_video_features_and_missing_ones(tmp_path, capsys):
    from crl.data.importers.lerobot import import_lerobot, main

    _lerobot(tmp_path / "v", video=True)
    assert import_lerobot(tmp_path / "v", tmp_path / "o")["frames"] == 8  # the states alone
    assert open_dataset(tmp_path / "o").image.shape == (8, 0, 0, 3)
    assert main([f"src={tmp_path / 'v'}", f"out={tmp_path / 'p'}", "state=observation.joints"]) == 2
    assert "no feature 'observation.joints'; features: action, episode_index" in capsys.readouterr().err
    assert main([f"src={tmp_path / 'nowhere'}", f"out={tmp_path / 'p'}"]) == 2
    assert "meta/info.json does not exist" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()
