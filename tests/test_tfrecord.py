"""TFRecord framing, tf.train.Example and TensorProto decoding, BridgeData V2's own TFRecords and Bridge V2 RLDS
episodes, read without TensorFlow, on files the tests write by the published layouts (tensorflow record_writer.cc,
example.proto / feature.proto / tensor.proto, bridge_data_v2's numpy-to-tfrecord converter, TFDS RLDS)."""

from __future__ import annotations

import io
import struct

import numpy as np
import pytest
from PIL import Image

from real_eval.bridge import TrajectoryError, read_rlds, read_tfrecord
from real_eval.tfrecord import (
    RecordError,
    crc32c,
    encode_example,
    encode_tensor,
    masked_crc,
    parse_example,
    parse_tensor,
    read_records,
    write_records,
)


def test_crc32c_is_castagnoli():
    assert crc32c(b"123456789") == 0xE3069283  # the standard check value of CRC-32C
    assert crc32c(b"") == 0


def test_an_example_decodes_from_its_wire_bytes_worked_out_by_hand():
    # Example{features{feature{key: "a", value{int64_list{value: [1]}}}}}, field by field:
    int64_list = b"\x0a\x01\x01"  # field 1, packed, 1 byte: varint 1
    feature = b"\x1a\x03" + int64_list  # Feature.int64_list = field 3
    entry = b"\x0a\x01a" + b"\x12\x05" + feature  # map entry: key (1), value (2)
    example = b"\x0a\x0c" + b"\x0a\x0a" + entry  # Example.features (1) -> Features.feature (1)
    assert parse_example(example)["a"].tolist() == [1]
    assert encode_example({"a": np.array([1])}) == example
    # unpacked floats (wire type 5) and negative int64 (ten-byte varints) as TensorFlow may write them
    floats = b"\x12\x0a" + b"\x0d" + struct.pack("<f", 1.5) + b"\x0d" + struct.pack("<f", -2.0)
    entry = b"\x0a\x01f" + bytes([0x12, len(floats)]) + floats
    example = bytes([0x0a, len(entry) + 2, 0x0a, len(entry)]) + entry
    assert parse_example(example)["f"].tolist() == [1.5, -2.0]
    assert parse_example(encode_example({"n": np.array([-3, 2**40])}))["n"].tolist() == [-3, 2**40]


def test_records_round_trip_and_framing_damage_is_named(tmp_path):
    path = tmp_path / "data.tfrecord"
    records = [b"first", b"", b"x" * 1000]
    write_records(path, records)
    assert list(read_records(path)) == records
    raw = path.read_bytes()
    header = struct.pack("<Q", 5)
    assert raw[:12] == header + struct.pack("<I", masked_crc(header))  # length, then its masked checksum
    path.write_bytes(raw[:-3])
    with pytest.raises(RecordError, match=r"data\.tfrecord: record 2: truncated \(1000 of 1000 data bytes\)"):
        list(read_records(path))
    damaged = bytearray(raw)
    damaged[12] ^= 0xFF  # one data byte of record 0
    path.write_bytes(bytes(damaged))
    with pytest.raises(RecordError, match=r"record 0: data checksum mismatch"):
        list(read_records(path))
    assert next(read_records(path, verify=False)) != b"first"  # unverified reads take the bytes as they are
    path.write_bytes(b"not a tfrecord file at all")
    with pytest.raises(RecordError, match=r"record 0: length checksum mismatch"):
        list(read_records(path))


def _jpeg(value: int, size: int = 32) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.full((size, size, 3), value, np.uint8)).save(buf, format="JPEG", quality=95)
    return buf.getvalue()


