"""protocol.fri: FRI 1.x datagrams byte for byte, strict decoding, sequence echo."""

from __future__ import annotations

import dataclasses
import re
import struct
import warnings
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from experiments import fuzz
from protocol import fri
from protocol.fri import FriCmd, FriDecodeError, FriMsr

SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=300)

# The reference's struct formats, written out here independently of the codec.
REF_MSR_FORMAT = "<4H16f16i2Hf2H3f4fI4H7f7f12f7f7f12f12f7f7f6f42f49f7f"
REF_CMD_FORMAT = "<4H16f16i2HI7f12f7f6f7f7f6f6f"


def ramp(n: int, start: float) -> np.ndarray:
    """Distinct float32-exact values."""
    return start + np.arange(n) * 0.25


def full_msr() -> FriMsr:
    """Every field set to a distinct float32-exact value."""
    kw: dict[str, object] = {}
    start = 1.0
    for f in dataclasses.fields(FriMsr):
        default = getattr(FriMsr(), f.name)
        if isinstance(default, np.ndarray):
            kw[f.name] = (
                ramp(default.size, start)
                if default.dtype.kind == "f"
                else (np.arange(default.size) - 8)
            )
            start += 100.0
    kw.update(
        send_seq=65000,
        refl_seq=17,
        bool_data=0xA5A5,
        timestamp=12.5,
        state=fri.FRI_STATE_CMD,
        quality=fri.FRI_QUALITY_PERFECT,
        desired_msr_sample_time=2.0**-10,
        desired_cmd_sample_time=2.0**-9,
        safety_limits=0.5,
        answer_rate=0.9921875,
        latency=2.0**-11,
        jitter=2.0**-13,
        miss_rate=2.0**-7,
        miss_counter=123456,
        power=0x7F,
        control=fri.FRI_CTRL_JNT_IMP,
        error=3,
        warning=4,
    )
    return FriMsr(**kw)  # type: ignore[arg-type]


def full_cmd() -> FriCmd:
    kw: dict[str, object] = {}
    start = -50.0
    for f in dataclasses.fields(FriCmd):
        default = getattr(FriCmd(), f.name)
        if isinstance(default, np.ndarray):
            kw[f.name] = (
                ramp(default.size, start)
                if default.dtype.kind == "f"
                else (np.arange(default.size) * 1000 - 2)
            )
            start += 100.0
    kw.update(send_seq=1, refl_seq=65535, bool_data=3, cmd_flags=fri.FRI_CMD_TORQUE)
    return FriCmd(**kw)  # type: ignore[arg-type]


def assert_same(a: object, b: object) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


def patched(data: bytes, fmt: str, offset: int, *values: object) -> bytes:
    buf = bytearray(data)
    struct.pack_into(fmt, buf, offset, *values)
    return bytes(buf)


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


