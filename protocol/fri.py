"""KUKA FRI 1.x datagram codec (KRC2lr / LWR 4+), byte for byte as KUKA's ``friComm.h``.

The box sends one MSR (916 bytes, id 0x2006) per cycle; the remote answers with one CMD
(376 bytes, id 0x1005) echoing the MSR's sendSeqCount in reflSeqCount. Little endian, float32 on
the wire; here floats are Python floats and float64 read-only arrays (exact widenings of float32).
Flat arrays keep the wire's row-major order: Cartesian frames (12,) are 3x4, the Jacobian (42,)
is 6x7 (rows X Y Z RZ RY RX), the mass matrix (49,) is 7x7.

``quality`` is signed here (INVALID is -1); on the wire it is the u16 two's complement (0xFFFF).
Compare messages field by field (the dataclasses hold arrays, so ``==`` is identity).
"""

from __future__ import annotations

import math
import operator
import re
import struct
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from protocol.checks import all_finite, checked_int

# --- constants (friComm.h) ---------------------------------------------------------------------

LBR_MNJ = 7  # joints
FRI_USER_SIZE = 16  # KRL user data entries
FRI_CART_FRM_DIM = 12  # 3x4 frame, row-major
FRI_CART_VEC = 6
FRI_DEFAULT_PORT = 49938  # UDP port the remote PC binds

FRI_DATAGRAM_ID_MSR = 0x2006
FRI_DATAGRAM_ID_CMD = 0x1005
MSR_SIZE = 916
CMD_SIZE = 376

FRI_STATE_OFF = 0
FRI_STATE_MON = 1
FRI_STATE_CMD = 2

FRI_QUALITY_INVALID = -1
FRI_QUALITY_UNACCEPTABLE = 0
FRI_QUALITY_BAD = 1
FRI_QUALITY_OK = 2
FRI_QUALITY_PERFECT = 3

FRI_CTRL_OTHER = 0
FRI_CTRL_POSITION = 1
FRI_CTRL_CART_IMP = 2
FRI_CTRL_JNT_IMP = 3

FRI_CMD_JNTPOS = 0x0001
FRI_CMD_JNTTRQ = 0x0004
FRI_CMD_JNTSTIFF = 0x0010
FRI_CMD_JNTDAMP = 0x0020
FRI_CMD_CARTPOS = 0x0100
FRI_CMD_TCPFT = 0x0400
FRI_CMD_CARTSTIFF = 0x1000
FRI_CMD_CARTDAMP = 0x2000
# Torque control: joint impedance with zero stiffness and damping, torque in addJntTrq.
FRI_CMD_TORQUE = FRI_CMD_JNTPOS | FRI_CMD_JNTSTIFF | FRI_CMD_JNTDAMP | FRI_CMD_JNTTRQ

MSR_FORMAT = "<4H16f16i2Hf2H3f4fI4H7f7f12f7f7f12f12f7f7f6f42f49f7f"
CMD_FORMAT = "<4H16f16i2HI7f12f7f6f7f7f6f6f"

_STATES = (FRI_STATE_OFF, FRI_STATE_MON, FRI_STATE_CMD)
_QUALITIES = range(FRI_QUALITY_INVALID, FRI_QUALITY_PERFECT + 1)

