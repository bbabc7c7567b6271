"""Robot endpoints: the daemon's one small interface to a robot, swappable by URL.

``read(timeout_s) -> JointState | None`` blocks until the next state (None on timeout);
``write(TorqueCommand)`` sends the answer. URLs: ``inproc``, ``zenoh://[locator]``,
``fri://HOST:PORT``. Malformed input is counted (``stats``) and dropped, never raised.
"""

from __future__ import annotations

from typing import Any, Protocol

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


class Endpoint(Protocol):
    """What the control loop needs of a robot connection."""

    def open(self) -> None: ...
    def read(self, timeout_s: float) -> JointState | None: ...
    def write(self, command: TorqueCommand) -> None: ...
    def close(self) -> None: ...
    @property
    def stats(self) -> dict[str, int]: ...


class InprocRobot(Protocol):
    """A robot object in the same process (the experiments hand in a MuJoCo plant)."""

    t: float
    stopped: bool

    def measure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...
    def step(self, tau: np.ndarray) -> None: ...
    def stop(self, reason: str = ...) -> None: ...


def _fresh_vector(a: object) -> bool:
    """A read-only, finite float64 (7,) array (what JointState keeps)."""
    return (type(a) is np.ndarray and a.dtype == np.float64 and a.shape == (N_JOINTS,)
            and not a.flags.writeable and all_finite(a))


class InprocEndpoint:
    """Lockstep endpoint around an in-process robot: read() measures, write() steps one period.

    HOLD commands (or a robot that stopped) make the robot hold; the session state reported is
    CMD while the robot runs and MON once it stopped.
    """

    def __init__(self, robot: Any, dt_ns: int = 1_000_000) -> None:
        self.robot = robot
        self.dt_ns = dt_ns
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
                      tau_ext=tau_ext, quality=Quality.PERFECT,
                      state=SessionState.MON if self.robot.stopped else SessionState.CMD)
        # finite read-only float64 (7,) arrays (what a Plant's measure() hands out) are what
        # JointState's checks would make: skip its copies; anything else gets the checks
        fresh = all(_fresh_vector(a) for a in (q, dq, tau_msr, tau_ext))
        state = trusted(JointState, **values) if fresh else JointState(**values)
        self._stats["states"] += 1
        return state

    def write(self, command: TorqueCommand) -> None:
        self._stats["commands"] += 1
        if command.mode == CommandMode.HOLD and not self.robot.stopped:
            self.robot.stop("daemon asked to hold")
        self.robot.step(command.tau)
        self._seq += 1

    def close(self) -> None:
        """Nothing to close."""

    @property
    def stats(self) -> dict[str, int]:
        return dict(self._stats)