# (wire field, dataclass field, byte offset, count, struct code). Offsets given in the reference,
# and the rest derived from its field order and counts.
MSR_OFFSETS = [
    ("realData", "real_data", 8, 16, "f"),
    ("intData", "int_data", 72, 16, "i"),
    ("boolData", "bool_data", 136, 1, "H"),
    ("timestamp", "timestamp", 140, 1, "f"),
    ("state", "state", 144, 1, "H"),
    ("quality", "quality", 146, 1, "H"),
    ("desiredMsrSampleTime", "desired_msr_sample_time", 148, 1, "f"),
    ("desiredCmdSampleTime", "desired_cmd_sample_time", 152, 1, "f"),
    ("safetyLimits", "safety_limits", 156, 1, "f"),
    ("answerRate", "answer_rate", 160, 1, "f"),
    ("latency", "latency", 164, 1, "f"),
    ("jitter", "jitter", 168, 1, "f"),
    ("missRate", "miss_rate", 172, 1, "f"),
    ("missCounter", "miss_counter", 176, 1, "I"),
    ("power", "power", 180, 1, "H"),
    ("control", "control", 182, 1, "H"),
    ("error", "error", 184, 1, "H"),
    ("warning", "warning", 186, 1, "H"),
    ("temperature", "temperature", 188, 7, "f"),
    ("msrJntPos", "msr_jnt_pos", 216, 7, "f"),
    ("msrCartPos", "msr_cart_pos", 244, 12, "f"),
    ("cmdJntPos", "cmd_jnt_pos", 292, 7, "f"),
    ("cmdJntPosFriOffset", "cmd_jnt_pos_fri_offset", 320, 7, "f"),
    ("cmdCartPos", "cmd_cart_pos", 348, 12, "f"),
    ("cmdCartPosFriOffset", "cmd_cart_pos_fri_offset", 396, 12, "f"),
    ("msrJntTrq", "msr_jnt_trq", 444, 7, "f"),
    ("estExtJntTrq", "est_ext_jnt_trq", 472, 7, "f"),
    ("estExtTcpFT", "est_ext_tcp_ft", 500, 6, "f"),
    ("jacobian", "jacobian", 524, 42, "f"),
    ("massMatrix", "mass_matrix", 692, 49, "f"),
    ("gravity", "gravity", 888, 7, "f"),
]
CMD_OFFSETS = [
    ("realData", "real_data", 8, 16, "f"),
    ("intData", "int_data", 72, 16, "i"),
    ("boolData", "bool_data", 136, 1, "H"),
    ("cmdFlags", "cmd_flags", 140, 1, "I"),
    ("jntPos", "jnt_pos", 144, 7, "f"),
    ("cartPos", "cart_pos", 172, 12, "f"),
    ("addJntTrq", "add_jnt_trq", 220, 7, "f"),
    ("addTcpFT", "add_tcp_ft", 248, 6, "f"),
    ("jntStiffness", "jnt_stiffness", 272, 7, "f"),
    ("jntDamping", "jnt_damping", 300, 7, "f"),
    ("cartStiffness", "cart_stiffness", 328, 6, "f"),
    ("cartDamping", "cart_damping", 352, 6, "f"),
]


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


# --- strict decoding ---------------------------------------------------------------------------


def test_wrong_length_is_rejected() -> None:
    data = fri.encode_msr(full_msr())
    with pytest.raises(FriDecodeError, match=r"^FriMsr: 915 bytes, expected 916$"):
        fri.decode_msr(data[:-1])
    with pytest.raises(FriDecodeError, match=r"^FriMsr: 917 bytes, expected 916$"):
        fri.decode_msr(data + b"\x00")
    with pytest.raises(FriDecodeError, match=r"^FriCmd: 3 bytes, too short"):
        fri.decode_cmd(b"abc")


def test_wrong_datagram_id_is_rejected() -> None:
    with pytest.raises(FriDecodeError, match=r"^FriMsr\.datagram_id: 0x1005, expected 0x2006$"):
        fri.decode_msr(fri.encode_cmd(full_cmd()))
    with pytest.raises(FriDecodeError, match=r"^FriCmd\.datagram_id: 0x2006, expected 0x1005$"):
        fri.decode_cmd(fri.encode_msr(full_msr()))


def test_wrong_packet_size_is_rejected() -> None:
    data = patched(fri.encode_msr(full_msr()), "<H", 4, 900)
    with pytest.raises(FriDecodeError, match=r"^FriMsr\.packet_size: 900, expected 916$"):
        fri.decode_msr(data)
    data = patched(fri.encode_cmd(full_cmd()), "<H", 4, 916)
    with pytest.raises(FriDecodeError, match=r"^FriCmd\.packet_size: 916, expected 376$"):
        fri.decode_cmd(data)


USED_MSR = [(n, o, c) for _, n, o, c, _ in MSR_OFFSETS if n in fri.MSR_FINITE_FIELDS]
USED_CMD = [(n, o, c) for _, n, o, c, _ in CMD_OFFSETS if n in fri.CMD_FINITE_FIELDS]