# Field tables in wire order: (name, struct code, count). "_"-names are not dataclass fields
# (packet size, datagram id and fill are fixed by the codec).
_Layout = tuple[tuple[str, str, int], ...]
_HEAD: _Layout = (
    ("send_seq", "H", 1),
    ("refl_seq", "H", 1),
    ("_packet_size", "H", 1),
    ("_datagram_id", "H", 1),
)
_KRL: _Layout = (
    ("real_data", "f", FRI_USER_SIZE),
    ("int_data", "i", FRI_USER_SIZE),
    ("bool_data", "H", 1),
    ("_fill", "H", 1),
)
_MSR_LAYOUT: _Layout = (
    *_HEAD,
    *_KRL,
    ("timestamp", "f", 1),
    ("state", "H", 1),
    ("quality", "H", 1),
    ("desired_msr_sample_time", "f", 1),
    ("desired_cmd_sample_time", "f", 1),
    ("safety_limits", "f", 1),
    ("answer_rate", "f", 1),
    ("latency", "f", 1),
    ("jitter", "f", 1),
    ("miss_rate", "f", 1),
    ("miss_counter", "I", 1),
    ("power", "H", 1),
    ("control", "H", 1),
    ("error", "H", 1),
    ("warning", "H", 1),
    ("temperature", "f", LBR_MNJ),
    ("msr_jnt_pos", "f", LBR_MNJ),
    ("msr_cart_pos", "f", FRI_CART_FRM_DIM),
    ("cmd_jnt_pos", "f", LBR_MNJ),
    ("cmd_jnt_pos_fri_offset", "f", LBR_MNJ),
    ("cmd_cart_pos", "f", FRI_CART_FRM_DIM),
    ("cmd_cart_pos_fri_offset", "f", FRI_CART_FRM_DIM),
    ("msr_jnt_trq", "f", LBR_MNJ),
    ("est_ext_jnt_trq", "f", LBR_MNJ),
    ("est_ext_tcp_ft", "f", FRI_CART_VEC),
    ("jacobian", "f", FRI_CART_VEC * LBR_MNJ),
    ("mass_matrix", "f", LBR_MNJ * LBR_MNJ),
    ("gravity", "f", LBR_MNJ),
)
_CMD_LAYOUT: _Layout = (
    *_HEAD,
    *_KRL,
    ("cmd_flags", "I", 1),
    ("jnt_pos", "f", LBR_MNJ),
    ("cart_pos", "f", FRI_CART_FRM_DIM),
    ("add_jnt_trq", "f", LBR_MNJ),
    ("add_tcp_ft", "f", FRI_CART_VEC),
    ("jnt_stiffness", "f", LBR_MNJ),
    ("jnt_damping", "f", LBR_MNJ),
    ("cart_stiffness", "f", FRI_CART_VEC),
    ("cart_damping", "f", FRI_CART_VEC),
)

# Fields the daemon (MSR) and the simulator (CMD) act on: decoding rejects non-finite values here.
MSR_FINITE_FIELDS = (
    "timestamp",
    "msr_jnt_pos",
    "cmd_jnt_pos",
    "cmd_jnt_pos_fri_offset",
    "msr_jnt_trq",
    "est_ext_jnt_trq",
    "gravity",
)
CMD_FINITE_FIELDS = ("jnt_pos", "add_jnt_trq", "jnt_stiffness", "jnt_damping")

_INT_RANGE = {"H": (0, 0xFFFF), "I": (0, 0xFFFFFFFF), "i": (-(1 << 31), (1 << 31) - 1)}
_F32_MAX = float(np.finfo(np.float32).max)


Buffer = bytes | bytearray | memoryview


class FriDecodeError(ValueError):
    """A datagram that is not a valid FRI 1.x MSR/CMD; the message names what was wrong."""


# --- messages ----------------------------------------------------------------------------------


def _zeros(n: int) -> Any:
    z = np.zeros(n)
    z.setflags(write=False)
    return field(default_factory=lambda: z)


def _izeros(n: int) -> Any:
    z = np.zeros(n, dtype=np.int64)
    z.setflags(write=False)
    return field(default_factory=lambda: z)


def _check_fields(obj: Any, layout: _Layout) -> None:
    """Shape and range checks for a message built by hand; arrays become read-only copies."""
    what = type(obj).__name__
    for name, code, count in layout:
        if name.startswith("_"):
            continue
        value = getattr(obj, name)
        where = f"{what}.{name}"
        if count > 1:
            a = np.asarray(value)
            kinds, dtype = ("fiu", np.float64) if code == "f" else ("iu", np.int64)
            if a.dtype.kind not in kinds:
                raise ValueError(f"{where}: dtype {a.dtype}, expected {np.dtype(dtype)}")
            if a.shape != (count,):
                raise ValueError(f"{where}: shape {a.shape}, expected ({count},)")
            if code != "f":
                lo, hi = _INT_RANGE[code]
                if a.min() < lo or a.max() > hi:
                    raise ValueError(f"{where}: value outside [{lo}, {hi}]")
            a = np.array(a, dtype=dtype)
            a.setflags(write=False)
            object.__setattr__(obj, name, a)
        elif code == "f":
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.integer, np.floating)
            ):
                raise ValueError(f"{where}: expected float, got {type(value).__name__}")
            object.__setattr__(obj, name, float(value))
        else:
            if isinstance(value, bool):
                raise ValueError(f"{where}: expected int, got bool")
            try:
                i = operator.index(value)
            except TypeError:
                raise ValueError(f"{where}: expected int, got {type(value).__name__}") from None
            lo, hi = _INT_RANGE[code]
            if name == "quality":
                lo, hi = FRI_QUALITY_INVALID, FRI_QUALITY_PERFECT
            elif name == "state":
                lo, hi = FRI_STATE_OFF, FRI_STATE_CMD
            if not lo <= i <= hi:
                raise ValueError(f"{where}: {i} outside [{lo}, {hi}]")
            object.__setattr__(obj, name, i)


