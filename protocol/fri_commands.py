"""The remote's answers to an FRI 1.x MSR (``protocol.fri``): the torque-mode CMD
(``torque_cmd``), the one that mirrors the box's pose (``mirror_cmd``, for MON or power off), the
one that holds the arm by the box's joint impedance (``hold_cmd``), and the 16-bit sequence
counter (``seq_next``). Angles [rad], torques [Nm], stiffness [Nm/rad].
"""

from __future__ import annotations

from typing import Any

import numpy as np

from protocol.checks import all_finite, checked_int
from protocol.fri import FRI_CMD_TORQUE, LBR_MNJ, FriCmd, FriMsr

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
    out.update(send_seq=send_seq, refl_seq=msr.send_seq, cmd_flags=FRI_CMD_TORQUE,
               jnt_pos=jnt_pos, add_jnt_trq=tau)  # fmt: skip
    if krl is not None:
        out.update(real_data=krl.real_data, int_data=krl.int_data, bool_data=krl.bool_data)
    return obj
