"""TFRecord files and `tf.train.Example` records, read without TensorFlow.

A TFRecord file is a sequence of records, each framed as

    uint64 length (little endian) | uint32 masked_crc32c(length bytes) | data[length] | uint32 masked_crc32c(data)

(tensorflow/core/lib/io/record_writer.cc), with masked_crc(x) = ((crc >> 15) | (crc << 17)) + 0xa282ead8 over the
CRC-32C (Castagnoli) checksum. A `tf.train.Example` (tensorflow/core/example/example.proto, feature.proto) is the
protobuf message Example{Features features = 1}, Features{map<string, Feature> feature = 1}, Feature{oneof:
BytesList bytes_list = 1; FloatList float_list = 2; Int64List int64_list = 3}, each list a `repeated value = 1`
(floats and ints packed). Both are decoded here from the protobuf wire format directly: the messages are small
and fixed, and TensorFlow is a 500 MB dependency for reading them.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np


class RecordError(ValueError):
    """A TFRecord file or Example that cannot be read; the message names the file, the record and the problem."""


# ------------------------------------------------------------------------------------------------- CRC-32C
def _table() -> list[int]:
    table = []
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_CRC_TABLE = _table()


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli), the checksum TFRecord frames carry; the C implementation of `google-crc32c` when it
    is installed (pure Python checks about 3 MB/s)."""
    try:
        import google_crc32c

        return google_crc32c.value(data)
    except ImportError:
        crc, table = 0xFFFFFFFF, _CRC_TABLE
        for byte in data:
            crc = table[(crc ^ byte) & 0xFF] ^ (crc >> 8)
        return crc ^ 0xFFFFFFFF


def masked_crc(data: bytes) -> int:
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def read_records(path: str | Path, verify: bool = True) -> Iterator[bytes]:
    """The records of a TFRecord file, in order. The length's checksum is always checked (a bad one means the
    framing is lost); `verify` also checks each record's data checksum."""
    path = Path(path)
    with path.open("rb") as f:
        index = 0
        while True:
            header = f.read(12)
            if not header:
                return
            if len(header) < 12:
                raise RecordError(f"{path}: record {index}: truncated header ({len(header)} of 12 bytes)")
            length, length_crc = struct.unpack("<QI", header)
            if masked_crc(header[:8]) != length_crc:
                raise RecordError(f"{path}: record {index}: length checksum mismatch (not a TFRecord file, or "
                                  "corrupt)")
            data, footer = f.read(length), f.read(4)
            if len(data) < length or len(footer) < 4:
                raise RecordError(f"{path}: record {index}: truncated ({len(data)} of {length} data bytes)")
            if verify and masked_crc(data) != struct.unpack("<I", footer)[0]:
                raise RecordError(f"{path}: record {index}: data checksum mismatch")
            yield data
            index += 1


# ----------------------------------------------------------------------------------- protobuf wire format
def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf):
            raise RecordError("truncated varint")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise RecordError("varint longer than 10 bytes")


def _fields(buf: bytes) -> Iterator[tuple[int, int, bytes | int]]:
    """(field number, wire type, value) of a protobuf message: varints as ints, the rest as bytes."""
    pos = 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 1:
            value, pos = buf[pos:pos + 8], pos + 8
        elif wire == 2:
            size, pos = _varint(buf, pos)
            value, pos = buf[pos:pos + size], pos + size
        elif wire == 5:
            value, pos = buf[pos:pos + 4], pos + 4
        else:
            raise RecordError(f"unsupported protobuf wire type {wire}")
        if pos > len(buf):
            raise RecordError("truncated protobuf field")
        yield number, wire, value


def _signed64(value: int) -> int:
    return value - (1 << 64) if value >= 1 << 63 else value


def _int_values(wire: int, value: bytes | int) -> list[int]:
    """A repeated integer field's values: one varint per field (wire type 0) or packed varints (wire type 2)."""
    if wire == 0:
        return [_signed64(value)]
    value = _message(value, "integer list")
    values, pos = [], 0
    while pos < len(value):
        x, pos = _varint(value, pos)
        values.append(_signed64(x))
    return values


