"""Messages and reference figures shared by the protocol.fri tests: every field set to a distinct
float32-exact value, field-by-field comparison, byte patches, and KUKA's friComm.h formats and
offsets written out independently of the codec.
"""

from __future__ import annotations

import dataclasses
import struct
from typing import Any

import numpy as np

from protocol import fri
from protocol.fri import FriCmd, FriMsr

# The reference's struct formats, written out here independently of the codec.
REF_MSR_FORMAT = "<4H16f16i2Hf2H3f4fI4H7f7f12f7f7f12f12f7f7f6f42f49f7f"
REF_CMD_FORMAT = "<4H16f16i2HI7f12f7f6f7f7f6f6f"


def ramp(n: int, start: float) -> np.ndarray:
    """Distinct float32-exact values."""
    return start + np.arange(n) * 0.25


def filled(cls: type[Any], start: float, ints: Any, **scalars: object) -> Any:
    """``cls`` with its float arrays ramps from ``start`` (each 100 above the last), its integer
    arrays ``ints(size)`` and the given scalars."""
    kw: dict[str, object] = {}
    for f in dataclasses.fields(cls):
        default = getattr(cls(), f.name)
        if isinstance(default, np.ndarray):
            kw[f.name] = (
                ramp(default.size, start) if default.dtype.kind == "f" else ints(default.size)
            )
            start += 100.0
    return cls(**kw, **scalars)


def full_msr() -> FriMsr:
    """Every field set to a distinct float32-exact value."""
    return filled(  # type: ignore[no-any-return]
        FriMsr,
        1.0,
        lambda n: np.arange(n) - 8,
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


def full_cmd() -> FriCmd:
    return filled(  # type: ignore[no-any-return]
        FriCmd,
        -50.0,
        lambda n: np.arange(n) * 1000 - 2,
        send_seq=1,
        refl_seq=65535,
        bool_data=3,
        cmd_flags=fri.FRI_CMD_TORQUE,
    )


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