@dataclass(frozen=True, eq=False)
class FriMsr:
    """One measurement datagram (box → remote). Times [s], angles [rad], torques [Nm].

    Header: send_seq, refl_seq (u16). KRL block ($FRI_TO_*): real_data (16,), int_data (16,)
    int32 values, bool_data (u16 bit mask). Interface: timestamp [s], state (FRI_STATE_*),
    quality (FRI_QUALITY_*), desired sample times [s], safety_limits, statistics (answer_rate,
    latency [s], jitter [s], miss_rate, miss_counter). Robot: power (bit per drive), control
    (FRI_CTRL_*), error, warning, temperature (7,). Data: see the module docstring for layouts.
    """

    send_seq: int = 0
    refl_seq: int = 0
    real_data: np.ndarray = _zeros(FRI_USER_SIZE)
    int_data: np.ndarray = _izeros(FRI_USER_SIZE)
    bool_data: int = 0
    timestamp: float = 0.0
    state: int = FRI_STATE_OFF
    quality: int = FRI_QUALITY_UNACCEPTABLE
    desired_msr_sample_time: float = 0.0
    desired_cmd_sample_time: float = 0.0
    safety_limits: float = 0.0
    answer_rate: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0
    miss_rate: float = 0.0
    miss_counter: int = 0
    power: int = 0
    control: int = FRI_CTRL_OTHER
    error: int = 0
    warning: int = 0
    temperature: np.ndarray = _zeros(LBR_MNJ)
    msr_jnt_pos: np.ndarray = _zeros(LBR_MNJ)
    msr_cart_pos: np.ndarray = _zeros(FRI_CART_FRM_DIM)
    cmd_jnt_pos: np.ndarray = _zeros(LBR_MNJ)
    cmd_jnt_pos_fri_offset: np.ndarray = _zeros(LBR_MNJ)
    cmd_cart_pos: np.ndarray = _zeros(FRI_CART_FRM_DIM)
    cmd_cart_pos_fri_offset: np.ndarray = _zeros(FRI_CART_FRM_DIM)
    msr_jnt_trq: np.ndarray = _zeros(LBR_MNJ)
    est_ext_jnt_trq: np.ndarray = _zeros(LBR_MNJ)
    est_ext_tcp_ft: np.ndarray = _zeros(FRI_CART_VEC)
    jacobian: np.ndarray = _zeros(FRI_CART_VEC * LBR_MNJ)
    mass_matrix: np.ndarray = _zeros(LBR_MNJ * LBR_MNJ)
    gravity: np.ndarray = _zeros(LBR_MNJ)

    def __post_init__(self) -> None:
        _check_fields(self, _MSR_LAYOUT)


@dataclass(frozen=True, eq=False)
class FriCmd:
    """One command datagram (remote → box). Angles [rad], torques [Nm], stiffness [Nm/rad].

    Header: send_seq, refl_seq (u16; refl_seq echoes the MSR's send_seq). KRL block
    ($FRI_FRM_*): real_data (16,), int_data (16,) int32 values, bool_data. cmd_flags
    (FRI_CMD_*), jnt_pos (7,), cart_pos (12,), add_jnt_trq (7,), add_tcp_ft (6,),
    jnt_stiffness (7,), jnt_damping (7,) normalized, cart_stiffness (6,), cart_damping (6,).
    """

    send_seq: int = 0
    refl_seq: int = 0
    real_data: np.ndarray = _zeros(FRI_USER_SIZE)
    int_data: np.ndarray = _izeros(FRI_USER_SIZE)
    bool_data: int = 0
    cmd_flags: int = 0
    jnt_pos: np.ndarray = _zeros(LBR_MNJ)
    cart_pos: np.ndarray = _zeros(FRI_CART_FRM_DIM)
    add_jnt_trq: np.ndarray = _zeros(LBR_MNJ)
    add_tcp_ft: np.ndarray = _zeros(FRI_CART_VEC)
    jnt_stiffness: np.ndarray = _zeros(LBR_MNJ)
    jnt_damping: np.ndarray = _zeros(LBR_MNJ)
    cart_stiffness: np.ndarray = _zeros(FRI_CART_VEC)
    cart_damping: np.ndarray = _zeros(FRI_CART_VEC)

    def __post_init__(self) -> None:
        _check_fields(self, _CMD_LAYOUT)


