"""Robot endpoints: the daemon's one small interface to a robot, swappable by URL.

``read(timeout_s) -> JointState | None`` blocks until the next state (None on timeout);
``write(TorqueCommand)`` sends the answer. URLs: ``inproc``, ``zenoh://[locator]``,
``fri://HOST:PORT``. Malformed input is counted (``stats``) and dropped, never raised.

Each endpoint also tells the loop what the robot side is:

- every JointState carries ``period_ns``, the robot's cycle [ns] (FRI: the MSR's
  desiredMsrSampleTime; Zenoh: the server's; in process: the plant's). The loop times the
  controller by sequence count x period, never by the robot's timestamps.
- ``robot_gravity()``: the gravity torque the robot side adds to every command for the last
  state read [Nm] (FRI: the box's model, the MSR's gravity vector), or None when it adds none
  (the simulator front-ends: they apply the full torque).

HOLD is one thing on every endpoint: the arm held where it is, gravity compensated and damped
(in process and over Zenoh: the plant's hold; over FRI: the box's joint impedance at the hold
pose).
"""

from __future__ import annotations

from typing import Protocol, Self

import numpy as np

from protocol.messages import JointState, TorqueCommand


class Endpoint(Protocol):
    """What the control loop needs of a robot connection."""

    def open(self) -> None: ...
    def read(self, timeout_s: float) -> JointState | None: ...
    def write(self, command: TorqueCommand) -> None: ...
    def close(self) -> None: ...
    @property
    def stats(self) -> dict[str, int]: ...
    def robot_gravity(self) -> np.ndarray | None: ...


class InprocRobot(Protocol):
    """A robot object in the same process (the experiments hand in a MuJoCo plant)."""

    t: float
    stopped: bool
    limit_exceeded: bool

    def measure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...
    def step(self, tau: np.ndarray) -> None: ...
    def stop(self, reason: str = ...) -> None: ...
    def resume(self) -> None: ...


class EndpointContext:
    """``with endpoint:`` opens the endpoint on entry and closes it on exit."""

    def open(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