def _episode(steps: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {"steps/observation/image_0": [_jpeg(20 * t) for t in range(steps)],
            "steps/observation/state": rng.normal(size=(steps, 7)).astype(np.float32).ravel(),
            "steps/action": rng.normal(size=(steps, 7)).astype(np.float32).ravel(),
            "steps/is_first": np.array([1] + [0] * (steps - 1)),
            "steps/language_instruction": [b"put the spoon in the pot"] * steps}


def test_an_rlds_shard_reads_as_trajectories_of_t_frames_and_t_minus_one_actions(tmp_path):
    path = tmp_path / "bridge_dataset-train.tfrecord-00000-of-00001"
    episodes = [_episode(5, 0), _episode(3, 1)]
    write_records(path, [encode_example(e) for e in episodes])
    trajectories = list(read_rlds(path, image_size=16))
    assert [len(t.images) for t in trajectories] == [5, 3] and trajectories[0].images.shape[1:] == (16, 16, 3)
    first = trajectories[0]
    np.testing.assert_array_equal(first.states, episodes[0]["steps/observation/state"].reshape(5, 7))
    np.testing.assert_array_equal(first.actions, episodes[0]["steps/action"].reshape(5, 7)[:4])
    assert first.language == "put the spoon in the pot"
    assert abs(int(first.images[2].mean()) - 40) <= 2  # frame t is the t-th encoded image (JPEG-exact within 2)


@pytest.mark.parametrize("damage, message", [
    (lambda e: e.pop("steps/action"), r"\[0\]: no field 'steps/action' \(an RLDS episode needs"),
    (lambda e: e.update({"steps/action": e["steps/action"][:-1]}), r"field 'steps/action' holds 34 values; "
                                                                  r"expected 5 steps x 7"),
    (lambda e: e["steps/observation/image_0"].__setitem__(1, b"junk"), r"field 'steps/observation/image_0' step 1 "
                                                                        r"is not a decodable image"),
])
def test_a_damaged_rlds_episode_is_one_error_naming_the_record_and_field(tmp_path, damage, message):
    path = tmp_path / "shard.tfrecord"
    episode = _episode(5)
    damage(episode)
    write_records(path, [encode_example(episode)])
    with pytest.raises(TrajectoryError, match=message):
        list(read_rlds(path))


def test_rlds_shards_convert_into_a_dataset_and_a_broken_shard_is_reported(tmp_path):
    from crl.data.format import open_dataset
    from real_eval.convert import convert

    src = tmp_path / "bridge_dataset" / "1.0.0"
    src.mkdir(parents=True)
    write_records(src / "bridge_dataset-train.tfrecord-00000-of-00002", [encode_example(_episode(4, 0)),
                                                                          encode_example(_episode(6, 1))])
    (src / "bridge_dataset-train.tfrecord-00001-of-00002").write_bytes(b"\x00" * 7)  # truncated shard
    report = convert(src, tmp_path / "out", fmt="rlds", image_size=16, progress=False)
    assert report["converted"] == 2 and report["frames"] == 10
    assert len(report["skipped"]) == 1 and "truncated header" in report["skipped"][0]["reason"]
    ds = open_dataset(tmp_path / "out")
    assert ds.num_episodes == 2 and ds.image.shape == (10, 16, 16, 3)
    again = convert(src, tmp_path / "out", fmt="rlds", image_size=16, progress=False)
    assert again.get("unchanged")  # idempotent: the same source and settings are not converted twice


def test_a_tensor_proto_decodes_from_its_wire_bytes_worked_out_by_hand():
    # tf.io.serialize_tensor(tf.constant([1, 2])): dtype (1) = DT_INT32 (3); tensor_shape (2) {dim (2) {size (1):
    # 2}}; tensor_content (4) = two little-endian int32
    wire = b"\x08\x03" + b"\x12\x04\x12\x02\x08\x02" + b"\x22\x08" + struct.pack("<2i", 1, 2)
    assert parse_tensor(wire).tolist() == [1, 2] and parse_tensor(wire).dtype == np.int32
    assert encode_tensor(np.array([1, 2], np.int32)) == wire
    # values in the typed repeated field instead of tensor_content: float_val (5), packed; a short list is
    # filled with its last value, as TensorFlow reads it
    floats = b"\x08\x01" + b"\x12\x04\x12\x02\x08\x03" + b"\x2a\x08" + struct.pack("<2f", 0.5, 2.0)
    assert parse_tensor(floats).tolist() == [0.5, 2.0, 2.0]
    strings = parse_tensor(encode_tensor(np.array(["open the drawer", ""])))
    assert strings.tolist() == [b"open the drawer", b""]
    for array in (np.arange(24, dtype=np.uint8).reshape(2, 3, 4), np.eye(3, dtype=np.float32), np.array([True])):
        np.testing.assert_array_equal(parse_tensor(encode_tensor(array)), array)


@pytest.mark.parametrize("wire, message", [
    (b"\x08\x03\x12\x04\x12\x02\x08\x02\x22\x04\x01\x00\x00\x00", r"needs 8 bytes of content, has 4"),
    (b"\x08\x63\x12\x00", r"unsupported tensor dtype 99"),
    (b"\x08\x07\x12\x04\x12\x02\x08\x02\x42\x01a", r"string tensor of shape \[2\] holds 1 strings"),
])
def test_a_damaged_tensor_proto_is_one_error_saying_what_is_wrong(wire, message):
    with pytest.raises(RecordError, match=message):
        parse_tensor(wire)


def _bridge_v2_trajectory(steps: int, seed: int = 0, size: int = 32) -> dict:
    """One Example as bridge_data_v2's `bridgedata_numpy_to_tfrecord.py` writes it: each feature one serialized
    tensor."""
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 255, size=(steps + 1, size, size, 3), dtype=np.uint8)
    states = rng.normal(size=(steps + 1, 7)).astype(np.float32)
    truncates = np.zeros(steps, bool)
    truncates[-1] = True
    tensors = {"observations/images0": frames[:-1], "observations/state": states[:-1],
               "next_observations/images0": frames[1:], "next_observations/state": states[1:],
               "language": np.array(["put the corn in the pot"]),
               "actions": rng.normal(size=(steps, 7)).astype(np.float32),
               "terminals": np.zeros(steps, bool), "truncates": truncates}
    return {key: [encode_tensor(value)] for key, value in tensors.items()}, frames, states, tensors["actions"]