# --- codec tables ------------------------------------------------------------------------------
#
# Every field is 4-byte aligned and float arrays hold nothing else, so a datagram is a row of
# float32 slots with the scalars and integer arrays in between.
#
# Encoding packs the datagram with one struct from a flat list of values, built by a precomputed
# plan. Small float arrays go in as Python floats (``tolist``; struct rounds to float32 and
# refuses values beyond its range; a finite field is checked with one sum, which is finite only
# if every term is). Where the float arrays are many (the MSR's), they are joined with one numpy
# concatenation instead, checked with one comparison (|x| <= float32 max: finite, and the cast
# cannot overflow), cast in one go and packed as "Ns" bytes fields; numpy's cast rounds to
# nearest as struct does. A message this fast path cannot vouch for (a non-finite value in a
# finite field, anything the numpy check refuses, a value struct refuses, a wrong shape or type)
# goes to the reference path: the whole datagram packed value by value with the reference
# format, which raises the exact error or, for values it accepts (NaN in an unchecked field),
# packs them.
#
# Decoding takes the float32 slots of the datagram with one fancy index and, if all are finite,
# widens them in one go (a NaN or inf, which may be a signalling NaN, goes through the checked
# widening); the float arrays are read-only views of that one array. The scalars come from one
# struct over the datagram (arrays as pad bytes), each integer array from one numpy conversion.
#
# Both paths agree with the reference format byte for byte (the layout is checked against it at
# import; the tests compare the bytes).


def _expand(fmt: str) -> str:
    return "".join(c * int(n or 1) for n, c in re.findall(r"(\d*)([a-zA-Z])", fmt))


# Encoding plan: the packer's values after the header, in wire order.
_SCALAR = 0  # a scalar field: its name
_SCALARS = 1  # a run of scalar fields: an itemgetter of their names
_LIST = 2  # an array as Python numbers: its name
_FINITE_LIST = 3  # the same for an array that must be finite
_BYTES = 4  # a run of float arrays as float32 bytes: (first, end) among the joined arrays' bytes
_Step = tuple[int, Any]
_NUMPY_FLOATS = 128  # join the float arrays with numpy from this many float32 slots on


@dataclass(frozen=True)
class _Codec:
    """Precomputed structs, plans and positions for one datagram type."""

    cls: type[Any]
    whole: struct.Struct  # the reference format: the whole datagram
    size: int
    datagram_id: int
    order: tuple[
        tuple[str, int, bool], ...
    ]  # dataclass fields in wire order: (name, count, finite)
    offsets: dict[str, int]  # byte offset of every wire field
    finite: tuple[str, ...]
    # encoding
    packer: struct.Struct  # the datagram, quality signed, "_fill" as pad bytes
    plan: tuple[_Step, ...]  # the packer's values after the header
    float_arrays: operator.itemgetter[Any] | None  # dict -> float arrays, if joined by numpy
    array_slots: int  # float32 slots in the float arrays
    array_types: tuple[type, ...]  # np.ndarray for each float array
    finite_scalars: tuple[str, ...]
    # decoding
    scalars: struct.Struct  # every scalar field (the rest as pad bytes), quality signed
    quality_at: int  # positions of quality and state among the scalars, or -1
    state_at: int
    int_arrays: tuple[tuple[np.dtype[Any], int, int], ...]  # (dtype, count, byte offset)
    float_slots: np.ndarray  # the datagram's float32 slots, in wire order
    float_views: operator.itemgetter[Any]  # their widening -> the float arrays (views)
    finite_views: tuple[tuple[str, slice], ...]  # (name, slots among float_slots) if finite
    finite_slots: np.ndarray  # the finite fields' slots among float_slots
    names: tuple[str, ...]  # the fields in decoding order: scalars, int arrays, float arrays


