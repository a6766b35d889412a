"""The on-disk episode format: round trip, atomic writes, and one clear error per kind of bad input."""

import json

import numpy as np
import pytest

from crl.data.format import DatasetError, DatasetWriter, open_dataset


def episode(n, seed=0, size=8):
    rng = np.random.default_rng(seed)
    return {"image": rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
            "state": rng.normal(size=(n, 4)).astype(np.float32),
            "action": rng.uniform(-1, 1, (n, 2)).astype(np.float32)}


def write(path, lengths=(5, 3, 7), **kwargs):
    with DatasetWriter(path, task="t", image_size=8, state_dim=4, action_low=[-1, -1], action_high=[1, 1],
                       collection={"noise": 0.1}, **kwargs) as w:
        for i, n in enumerate(lengths):
            w.add_episode(**episode(n, seed=i))
    return path


def test_round_trip(tmp_path):
    path = write(tmp_path / "ds")
    ds = open_dataset(path)
    assert ds.num_episodes == 3 and ds.num_frames == 15
    assert ds.episode_bounds.tolist() == [0, 5, 8, 15]
    for i, n in enumerate((5, 3, 7)):
        for key, value in episode(n, seed=i).items():
            np.testing.assert_array_equal(ds.episode(i)[key], value)
    assert isinstance(ds.image, np.memmap)  # random access from disk, not loaded into RAM
    assert ds.meta["schema_version"] == 1 and ds.meta["task"] == "t"
    assert ds.meta["action_space"] == {"low": [-1.0, -1.0], "high": [1.0, 1.0]}
    assert ds.meta["collection"] == {"noise": 0.1}
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp folder left


def test_existing_dataset_is_never_overwritten(tmp_path):
    path = write(tmp_path / "ds")
    before = (path / "image.npy").read_bytes()
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        write(path, lengths=(4,))
    assert (path / "image.npy").read_bytes() == before
    write(path, lengths=(4,), overwrite=True)
    assert open_dataset(path).num_frames == 4


def test_two_writers_racing_for_one_name_keep_the_first_and_leave_no_temporary_folder(tmp_path):
    path = tmp_path / "ds"
    kwargs = dict(task="t", image_size=8, state_dim=4, action_low=[-1, -1], action_high=[1, 1])
    first, second = DatasetWriter(path, **kwargs), DatasetWriter(path, **kwargs)  # both saw no dataset there
    first.add_episode(**episode(5, seed=0))
    second.add_episode(**episode(3, seed=1))
    first.close()
    with pytest.raises(FileExistsError, match=r"ds: appeared while this copy was being written .*that one is kept"):
        second.close()
    assert open_dataset(path).num_frames == 5  # the first one, untouched
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_run_whose_cached_dataset_another_run_published_first_uses_that_one(tmp_path, monkeypatch):
    from crl import tasks
    from crl.config import load_config

    cfg = load_config(["experiment=smoke", f"data.cache_dir={tmp_path}"])

    class Racing:  # publishes the dataset itself, as the other run would, then loses the race
        def collect(self, task_cfg, path):
            write(path)
            raise FileExistsError(f"{path}: appeared while this copy was being written")

    monkeypatch.setattr(tasks, "load_task", lambda task_cfg: Racing())
    target = tasks.dataset_path(cfg)
    assert tasks.ensure_dataset(cfg, log=lambda *_: None) == target
    assert open_dataset(target).num_frames == 15


def test_failure_while_writing_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with DatasetWriter(tmp_path / "ds", task="t", image_size=8, state_dim=4, action_low=[-1, -1],
                           action_high=[1, 1]) as w:
            w.add_episode(**episode(4))
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []


def test_missing_dataset_and_missing_meta(tmp_path):
    with pytest.raises(DatasetError, match="no dataset folder"):
        open_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"meta\.json: missing"):
        open_dataset(tmp_path / "empty")


