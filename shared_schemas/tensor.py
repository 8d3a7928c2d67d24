"""Tensor codec: a small header followed by a contiguous little-endian buffer.

Single tensor (``encode_tensor``)::

    b"DSMT" | u8 version | u8 dtype code | u8 ndim | u8 reserved | ndim x u64 shape | data

Message (``pack_message``), used for Zenoh payloads and binary HTTP bodies::

    b"DSM1" | u32 header length | JSON header | zero padding to 8 bytes | tensor buffers

The JSON header holds ``{"meta": {...}, "tensors": [{"name", "dtype", "shape", "offset"}]}``
with offsets relative to the start of the buffer area, each 8-byte aligned, so decoding is
``np.frombuffer`` on a memoryview: no copy, whatever the size.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from shared_schemas.errors import ContractError, ErrorCode

TENSOR_MAGIC = b"DSMT"
MESSAGE_MAGIC = b"DSM1"
CODEC_VERSION = 1
MAX_NDIM = 8
MAX_HEADER_BYTES = 1 << 20

# Wire dtype codes. Only little-endian, fixed-size numeric types travel.
DTYPE_CODES: dict[str, int] = {
    "float32": 1,
    "float64": 2,
    "float16": 3,
    "int32": 4,
    "int64": 5,
    "uint8": 6,
    "bool": 7,
}
CODE_DTYPES: dict[int, str] = {v: k for k, v in DTYPE_CODES.items()}

_TENSOR_HEAD = struct.Struct("<4sBBBB")
_U32 = struct.Struct("<I")


def _wire_dtype(arr: npt.NDArray[Any], field: str | None) -> np.dtype[Any]:
    name = arr.dtype.name
    if name not in DTYPE_CODES:
        raise ContractError(f"dtype {arr.dtype} cannot travel on the wire", field)
    return np.dtype(name).newbyteorder("<")


def encode_tensor(arr: npt.ArrayLike, field: str | None = None) -> bytes:
    """Encode one array as header + contiguous little-endian data."""
    a = np.asarray(arr)
    dt = _wire_dtype(a, field)
    if a.ndim > MAX_NDIM:
        raise ContractError(f"at most {MAX_NDIM} dimensions, got {a.ndim}", field)
    a = a.astype(dt, order="C", copy=False)  # keeps 0-d arrays 0-d
    head = _TENSOR_HEAD.pack(TENSOR_MAGIC, CODEC_VERSION, DTYPE_CODES[a.dtype.name], a.ndim, 0)
    shape = struct.pack(f"<{a.ndim}Q", *a.shape)
    return head + shape + a.tobytes()


def decode_tensor(
    buf: bytes | bytearray | memoryview, field: str | None = None
) -> npt.NDArray[Any]:
    """Decode ``encode_tensor`` output without copying the data (the result is read-only)."""
    mv = memoryview(buf).cast("B")
    if len(mv) < _TENSOR_HEAD.size:
        raise ContractError("truncated tensor header", field, ErrorCode.MALFORMED_PAYLOAD)
    magic, version, code, ndim, _ = _TENSOR_HEAD.unpack_from(mv, 0)
    if magic != TENSOR_MAGIC:
        raise ContractError("not a dimsam tensor (bad magic)", field, ErrorCode.MALFORMED_PAYLOAD)
    if version != CODEC_VERSION:
        raise ContractError(
            f"unsupported codec version {version}", field, ErrorCode.MALFORMED_PAYLOAD
        )
    if code not in CODE_DTYPES:
        raise ContractError(f"unknown dtype code {code}", field, ErrorCode.MALFORMED_PAYLOAD)
    if ndim > MAX_NDIM:
        raise ContractError(f"ndim {ndim} exceeds {MAX_NDIM}", field, ErrorCode.MALFORMED_PAYLOAD)
    off = _TENSOR_HEAD.size
    if len(mv) < off + 8 * ndim:
        raise ContractError("truncated tensor shape", field, ErrorCode.MALFORMED_PAYLOAD)
    shape = struct.unpack_from(f"<{ndim}Q", mv, off)
    off += 8 * ndim
    return _view(mv, off, CODE_DTYPES[code], shape, field)


def _view(
    mv: memoryview, offset: int, dtype_name: str, shape: tuple[int, ...], field: str | None
) -> npt.NDArray[Any]:
    dt = np.dtype(dtype_name).newbyteorder("<")
    count = 1
    for s in shape:
        count *= int(s)
    nbytes = count * dt.itemsize
    if offset < 0 or offset + nbytes > len(mv):
        raise ContractError(
            f"buffer holds {max(len(mv) - offset, 0)} bytes, shape {list(shape)} needs {nbytes}",
            field,
            ErrorCode.MALFORMED_PAYLOAD,
        )
    arr = np.frombuffer(mv, dtype=dt, count=count, offset=offset)
    return arr.reshape(shape)


def pack_message(meta: Mapping[str, Any], tensors: Mapping[str, npt.ArrayLike]) -> bytes:
    """Pack JSON metadata and named arrays into one binary message."""
    entries: list[dict[str, Any]] = []
    blobs: list[bytes] = []
    offset = 0
    for name, value in tensors.items():
        a = np.asarray(value)
        dt = _wire_dtype(a, name)
        a = a.astype(dt, order="C", copy=False)  # keeps 0-d arrays 0-d
        entries.append(
            {"name": name, "dtype": a.dtype.name, "shape": list(a.shape), "offset": offset}
        )
        raw = a.tobytes()
        pad = (-len(raw)) % 8
        blobs.append(raw + b"\0" * pad)
        offset += len(raw) + pad
    header = json.dumps({"meta": dict(meta), "tensors": entries}, separators=(",", ":")).encode()
    pre = MESSAGE_MAGIC + _U32.pack(len(header)) + header
    pre += b"\0" * ((-len(pre)) % 8)
    return pre + b"".join(blobs)


def unpack_message(
    buf: bytes | bytearray | memoryview,
) -> tuple[dict[str, Any], dict[str, npt.NDArray[Any]]]:
    """Inverse of ``pack_message``; arrays are zero-copy read-only views into ``buf``."""
    mv = memoryview(buf).cast("B")
    if len(mv) < 8 or bytes(mv[:4]) != MESSAGE_MAGIC:
        raise ContractError("not a dimsam message (bad magic)", "body", ErrorCode.MALFORMED_PAYLOAD)
    (hlen,) = _U32.unpack_from(mv, 4)
    if hlen > MAX_HEADER_BYTES or 8 + hlen > len(mv):
        raise ContractError("truncated or oversized header", "body", ErrorCode.MALFORMED_PAYLOAD)
    try:
        header = json.loads(bytes(mv[8 : 8 + hlen]))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ContractError(
            f"header is not JSON: {exc}", "body", ErrorCode.MALFORMED_PAYLOAD
        ) from exc
    if not isinstance(header, dict) or not isinstance(header.get("tensors", []), list):
        raise ContractError("header must be an object", "body", ErrorCode.MALFORMED_PAYLOAD)
    meta = header.get("meta", {})
    if not isinstance(meta, dict):
        raise ContractError("header.meta must be an object", "body", ErrorCode.MALFORMED_PAYLOAD)
    base = 8 + hlen + ((-(8 + hlen)) % 8)
    data = mv[base:]
    out: dict[str, npt.NDArray[Any]] = {}
    for entry in header.get("tensors", []):
        try:
            name = str(entry["name"])
            dtype = str(entry["dtype"])
            shape = tuple(int(s) for s in entry["shape"])
            off = int(entry["offset"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ContractError(
                f"bad tensor entry {entry!r}", "body", ErrorCode.MALFORMED_PAYLOAD
            ) from exc
        if dtype not in DTYPE_CODES:
            raise ContractError(f"unknown dtype {dtype!r}", name, ErrorCode.MALFORMED_PAYLOAD)
        if len(shape) > MAX_NDIM or any(s < 0 for s in shape):
            raise ContractError(f"bad shape {list(shape)}", name, ErrorCode.MALFORMED_PAYLOAD)
        out[name] = _view(data, off, dtype, shape, name)
    return meta, out