def test_finite_field_lists_are_the_ones_the_daemon_and_simulator_use() -> None:
    assert {n for n, _, _ in USED_MSR} == set(fri.MSR_FINITE_FIELDS)
    assert {n for n, _, _ in USED_CMD} == set(fri.CMD_FINITE_FIELDS)


@pytest.mark.parametrize(("name", "offset", "count"), USED_MSR)
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_msr_non_finite_used_field_is_rejected(
    name: str, offset: int, count: int, bad: float
) -> None:
    data = patched(fri.encode_msr(full_msr()), "<f", offset + 4 * (count - 1), bad)
    with pytest.raises(FriDecodeError, match=rf"^FriMsr\.{name}: non-finite value$"):
        fri.decode_msr(data)


@pytest.mark.parametrize(("name", "offset", "count"), USED_CMD)
def test_cmd_non_finite_used_field_is_rejected(name: str, offset: int, count: int) -> None:
    data = patched(fri.encode_cmd(full_cmd()), "<f", offset, float("nan"))
    with pytest.raises(FriDecodeError, match=rf"^FriCmd\.{name}: non-finite value$"):
        fri.decode_cmd(data)


def test_non_finite_unused_field_is_passed_through() -> None:
    data = patched(fri.encode_msr(full_msr()), "<f", 524, float("nan"))  # jacobian[0]
    assert np.isnan(fri.decode_msr(data).jacobian[0])


def test_unknown_state_and_quality_are_rejected() -> None:
    data = fri.encode_msr(full_msr())
    with pytest.raises(FriDecodeError, match=r"^FriMsr\.state: 3, expected one of 0 1 2$"):
        fri.decode_msr(patched(data, "<H", 144, 3))
    with pytest.raises(FriDecodeError, match=r"^FriMsr\.quality: 4, expected one of -1\.\.3$"):
        fri.decode_msr(patched(data, "<H", 146, 4))
    with pytest.raises(FriDecodeError, match=r"^FriMsr\.quality: -2, expected"):
        fri.decode_msr(patched(data, "<H", 146, 0xFFFE))


def test_non_bytes_input_is_rejected() -> None:
    with pytest.raises(FriDecodeError, match=r"^FriMsr: expected bytes, got list$"):
        fri.decode_msr([0] * 916)  # type: ignore[arg-type]


def test_bytearray_and_memoryview_decode() -> None:
    data = fri.encode_cmd(full_cmd())
    assert_same(fri.decode_cmd(bytearray(data)), full_cmd())
    assert_same(fri.decode_cmd(memoryview(data)), full_cmd())


# (random bytes without a valid header: tests/test_fuzz.py)
@SETTINGS
@given(st.sampled_from([(916, 0x2006), (376, 0x1005)]), st.data())
def test_random_bodies_with_valid_headers_raise_only_fri_decode_error(
    kind: tuple[int, int], data: st.DataObject
) -> None:
    size, did = kind
    body = data.draw(st.binary(min_size=size - 8, max_size=size - 8))
    fuzz.fuzz_one_fri(struct.pack("<4H", 1, 2, size, did) + body)  # raises anything else


# --- construction and encoding checks ----------------------------------------------------------


def test_construction_checks_shapes_and_ranges() -> None:
    with pytest.raises(ValueError, match=r"^FriMsr\.msr_jnt_pos: shape \(6,\), expected \(7,\)$"):
        FriMsr(msr_jnt_pos=np.zeros(6))
    with pytest.raises(ValueError, match=r"^FriCmd\.send_seq: 65536 outside \[0, 65535\]$"):
        FriCmd(send_seq=65536)
    with pytest.raises(ValueError, match=r"^FriMsr\.quality: 4 outside \[-1, 3\]$"):
        FriMsr(quality=4)
    with pytest.raises(ValueError, match=r"^FriCmd\.int_data: value outside"):
        FriCmd(int_data=np.full(16, 1 << 31))
    with pytest.raises(ValueError, match=r"^FriCmd\.int_data: dtype float64"):
        FriCmd(int_data=np.full(16, 1.5))
    with pytest.raises(ValueError, match=r"^FriMsr\.timestamp: expected float, got str$"):
        FriMsr(timestamp="0")  # type: ignore[arg-type]


