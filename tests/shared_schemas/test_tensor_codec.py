from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from shared_schemas import ContractError, ErrorCode
from shared_schemas.tensor import (
    DTYPE_CODES,
    decode_tensor,
    encode_tensor,
    pack_message,
    unpack_message,
)

dtypes = st.sampled_from([np.float32, np.float64, np.int32, np.int64, np.uint8, np.float16])
arrays = dtypes.flatmap(
    lambda dt: hnp.arrays(dt, hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=5))
)


@settings(max_examples=60, deadline=None)
@given(arrays)
def test_tensor_round_trip(arr: np.ndarray) -> None:
    out = decode_tensor(encode_tensor(arr))
    assert out.dtype == arr.dtype and out.shape == arr.shape
    np.testing.assert_array_equal(out, arr)


@settings(max_examples=40, deadline=None)
@given(
    st.dictionaries(st.text("abcxyz_", min_size=1, max_size=6), arrays, max_size=4),
    st.dictionaries(st.text("mnop", min_size=1, max_size=4), st.integers() | st.text(), max_size=3),
)
def test_message_round_trip(tensors: dict[str, np.ndarray], meta: dict[str, object]) -> None:
    got_meta, got = unpack_message(pack_message(meta, tensors))
    assert got_meta == meta
    assert set(got) == set(tensors)
    for k, v in tensors.items():
        assert got[k].dtype == v.dtype and got[k].shape == v.shape
        np.testing.assert_array_equal(got[k], v)


def test_decode_is_zero_copy_and_aligned() -> None:
    big = np.random.default_rng(0).standard_normal((64, 1024, 3)).astype(np.float32)
    payload = pack_message({"a": 1}, {"x": np.ones(3, np.float32), "points": big})
    _, out = unpack_message(payload)
    arr = out["points"]
    assert not arr.flags.owndata and not arr.flags.writeable  # a view into the payload
    assert np.shares_memory(arr, np.frombuffer(payload, dtype=np.uint8))
    assert arr.ctypes.data % 8 == 0 or arr.flags.aligned
    single = encode_tensor(big)
    assert np.shares_memory(decode_tensor(single), np.frombuffer(single, dtype=np.uint8))


def test_big_endian_input_travels_as_little_endian() -> None:
    be = np.arange(6, dtype=">f4").reshape(2, 3)
    out = decode_tensor(encode_tensor(be))
    assert out.dtype.byteorder in ("<", "=") and out.dtype.name == "float32"
    np.testing.assert_array_equal(out, be)


def test_header_layout_is_documented_one() -> None:
    raw = encode_tensor(np.zeros((2, 3), np.float32))
    magic, ver, code, ndim, _ = struct.unpack_from("<4sBBBB", raw)
    assert (magic, ver, code, ndim) == (b"DSMT", 1, DTYPE_CODES["float32"], 2)
    assert struct.unpack_from("<2Q", raw, 8) == (2, 3)
    assert len(raw) == 8 + 16 + 24


@pytest.mark.parametrize(
    "payload",
    [b"", b"DSM", b"XXXX\x00\x00\x00\x00", b"DSM1\xff\xff\xff\x00", b"DSM1\x05\x00\x00\x00{bad}"],
)
def test_malformed_messages_raise_contract_errors(payload: bytes) -> None:
    with pytest.raises(ContractError) as info:
        unpack_message(payload)
    assert info.value.code == ErrorCode.MALFORMED_PAYLOAD


def test_truncated_buffer_names_the_tensor() -> None:
    payload = pack_message({}, {"points": np.zeros((10, 3), np.float32)})
    with pytest.raises(ContractError) as info:
        unpack_message(payload[:-8])
    assert info.value.field == "points"
    with pytest.raises(ContractError):
        decode_tensor(encode_tensor(np.zeros(5, np.float32))[:-1])


def test_unsupported_dtype_rejected() -> None:
    with pytest.raises(ContractError):
        encode_tensor(np.array(["a", "b"]), field="names")
    with pytest.raises(ContractError):
        encode_tensor(np.zeros(2, np.complex64))
