"""KUKA FRI 1.x datagram codec (KRC2lr / LWR 4+), byte for byte as KUKA's ``friComm.h``.

The box sends one MSR (916 bytes, id 0x2006) per cycle; the remote answers with one CMD
(376 bytes, id 0x1005) echoing the MSR's sendSeqCount in reflSeqCount. The wire layouts are the
numpy structured dtypes MSR_DTYPE and CMD_DTYPE (little endian, float32); the messages hold Python
floats and float64 read-only arrays (exact widenings of float32). Flat arrays keep the wire's
row-major order: Cartesian frames (12,) are 3x4, the Jacobian (42,) is 6x7 (rows X Y Z RZ RY RX),
the mass matrix (49,) is 7x7. ``quality`` is signed (INVALID is -1, on the wire the u16 0xFFFF).
Compare messages field by field (the dataclasses hold arrays, so ``==`` is identity).
The remote's answers (torque, mirror, hold) and the sequence counter: ``protocol.fri_commands``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from operator import itemgetter
from typing import Any

import numpy as np

from protocol.checks import checked_int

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

FRI_STATE_OFF, FRI_STATE_MON, FRI_STATE_CMD = 0, 1, 2
FRI_QUALITY_INVALID, FRI_QUALITY_UNACCEPTABLE, FRI_QUALITY_BAD = -1, 0, 1
FRI_QUALITY_OK, FRI_QUALITY_PERFECT = 2, 3
FRI_CTRL_OTHER, FRI_CTRL_POSITION, FRI_CTRL_CART_IMP, FRI_CTRL_JNT_IMP = 0, 1, 2, 3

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

# The reference's struct formats (MSR_DTYPE and CMD_DTYPE are checked against them in tests).
MSR_FORMAT = "<4H16f16i2Hf2H3f4fI4H7f7f12f7f7f12f12f7f7f6f42f49f7f"
CMD_FORMAT = "<4H16f16i2HI7f12f7f6f7f7f6f6f"

# Fields the daemon (MSR) and the simulator (CMD) act on: decoding rejects non-finite values here.
MSR_FINITE_FIELDS = ("timestamp", "msr_jnt_pos", "cmd_jnt_pos", "cmd_jnt_pos_fri_offset",
                     "msr_jnt_trq", "est_ext_jnt_trq", "gravity")  # fmt: skip
CMD_FINITE_FIELDS = ("jnt_pos", "add_jnt_trq", "jnt_stiffness", "jnt_damping")

U2, I2, U4, I4, F4 = "<u2", "<i2", "<u4", "<i4", "<f4"  # wire types
# Fields narrower than their wire type: (lo, hi, as a decoder names them).
_RANGES = {
    "quality": (FRI_QUALITY_INVALID, FRI_QUALITY_PERFECT, "-1..3"),
    "state": (FRI_STATE_OFF, FRI_STATE_CMD, "0 1 2"),
}
_F8, _I8 = np.dtype(np.float64), np.dtype(np.int64)
_F32_MAX = float(np.finfo(np.float32).max)

Buffer = bytes | bytearray | memoryview


class FriDecodeError(ValueError):
    """A datagram that is not a valid FRI 1.x MSR/CMD; the message names what was wrong."""


# --- messages: the dataclass fields in wire order, each with its wire type ----------------------


def _wire(code: str, n: int = 0, default: float = 0) -> Any:
    """A field of wire type ``code`` (an array of ``n`` if n > 0): a read-only float64/int64
    array of zeros, or ``default`` as a float (float32 fields) or an int."""
    if not n:
        default = float(default) if code == F4 else int(default)
        return field(default=default, metadata={"wire": (code, n), "zeros": None})
    z = np.zeros(n, np.float64 if code == F4 else np.int64)
    z.setflags(write=False)
    return field(default_factory=lambda: z, metadata={"wire": (code, n), "zeros": z})


def _dtype(cls: type[Any]) -> np.dtype[Any]:
    """The datagram of ``cls``: its fields, with packetSize and datagramId after the header's
    counters and a u16 fill after bool_data ("_" fields: set by the codec)."""
    out: list[Any] = []
    for f in fields(cls):
        code, n = f.metadata["wire"]
        out.append((f.name, code, n) if n else (f.name, code))
        out += {"refl_seq": [("_packet_size", U2), ("_datagram_id", U2)],
                "bool_data": [("_fill", U2)]}.get(f.name, [])  # fmt: skip
    return np.dtype(out)


def _check_fields(obj: Any) -> None:
    """Type, shape and range checks for a message built by hand; arrays become read-only copies."""
    for f in fields(obj):
        (code, n), v = f.metadata["wire"], getattr(obj, f.name)
        if v is f.metadata["zeros"]:  # the shared read-only default: no copy
            continue
        where, real = f"{type(obj).__name__}.{f.name}", code == F4
        if n:
            a, want = np.asarray(v), _F8 if real else _I8
            if a.dtype.kind not in ("fiu" if real else "iu"):
                raise ValueError(f"{where}: dtype {a.dtype}, expected {want}")
            if a.shape != (n,):
                raise ValueError(f"{where}: shape {a.shape}, expected ({n},)")
            info = None if real else np.iinfo(code)
            if info and (a.min() < info.min or a.max() > info.max):
                raise ValueError(f"{where}: value outside [{info.min}, {info.max}]")
            v = np.array(a, want)
            v.setflags(write=False)
        elif real:
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"{where}: expected float, got {type(v).__name__}")
            v = float(v)
        else:
            info = np.iinfo(code)
            lo, hi, _ = _RANGES.get(f.name, (info.min, info.max, ""))
            v = checked_int(where, v, lo, hi, f"[{lo}, {hi}]")
        object.__setattr__(obj, f.name, v)


@dataclass(frozen=True, eq=False)
class FriMsr:
    """One measurement datagram (box → remote). Times [s], angles [rad], torques [Nm].

    Header: send_seq, refl_seq (u16). KRL block ($FRI_TO_*): real_data (16,), int_data (16,)
    int32 values, bool_data (u16 bit mask). Interface: timestamp [s], state (FRI_STATE_*),
    quality (FRI_QUALITY_*), desired sample times [s], safety_limits, statistics (answer_rate,
    latency [s], jitter [s], miss_rate, miss_counter). Robot: power (bit per drive), control
    (FRI_CTRL_*), error, warning, temperature (7,). Data: see the module docstring for layouts.
    """

    send_seq: int = _wire(U2)
    refl_seq: int = _wire(U2)
    real_data: np.ndarray = _wire(F4, FRI_USER_SIZE)
    int_data: np.ndarray = _wire(I4, FRI_USER_SIZE)
    bool_data: int = _wire(U2)
    timestamp: float = _wire(F4)
    state: int = _wire(U2, default=FRI_STATE_OFF)
    quality: int = _wire(I2, default=FRI_QUALITY_UNACCEPTABLE)  # a u16 read as signed
    desired_msr_sample_time: float = _wire(F4)
    desired_cmd_sample_time: float = _wire(F4)
    safety_limits: float = _wire(F4)
    answer_rate: float = _wire(F4)
    latency: float = _wire(F4)
    jitter: float = _wire(F4)
    miss_rate: float = _wire(F4)
    miss_counter: int = _wire(U4)
    power: int = _wire(U2)
    control: int = _wire(U2, default=FRI_CTRL_OTHER)
    error: int = _wire(U2)
    warning: int = _wire(U2)
    temperature: np.ndarray = _wire(F4, LBR_MNJ)
    msr_jnt_pos: np.ndarray = _wire(F4, LBR_MNJ)
    msr_cart_pos: np.ndarray = _wire(F4, FRI_CART_FRM_DIM)
    cmd_jnt_pos: np.ndarray = _wire(F4, LBR_MNJ)
    cmd_jnt_pos_fri_offset: np.ndarray = _wire(F4, LBR_MNJ)
    cmd_cart_pos: np.ndarray = _wire(F4, FRI_CART_FRM_DIM)
    cmd_cart_pos_fri_offset: np.ndarray = _wire(F4, FRI_CART_FRM_DIM)
    msr_jnt_trq: np.ndarray = _wire(F4, LBR_MNJ)
    est_ext_jnt_trq: np.ndarray = _wire(F4, LBR_MNJ)
    est_ext_tcp_ft: np.ndarray = _wire(F4, FRI_CART_VEC)
    jacobian: np.ndarray = _wire(F4, FRI_CART_VEC * LBR_MNJ)
    mass_matrix: np.ndarray = _wire(F4, LBR_MNJ * LBR_MNJ)
    gravity: np.ndarray = _wire(F4, LBR_MNJ)

    def __post_init__(self) -> None:
        _check_fields(self)


@dataclass(frozen=True, eq=False)
class FriCmd:
    """One command datagram (remote → box). Angles [rad], torques [Nm], stiffness [Nm/rad].

    Header: send_seq, refl_seq (u16; refl_seq echoes the MSR's send_seq). KRL block
    ($FRI_FRM_*): real_data (16,), int_data (16,) int32 values, bool_data. cmd_flags
    (FRI_CMD_*), jnt_pos (7,), cart_pos (12,), add_jnt_trq (7,), add_tcp_ft (6,),
    jnt_stiffness (7,), jnt_damping (7,) normalized, cart_stiffness (6,), cart_damping (6,).
    """

    send_seq: int = _wire(U2)
    refl_seq: int = _wire(U2)
    real_data: np.ndarray = _wire(F4, FRI_USER_SIZE)
    int_data: np.ndarray = _wire(I4, FRI_USER_SIZE)
    bool_data: int = _wire(U2)
    cmd_flags: int = _wire(U4)
    jnt_pos: np.ndarray = _wire(F4, LBR_MNJ)
    cart_pos: np.ndarray = _wire(F4, FRI_CART_FRM_DIM)
    add_jnt_trq: np.ndarray = _wire(F4, LBR_MNJ)
    add_tcp_ft: np.ndarray = _wire(F4, FRI_CART_VEC)
    jnt_stiffness: np.ndarray = _wire(F4, LBR_MNJ)
    jnt_damping: np.ndarray = _wire(F4, LBR_MNJ)
    cart_stiffness: np.ndarray = _wire(F4, FRI_CART_VEC)
    cart_damping: np.ndarray = _wire(F4, FRI_CART_VEC)

    def __post_init__(self) -> None:
        _check_fields(self)


# --- codec -------------------------------------------------------------------------------------
#
# Every float32 field is 4-byte aligned, so a datagram is also a row of float32 slots. Decoding
# widens all the slots in one go (the float arrays are read-only views of that float64 row) and
# reads the scalars and integer arrays as one record of the dtype's other fields. Encoding joins
# the float arrays with one concatenation, casts it once and writes its bytes over the runs of
# adjacent float arrays, the other fields as one record. A message the fast path cannot vouch for
# (NaN, inf, a value beyond float32, an int the field cannot hold, a hand-built oddity) is encoded
# field by field instead, which names the first bad field or packs a NaN in an unchecked field.


class _Codec:
    """Precomputed views of one datagram type's dtype."""

    def __init__(self, cls: type[Any], did: int, finite: tuple[str, ...]):
        self.cls, self.what, self.dtype = cls, cls.__name__, _dtype(cls)
        self.size, self.did, self.finite = self.dtype.itemsize, did, finite
        self.names = names = [f.name for f in fields(cls)]
        sub = {n: self.dtype[n] for n in names}
        off = {n: self.dtype.fields[n][1] for n in names}  # type: ignore[index]
        if any(off[n] % 4 for n in names if sub[n].base == F4):
            raise ImportError(f"protocol.fri: {self.what} has an unaligned float32 field")
        self.at = {n: slice(off[n] // 4, (off[n] + sub[n].itemsize) // 4) for n in names}
        arrays = [n for n in names if sub[n].base == F4 and sub[n].shape]
        rest = [n for n in names if not sub[n].shape]  # the scalars
        zeros = {f.name: f.metadata["zeros"] for f in fields(cls)}
        self.rest = np.dtype({"names": rest, "formats": [sub[n] for n in rest],
                              "offsets": [off[n] for n in rest], "itemsize": self.size})
        ints = [n for n in names if sub[n].shape and n not in arrays]
        self.order = (*rest, *ints, *arrays)  # the decoder's values
        # integer arrays: (name, bytes, slots, the dataclass default: zeros, as in the template)
        self.ints = [(n, slice(off[n], off[n] + sub[n].itemsize), self.at[n], zeros[n])
                     for n in ints]  # fmt: skip
        self.ranges = [(rest.index(n), n, *r) for n, r in _RANGES.items() if n in rest]
        self.get_rest, self.get_arrays = itemgetter(*rest), itemgetter(*arrays)
        self.array_types = (np.ndarray,) * len(arrays)
        self.float_scalars = [n for n in rest if sub[n].base == F4]
        self.views = itemgetter(*(self.at[n] for n in arrays))
        runs: list[list[int]] = []  # adjacent float arrays: [start, end, start in the joined]
        pos = 0
        for n in arrays:
            if runs and runs[-1][1] == off[n]:
                runs[-1][1] += sub[n].itemsize
            else:
                runs.append([off[n], off[n] + sub[n].itemsize, pos])
            pos += sub[n].itemsize
        self.runs = [(slice(a, b), slice(j, j + b - a)) for a, b, j in runs]
        self.n_floats = pos // 4
        head = np.zeros(1, self.dtype)
        head["_packet_size"], head["_datagram_id"] = self.size, did
        self.template = head.tobytes()


_MSR = _Codec(FriMsr, FRI_DATAGRAM_ID_MSR, MSR_FINITE_FIELDS)
_CMD = _Codec(FriCmd, FRI_DATAGRAM_ID_CMD, CMD_FINITE_FIELDS)
MSR_DTYPE = _MSR.dtype  # the 916-byte MSR as a numpy structured dtype
CMD_DTYPE = _CMD.dtype  # the 376-byte CMD


def _encode(c: _Codec, msg: Any) -> bytes:
    if not isinstance(msg, c.cls):
        raise TypeError(f"expected {c.what}, got {type(msg).__name__}")
    d = msg.__dict__
    try:
        arrays = c.get_arrays(d)
        ok = tuple(map(type, arrays)) == c.array_types  # concatenate would take lists
        floats = np.concatenate(arrays) if ok else np.empty(0)
        # Every |x| <= float32 max if their sum of squares is; NaN, inf and overflow fail it.
        if (len(floats) == c.n_floats and np.vdot(floats, floats) <= _F32_MAX**2
                and all([abs(d[n]) <= _F32_MAX for n in c.float_scalars])):  # fmt: skip
            out = bytearray(c.template)
            np.frombuffer(out, c.rest)[0] = c.get_rest(d)
            for name, wire, _, zeros in c.ints:
                if d[name] is not zeros:  # Python ints: numpy refuses one out of range
                    out[wire] = np.array(d[name].tolist(), I4).tobytes()
            joined = floats.astype(F4).tobytes()  # rounds to nearest, as struct does
            for wire, part in c.runs:
                out[wire] = joined[part]
            return bytes(out)
    except (ArithmeticError, LookupError, TypeError, ValueError, AttributeError):
        pass
    return _encode_fields(c, d)


def _encode_fields(c: _Codec, d: dict[str, Any]) -> bytes:
    """Field by field: the first non-finite checked field, then the first value its field cannot
    hold, named (ValueError); a NaN or inf in an unchecked field is packed."""
    for name in c.finite:
        if not np.isfinite(d[name]).all():
            raise ValueError(f"{c.what}.{name}: non-finite value")
    rec = np.frombuffer(bytearray(c.template), c.dtype)
    for name in c.names:
        v, sub, where = d[name], c.dtype[name], f"{c.what}.{name}"
        if sub.shape and v.shape != sub.shape:
            raise ValueError(f"{where}: shape {v.shape}, expected {sub.shape}")
        with np.errstate(over="ignore", invalid="ignore"):
            rec[name] = np.asarray(v)  # an int out of range wraps: caught below
        got = rec[name][0]
        if sub.base == F4 and (np.isfinite(v) & ~np.isfinite(got)).any():
            raise ValueError(f"{where}: finite value outside float32 range")
        if sub.base != F4 and (got != v).any():
            info = np.iinfo(sub.base)
            raise ValueError(f"{where}: value outside [{info.min}, {info.max}]")
    return rec.tobytes()


def _decode(c: _Codec, data: Buffer) -> Any:
    what = c.what
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise FriDecodeError(f"{what}: expected bytes, got {type(data).__name__}")
    data = data if isinstance(data, bytes) else bytes(data)
    n = len(data)
    if n < 8:
        raise FriDecodeError(f"{what}: {n} bytes, too short for a header (expected {c.size})")
    size, did = int.from_bytes(data[4:6], "little"), int.from_bytes(data[6:8], "little")
    if did != c.did:
        raise FriDecodeError(f"{what}.datagram_id: 0x{did:04x}, expected 0x{c.did:04x}")
    if size != c.size:
        raise FriDecodeError(f"{what}.packet_size: {size}, expected {c.size}")
    if n != c.size:
        raise FriDecodeError(f"{what}: {n} bytes, expected {c.size}")
    f4 = np.frombuffer(data, F4)  # integer fields too: they may read as NaN, even signalling
    if np.count_nonzero(np.isfinite(f4)) == len(f4):
        f64 = f4.astype(_F8)
    else:
        with np.errstate(invalid="ignore"):  # widening a signalling NaN sets the invalid flag
            f64 = f4.astype(_F8)
        for name in c.finite:
            if not np.isfinite(f64[c.at[name]]).all():
                raise FriDecodeError(f"{what}.{name}: non-finite value")
    f64.setflags(write=False)  # and so are its views
    values = np.frombuffer(data, c.rest).tolist()[0]
    for i, name, lo, hi, text in c.ranges:
        if not lo <= values[i] <= hi:
            raise FriDecodeError(f"{what}.{name}: {values[i]}, expected one of {text}")
    ints = []
    for _, _, slots, _ in c.ints:
        ints.append(a := np.frombuffer(data, I4)[slots].astype(_I8))
        a.setflags(write=False)
    obj: Any = object.__new__(c.cls)  # fields are checked here; skip __post_init__'s copies
    obj.__dict__.update(zip(c.order, (*values, *ints, *c.views(f64)), strict=True))
    return obj


def encode_msr(msr: FriMsr) -> bytes:
    """FriMsr → 916-byte datagram. ValueError naming the field for a non-finite value in
    MSR_FINITE_FIELDS or a finite value beyond float32 range."""
    return _encode(_MSR, msr)


def decode_msr(data: Buffer) -> FriMsr:
    """916-byte datagram → FriMsr. Raises only FriDecodeError (wrong length, datagram id,
    packetSize, state, quality; non-finite value in MSR_FINITE_FIELDS)."""
    return _decode(_MSR, data)  # type: ignore[no-any-return]


def encode_cmd(cmd: FriCmd) -> bytes:
    """FriCmd → 376-byte datagram. ValueError naming the field for a non-finite value in
    CMD_FINITE_FIELDS or a finite value beyond float32 range."""
    return _encode(_CMD, cmd)


def decode_cmd(data: Buffer) -> FriCmd:
    """376-byte datagram → FriCmd. Raises only FriDecodeError (wrong length, datagram id,
    packetSize; non-finite value in CMD_FINITE_FIELDS)."""
    return _decode(_CMD, data)  # type: ignore[no-any-return]