def test_missing_field_file(tmp_path):
    path = write(tmp_path / "ds")
    (path / "action.npy").unlink()
    with pytest.raises(DatasetError, match=r"action\.npy: missing \(field 'action'\)"):
        open_dataset(path)


def test_truncated_array(tmp_path):
    path = write(tmp_path / "ds")
    data = (path / "image.npy").read_bytes()
    (path / "image.npy").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"image\.npy: field 'image' cannot be read.*truncated"):
        open_dataset(path)


def test_wrongly_shaped_field(tmp_path):
    path = write(tmp_path / "ds")
    np.save(path / "state.npy", np.zeros((14, 4), np.float32))  # one frame short
    meta = json.loads((path / "meta.json").read_text())
    meta["fields"].pop("state")
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"state\.npy: field 'state' has 14 frames, image\.npy has 15"):
        open_dataset(path)


def test_shape_disagreeing_with_meta(tmp_path):
    path = write(tmp_path / "ds")
    np.save(path / "action.npy", np.zeros((15, 3), np.float32))
    message = r"action\.npy: field 'action' has shape \[15, 3\], meta\.json says \[15, 2\]"
    with pytest.raises(DatasetError, match=message):
        open_dataset(path)


def test_wrong_dtype(tmp_path):
    path = write(tmp_path / "ds")
    np.save(path / "image.npy", np.zeros((15, 8, 8, 3), np.float32))
    with pytest.raises(DatasetError, match=r"image\.npy: field 'image' has dtype float32, expected uint8"):
        open_dataset(path)


@pytest.mark.parametrize("bounds, message", [
    ([0, 5, 5, 15], "episode 1 is empty"),
    ([0, 5, 6, 15], "episode 1 is of length 1"),
    ([0, 5, 8, 14], "must run from 0 to the frame count 15"),
])
def test_bad_episode_bounds(tmp_path, bounds, message):
    path = write(tmp_path / "ds")
    np.save(path / "episode_bounds.npy", np.array(bounds, np.int64))
    with pytest.raises(DatasetError, match=rf"episode_bounds\.npy: field 'episode_bounds'.*{message}"):
        open_dataset(path)


def test_writer_refuses_short_episodes(tmp_path):
    with DatasetWriter(tmp_path / "ds", task="t", image_size=8, state_dim=4, action_low=[-1, -1],
                       action_high=[1, 1]) as w:
        with pytest.raises(DatasetError, match="has 1 frame"):
            w.add_episode(**episode(1))
        w.add_episode(**episode(2))
    assert open_dataset(tmp_path / "ds").num_episodes == 1


def test_schema_version_is_checked(tmp_path):
    path = write(tmp_path / "ds")
    meta = json.loads((path / "meta.json").read_text())
    meta["schema_version"] = 99
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="field 'schema_version' is 99"):
        open_dataset(path)


# ------------------------------------------------------------------------------------------- content digests
def test_each_field_records_the_sha256_of_its_array_bytes_and_one_digest_covers_them_all(tmp_path):
    import hashlib

    from crl.data.format import content_digest, verify_dataset

    ds = open_dataset(write(tmp_path / "ds"))
    episodes = [episode(n, seed=i) for i, n in enumerate((5, 3, 7))]
    for name in ("image", "state", "action"):
        expected = hashlib.sha256(np.concatenate([e[name] for e in episodes]).tobytes()).hexdigest()
        assert ds.meta["fields"][name]["sha256"] == expected
    bounds = hashlib.sha256(np.array([0, 5, 8, 15], np.int64).tobytes()).hexdigest()
    assert ds.meta["fields"]["episode_bounds"]["sha256"] == bounds
    digests = {name: ds.meta["fields"][name]["sha256"] for name in ("image", "state", "action", "episode_bounds")}
    line = "".join(f"{name}:{digests[name]}\n" for name in ("image", "state", "action", "episode_bounds"))
    assert ds.meta["content_sha256"] == content_digest(digests) == hashlib.sha256(line.encode()).hexdigest()
    assert verify_dataset(ds.path) == ds.meta["content_sha256"]


