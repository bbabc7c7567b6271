"""The robot in the same process: a lockstep endpoint around an ``InprocRobot`` (the experiments
hand in a MuJoCo plant). No URL: build ``InprocEndpoint(robot)`` directly."""

from __future__ import annotations

from typing import Any

import numpy as np

from protocol.checks import all_finite
from protocol.messages import (
    CommandMode,
    JointState,
    Quality,
    SessionState,
    TorqueCommand,
    trusted,
)
from protocol.robot import N_JOINTS


def _fresh_vector(a: object) -> bool:
    """A read-only, finite float64 (7,) array (what JointState keeps)."""
    return (type(a) is np.ndarray and a.dtype == np.float64 and a.shape == (N_JOINTS,)
            and not a.flags.writeable and all_finite(a))


class InprocEndpoint:
    """Lockstep endpoint around an in-process robot: read() measures, write() steps one period
    (``cycle_steps`` robot steps of ``dt_ns / cycle_steps`` each, the torque held over them).

    A HOLD command makes the robot hold (``robot.stop``) and the next TORQUE command resumes it,
    as the Zenoh front-end does; the session state reported is CMD, and MON once the robot
    stopped itself on a limit. The robot adds no gravity (``robot_gravity()`` is None).
    """

    def __init__(self, robot: Any, dt_ns: int = 1_000_000, cycle_steps: int = 1) -> None:
        if cycle_steps < 1 or dt_ns <= 0:
            raise ValueError(f"InprocEndpoint: dt_ns > 0 and cycle_steps >= 1, got {dt_ns}, "
                             f"{cycle_steps}")
        self.robot = robot
        self.dt_ns = dt_ns
        self.cycle_steps = cycle_steps
        self._seq = 0
        self._stats = {"states": 0, "commands": 0, "malformed": 0}
        self.tau_ext = np.zeros(7)

    def open(self) -> None:
        """Nothing to open."""

    def read(self, timeout_s: float) -> JointState | None:
        q, dq, tau_msr, tau_ext = self.robot.measure()
        self.tau_ext = tau_ext
        seq = self._seq
        values = dict(seq=seq & 0xFFFF, t_ns=seq * self.dt_ns, q=q, dq=dq, tau_msr=tau_msr,
                      tau_ext=tau_ext, quality=Quality.PERFECT, period_ns=self.dt_ns,
                      state=SessionState.MON if self._stopped_itself() else SessionState.CMD)
        # finite read-only float64 (7,) arrays (what a Plant's measure() hands out) are what
        # JointState's checks would make: skip its copies; anything else gets the checks
        fresh = all(_fresh_vector(a) for a in (q, dq, tau_msr, tau_ext))
        state = trusted(JointState, **values) if fresh else JointState(**values)
        self._stats["states"] += 1
        return state

    def _stopped_itself(self) -> bool:
        r = self.robot
        return bool(r.stopped and getattr(r, "limit_exceeded", True))

    def robot_gravity(self) -> np.ndarray | None:
        """None: the in-process robot applies the full torque."""
        return None

    def write(self, command: TorqueCommand) -> None:
        self._stats["commands"] += 1
        robot = self.robot
        if command.mode == CommandMode.HOLD:
            if not robot.stopped:
                robot.stop("daemon asked to hold")
        elif robot.stopped and not self._stopped_itself():
            robot.resume()  # the hold was ours: commanding again
        for _ in range(self.cycle_steps):
            robot.step(command.tau)
        self._seq += 1

    def close(self) -> None:
        """Nothing to close."""

    @property
    def stats(self) -> dict[str, int]:
        return dict(self._stats)
