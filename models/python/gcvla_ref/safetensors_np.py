"""The safetensors format with numpy alone: an 8-byte little-endian header
length N, N bytes of JSON header (dtype, shape, [begin, end) data offsets per
tensor, optional "__metadata__"), then raw little-endian data.

`serialize` lays tensors out exactly as models/package/safetensors.cc does
(name order, compact sorted header padded with spaces to a multiple of 8),
so the same tensors give the same bytes from C++ and from Python.
"""

import json
import struct

import numpy as np

from .canonical_json import dumps_compact

_DTYPES = {
    "BOOL": np.dtype("bool"), "U8": np.dtype("u1"), "I8": np.dtype("i1"),
    "I16": np.dtype("<i2"), "U16": np.dtype("<u2"), "F16": np.dtype("<f2"),
    "I32": np.dtype("<i4"), "U32": np.dtype("<u4"), "F32": np.dtype("<f4"),
    "I64": np.dtype("<i8"), "U64": np.dtype("<u8"), "F64": np.dtype("<f8"),
}
# BF16 has no numpy dtype: its tensors are read (widened exactly) as float32.
_MAX_HEADER_BYTES = 100_000_000
_WRITABLE = ("F32", "BF16", "F16")


def bf16_bits(array):
    """float32 array -> uint16 bfloat16 bits, rounded to nearest even (as
    models/package/half_float.cc; finite values only)."""
    bits = np.ascontiguousarray(array, dtype="<f4").view("<u4")
    rounding = np.uint32(0x7FFF) + ((bits >> np.uint32(16)) & np.uint32(1))
    return ((bits + rounding) >> np.uint32(16)).astype("<u2")


def bf16_to_float32(bits):
    """uint16 bfloat16 bits -> float32 values (exact)."""
    return (np.asarray(bits, dtype="<u2").astype("<u4")
            << np.uint32(16)).view("<f4")


def round_to(array, dtype):
    """float32 values as `dtype` ("F32", "BF16", "F16") stores them, as
    float32."""
    array = np.asarray(array, dtype=np.float32)
    if dtype == "BF16":
        return bf16_to_float32(bf16_bits(array)).reshape(array.shape)
    if dtype == "F16":
        return array.astype("<f2").astype(np.float32)
    return array


class SafetensorsError(ValueError):
    pass


def parse(data, label="model.safetensors"):
    """bytes -> (dict name -> np.ndarray (read-only views; BF16 tensors
    widened to float32 copies), metadata dict).

    Refuses what the C++ parser refuses: truncation, a bad header, unknown
    dtypes, sizes that do not match shape x dtype, overlapping tensors."""
    def fail(what):
        raise SafetensorsError(f"{label}: {what}")

    if len(data) < 8:
        fail(f"file is {len(data)} bytes, shorter than the 8-byte header "
             "length")
    (header_len,) = struct.unpack("<Q", data[:8])
    if header_len > len(data) - 8:
        fail(f"truncated: header length {header_len} but only "
             f"{len(data) - 8} bytes follow the length prefix")
    if header_len > _MAX_HEADER_BYTES:
        fail(f"bad header: length {header_len} exceeds {_MAX_HEADER_BYTES}")
    try:
        header = json.loads(bytes(data[8:8 + header_len]).decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        fail("bad header: not valid JSON")
    if not isinstance(header, dict):
        fail("bad header: not a JSON object")
    metadata = header.pop("__metadata__", {})
    if not isinstance(metadata, dict) or not all(
            isinstance(v, str) for v in metadata.values()):
        fail("bad header: __metadata__ must map names to strings")
    body = memoryview(data)[8 + header_len:]
    tensors, spans = {}, []
    for name in sorted(header):
        entry = header[name]
        if not isinstance(entry, dict) or not all(
                k in entry for k in ("dtype", "shape", "data_offsets")):
            fail(f"bad header: tensor '{name}' needs dtype, shape and "
                 "data_offsets")
        dtype = _DTYPES.get(entry["dtype"])
        bf16 = entry["dtype"] == "BF16"
        if bf16:
            dtype = np.dtype("<u2")
        if dtype is None:
            fail(f"tensor '{name}' has unknown dtype '{entry['dtype']}'")
        shape = entry["shape"]
        if any(not isinstance(s, int) or s < 0 for s in shape):
            fail(f"tensor '{name}' has a bad shape {shape}")
        begin, end = entry["data_offsets"]
        numel = int(np.prod(shape, dtype=np.int64)) if shape else 1
        if end < begin or end - begin != numel * dtype.itemsize:
            fail(f"tensor '{name}' has {end - begin} bytes but shape {shape} "
                 f"of {entry['dtype']} needs {numel} x {dtype.itemsize}")
        if end > len(body):
            fail(f"truncated: tensor '{name}' needs bytes [{begin}, {end}) "
                 f"but data section has {len(body)}")
        if end > begin:
            spans.append((begin, end, name))
        array = np.frombuffer(body[begin:end], dtype=dtype)
        tensors[name] = (bf16_to_float32(array) if bf16 else array).reshape(
            shape)
    spans.sort()
    for (_, prev_end, prev), (begin, _, name) in zip(spans, spans[1:]):
        if begin < prev_end:
            fail(f"tensors '{prev}' and '{name}' overlap")
    return tensors, dict(metadata)


def serialize(tensors, metadata=None, dtypes=None):
    """dict name -> float32 array-like -> bytes, as the C++ writer; each
    tensor stored as dtypes.get(name, "F32"): "F32", "BF16" or "F16"
    (rounded to nearest even)."""
    header, blobs, offset = {}, [], 0
    dtypes = dtypes or {}
    for name in sorted(tensors):
        array = np.ascontiguousarray(np.asarray(tensors[name]),
                                     dtype=np.dtype("<f4"))
        dtype = dtypes.get(name, "F32")
        if dtype not in _WRITABLE:
            raise SafetensorsError(f"tensor '{name}' has dtype '{dtype}', "
                                   "expected F32, BF16 or F16")
        if dtype == "BF16":
            raw = bf16_bits(array).tobytes()
        elif dtype == "F16":
            raw = array.astype("<f2").tobytes()
        else:
            raw = array.tobytes()
        header[name] = {"dtype": dtype, "shape": list(array.shape),
                        "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    if metadata:
        header["__metadata__"] = dict(metadata)
    text = dumps_compact(header).encode("utf-8")
    text += b" " * ((8 - len(text) % 8) % 8)
    return struct.pack("<Q", len(text)) + text + b"".join(blobs)
