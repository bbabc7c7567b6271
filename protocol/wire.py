"""msgpack encoding of JointState, TorqueCommand and a status dict, for the Zenoh link.

Each payload is a msgpack map: ``v`` (``protocol.messages.MESSAGE_VERSION``), ``type`` (a tag:
``"state"``, ``"command"``, ``"status"``) and one entry per dataclass field, keyed by field name.
Joint vectors travel as raw little-endian float64 bytes (8 bytes per joint); integers as msgpack
ints in int64 range; enums as their int value. Status arrays travel as msgpack ext type
``ARRAY_EXT`` (ndim u8, dims u32 each, then little-endian float64 data).

Decoding is strict and raises only :class:`DecodeError`, whose message names the field.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import fields
from enum import IntEnum
from typing import Any

import msgpack
import numpy as np

from protocol.checks import all_finite, checked_int
from protocol.messages import (
    COMMAND_MODES,
    MESSAGE_VERSION,
    QUALITIES,
    SESSION_STATES,
    JointState,
    TorqueCommand,
    trusted,
)
from protocol.robot import N_JOINTS

STATE_TAG = "state"
COMMAND_TAG = "command"
STATUS_TAG = "status"
ARRAY_EXT = 1  # msgpack ext type code of a float64 array in a status payload

_F8 = np.dtype("<f8")
_VEC_BYTES = N_JOINTS * _F8.itemsize
_I64_MIN = -(1 << 63)
_I64_MAX = (1 << 63) - 1
_MISSING = object()
_MAX_NDIM = 32

_STATE_FIELDS = ("seq", "t_ns", "q", "dq", "tau_msr", "tau_ext", "state", "quality",
                 "period_ns")
_COMMAND_FIELDS = ("seq", "state_seq", "tau", "mode")
_STATE_KEYS = frozenset(("v", "type", *_STATE_FIELDS))
_COMMAND_KEYS = frozenset(("v", "type", *_COMMAND_FIELDS))
_STATUS_KEYS = frozenset(("v", "type", "data"))


# Encoder and decoder list the fields one by one (decoding has done the constructor's checks and
# builds with messages.trusted); refuse to import if the message definitions drift from them.
if (
    tuple(f.name for f in fields(JointState)) != _STATE_FIELDS
    or tuple(f.name for f in fields(TorqueCommand)) != _COMMAND_FIELDS
):
    raise ImportError("protocol.wire: field lists out of date with protocol.messages")


Buffer = bytes | bytearray | memoryview


class DecodeError(ValueError):
    """A payload that is not a valid message; the message names what was wrong."""


# --- encoding ----------------------------------------------------------------------------------


def _enc_int(name: str, value: object) -> int:
    return checked_int(name, value, _I64_MIN, _I64_MAX, "int64")


def _enc_vec(a: np.ndarray) -> bytes:
    return a.astype(_F8, copy=False).tobytes()


def _pack_small(obj: dict[str, Any]) -> bytes:
    """msgpack bytes of a message of a few hundred bytes: a packer with a 1 kB buffer (it grows
    if needed); ``msgpack.packb``'s default packer reserves 256 kB per call."""
    return msgpack.Packer(buf_size=1024).pack(obj)  # type: ignore[no-any-return]


def encode_state(state: JointState) -> bytes:
    """JointState → msgpack bytes. ValueError naming the field if seq or t_ns is not an int64."""
    if not isinstance(state, JointState):
        raise TypeError(f"encode_state: expected JointState, got {type(state).__name__}")
    return _pack_small(
        {
            "v": MESSAGE_VERSION,
            "type": STATE_TAG,
            "seq": _enc_int("JointState.seq", state.seq),
            "t_ns": _enc_int("JointState.t_ns", state.t_ns),
            "q": _enc_vec(state.q),
            "dq": _enc_vec(state.dq),
            "tau_msr": _enc_vec(state.tau_msr),
            "tau_ext": _enc_vec(state.tau_ext),
            "state": int(state.state),
            "quality": int(state.quality),
            "period_ns": _enc_int("JointState.period_ns", state.period_ns),
        }
    )


def encode_command(command: TorqueCommand) -> bytes:
    """TorqueCommand → msgpack bytes. ValueError naming the field if a counter is not an int64."""
    if not isinstance(command, TorqueCommand):
        raise TypeError(f"encode_command: expected TorqueCommand, got {type(command).__name__}")
    return _pack_small(
        {
            "v": MESSAGE_VERSION,
            "type": COMMAND_TAG,
            "seq": _enc_int("TorqueCommand.seq", command.seq),
            "state_seq": _enc_int("TorqueCommand.state_seq", command.state_seq),
            "tau": _enc_vec(command.tau),
            "mode": int(command.mode),
        }
    )