def _message(value: bytes | int, what: str) -> bytes:
    """A field that must hold a nested message or packed values (wire type 2), else one RecordError."""
    if not isinstance(value, bytes):
        raise RecordError(f"{what}: expected a length-delimited field, found a varint")
    return value


def _floats(value: bytes | int) -> np.ndarray:
    data = _message(value, "float list")
    if len(data) % 4:
        raise RecordError(f"float list of {len(data)} bytes (not a multiple of 4)")
    return np.frombuffer(data, "<f4")


def _feature(buf: bytes) -> list[bytes] | np.ndarray:
    """One Feature: a list of bytes, or a float32 / int64 array."""
    for number, _, payload in _fields(buf):
        payload = _message(payload, "Feature")
        if number == 1:  # BytesList
            return [v for n, w, v in _fields(payload) if n == 1 and w == 2]
        if number == 2:  # FloatList: packed (wire 2) or one value per field (wire 5)
            parts = [_floats(v) for n, _, v in _fields(payload) if n == 1]
            return np.concatenate(parts).astype(np.float32) if parts else np.zeros(0, np.float32)
        if number == 3:  # Int64List
            return np.asarray([x for n, w, v in _fields(payload) if n == 1 for x in _int_values(w, v)], np.int64)
    return []  # a Feature with no list set


def parse_example(record: bytes) -> dict[str, list[bytes] | np.ndarray]:
    """A serialized tf.train.Example as {feature name: list of bytes | float32 array | int64 array}."""
    features: dict[str, list[bytes] | np.ndarray] = {}
    for number, wire, features_msg in _fields(record):
        if number != 1 or wire != 2:
            continue
        for entry_number, _, entry in _fields(features_msg):
            if entry_number != 1:
                continue
            key, value = None, b""
            for n, _, v in _fields(_message(entry, "Features entry")):
                if n == 1:
                    key = _message(v, "feature name").decode("utf-8", "replace")
                elif n == 2:
                    value = _message(v, f"feature {key!r}")
            if key is not None:
                features[key] = _feature(value)
    return features


# ------------------------------------------------------------------------------- TensorProto (serialize_tensor)
# tensorflow/core/framework/types.proto: DataType -> numpy dtype (little endian, as tensor_content is written)
_TF_DTYPES = {1: "<f4", 2: "<f8", 3: "<i4", 4: "u1", 5: "<i2", 6: "i1", 9: "<i8", 10: "?", 17: "<u2", 19: "<f2",
              22: "<u4", 23: "<u8"}
_DT_STRING = 7
# TensorProto's repeated value fields (used when tensor_content is empty): field number -> how to read one field
_VALUE_FIELDS = {5: "<f4", 6: "<f8", 7: "int", 10: "int", 11: "int", 13: "int", 16: "int", 17: "int"}


