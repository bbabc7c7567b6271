"""The robot endpoint as the daemon's loop sees it: the first state read during start-up,
whether the robot left CMD after commanding, and the one HOLD that ends a clean stop."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from daemon.endpoints import Endpoint
from daemon.errors import EndpointError
from protocol.messages import CommandMode, JointState, SessionState, TorqueCommand
from protocol.robot import N_JOINTS

log = logging.getLogger("daemon")


class Session:
    """The endpoint as the loop sees it: replays the first state (read during start-up) and
    notes whether the robot left CMD after commanding."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.pending: JointState | None = None
        self.seen_cmd = False
        self.left_cmd: SessionState | None = None

    def open(self) -> None:
        self.endpoint.open()

    def close(self) -> None:
        self.endpoint.close()

    def read(self, timeout_s: float) -> JointState | None:
        state, self.pending = self.pending, None
        if state is None:
            state = self.endpoint.read(timeout_s)
        if state is not None:
            if state.state == SessionState.CMD:
                self.seen_cmd = True
                self.left_cmd = None
            elif self.seen_cmd:
                self.left_cmd = state.state
        return state

    def write(self, command: TorqueCommand) -> None:
        self.endpoint.write(command)

    @property
    def stats(self) -> dict[str, int]:
        return self.endpoint.stats

    def robot_gravity(self) -> np.ndarray | None:
        return self.endpoint.robot_gravity()


def wait_first_state(endpoint: Endpoint, timeout_s: float,
                      stop: threading.Event) -> JointState | None:
    deadline = time.monotonic() + timeout_s
    while not stop.is_set():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return None
        state = endpoint.read(min(0.1, remaining))
        if state is not None:
            return state
    return None


def final_hold(session: Session, loop: Any, timeout_s: float) -> None:
    """Answer one more state with HOLD (clean stop); nothing if none comes within timeout_s."""
    try:
        state = session.read(timeout_s)
        if state is not None:
            session.write(TorqueCommand(seq=loop.summary.ticks, state_seq=state.seq,
                                        tau=np.zeros(N_JOINTS), mode=CommandMode.HOLD))
    except EndpointError as e:
        log.warning("final HOLD not sent: %s", e)