def _enc_array(name: str, value: np.ndarray) -> msgpack.ExtType:
    if value.dtype.kind not in "fiu":
        raise ValueError(f"{name}: array dtype {value.dtype}, expected a real number dtype")
    if value.ndim > _MAX_NDIM:
        raise ValueError(f"{name}: {value.ndim} dimensions, at most {_MAX_NDIM}")
    a = np.ascontiguousarray(value, dtype=_F8)
    if not all_finite(a):
        raise ValueError(f"{name}: non-finite value")
    head = struct.pack(f"<B{a.ndim}I", a.ndim, *a.shape)
    return msgpack.ExtType(ARRAY_EXT, head + a.tobytes())


def _enc_status_value(name: str, value: object) -> object:
    if isinstance(value, np.ndarray):
        return _enc_array(name, value)
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return _enc_int(name, value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        if not math.isfinite(f):
            raise ValueError(f"{name}: non-finite value")
        return f
    raise ValueError(
        f"{name}: unsupported type {type(value).__name__} "
        "(expected None, bool, int, float, str or a numpy array)"
    )


def encode_status(status: Mapping[str, object]) -> bytes:
    """Status dict → msgpack bytes.

    Keys: non-empty str. Values: None, bool, int (int64), finite float, str, or a numpy array of
    real numbers (sent as float64, finite). Anything else raises ValueError naming the key.
    """
    data: dict[str, object] = {}
    for key, value in status.items():
        if type(key) is not str or not key:
            raise ValueError(f"status key {key!r}: expected a non-empty str")
        data[key] = _enc_status_value(f"status.{key}", value)
    return msgpack.packb({"v": MESSAGE_VERSION, "type": STATUS_TAG, "data": data})


# --- decoding ----------------------------------------------------------------------------------


def _unpack(data: Buffer, what: str, tag: str, keys: frozenset[str]) -> dict[Any, Any]:
    """msgpack → the payload map, its version, tag and key set checked."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError(f"{what}: expected bytes, got {type(data).__name__}")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises many types on bad input; all become DecodeError
        raise DecodeError(f"{what}: not a msgpack message ({type(e).__name__}: {e})") from e
    if type(obj) is not dict:
        raise DecodeError(f"{what}: expected a map, got {type(obj).__name__}")
    version = obj.get("v", _MISSING)
    if version is _MISSING:
        raise DecodeError(f"{what}.v: missing")
    if type(version) is not int or version != MESSAGE_VERSION:
        raise DecodeError(f"{what}: version {version!r}, expected {MESSAGE_VERSION}")
    got_tag = obj.get("type", _MISSING)
    if got_tag is _MISSING:
        raise DecodeError(f"{what}.type: missing")
    if got_tag != tag:
        raise DecodeError(f"{what}: type tag {got_tag!r}, expected {tag!r}")
    if obj.keys() != keys:
        missing = sorted(keys - obj.keys())
        if missing:
            raise DecodeError(f"{what}.{missing[0]}: missing")
        extra = sorted(str(k) for k in obj.keys() - keys)
        raise DecodeError(f"{what}.{extra[0]}: unexpected field")
    return obj


def _dec_int(obj: dict[Any, Any], what: str, name: str) -> int:
    v = obj[name]
    if type(v) is not int:
        raise DecodeError(f"{what}.{name}: expected int, got {type(v).__name__}")
    if not _I64_MIN <= v <= _I64_MAX:
        raise DecodeError(f"{what}.{name}: {v} outside int64")
    return v


def _dec_enum(obj: dict[Any, Any], what: str, name: str, members: Mapping[int, IntEnum]) -> Any:
    v = _dec_int(obj, what, name)
    member = members.get(v)
    if member is None:
        kind = type(next(iter(members.values()))).__name__
        raise DecodeError(f"{what}.{name}: {v} is not a {kind}")
    return member


def _dec_vec_bytes(obj: dict[Any, Any], what: str, name: str) -> bytes:
    b = obj[name]
    if type(b) is not bytes:
        raise DecodeError(f"{what}.{name}: expected float64 bytes, got {type(b).__name__}")
    n = len(b)
    if n != _VEC_BYTES:
        got = f"shape ({n // 8},)" if n % 8 == 0 else f"{n} bytes"
        raise DecodeError(f"{what}.{name}: {got}, expected ({N_JOINTS},)")
    return b


def _dec_vecs(obj: dict[Any, Any], what: str, names: tuple[str, ...]) -> np.ndarray:
    """The named joint vectors as rows of one read-only (len(names), 7) float64 array."""
    raw = b"".join([_dec_vec_bytes(obj, what, name) for name in names])
    values = struct.unpack(f"<{len(names) * N_JOINTS}d", raw)
    # A sum is finite only if every term is; an overflowing sum of finite terms falls through
    # to the per-field check, which then passes.
    if not math.isfinite(sum(values)):
        for i, name in enumerate(names):
            if not all(map(math.isfinite, values[i * N_JOINTS : (i + 1) * N_JOINTS])):
                raise DecodeError(f"{what}.{name}: non-finite value")
    return np.frombuffer(raw, dtype=_F8).reshape(len(names), N_JOINTS)


def decode_state(data: Buffer) -> JointState:
    """msgpack bytes → JointState (arrays float64, read-only). Raises only DecodeError."""
    w = "JointState"
    obj = _unpack(data, w, STATE_TAG, _STATE_KEYS)
    q, dq, tau_msr, tau_ext = _dec_vecs(obj, w, ("q", "dq", "tau_msr", "tau_ext"))
    return trusted(
        JointState,
        seq=_dec_int(obj, w, "seq"),
        t_ns=_dec_int(obj, w, "t_ns"),
        q=q,
        dq=dq,
        tau_msr=tau_msr,
        tau_ext=tau_ext,
        state=_dec_enum(obj, w, "state", SESSION_STATES),
        quality=_dec_enum(obj, w, "quality", QUALITIES),
        period_ns=_dec_int(obj, w, "period_ns"),
    )


def decode_command(data: Buffer) -> TorqueCommand:
    """msgpack bytes → TorqueCommand (tau float64, read-only). Raises only DecodeError."""
    w = "TorqueCommand"
    obj = _unpack(data, w, COMMAND_TAG, _COMMAND_KEYS)
    (tau,) = _dec_vecs(obj, w, ("tau",))
    return trusted(
        TorqueCommand,
        seq=_dec_int(obj, w, "seq"),
        state_seq=_dec_int(obj, w, "state_seq"),
        tau=tau,
        mode=_dec_enum(obj, w, "mode", COMMAND_MODES),
    )


def _dec_array(name: str, ext: msgpack.ExtType) -> np.ndarray:
    if ext.code != ARRAY_EXT:
        raise DecodeError(f"{name}: ext type {ext.code}, expected {ARRAY_EXT} (float64 array)")
    raw = ext.data
    if len(raw) < 1:
        raise DecodeError(f"{name}: empty array header")
    ndim = raw[0]
    if ndim > _MAX_NDIM:
        raise DecodeError(f"{name}: {ndim} dimensions, at most {_MAX_NDIM}")
    start = 1 + 4 * ndim
    if len(raw) < start:
        raise DecodeError(f"{name}: array header truncated")
    shape = struct.unpack_from(f"<{ndim}I", raw, 1)
    size = math.prod(shape)
    if len(raw) - start != 8 * size:
        raise DecodeError(
            f"{name}: {len(raw) - start} data bytes, expected {8 * size} for shape {shape}"
        )
    a = np.frombuffer(raw, dtype=_F8, offset=start)
    if ndim != 1:
        a = a.reshape(shape)
    if not all_finite(a):
        raise DecodeError(f"{name}: non-finite value")
    return a


def _dec_status_value(name: str, value: object) -> object:
    if value is None or type(value) in (bool, str):
        return value
    if type(value) is int:
        if not _I64_MIN <= value <= _I64_MAX:  # type: ignore[operator]
            raise DecodeError(f"{name}: {value} outside int64")
        return value
    if type(value) is float:
        if not math.isfinite(value):  # type: ignore[arg-type]
            raise DecodeError(f"{name}: non-finite value")
        return value
    if type(value) is msgpack.ExtType:
        return _dec_array(name, value)
    raise DecodeError(f"{name}: unsupported type {type(value).__name__}")


def decode_status(data: Buffer) -> dict[str, object]:
    """msgpack bytes → status dict (arrays float64, read-only). Raises only DecodeError."""
    obj = _unpack(data, "status", STATUS_TAG, _STATUS_KEYS)
    body = obj["data"]
    if type(body) is not dict:
        raise DecodeError(f"status.data: expected a map, got {type(body).__name__}")
    out: dict[str, object] = {}
    for key, value in body.items():
        if type(key) is not str or not key:
            raise DecodeError(f"status key {key!r}: expected a non-empty str")
        out[key] = _dec_status_value(f"status.{key}", value)
    return out
