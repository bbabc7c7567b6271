"""protocol.fri against the plain struct packing of the reference formats (the independent oracle):
float32 rounding, edge values, non-finite values in unchecked fields, exact widenings."""

from __future__ import annotations

import dataclasses
import struct
from typing import Any

import numpy as np
import pytest
from fri_samples import REF_CMD_FORMAT, REF_MSR_FORMAT, full_cmd, full_msr

from protocol import fri
from protocol.fri import FriCmd, FriMsr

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


def test_encode_of_a_hand_built_message_with_a_float32_array_matches_struct() -> None:
    cmd = full_cmd()
    cmd.__dict__["jnt_pos"] = np.full(7, 0.1, dtype=np.float32)  # as a builder bypassing checks
    msr = full_msr()
    msr.__dict__["gravity"] = np.arange(7, dtype=np.float32) / 3
    assert fri.encode_cmd(cmd) == struct_datagram(cmd)
    assert fri.encode_msr(msr) == struct_datagram(msr)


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
