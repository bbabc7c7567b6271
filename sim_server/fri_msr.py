"""The FRI box's measurement: the 916-byte MSR of each cycle, built from the plant, the box's
nominal model and the link statistics (``protocol.fri`` encodes it).

MSR contents: msrJntPos = q + noise; cmdJntPos = msrJntPos (offset 0) while torque commanding;
msrCartPos = cmdCartPos = the flange frame (3x4, base frame); msrJntTrq = the torque applied in
the last step (before physics, the gravity torque the box's hold reads); estExtJntTrq = the
plant's disturbance torque; jacobian (6x7 at the flange origin, base frame, rows X Y Z RZ RY RX),
massMatrix (7x7) and gravity (7) from the box's own nominal model (no payload) at msrJntPos
(``sim_server.box_model``); timestamp = timestamp_start + box cycles * cycle [s], sent as float32
like every float (at 1e5 s the float32 steps by 7.8 ms); desired sample times = the cycle; power
0x7F; control JNT_IMP (3); statistics from ``link_quality.LinkQuality``. No joint velocity.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from protocol import fri
from protocol.messages import SessionState
from protocol.robot import N_JOINTS
from sim_server.box_model import BoxModel
from sim_server.link_quality import LinkQuality
from sim_server.plant import Plant

POWER_ON = 0x7F  # one bit per drive
_ID_FRAME = np.array([1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0])
_MSR_DEFAULTS: dict[str, Any] = dict(vars(fri.FriMsr()))
_STATE_OF = {SessionState.MON: fri.FRI_STATE_MON, SessionState.CMD: fri.FRI_STATE_CMD}


def _f32(a: np.ndarray) -> np.ndarray:
    """a rounded to float32 (what the wire carries), as a read-only float64 array."""
    out = np.asarray(a, dtype=np.float32).astype(np.float64)
    out.setflags(write=False)
    return out


class MsrBuilder:
    """The MSR of each cycle (module docstring). cycle_s: box cycle [s]; timestamp_start: the
    first MSR's timestamp [s]. After ``build``, what the session checks the answer against:
    ``cmd_pos`` (cmdJntPos as sent [rad]) and ``mass_diag`` (massMatrix's diagonal [kg m^2])."""

    def __init__(
        self, plant: Plant, link: LinkQuality, *, cycle_s: float, timestamp_start: float
    ) -> None:
        self.plant = plant
        self.link = link
        self.cycle_s = cycle_s
        self.timestamp_start = timestamp_start
        self._box = BoxModel(plant.box_model)
        self._n_msr = 0
        self.cmd_pos = np.zeros(N_JOINTS)
        self.mass_diag = np.zeros(N_JOINTS)

    def build(self, seq: int, refl_seq: int, state: SessionState, error: int) -> bytes:
        """The encoded MSR of cycle ``seq`` (sendSeqCount: its low 16 bits) from the plant's
        current state; refl_seq: the last answer's sendSeqCount; state, error: the session's."""
        p = self.plant
        q, _dq, tau_msr, tau_ext = p.measure()
        g, jac, mass, frame = self._box.at(q)
        g = _f32(g)
        if p.tick == 0:  # before physics the box holds the arm: its sensors read the gravity
            tau_msr = g  # torque (the daemon's rate limiter ramps from it), not zero
        self.cmd_pos = _f32(q)
        self.mass_diag = mass[:: N_JOINTS + 1]
        link = self.link
        msr = object.__new__(fri.FriMsr)  # all fields below are built with the right shapes
        msr.__dict__.update(_MSR_DEFAULTS)
        msr.__dict__.update(
            send_seq=seq & 0xFFFF,
            refl_seq=refl_seq,
            timestamp=self.timestamp_start + self._n_msr * self.cycle_s,
            state=_STATE_OF[state],
            quality=int(link.quality),
            desired_msr_sample_time=self.cycle_s,
            desired_cmd_sample_time=self.cycle_s,
            answer_rate=link.answer_rate,
            latency=link.latency_s,
            jitter=link.jitter_s,
            miss_rate=link.miss_rate,
            miss_counter=link.miss_counter & 0xFFFFFFFF,
            power=POWER_ON,
            control=fri.FRI_CTRL_JNT_IMP,
            error=error,
            msr_jnt_pos=self.cmd_pos,
            msr_cart_pos=frame,
            cmd_jnt_pos=self.cmd_pos,
            cmd_cart_pos=frame,
            cmd_cart_pos_fri_offset=_ID_FRAME,
            msr_jnt_trq=tau_msr,
            est_ext_jnt_trq=tau_ext,
            jacobian=jac,
            mass_matrix=mass,
            gravity=g,
        )
        datagram = fri.encode_msr(msr)
        self._n_msr += 1
        return datagram