def parse_tensor(buf: bytes) -> np.ndarray:
    """A serialized `tensorflow.TensorProto` (what `tf.io.serialize_tensor` writes; tensorflow/core/framework/
    tensor.proto: dtype = 1, tensor_shape = 2 {dim = 2 {size = 1}}, tensor_content = 4, the typed repeated *_val
    fields, string_val = 8) as a numpy array; strings as an object array of bytes."""
    dtype, shape, content, strings, values = None, [], None, [], []
    for number, wire, value in _fields(buf):
        if number == 1 and wire == 0:
            dtype = value
        elif number == 2 and wire == 2:
            for n, w, dim in _fields(value):
                if n == 2 and w == 2:
                    shape.append(next((_signed64(v) for k, wd, v in _fields(dim) if k == 1 and wd == 0), 0))
                elif n == 3 and w == 0 and value:
                    raise RecordError("tensor of unknown rank")
        elif number == 4 and wire == 2:
            content = value
        elif number == 8 and wire == 2:
            strings.append(value)
        elif number in _VALUE_FIELDS:
            kind = _VALUE_FIELDS[number]
            if kind == "int":
                values.extend(_int_values(wire, value))
            elif isinstance(value, bytes) and len(value) % np.dtype(kind).itemsize == 0:
                values.extend(np.frombuffer(value, kind).tolist())
            else:
                raise RecordError(f"tensor value field {number} is not packed {np.dtype(kind)} values")
    if any(d < 0 for d in shape):
        raise RecordError(f"tensor shape {shape} has an unknown dimension")
    size = int(np.prod(shape)) if shape else 1
    if dtype == _DT_STRING:
        if len(strings) != size:
            raise RecordError(f"string tensor of shape {shape} holds {len(strings)} strings")
        out = np.empty(size, dtype=object)
        out[:] = strings
        return out.reshape(shape)
    if dtype not in _TF_DTYPES:
        raise RecordError(f"unsupported tensor dtype {dtype} (supported: DataType numbers "
                          f"{sorted(_TF_DTYPES)} and {_DT_STRING}, strings)")
    np_dtype = np.dtype(_TF_DTYPES[dtype])
    if content is not None:
        if len(content) != size * np_dtype.itemsize:
            raise RecordError(f"tensor of shape {shape} and dtype {np_dtype} needs {size * np_dtype.itemsize} "
                              f"bytes of content, has {len(content)}")
        return np.frombuffer(content, np_dtype).reshape(shape)
    if size and not values or len(values) > size:
        raise RecordError(f"tensor of shape {shape} holds {len(values)} values")
    # TensorFlow's rule for short value lists: the last value fills the rest (tensor_util.MakeNdarray)
    filled = values + values[-1:] * (size - len(values)) if values else []
    return np.asarray(filled, np_dtype).reshape(shape)


def encode_tensor(array: np.ndarray | list[str]) -> bytes:
    """A serialized TensorProto as `tf.io.serialize_tensor` writes it (tensor_content for numbers, string_val for
    strings), for making test files."""
    array = np.asarray(array)
    dims = b"".join(_length_delimited(2, _key(1, 0) + _encode_varint(d)) for d in array.shape)
    if array.dtype.kind in "USO":
        number = _DT_STRING
        body = b"".join(_length_delimited(8, s if isinstance(s, bytes) else str(s).encode())
                        for s in array.ravel())
    else:
        number = next(k for k, v in _TF_DTYPES.items() if np.dtype(v) == array.dtype.newbyteorder("<"))
        body = _length_delimited(4, np.ascontiguousarray(array, array.dtype.newbyteorder("<")).tobytes())
    return _key(1, 0) + _encode_varint(number) + _length_delimited(2, dims) + body


# ------------------------------------------------------------------------------------- writing (for tests)
def _key(number: int, wire: int) -> bytes:
    return _encode_varint(number << 3 | wire)


def _encode_varint(value: int) -> bytes:
    value &= (1 << 64) - 1
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _length_delimited(number: int, payload: bytes) -> bytes:
    return _key(number, 2) + _encode_varint(len(payload)) + payload


def encode_example(features: dict[str, list[bytes] | np.ndarray]) -> bytes:
    """A tf.train.Example from {name: list of bytes | float array | int array}: what TensorFlow's
    `SerializeToString` writes, for making test files and small exports."""
    entries = b""
    for name, value in features.items():
        if isinstance(value, list):
            inner = _length_delimited(1, b"".join(_length_delimited(1, v) for v in value))
        elif np.asarray(value).dtype.kind == "f":
            inner = _length_delimited(2, _length_delimited(1, np.asarray(value, "<f4").tobytes()))
        else:
            packed = b"".join(_encode_varint(int(v)) for v in np.asarray(value).ravel())
            inner = _length_delimited(3, _length_delimited(1, packed))
        entry = _length_delimited(1, name.encode()) + _length_delimited(2, inner)
        entries += _length_delimited(1, entry)
    return _length_delimited(1, entries)


def frame_records(records: list[bytes]) -> bytes:
    """Records framed as a TFRecord file holds them."""
    out = bytearray()
    for data in records:
        header = struct.pack("<Q", len(data))
        out += header + struct.pack("<I", masked_crc(header)) + data + struct.pack("<I", masked_crc(data))
    return bytes(out)


def write_records(path: str | Path, records: list[bytes]) -> None:
    Path(path).write_bytes(frame_records(records))