def _plan(
    layout: _Layout, finite: tuple[str, ...], numpy_floats: bool
) -> tuple[str, tuple[_Step, ...]]:
    """The packer format and the steps giving its values after the header."""
    fmt = ["<4H"]  # the header is packed by hand
    steps: list[_Step] = []
    joined = 0  # float32 bytes of the float arrays so far (numpy_floats)

    def add(step: _Step, code: str) -> None:
        kind, what = step
        last: _Step = steps[-1] if steps else (-1, None)
        if kind == _SCALAR and last[0] == _SCALAR:  # a run of scalars
            steps[-1] = (_SCALARS, (last[1], what))
        elif kind == _SCALAR and last[0] == _SCALARS:
            steps[-1] = (_SCALARS, (*last[1], what))
        elif kind == _BYTES and last[0] == _BYTES:  # a run of float arrays
            steps[-1] = (_BYTES, (last[1][0], what[1]))
            fmt.pop()
            code = f"{what[1] - last[1][0]}s"
        else:
            steps.append(step)
        fmt.append(code)

    for name, code, count in layout[len(_HEAD) :]:
        if name == "_fill":
            fmt.append(f"{count * struct.calcsize(code)}x")
        elif count == 1:
            add((_SCALAR, name), "h" if name == "quality" else code)  # signed: -1 is 0xFFFF
        elif code == "f" and numpy_floats:
            add((_BYTES, (joined, joined + 4 * count)), f"{4 * count}s")
            joined += 4 * count
        else:
            add((_FINITE_LIST if name in finite else _LIST, name), f"{count}{code}")
    plan = tuple(
        (_SCALARS, operator.itemgetter(*what)) if kind == _SCALARS else (kind, what)
        for kind, what in steps
    )
    return "".join(fmt), plan