def test_the_same_numbers_give_the_same_digest_whatever_the_chunking_and_one_changed_value_another(tmp_path):
    from crl.data.format import field_digests

    first, second = open_dataset(write(tmp_path / "a")), open_dataset(write(tmp_path / "b"))
    assert first.meta["content_sha256"] == second.meta["content_sha256"]
    assert field_digests(first, chunk_bytes=1) == field_digests(first) == {
        name: first.meta["fields"][name]["sha256"] for name in ("image", "state", "action", "episode_bounds")}
    other = open_dataset(write(tmp_path / "c", lengths=(5, 3, 6)))
    assert other.meta["content_sha256"] != first.meta["content_sha256"]


def test_a_field_changed_after_it_was_written_is_named_by_verification(tmp_path):
    from crl.data.format import verify_dataset

    path = write(tmp_path / "ds")
    state = np.load(path / "state.npy", mmap_mode="r+")
    state[3, 1] += 1.0
    state.flush()
    del state
    with pytest.raises(DatasetError, match=r"state\.npy: field 'state' has SHA-256 .* meta\.json records .*changed"):
        verify_dataset(path)


def test_a_recorded_content_digest_its_fields_do_not_give_is_named(tmp_path):
    from crl.data.format import verify_dataset

    path = write(tmp_path / "ds")
    meta = json.loads((path / "meta.json").read_text())
    meta["content_sha256"] = "0" * 64
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"meta\.json: field 'content_sha256' is 000000000000\.\.\., but the "
                                           r"fields' digests give"):
        verify_dataset(path)


def test_a_malformed_recorded_digest_is_named(tmp_path):
    path = write(tmp_path / "ds")
    meta = json.loads((path / "meta.json").read_text())
    meta["fields"]["action"]["sha256"] = "abc"
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"field 'fields\.action\.sha256' is 'abc', expected 64 hex digits"):
        open_dataset(path)


def test_the_verify_tool_records_the_digests_of_an_older_dataset_once_and_never_rewrites_them(tmp_path, capsys):
    from crl.data.verify import main

    path = write(tmp_path / "ds")
    meta = json.loads((path / "meta.json").read_text())
    digest = meta.pop("content_sha256")
    older = meta | {"fields": {k: {f: v for f, v in field.items() if f != "sha256"}
                               for k, field in meta["fields"].items()}}
    (path / "meta.json").write_text(json.dumps(older))

    assert main([f"data={path}"]) == 0
    assert f"content_sha256 {digest}: meta.json records no digests; record=true" in capsys.readouterr().out
    assert json.loads((path / "meta.json").read_text()) == older  # looking writes nothing

    assert main([f"data={path}", "record=true"]) == 0
    assert "digests now recorded in meta.json" in capsys.readouterr().out
    assert json.loads((path / "meta.json").read_text()) == meta | {"content_sha256": digest}
    written = (path / "meta.json").read_bytes()
    assert main([f"data={path}", "record=true"]) == 0
    assert "matches the digests meta.json records" in capsys.readouterr().out
    assert (path / "meta.json").read_bytes() == written
    assert not [p.name for p in path.iterdir() if p.name.startswith(".")]


def test_the_verify_tool_refuses_a_changed_dataset_in_one_line_and_leaves_it_as_it_was(tmp_path, capsys):
    from crl.data.verify import main

    path = write(tmp_path / "ds")
    image = np.load(path / "image.npy", mmap_mode="r+")
    image[0, 0, 0, 0] ^= 1
    image.flush()
    del image
    before = (path / "meta.json").read_bytes()
    assert main([f"data={path}", "record=true"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "image.npy: field 'image' has SHA-256" in err
    assert (path / "meta.json").read_bytes() == before