def test_a_bridge_v2_tfrecord_reads_as_trajectories_of_t_plus_one_frames_and_t_actions(tmp_path):
    path = tmp_path / "train" / "out.tfrecord"
    path.parent.mkdir()
    (first, frames, states, actions), (second, *_) = _bridge_v2_trajectory(5, 0), _bridge_v2_trajectory(3, 1)
    write_records(path, [encode_example(first), encode_example(second)])
    trajectories = list(read_tfrecord(path, image_size=32))
    assert [len(t.images) for t in trajectories] == [6, 4] and [len(t.actions) for t in trajectories] == [5, 3]
    np.testing.assert_array_equal(trajectories[0].images, frames)  # the last frame is the last next observation
    np.testing.assert_array_equal(trajectories[0].states, states)
    np.testing.assert_array_equal(trajectories[0].actions, actions)
    assert trajectories[0].language == "put the corn in the pot"
    assert list(read_tfrecord(path, image_size=16))[0].images.shape == (6, 16, 16, 3)


@pytest.mark.parametrize("damage, message", [
    (lambda e: e.pop("actions"), r"\[0\]: no field 'actions'"),
    (lambda e: e.update({"observations/state": [encode_tensor(np.zeros((4, 7), np.float32))]}),
     r"field 'observations/state' has shape \[4, 7\]; expected 5x7 \(5 actions\)"),
    (lambda e: e.update({"actions": [b"\x08\x01\x12\x00\x22\x03abc"]}), r"field 'actions': tensor of shape \[\]"),
    (lambda e: e.update({"actions": e["actions"] * 2}), r"field 'actions' is not one serialized tensor"),
    (lambda e: e.update({"steps/observation/image_0": [b""]}) or e.pop("observations/images0"),
     r"no field 'observations/images0' \(this looks like an RLDS shard: format=rlds\)"),
])
def test_a_damaged_bridge_v2_trajectory_is_one_error_naming_the_record_and_field(tmp_path, damage, message):
    path = tmp_path / "out.tfrecord"
    example = _bridge_v2_trajectory(5)[0]
    damage(example)
    write_records(path, [encode_example(example)])
    with pytest.raises(TrajectoryError, match=message):
        list(read_tfrecord(path))


def test_bridge_v2_tfrecords_convert_into_a_dataset(tmp_path):
    from crl.data.format import open_dataset
    from real_eval.convert import main

    src = tmp_path / "bridgedata_tfrecord" / "toykitchen2" / "set_table" / "00"
    for split, seed in (("train", 0), ("val", 1)):
        (src / split).mkdir(parents=True)
        write_records(src / split / "out.tfrecord", [encode_example(_bridge_v2_trajectory(4, seed)[0])])
    assert main([f"src={tmp_path / 'bridgedata_tfrecord'}", f"out={tmp_path / 'out'}", "format=tfrecord",
                 "image_size=16"]) == 0
    ds = open_dataset(tmp_path / "out")
    assert ds.num_episodes == 2 and ds.image.shape == (10, 16, 16, 3)