def _codec(
    cls: type[Any], layout: _Layout, fmt: str, size: int, did: int, finite: tuple[str, ...]
) -> _Codec:
    s = struct.Struct(fmt)
    table = "<" + "".join(f"{n}{c}" for _, c, n in layout)
    if _expand(table) != _expand(fmt) or s.size != size:
        raise ImportError(f"protocol.fri: {cls.__name__} layout disagrees with {fmt}")
    if [n for n, _, _ in layout if not n.startswith("_")] != [f.name for f in fields(cls)]:
        raise ImportError(f"protocol.fri: {cls.__name__} fields disagree with its layout")
    if layout[: len(_HEAD)] != _HEAD:
        raise ImportError(f"protocol.fri: {cls.__name__} does not start with the header")
    array_names = [name for name, code, count in layout if code == "f" and count > 1]
    array_slots = sum(count for _, code, count in layout if code == "f" and count > 1)
    numpy_floats = array_slots >= _NUMPY_FLOATS
    packer, plan = _plan(layout, finite, numpy_floats)
    if struct.calcsize(packer) != size:
        raise ImportError(f"protocol.fri: {cls.__name__} packer disagrees with {fmt}")
    offsets: dict[str, int] = {}
    float_slots: list[int] = []
    float_views: list[tuple[str, slice]] = []
    finite_views: list[tuple[str, slice]] = []
    scalars = ["<"]
    scalar_names: list[str] = []
    int_names: list[str] = []
    int_arrays: list[tuple[np.dtype[Any], int, int]] = []
    offset = 0
    for name, code, count in layout:
        offsets[name] = offset
        width = struct.calcsize("<" + code)
        if offset % 4 and width == 4:
            raise ImportError(f"protocol.fri: {cls.__name__}.{name} is not 4-byte aligned")
        if count == 1 and not name.startswith("_"):
            scalars.append("h" if name == "quality" else code)
            scalar_names.append(name)
        else:
            scalars.append(f"{count * width}x")
        if code == "f":
            view = (name, slice(len(float_slots), len(float_slots) + count))
            float_slots.extend(range(offset // 4, offset // 4 + count))
            if name in finite:
                finite_views.append(view)
            if count > 1:
                float_views.append(view)
        elif count > 1 and not name.startswith("_"):
            int_names.append(name)
            int_arrays.append((np.dtype("<" + code), count, offset))
        offset += count * width
    names = (*scalar_names, *int_names, *(name for name, _ in float_views))
    if sorted(names) != sorted(f.name for f in fields(cls)):
        raise ImportError(f"protocol.fri: {cls.__name__} decoding misses a field")
    order = tuple(
        (name, count, name in finite) for name, _, count in layout if not name.startswith("_")
    )
    return _Codec(
        cls=cls,
        whole=s,
        size=size,
        datagram_id=did,
        order=order,
        offsets=offsets,
        finite=finite,
        packer=struct.Struct(packer),
        plan=plan,
        float_arrays=operator.itemgetter(*array_names) if numpy_floats else None,
        array_slots=array_slots,
        array_types=(np.ndarray,) * len(array_names),
        finite_scalars=tuple(n for n, c, k in layout if k == 1 and c == "f" and n in finite),
        scalars=struct.Struct("".join(scalars)),
        quality_at=scalar_names.index("quality") if "quality" in scalar_names else -1,
        state_at=scalar_names.index("state") if "state" in scalar_names else -1,
        int_arrays=tuple(int_arrays),
        float_slots=np.array(float_slots, dtype=np.intp),
        float_views=operator.itemgetter(*(slots for _, slots in float_views)),
        finite_views=tuple(finite_views),
        finite_slots=np.array(
            [i for _, sl in finite_views for i in range(sl.start, sl.stop)], dtype=np.intp
        ),
        names=names,
    )


_HEADER = struct.Struct("<4H")
_MSR = _codec(FriMsr, _MSR_LAYOUT, MSR_FORMAT, MSR_SIZE, FRI_DATAGRAM_ID_MSR, MSR_FINITE_FIELDS)
_CMD = _codec(FriCmd, _CMD_LAYOUT, CMD_FORMAT, CMD_SIZE, FRI_DATAGRAM_ID_CMD, CMD_FINITE_FIELDS)
MSR_OFFSETS: dict[str, int] = _MSR.offsets  # byte offset of each field in the MSR datagram
CMD_OFFSETS: dict[str, int] = _CMD.offsets  # byte offset of each field in the CMD datagram
_F4 = np.dtype("<f4")
_F8 = np.dtype(np.float64)
_F32_LIMIT = np.array(_F32_MAX)  # 0-d: compares faster than a Python float


# --- encode / decode ---------------------------------------------------------------------------


class _Unchecked(Exception):
    """The fast encoder cannot vouch for a value: the reference path decides."""


def _out_of_f32(values: list[Any]) -> bool:
    return any(isinstance(v, float) and math.isfinite(v) and abs(v) > _F32_MAX for v in values)


def _encode_reference(c: _Codec, msg: Any) -> bytes:
    """The whole datagram with the reference format, checking every value on the way."""
    what = c.cls.__name__
    values: list[Any] = [msg.send_seq, msg.refl_seq, c.size, c.datagram_id]
    d = msg.__dict__
    for name, count, finite in c.order[2:]:
        v = d[name]
        if count == 1:
            if finite and not math.isfinite(v):
                raise ValueError(f"{what}.{name}: non-finite value")
            values.append(v & 0xFFFF if name == "quality" else v)
            if name == "bool_data":
                values.append(0)  # fill
        else:
            lst = v.tolist()
            # A sum is finite if every term is; an overflowing sum falls through to the check.
            if finite and not math.isfinite(sum(lst)) and not all(map(math.isfinite, lst)):
                raise ValueError(f"{what}.{name}: non-finite value")
            values.extend(lst)
    try:
        return c.whole.pack(*values)
    except (OverflowError, struct.error):
        for name, _, _ in c.order:
            v = d[name]
            if _out_of_f32(v.tolist() if isinstance(v, np.ndarray) else [v]):
                raise ValueError(f"{what}.{name}: finite value outside float32 range") from None
        raise


def _encode(c: _Codec, msg: Any) -> bytes:
    if not isinstance(msg, c.cls):
        raise TypeError(f"expected {c.cls.__name__}, got {type(msg).__name__}")
    d = msg.__dict__
    isfinite = math.isfinite
    try:
        if c.float_arrays is not None:
            arrays = c.float_arrays(d)
            if tuple(map(type, arrays)) != c.array_types:  # concatenate would take lists
                raise _Unchecked
            floats = np.concatenate(arrays)
            if (
                floats.dtype != _F8
                or len(floats) != c.array_slots
                or np.count_nonzero(np.abs(floats) <= _F32_LIMIT) != len(floats)  # NaN: False
            ):
                raise _Unchecked
            joined = floats.astype(_F4).tobytes()
        for name in c.finite_scalars:
            if not isfinite(d[name]):
                raise _Unchecked
        values: list[Any] = [d["send_seq"], d["refl_seq"], c.size, c.datagram_id]
        for kind, what in c.plan:
            if kind == _SCALARS:
                values += what(d)
            elif kind == _LIST:
                values += d[what].tolist()
            elif kind == _FINITE_LIST:
                lst = d[what].tolist()
                if not isfinite(sum(lst)):  # finite iff every term is, unless it overflows
                    raise _Unchecked
                values += lst
            elif kind == _BYTES:
                values.append(joined[what[0] : what[1]])
            else:
                values.append(d[what])
        return c.packer.pack(*values)  # OverflowError beyond float32, struct.error for ints
    except (
        _Unchecked,
        ArithmeticError,
        LookupError,
        TypeError,
        ValueError,
        AttributeError,
        struct.error,
    ):
        return _encode_reference(c, msg)


def _widen_checked(c: _Codec, f4: np.ndarray) -> np.ndarray:
    """The float32 slots widened when some are NaN or inf; FriDecodeError for a finite field."""
    with np.errstate(invalid="ignore"):  # widening a signalling NaN sets the invalid flag
        f64 = f4.astype(np.float64)
    # float32 values cannot overflow a float64 sum: the sum is finite iff every term is.
    # (A Python sum: inf - inf gives nan without a numpy warning.)
    if not math.isfinite(sum(f64[c.finite_slots].tolist())):
        for name, slots in c.finite_views:
            if not np.isfinite(f64[slots]).all():
                raise FriDecodeError(f"{c.cls.__name__}.{name}: non-finite value")
    return f64


def _decode(c: _Codec, data: Buffer) -> Any:
    what = c.cls.__name__
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise FriDecodeError(f"{what}: expected bytes, got {type(data).__name__}")
    data = bytes(data) if not isinstance(data, bytes) else data
    n = len(data)
    if n < _HEADER.size:
        raise FriDecodeError(f"{what}: {n} bytes, too short for a header (expected {c.size})")
    _, _, packet_size, datagram_id = _HEADER.unpack_from(data)
    if datagram_id != c.datagram_id:
        raise FriDecodeError(
            f"{what}.datagram_id: 0x{datagram_id:04x}, expected 0x{c.datagram_id:04x}"
        )
    if packet_size != c.size:
        raise FriDecodeError(f"{what}.packet_size: {packet_size}, expected {c.size}")
    if n != c.size:
        raise FriDecodeError(f"{what}: {n} bytes, expected {c.size}")
    f4 = np.frombuffer(data, dtype=_F4)[c.float_slots]
    if np.count_nonzero(np.isfinite(f4)) == len(f4):
        f64 = f4.astype(np.float64)
    else:
        f64 = _widen_checked(c, f4)
    f64.setflags(write=False)  # and so are its views
    scalars = c.scalars.unpack_from(data)  # quality signed: 0xFFFF is -1
    if c.state_at >= 0:
        quality, state = scalars[c.quality_at], scalars[c.state_at]
        if quality not in _QUALITIES:
            raise FriDecodeError(f"{what}.quality: {quality}, expected one of -1..3")
        if state not in _STATES:
            raise FriDecodeError(f"{what}.state: {state}, expected one of 0 1 2")
    ints = []
    for dtype, count, offset in c.int_arrays:
        a = np.frombuffer(data, dtype, count, offset).astype(np.int64)
        a.setflags(write=False)
        ints.append(a)
    obj: Any = object.__new__(c.cls)  # fields are checked here; skip __post_init__'s copies
    values = (*scalars, *ints, *c.float_views(f64))  # as many as names (checked at import)
    obj.__dict__.update(zip(c.names, values, strict=False))
    return obj


def encode_msr(msr: FriMsr) -> bytes:
    """FriMsr → 916-byte datagram. ValueError naming the field for a non-finite value in
    MSR_FINITE_FIELDS or a finite value beyond float32 range."""
    return _encode(_MSR, msr)


def decode_msr(data: Buffer) -> FriMsr:
    """916-byte datagram → FriMsr. Raises only FriDecodeError (wrong length, datagram id,
    packetSize, state, quality; non-finite value in MSR_FINITE_FIELDS)."""
    return _decode(_MSR, data)


def encode_cmd(cmd: FriCmd) -> bytes:
    """FriCmd → 376-byte datagram. ValueError naming the field for a non-finite value in
    CMD_FINITE_FIELDS or a finite value beyond float32 range."""
    return _encode(_CMD, cmd)


def decode_cmd(data: Buffer) -> FriCmd:
    """376-byte datagram → FriCmd. Raises only FriDecodeError (wrong length, datagram id,
    packetSize; non-finite value in CMD_FINITE_FIELDS)."""
    return _decode(_CMD, data)


# --- helpers -----------------------------------------------------------------------------------

_CMD_DEFAULTS: dict[str, Any] = dict(vars(FriCmd()))
_ZERO_TAU = np.zeros(LBR_MNJ)
_ZERO_TAU.setflags(write=False)


def _u16(name: str, value: object) -> int:
    return checked_int(name, value, 0, 0xFFFF, "[0, 65535]")


def seq_next(n: int) -> int:
    """The sequence counter after ``n`` (16-bit, 65535 → 0)."""
    return (_u16("seq_next", n) + 1) & 0xFFFF


def torque_cmd(msr: FriMsr, tau_add: object, send_seq: int, *, krl: FriCmd | None = None) -> FriCmd:
    """The torque-mode CMD answering ``msr``: flags FRI_CMD_TORQUE, jnt_pos = cmd_jnt_pos +
    cmd_jnt_pos_fri_offset, zero stiffness and damping, add_jnt_trq = tau_add [Nm] (added by
    the box to its gravity model), refl_seq = msr.send_seq. KRL block copied from ``krl``
    (e.g. the previous command) or zero."""
    tau = np.array(tau_add, dtype=np.float64)
    if tau.shape != (LBR_MNJ,):
        raise ValueError(f"torque_cmd.tau_add: shape {tau.shape}, expected ({LBR_MNJ},)")
    if not all_finite(tau):
        raise ValueError("torque_cmd.tau_add: non-finite value")
    tau.setflags(write=False)
    return _torque_cmd(msr, tau, _u16("torque_cmd.send_seq", send_seq), krl)


def mirror_cmd(msr: FriMsr, send_seq: int, *, krl: FriCmd | None = None) -> FriCmd:
    """The CMD for MON (or power off): torque-mode flags, jnt_pos mirroring the MSR, zero torque."""
    return _torque_cmd(msr, _ZERO_TAU, _u16("torque_cmd.send_seq", send_seq), krl)


def hold_cmd(msr: FriMsr, q_hold: object, stiffness: object, damping: object, send_seq: int,
             *, krl: FriCmd | None = None) -> FriCmd:
    """The CMD that holds the arm in CMD: the torque-mode flags (the box lets cmdFlags change only
    in MON), the box's joint impedance at ``q_hold`` [rad] with ``stiffness`` [Nm/rad] (> 0) and
    normalized ``damping`` (0..1) per joint, zero added torque: the box applies
    k (q_hold - q) + D(d) + gravity(q), the arm held where it is, gravity compensated, damped."""
    seq = _u16("hold_cmd.send_seq", send_seq)
    cmd = _torque_cmd(msr, _ZERO_TAU, seq, krl)
    values = {}
    for name, v in (("jnt_pos", q_hold), ("jnt_stiffness", stiffness), ("jnt_damping", damping)):
        a = np.array(np.broadcast_to(np.asarray(v, dtype=np.float64), (LBR_MNJ,)))
        if not all_finite(a):
            raise ValueError(f"hold_cmd.{name}: non-finite value")
        a.setflags(write=False)
        values[name] = a
    if not (np.all(values["jnt_stiffness"] > 0.0) and np.all(values["jnt_damping"] >= 0.0)
            and np.all(values["jnt_damping"] <= 1.0)):
        raise ValueError("hold_cmd: stiffness must be > 0 and damping in [0, 1]")
    cmd.__dict__.update(values)
    return cmd


def _torque_cmd(msr: FriMsr, tau: np.ndarray, send_seq: int, krl: FriCmd | None) -> FriCmd:
    """torque_cmd with ``tau`` a checked read-only (7,) float64 array and ``send_seq`` a u16."""
    jnt_pos = msr.cmd_jnt_pos + msr.cmd_jnt_pos_fri_offset
    jnt_pos.setflags(write=False)
    obj = object.__new__(FriCmd)  # every field is checked or a default; skip the copies
    out = obj.__dict__
    out.update(_CMD_DEFAULTS)
    out.update(
        send_seq=send_seq,
        refl_seq=msr.send_seq,
        cmd_flags=FRI_CMD_TORQUE,
        jnt_pos=jnt_pos,
        add_jnt_trq=tau,
    )
    if krl is not None:
        out.update(real_data=krl.real_data, int_data=krl.int_data, bool_data=krl.bool_data)
    return obj