def test_constructed_arrays_are_read_only_copies() -> None:
    q = np.zeros(7)
    msr = FriMsr(msr_jnt_pos=q)
    q[0] = 1.0
    assert msr.msr_jnt_pos[0] == 0.0
    with pytest.raises(ValueError):
        msr.msr_jnt_pos[0] = 1.0


def test_encode_rejects_non_finite_commanded_torque() -> None:
    with pytest.raises(ValueError, match=r"^FriCmd\.add_jnt_trq: non-finite value$"):
        fri.encode_cmd(FriCmd(add_jnt_trq=np.full(7, np.nan)))


def test_encode_rejects_values_beyond_float32() -> None:
    with pytest.raises(ValueError, match=r"^FriCmd\.cart_pos: finite value outside float32"):
        fri.encode_cmd(FriCmd(cart_pos=np.full(12, 1e39)))


# --- sequence counters and command helpers -----------------------------------------------------


def test_seq_next_wraps_at_16_bits() -> None:
    assert fri.seq_next(0) == 1
    assert fri.seq_next(65534) == 65535
    assert fri.seq_next(65535) == 0
    with pytest.raises(ValueError):
        fri.seq_next(65536)


def test_torque_cmd_follows_the_torque_mode_recipe() -> None:
    msr = full_msr()
    tau = np.array([1.0, -2.0, 3.5, -4.25, 0.5, 0.0, 7.0])
    cmd = fri.torque_cmd(msr, tau, send_seq=42)
    assert cmd.send_seq == 42 and cmd.refl_seq == msr.send_seq
    assert cmd.cmd_flags == 0x0001 | 0x0010 | 0x0020 | 0x0004
    np.testing.assert_array_equal(cmd.jnt_pos, msr.cmd_jnt_pos + msr.cmd_jnt_pos_fri_offset)
    np.testing.assert_array_equal(cmd.add_jnt_trq, tau)
    np.testing.assert_array_equal(cmd.jnt_stiffness, np.zeros(7))
    np.testing.assert_array_equal(cmd.jnt_damping, np.zeros(7))
    data = fri.encode_cmd(cmd)
    assert struct.unpack_from("<2H", data, 0) == (42, msr.send_seq)
    assert struct.unpack_from("<I", data, 140) == (0x35,)
    np.testing.assert_array_equal(
        struct.unpack_from("<7f", data, 144),
        (msr.cmd_jnt_pos + msr.cmd_jnt_pos_fri_offset).astype(np.float32),
    )
    assert struct.unpack_from("<7f", data, 220) == tuple(tau)
    assert struct.unpack_from("<14f", data, 272) == (0.0,) * 14


def test_torque_cmd_carries_the_krl_block_it_is_given() -> None:
    previous = full_cmd()
    cmd = fri.torque_cmd(full_msr(), np.zeros(7), 0, krl=previous)
    np.testing.assert_array_equal(cmd.int_data, previous.int_data)
    np.testing.assert_array_equal(cmd.real_data, previous.real_data)
    assert cmd.bool_data == previous.bool_data
    assert not fri.torque_cmd(full_msr(), np.zeros(7), 0).int_data.any()


def test_torque_cmd_rejects_bad_torque() -> None:
    with pytest.raises(ValueError, match=r"^torque_cmd\.tau_add: shape \(6,\)"):
        fri.torque_cmd(full_msr(), np.zeros(6), 0)
    with pytest.raises(ValueError, match=r"^torque_cmd\.tau_add: non-finite value$"):
        fri.torque_cmd(full_msr(), np.full(7, np.inf), 0)


