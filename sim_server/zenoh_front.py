"""Zenoh front-end of the robot server: JointState out, TorqueCommand in, ground truth out.

One zenoh session per process (peer mode, listening on ``keys.SERVER_ENDPOINT`` unless told
otherwise, multicast scouting off), opened by ``open_session``. Keys (``protocol.keys``):

- ``state_key(robot)``: one encoded JointState per cycle (``protocol.wire``); ``seq`` is a
  monotone integer (not wrapped), ``t_ns`` the robot's clock: cycles since the first state x
  the period (it runs whether or not physics steps, as a KUKA box's timestamp), q and dq with the
  scenario's measurement noise, tau_msr the torque applied in the last step, tau_ext the
  disturbance torque, state CMD/MON and the link quality. Lockstep re-sends repeat the payload.
- ``command_key(robot)``: TorqueCommands. A command answers the current state only if its
  ``state_seq`` equals that state's ``seq`` exactly; others are counted as stale (and, when they
  answer a cycle that went missing, as late) and dropped. Undecodable payloads are counted as
  malformed and dropped; the callback never raises.
- ``truth_key(robot)``: ground truth per cycle (``TruthPublisher``), for evaluation only.
- ``liveliness_key(robot, "server")``: a liveliness token while the server runs.

Session logic:

- The session reports CMD from the start; physics starts with the first command.
- TORQUE applies ``tau`` (the full torque, gravity included). HOLD makes the plant hold
  (``Plant.stop("controller asked to hold")``); the session stays CMD and the next TORQUE resumes.
- Missing command (real time): the last command is applied once more; the ``hold_after``-th
  consecutive missing cycle holds (``Plant.stop("commands lost")``) and the session goes to MON.
  It returns to CMD on the next command that answers its state in time (any mode: a controller
  in MON sends HOLD, then sees CMD and commands again; a TORQUE resumes the plant).
- A limit violation (the plant stops itself) puts the session in MON for good; commands are
  then ignored and the plant holds.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np
import zenoh

from protocol import keys, zenoh_config
from protocol.messages import CommandMode, JointState, SessionState, TorqueCommand, trusted
from protocol.robot import N_JOINTS
from protocol.wire import decode_command, encode_state, encode_status
from sim_server.link_quality import LinkQuality
from sim_server.plant import Plant

TICK_NS = 1_000_000  # plant step [ns]


def open_session(listen: str = keys.SERVER_ENDPOINT,
                 config: dict[str, Any] | None = None) -> zenoh.Session:
    """The process's zenoh session: peer mode, listening on ``listen``, scouting off; or from
    ``config`` (``protocol.zenoh_config.session_dict``: TLS, access control, a user's file).
    ValueError if zenoh rejects the endpoint or cannot listen on it."""
    d = zenoh_config.base("peer", listen=[listen]) if config is None else config
    try:
        return zenoh.open(zenoh_config.build(d))
    except (ValueError, zenoh.ZError) as e:
        raise ValueError(f"cannot listen on {listen!r}: {e}") from e


class TruthPublisher:
    """Ground truth on ``truth_key(robot)`` each cycle: an encoded status map with t_ns, seq,
    tau_ext [Nm], q [rad], dq [rad/s] (true state, no noise), stopped, limit_exceeded and the
    session state (int). The controller never reads it. Published only while a subscriber
    matches the key (checked per cycle: ~1 us against ~60 us for encoding and sending it);
    ``published`` counts the messages sent."""

    def __init__(self, session: zenoh.Session, plant: Plant, robot: str = keys.DEFAULT_ROBOT):
        self.plant = plant
        self.published = 0
        # Any: zenoh's stub types matching_status as bool; it is a MatchingStatus object
        self._pub: Any = session.declare_publisher(keys.truth_key(robot), express=True)

    def __call__(self, seq: int, state: SessionState) -> None:
        if not self._pub.matching_status.matching:
            return
        self.published += 1
        p = self.plant
        self._pub.put(
            encode_status(
                {
                    "t_ns": p.tick * TICK_NS,
                    "seq": seq,
                    "tau_ext": p.tau_ext_true,
                    "q": p.q,
                    "dq": p.dq,
                    "stopped": bool(p.stopped),
                    "limit_exceeded": bool(p.limit_exceeded),
                    "state": int(state),
                }
            )
        )

    def close(self) -> None:
        self._pub.undeclare()


class ZenohFrontend:
    """The Zenoh wire and its session logic (module docstring). hold_after: consecutive missing
    cycles before the hold (>= 1); period_ns: the server's cycle [ns], sent in every state."""

    name = "zenoh"

    def __init__(
        self,
        session: zenoh.Session,
        plant: Plant,
        link: LinkQuality,
        *,
        robot: str = keys.DEFAULT_ROBOT,
        hold_after: int = 2,
        period_ns: int = TICK_NS,
    ) -> None:
        if hold_after < 1:
            raise ValueError(f"hold_after: must be >= 1, got {hold_after}")
        self.period_ns = period_ns  # the cycle each JointState reports
        self._cycles = 0  # states prepared: the robot's clock is cycles x period
        self.plant = plant
        self.link = link
        self.hold_after = hold_after
        self.state = SessionState.CMD
        self.reason: str | None = None
        self._zero = np.zeros(N_JOINTS)
        self._cond = threading.Condition()
        self._waiting: int | None = None  # seq whose answer is awaited (guarded by _cond)
        self._answer: TorqueCommand | None = None
        self._recv_ns = 0
        self._missed: deque[int] = deque(maxlen=64)  # recent cycles without an answer in time
        self._counts = {"malformed": 0, "stale": 0, "late": 0}
        self._last: TorqueCommand | None = None
        self._missing = 0
        self._payload = b""
        self._pub = session.declare_publisher(
            keys.state_key(robot), priority=zenoh.Priority.REAL_TIME, express=True
        )
        self._sub = session.declare_subscriber(keys.command_key(robot), self._on_command)
        self._token = session.liveliness().declare_token(keys.liveliness_key(robot, "server"))

    # --- input (zenoh's thread) --------------------------------------------------------------

    def _on_command(self, sample: Any) -> None:
        t = time.monotonic_ns()
        try:
            cmd = decode_command(sample.payload.to_bytes())
        except Exception:  # DecodeError, or a payload that cannot be read: count, never raise
            with self._cond:
                self._counts["malformed"] += 1
            return
        with self._cond:
            if cmd.state_seq == self._waiting and self._answer is None:
                self._recv_ns = t
                self._answer = cmd
                self._cond.notify()
                return
            self._counts["stale"] += 1
            if cmd.state_seq in self._missed:
                self._missed.remove(cmd.state_seq)
                self._counts["late"] += 1

    # --- the cycle (server thread) -----------------------------------------------------------

    def prepare(self, seq: int) -> None:
        p = self.plant
        with self._cond:
            self._waiting = seq
            self._answer = None
        q, dq, tau_msr, tau_ext = p.measure()
        if p.tick == 0:  # before physics the arm rests held: the joint sensors read gravity
            tau_msr = p.box_gravity(q)  # (the daemon's rate limiter ramps from it), not zero
            tau_msr.setflags(write=False)
        # measure() hands out finite read-only (7,) copies, what JointState's checks would make
        state = trusted(
            JointState,
            seq=seq,
            t_ns=self._cycles * self.period_ns,
            q=q,
            dq=dq,
            tau_msr=tau_msr,
            tau_ext=tau_ext,
            state=self.state,
            quality=self.link.quality,
            period_ns=self.period_ns,
        )
        self._payload = encode_state(state)
        self._cycles += 1

    def send(self) -> int:
        t = time.monotonic_ns()
        self._pub.put(self._payload)
        return t

    def wait_answer(self, seq: int, until_ns: int) -> int | None:
        with self._cond:
            while self._answer is None:
                remaining = until_ns - time.monotonic_ns()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining * 1e-9)
            return self._recv_ns

    def missed(self, seq: int) -> None:
        with self._cond:
            self._waiting = None  # later answers to seq are late
            if self._answer is not None:  # it came in just after the deadline
                self._answer = None
                self._counts["stale"] += 1
                self._counts["late"] += 1
            else:
                self._missed.append(seq)

    def decide(self, answered: bool) -> np.ndarray | None:
        p = self.plant
        if p.limit_exceeded:  # the plant stopped itself and holds; commands are ignored
            self.state = SessionState.MON
            return self._zero
        cmd = self._answer if answered else None
        if cmd is not None:
            self._missing = 0
            self._last = cmd
            self.state = SessionState.CMD
        elif self._last is None:
            return None  # physics starts with the first command
        else:
            self._missing += 1
            if self._missing >= self.hold_after:
                self._hold("commands lost")
                self.state = SessionState.MON
                return self._zero
            cmd = self._last  # the last command once more
        if cmd.mode == CommandMode.HOLD:
            self._hold("controller asked to hold")
            return self._zero
        if p.stopped:
            p.resume()
        return cmd.tau

    def _hold(self, reason: str) -> None:
        if not self.plant.stopped:
            self.plant.stop(reason)
            self.reason = reason

    def after_step(self) -> None:
        p = self.plant
        if p.limit_exceeded and self.state != SessionState.MON:
            self.state = SessionState.MON
            self.reason = p.violation

    def counters(self) -> dict[str, int]:
        with self._cond:
            return dict(self._counts)

    def close(self) -> None:
        for entity in (self._token, self._sub, self._pub):
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass
