"""protocol.fri: FRI 1.x datagrams byte for byte (sizes, ids, offsets), round trips, read-only
arrays."""

from __future__ import annotations

import dataclasses
import re
import struct
from typing import Any

import numpy as np
import pytest
from fri_samples import (
    CMD_OFFSETS,
    MSR_OFFSETS,
    REF_CMD_FORMAT,
    REF_MSR_FORMAT,
    assert_same,
    full_cmd,
    full_msr,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import fri
from protocol.fri import FriCmd, FriMsr

SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=300)


# --- sizes, ids, offsets -----------------------------------------------------------------------


def test_reference_formats_have_the_datagram_sizes() -> None:
    assert struct.calcsize(REF_MSR_FORMAT) == fri.MSR_SIZE == 916
    assert struct.calcsize(REF_CMD_FORMAT) == fri.CMD_SIZE == 376
    assert fri.MSR_FORMAT == REF_MSR_FORMAT and fri.CMD_FORMAT == REF_CMD_FORMAT


def expand(fmt: str) -> list[str]:
    """A struct format as one code per value: "<2Hf" -> ["H", "H", "f"]."""
    return [c for n, c in re.findall(r"(\d*)([a-zA-Z])", fmt) for _ in range(int(n or 1))]


@pytest.mark.parametrize(
    ("dtype", "fmt"), [(fri.MSR_DTYPE, REF_MSR_FORMAT), (fri.CMD_DTYPE, REF_CMD_FORMAT)]
)
def test_dtypes_are_the_reference_formats(dtype: np.dtype[Any], fmt: str) -> None:
    code = {"<u2": "H", "<i2": "H", "<u4": "I", "<i4": "i", "<f4": "f"}  # quality: u16 as i2
    got = []
    for name in dtype.names or ():
        sub = dtype[name]
        got += [code[sub.base.str]] * (sub.itemsize // sub.base.itemsize)
    assert got == expand(fmt) and dtype.itemsize == struct.calcsize(fmt)


def test_encoded_sizes_and_header() -> None:
    msr, cmd = fri.encode_msr(full_msr()), fri.encode_cmd(full_cmd())
    assert len(msr) == 916 and len(cmd) == 376
    assert struct.unpack_from("<4H", msr) == (65000, 17, 916, 0x2006)
    assert struct.unpack_from("<4H", cmd) == (1, 65535, 376, 0x1005)


def test_defaults_encode_to_zero_bodies() -> None:
    assert fri.encode_msr(FriMsr())[8:] == bytes(916 - 8)
    assert fri.encode_cmd(FriCmd())[8:] == bytes(376 - 8)


@pytest.mark.parametrize(
    ("msg", "wire_name", "name", "offset", "count", "code"),
    [("msr", *row) for row in MSR_OFFSETS] + [("cmd", *row) for row in CMD_OFFSETS],
)
def test_field_sits_at_its_offset(
    msg: str, wire_name: str, name: str, offset: int, count: int, code: str
) -> None:
    m, encode, dtype = (
        (full_msr(), fri.encode_msr, fri.MSR_DTYPE)
        if msg == "msr"
        else (full_cmd(), fri.encode_cmd, fri.CMD_DTYPE)
    )
    got = struct.unpack_from(f"<{count}{code}", encode(m), offset)  # type: ignore[arg-type]
    np.testing.assert_array_equal(np.array(got), np.atleast_1d(getattr(m, name)), wire_name)
    assert dtype.fields[name][1] == offset  # type: ignore[index]


def test_datagrams_end_where_the_last_field_ends() -> None:
    assert 888 + 7 * 4 == fri.MSR_SIZE and 352 + 6 * 4 == fri.CMD_SIZE


def test_quality_invalid_is_0xffff_on_the_wire() -> None:
    data = fri.encode_msr(dataclasses.replace(full_msr(), quality=fri.FRI_QUALITY_INVALID))
    assert struct.unpack_from("<H", data, 146) == (0xFFFF,)
    assert fri.decode_msr(data).quality == -1


# --- round trips -------------------------------------------------------------------------------


def test_full_msr_round_trip() -> None:
    msr = full_msr()
    assert_same(fri.decode_msr(fri.encode_msr(msr)), msr)


def test_full_cmd_round_trip() -> None:
    cmd = full_cmd()
    assert_same(fri.decode_cmd(fri.encode_cmd(cmd)), cmd)


f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def messages(cls: type[FriMsr] | type[FriCmd]) -> st.SearchStrategy[Any]:
    """Messages with every field drawn over its wire type (state and quality over their values)."""
    dtype = fri.MSR_DTYPE if cls is FriMsr else fri.CMD_DTYPE
    special = {"state": st.sampled_from([0, 1, 2]), "quality": st.integers(-1, 3)}
    kw: dict[str, st.SearchStrategy[Any]] = {}
    for f in dataclasses.fields(cls):
        sub = dtype[f.name]
        info = None if sub.base.kind == "f" else np.iinfo(sub.base)
        one: st.SearchStrategy[Any] = st.integers(info.min, info.max) if info else f32
        one = special.get(f.name, one)
        if sub.shape:
            one = st.lists(one, min_size=sub.shape[0], max_size=sub.shape[0]).map(np.array)
        kw[f.name] = one
    return st.builds(cls, **kw)


msrs, cmds = messages(FriMsr), messages(FriCmd)


@SETTINGS
@given(msrs)
def test_msr_round_trip(msr: FriMsr) -> None:
    assert_same(fri.decode_msr(fri.encode_msr(msr)), msr)


@SETTINGS
@given(cmds)
def test_cmd_round_trip(cmd: FriCmd) -> None:
    assert_same(fri.decode_cmd(fri.encode_cmd(cmd)), cmd)


def test_decoded_arrays_are_read_only() -> None:
    msr = fri.decode_msr(fri.encode_msr(full_msr()))
    for name in ("msr_jnt_pos", "jacobian", "int_data"):
        with pytest.raises(ValueError):
            getattr(msr, name)[0] = 0
    assert msr.msr_jnt_pos.dtype == np.float64 and msr.int_data.dtype == np.int64


def test_bytearray_and_memoryview_decode() -> None:
    data = fri.encode_cmd(full_cmd())
    assert_same(fri.decode_cmd(bytearray(data)), full_cmd())
    assert_same(fri.decode_cmd(memoryview(data)), full_cmd())


def test_constructed_arrays_are_read_only_copies() -> None:
    q = np.zeros(7)
    msr = FriMsr(msr_jnt_pos=q)
    q[0] = 1.0
    assert msr.msr_jnt_pos[0] == 0.0
    with pytest.raises(ValueError):
        msr.msr_jnt_pos[0] = 1.0