def test_mirror_cmd_sends_zero_torque_and_mirrors_position() -> None:
    msr = full_msr()
    cmd = fri.mirror_cmd(msr, send_seq=7)
    assert (cmd.send_seq, cmd.refl_seq, cmd.cmd_flags) == (7, msr.send_seq, fri.FRI_CMD_TORQUE)
    np.testing.assert_array_equal(cmd.add_jnt_trq, np.zeros(7))
    np.testing.assert_array_equal(cmd.jnt_pos, msr.cmd_jnt_pos + msr.cmd_jnt_pos_fri_offset)


def test_sequence_echo_across_the_16_bit_wrap() -> None:
    box_seq, remote_seq = 65533, 65534
    for _ in range(6):
        msr = fri.decode_msr(fri.encode_msr(FriMsr(send_seq=box_seq, state=fri.FRI_STATE_CMD)))
        cmd = fri.decode_cmd(fri.encode_cmd(fri.torque_cmd(msr, np.ones(7), remote_seq)))
        assert cmd.refl_seq == box_seq and cmd.send_seq == remote_seq
        box_seq, remote_seq = fri.seq_next(box_seq), fri.seq_next(remote_seq)
    assert (box_seq, remote_seq) == (3, 4)


# --- the fast codec against the plain struct packing -------------------------------------------


def struct_datagram(msg: FriMsr | FriCmd) -> bytes:
    """The datagram packed value by value with the reference format (the independent oracle)."""
    msr = isinstance(msg, FriMsr)
    values: list[object] = [msg.send_seq, msg.refl_seq]
    values += [916, 0x2006] if msr else [376, 0x1005]
    for f in dataclasses.fields(msg)[2:]:
        v = getattr(msg, f.name)
        if isinstance(v, np.ndarray):
            values += v.tolist()
        else:
            values.append(v & 0xFFFF if f.name == "quality" else v)
        if f.name == "bool_data":
            values.append(0)  # fill
    return struct.pack(REF_MSR_FORMAT if msr else REF_CMD_FORMAT, *values)


F32_MAX = float(np.finfo(np.float32).max)
F32_TINY = float(np.finfo(np.float32).smallest_subnormal)
# Values whose float32 rounding is the delicate part: subnormals, ties, near the top of the range
# (just above float32 max still rounds to it), negative zero, and below the smallest subnormal.
EDGE_VALUES = [
    0.0, -0.0, F32_TINY, -F32_TINY, F32_TINY / 2, F32_TINY * 0.75, 1e-40, -3e-39, 1e-300,
    F32_MAX, -F32_MAX, np.nextafter(F32_MAX, np.inf), 3.4028235e38, 1.0 + 2.0**-24,
    1.0 + 3 * 2.0**-24, 16777217.0, -16777219.0, 0.1, 1e30, 123456.789,
]  # fmt: skip


def random_floats(rng: np.random.Generator, n: int) -> np.ndarray:
    """float64 values that are not float32-exact, over float32's whole range, with edge values."""
    x = rng.standard_normal(n) * 10.0 ** rng.integers(-44, 38, n)
    pick = rng.random(n) < 0.2
    x[pick] = rng.choice(EDGE_VALUES, pick.sum())
    return x


def random_message(rng: np.random.Generator, cls: type[FriMsr] | type[FriCmd]) -> Any:
    kw: dict[str, object] = {}
    for f in dataclasses.fields(cls):
        default = getattr(cls(), f.name)
        if isinstance(default, np.ndarray) and default.dtype.kind == "f":
            kw[f.name] = random_floats(rng, default.size)
        elif isinstance(default, np.ndarray):
            kw[f.name] = rng.integers(-(1 << 31), 1 << 31, default.size)
        elif isinstance(default, float):
            kw[f.name] = float(random_floats(rng, 1)[0])
        elif f.name == "quality":
            kw[f.name] = int(rng.integers(-1, 4))
        elif f.name == "state":
            kw[f.name] = int(rng.integers(0, 3))
        else:
            kw[f.name] = int(rng.integers(0, 1 << 16 if f.name != "cmd_flags" else 1 << 32))
    if cls is FriMsr:
        kw["miss_counter"] = int(rng.integers(0, 1 << 32))
    return cls(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("cls", [FriMsr, FriCmd])
def test_encoding_matches_struct_packing_over_random_float64_messages(
    cls: type[FriMsr] | type[FriCmd],
) -> None:
    rng = np.random.default_rng(7)
    encode = fri.encode_msr if cls is FriMsr else fri.encode_cmd
    for _ in range(400):
        msg = random_message(rng, cls)
        assert encode(msg) == struct_datagram(msg)


def test_float32_rounding_of_edge_values_matches_struct() -> None:
    for v in EDGE_VALUES:
        cmd = FriCmd(jnt_pos=np.full(7, v), cart_pos=np.full(12, -v))
        msr = FriMsr(msr_jnt_pos=np.full(7, v), jacobian=np.full(42, -v), latency=v)
        assert fri.encode_cmd(cmd) == struct_datagram(cmd), v
        assert fri.encode_msr(msr) == struct_datagram(msr), v


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_values_in_unchecked_fields_are_packed_as_struct_packs_them(bad: float) -> None:
    msr = dataclasses.replace(full_msr(), jacobian=np.full(42, bad), latency=bad)
    cmd = dataclasses.replace(full_cmd(), cart_pos=np.full(12, bad), real_data=np.full(16, bad))
    assert fri.encode_msr(msr) == struct_datagram(msr)
    assert fri.encode_cmd(cmd) == struct_datagram(cmd)


def test_encode_names_the_first_non_finite_field_before_any_range_error() -> None:
    msr = dataclasses.replace(full_msr(), temperature=np.full(7, 1e39), gravity=np.full(7, np.nan))
    with pytest.raises(ValueError, match=r"^FriMsr\.gravity: non-finite value$"):
        fri.encode_msr(msr)
    with pytest.raises(ValueError, match=r"^FriMsr\.timestamp: non-finite value$"):
        fri.encode_msr(dataclasses.replace(full_msr(), timestamp=float("inf")))
    cmd = dataclasses.replace(
        full_cmd(), cart_pos=np.full(12, 1e39), jnt_damping=np.full(7, np.inf)
    )
    with pytest.raises(ValueError, match=r"^FriCmd\.jnt_damping: non-finite value$"):
        fri.encode_cmd(cmd)


@pytest.mark.parametrize(
    ("name", "value"),
    [("real_data", np.full(16, 1e39)), ("mass_matrix", np.full(49, -1e300)), ("latency", 4e38)],
)
def test_encode_names_the_field_beyond_float32(name: str, value: object) -> None:
    changes: dict[str, Any] = {name: value}
    msr = dataclasses.replace(full_msr(), **changes)
    with pytest.raises(ValueError, match=rf"^FriMsr\.{name}: finite value outside float32 range"):
        fri.encode_msr(msr)


def test_encode_of_a_hand_built_message_with_a_float32_array_matches_struct() -> None:
    cmd = full_cmd()
    cmd.__dict__["jnt_pos"] = np.full(7, 0.1, dtype=np.float32)  # as a builder bypassing checks
    msr = full_msr()
    msr.__dict__["gravity"] = np.arange(7, dtype=np.float32) / 3
    assert fri.encode_cmd(cmd) == struct_datagram(cmd)
    assert fri.encode_msr(msr) == struct_datagram(msr)


def test_decode_warns_of_nothing_for_nan_bit_patterns_in_integer_fields() -> None:
    # refl_seq 0x7f80 over send_seq 1 reads as a signalling NaN when taken as a float32 slot.
    msr = dataclasses.replace(full_msr(), send_seq=1, refl_seq=0x7F80, int_data=np.full(16, -1))
    data = fri.encode_msr(msr)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert_same(fri.decode_msr(data), msr)


def test_decode_passes_a_signalling_nan_in_an_unchecked_field_without_a_warning() -> None:
    data = patched(fri.encode_msr(full_msr()), "<I", 524, 0x7F800001)  # jacobian[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(fri.decode_msr(data).jacobian[0])
    data = patched(fri.encode_msr(full_msr()), "<I", 888, 0x7F800001)  # gravity[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(FriDecodeError, match=r"^FriMsr\.gravity: non-finite value$"):
            fri.decode_msr(data)


def test_decode_reports_non_finite_before_bad_quality() -> None:
    data = patched(patched(fri.encode_msr(full_msr()), "<H", 146, 7), "<f", 216, float("nan"))
    with pytest.raises(FriDecodeError, match=r"^FriMsr\.msr_jnt_pos: non-finite value$"):
        fri.decode_msr(data)


def test_decoded_fields_are_exact_widenings_with_the_dataclass_types() -> None:
    rng = np.random.default_rng(3)
    for cls, encode, decode in (
        (FriMsr, fri.encode_msr, fri.decode_msr),
        (FriCmd, fri.encode_cmd, fri.decode_cmd),
    ):
        for _ in range(50):
            data = encode(random_message(rng, cls))
            got = decode(data)
            assert list(vars(got)) and set(vars(got)) == {f.name for f in dataclasses.fields(cls)}
            ref = struct.unpack(REF_MSR_FORMAT if cls is FriMsr else REF_CMD_FORMAT, data)
            flat: list[object] = []
            for f in dataclasses.fields(cls):
                v: Any = getattr(got, f.name)
                if isinstance(v, np.ndarray):
                    assert v.dtype == (np.float64 if v.dtype.kind == "f" else np.int64)
                    assert not v.flags.writeable and v.shape == (v.size,)
                    flat += v.tolist()
                else:
                    assert type(v) is (float if f.type == "float" else int), f.name
                    flat.append(int(v) & 0xFFFF if f.name == "quality" else v)
                if f.name == "refl_seq":
                    flat += [len(data), 0x2006 if cls is FriMsr else 0x1005]
                if f.name == "bool_data":
                    flat.append(0)  # fill
            assert tuple(flat) == ref


def test_torque_cmd_copies_tau_and_hands_out_read_only_arrays() -> None:
    tau = np.ones(7)
    cmd = fri.torque_cmd(full_msr(), tau, 1)
    tau[0] = 5.0
    assert cmd.add_jnt_trq[0] == 1.0
    for c in (cmd, fri.mirror_cmd(full_msr(), 1)):
        for name in ("add_jnt_trq", "jnt_pos", "jnt_stiffness"):
            with pytest.raises(ValueError):
                getattr(c, name)[0] = 1.0


def test_mirror_cmd_checks_send_seq_as_torque_cmd_does() -> None:
    with pytest.raises(ValueError, match=r"^torque_cmd\.send_seq: 65536 outside \[0, 65535\]$"):
        fri.mirror_cmd(full_msr(), 65536)
    with pytest.raises(ValueError, match=r"^torque_cmd\.send_seq: expected int, got bool$"):
        fri.mirror_cmd(full_msr(), True)


def test_encode_of_a_hand_built_message_names_an_int_its_field_cannot_hold() -> None:
    cmd, msr = full_cmd(), full_msr()
    cmd.__dict__["send_seq"] = 65536  # as a builder bypassing the constructor's checks
    msr.__dict__["int_data"] = np.full(16, 1 << 31)
    with pytest.raises(ValueError, match=r"^FriCmd\.send_seq: value outside \[0, 65535\]$"):
        fri.encode_cmd(cmd)
    with pytest.raises(ValueError, match=r"^FriMsr\.int_data: value outside \[-2147483648, "):
        fri.encode_msr(msr)


def test_encode_of_a_hand_built_message_with_a_list_for_an_array_raises_as_before() -> None:
    msr, cmd = FriMsr(), FriCmd()
    msr.__dict__["gravity"] = [0.0] * 7  # as a builder bypassing the constructor's checks
    cmd.__dict__["jnt_pos"] = [0.0] * 7
    with pytest.raises(AttributeError):
        fri.encode_msr(msr)
    with pytest.raises(AttributeError):
        fri.encode_cmd(cmd)
