"""The control loop: read -> gate -> step -> guard -> write, once per robot state.

The robot side is the clock master (the KUKA box sends first; the simulator likewise): the loop
answers each state as soon as it arrives. A state that does not arrive within the watchdog period
is a counted fault; after ``watchdog_limit`` consecutive faults the loop ends with
``WatchdogTimeout``. While the robot is not commanding (MON, OFF) the loop sends HOLD commands and
keeps the controller reset, so that entering CMD starts from a clean state without a torque jump.
A controller torque above the robot's limits either stops the session (``on_limit="stop"``: a
HOLD command, as the KUKA box does on a limit) or is clamped by the safety chain (``"clamp"``).
A non-finite controller torque is no limit: it cannot be clamped. With "stop" it stops the
session at once; with "clamp" the chain's fallback (gravity kept, damped) answers it, and
``gate.max_in_row`` of them in a row stop the session (the controller's state is broken: NaN
stays in its filters and its estimate), naming the joint.

Time is the robot's cycle count, never its timestamps. Each state's elapsed time is
dt = (sequence delta since the last state the controller saw) x the robot's period
(``JointState.period_ns``: FRI's desiredMsrSampleTime, the Zenoh server's or the plant's cycle);
the controller's time is (sequence count since CMD began) x period, so the trajectory starts
when commanding starts and a lost cycle advances it by one period. A gap of lost cycles is
integrated once, in one tick of that dt; above ``FILTER_RESTART_CYCLES`` the controller's W/y
filters restart (its momentum balance would span torques nobody knows). The period is part of
the plausibility gate: outside 1..100 ms (FRI's range) commanding does not begin, and while
commanding a state with another period than the session's is rejected (a box cannot change its
cycle in CMD: it is a corrupt datagram); ``gate.max_in_row`` in a row stop the session, naming
the period.

Timestamps are checked for monotonicity only: a state whose ``t_ns`` is not after the last one
(its sequence number ahead) is rejected like a stale state (HOLD, counted in ``clock_backward``);
a forward leap larger than ``max_step_s`` per sequence step is counted (``clock_jumps``) and
changes nothing else. After a watchdog fault the last sequence number and time are forgotten: a
restarted robot (sequence and time from 0) is served from a clean state.

Before the controller, each CMD state passes the plausibility gate (``daemon.gate``): a state that
fails never reaches the controller, is counted per reason (``summary.gate``) and answered with a
HOLD; ``gate.max_in_row`` failures in a row stop the session with the gate's reason (joint,
field, value).

At each entry into CMD the optional ``on_enter(controller, q)`` hook (``daemon.entry.CmdEntry``)
sets the episode's trajectory and may refuse (the start guard): the session stops with its
reason, holding.

Shadow mode (``shadow=True``): the whole controller runs on every state, in MON and in CMD, with
the gate, the safety chain, the trace and telemetry, exactly as it would command (the torque it
would have sent feeds its prediction error as if applied, so it computes what a normal run
computes on the same states); every answer is a HOLD. A limit it would have hit is counted
(``shadow_violations``, the first one in ``shadow_first_violation``) and does not stop it.

The safety chain works in the robot's torque frame: on tau - g_robot, g_robot the gravity the
robot side adds (``endpoint.robot_gravity()``: over FRI the MSR's gravity vector) or, for the
simulator front-ends, which add none, the daemon's nominal-model gravity. Its fallbacks keep the
gravity support and damp.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from daemon.control.controller import AdaptiveController
from daemon.control.model import NominalModel
from daemon.diagnostics import telemetry_record
from daemon.endpoints import Endpoint
from daemon.errors import LifecycleError, LoopError, WatchdogTimeout
from daemon.gate import PlausibilityGate
from daemon.lifecycle import FlightRecorder, Lifecycle
from daemon.safety import SafetyChain
from daemon.timing import TickStats
from daemon.trace import TraceRecorder
from protocol.messages import CommandMode, JointState, SessionState, TorqueCommand
from protocol.robot import JOINT_NAMES, N_JOINTS, limits

ON_LIMIT = ("stop", "clamp")
MIN_PERIOD_NS = 1_000_000  # the shortest robot cycle served [ns] (FRI: 1 ms)
MAX_PERIOD_NS = 100_000_000  # the longest [ns] (FRI: 100 ms)
FILTER_RESTART_CYCLES = 5  # a gap of more lost cycles restarts the W/y filters
MAX_BRIDGED_CYCLES = 100  # a gap of more re-enters CMD from a clean controller state


@dataclass
class LoopSummary:
    """How a loop run ended, and its per-tick statistics."""

    ticks: int = 0
    commanded: int = 0
    commanded_ns: int = 0  # robot time commanded [ns]: sum of the commanded ticks' spans
    held: int = 0
    watchdog_faults: int = 0
    stale: int = 0
    clock_backward: int = 0
    clock_jumps: int = 0
    gate: dict[str, int] = field(default_factory=dict)
    filter_restarts: int = 0
    reentries: int = 0  # clean restarts of the controller after a gap of > MAX_BRIDGED_CYCLES
    shadow: bool = False
    shadowed: int = 0  # shadow mode: ticks the controller ran (and would have commanded)
    shadow_violations: int = 0  # shadow mode: ticks that would have hit a torque limit
    shadow_first_violation: str = ""
    period_ns: int = 0
    limit_exceeded: bool = False
    stopped: bool = False
    reason: str = ""
    safety: dict[str, int] = field(default_factory=dict)
    endpoint: dict[str, int] = field(default_factory=dict)
    timing: dict[str, Any] = field(default_factory=dict)
    telemetry_dropped: int = 0


class ControlLoop:
    """Owns the loop. endpoint: the robot; controller: an AdaptiveController; safety: the chain
    (default: ``SafetyChain(limits())``); watchdog_s: state timeout [s]; trace: optional
    recorder; telemetry: optional object with ``push(record)``; on_limit: "stop" or "clamp";
    max_step_s: longest robot time per sequence step before it counts as a clock jump [s];
    gate: the plausibility gate (default ``PlausibilityGate(limits())``); gravity_model: the
    nominal model whose gravity stands for the robot's when the endpoint adds none (default: a
    ``NominalModel`` of the robot description)."""

    def __init__(
        self,
        endpoint: Endpoint,
        controller: AdaptiveController,
        safety: SafetyChain | None = None,
        *,
        watchdog_s: float = 0.05,
        watchdog_limit: int = 100,
        trace: TraceRecorder | None = None,
        telemetry: Any = None,
        on_limit: str = "stop",
        flight_records: int = 200,
        max_step_s: float = 0.2,
        clock: Callable[[], int] = time.perf_counter_ns,
        gate: PlausibilityGate | None = None,
        gravity_model: NominalModel | None = None,
        on_enter: Callable[[Any, np.ndarray], str | None] | None = None,
        shadow: bool = False,
    ) -> None:
        if on_limit not in ON_LIMIT:
            raise ValueError(f"on_limit: must be one of {ON_LIMIT}, got {on_limit!r}")
        self.endpoint = endpoint
        self.controller = controller
        self.safety = safety if safety is not None else SafetyChain(limits())
        self.watchdog_s = watchdog_s
        self.watchdog_limit = watchdog_limit
        self.trace = trace
        self.telemetry = telemetry
        self.on_limit = on_limit
        self.flight = FlightRecorder(flight_records)
        self.error: LoopError | None = None  # set by the caller when run() ended on one
        self._max_step_ns = round(max_step_s * 1e9)
        self.gate = gate if gate is not None else PlausibilityGate(limits())
        self.on_enter = on_enter
        self.shadow = shadow
        self._gravity_model = gravity_model
        # an endpoint that does not say (a test double) adds no gravity
        self._endpoint_gravity: Callable[[], np.ndarray | None] = getattr(
            endpoint, "robot_gravity", lambda: None)
        self._last_t_ns: int | None = None
        self.clock = clock
        self.stats = TickStats()
        self.summary = LoopSummary(shadow=shadow)
        self._tau_max = np.asarray(limits().tau_max)
        self._seq = 0
        self._last_state_seq: int | None = None
        self.lifecycle = Lifecycle()  # unconfigured -> inactive (states read, zero torque)
        self.lifecycle.configure()
        self._n = 0  # robot cycles since CMD began (the controller's clock)
        self._ctrl_seq = 0  # sequence number of the last state the controller saw
        self._q_prev: np.ndarray | None = None  # its q (the gate's step reference)
        self._answer_ns = 0
        self._nonfinite_in_row = 0
        self._held_while_active = False  # a HOLD answered a state since the controller's last
        self._applied = np.zeros(N_JOINTS)
        self._zero = np.zeros(N_JOINTS)
        self._work = np.zeros(N_JOINTS)

    @property
    def _active(self) -> bool:
        """Whether the controller's commands flow (lifecycle ACTIVE)."""
        return self.lifecycle.active

    @_active.setter
    def _active(self, value: bool) -> None:
        if value and not self.lifecycle.active:
            self.lifecycle.activate()
        elif not value and self.lifecycle.active:
            self.lifecycle.deactivate()

    def finalize(self) -> None:
        """End of the loop's life: inactive, then finalized (idempotent)."""
        self._active = False
        if self.lifecycle.allowed("finalize"):
            self.lifecycle.finalize()

    # --- one tick --------------------------------------------------------------------------

    def _hold(self, state: JointState | None) -> TorqueCommand:
        cmd = TorqueCommand(
            seq=self._seq, state_seq=-1 if state is None else state.seq, tau=self._zero,
            mode=CommandMode.HOLD,
        )
        self._seq += 1
        return cmd

    def _is_stale(self, state: JointState) -> bool:
        """A state whose 16-bit sequence is not ahead of the last one (duplicate, reordered)."""
        last = self._last_state_seq
        if last is None:
            return False
        ahead = (state.seq - last) & 0xFFFF
        return ahead == 0 or ahead > 0x8000

    def _nominal_gravity(self, q: np.ndarray) -> np.ndarray:
        """The nominal model's gravity [Nm]: g_robot of an endpoint that adds none."""
        if self._gravity_model is None:
            self._gravity_model = NominalModel()
        return self._gravity_model.gravity(q)

    def _held(self, state: JointState) -> TorqueCommand:
        """The HOLD answering ``state`` while not commanding it (counted, recorded)."""
        self.summary.held += 1
        self._held_while_active = self._active
        cmd = self._hold(state)
        self.flight.record(state, cmd)
        return cmd

    def _stop(self, state: JointState, reason: str) -> TorqueCommand:
        """End commanding with ``reason``; the HOLD answering ``state``."""
        s = self.summary
        if not s.stopped:
            s.stopped = True
            s.reason = reason
        cmd = self._hold(state)
        self.flight.record(state, cmd)
        return cmd

    def _admit(self, state: JointState) -> TorqueCommand | None:
        """The clock and sequence checks; a HOLD for a state that fails them, else None (and
        the state's sequence and time become the last ones)."""
        s = self.summary
        if self._is_stale(state):
            s.stale += 1
            self._held_while_active = self._active
            return self._hold(state)
        last_t = self._last_t_ns
        if last_t is not None and state.t_ns <= last_t:  # robot clock went backward
            s.clock_backward += 1
            self._held_while_active = self._active
            return self._hold(state)
        steps = 1 if self._last_state_seq is None else (state.seq - self._last_state_seq) & 0xFFFF
        if last_t is not None and self.gate.check_sequence(
                steps, state.t_ns - last_t, state.period_ns, MAX_BRIDGED_CYCLES) is not None:
            s.gate = dict(self.gate.counts)  # a corrupt counter: not taken as the last seq
            if self.gate.exhausted:
                return self._stop(state, self._gate_reason())
            return self._held(state)
        self._last_state_seq = state.seq
        self._last_t_ns = state.t_ns
        if last_t is not None and state.t_ns - last_t > self._max_step_ns * steps:
            s.clock_jumps += 1  # a forward leap: counted; time is the cycle count regardless
        if not s.period_ns or not self._active:
            s.period_ns = state.period_ns  # the session's period: fixed while commanding
        return None

    def _gate(self, state: JointState, gap: int, g_robot: np.ndarray | None
              ) -> TorqueCommand | None:
        """The plausibility gate (the period: in 1..100 ms to begin commanding, then the
        session's own); a HOLD (or the stop) for a state that fails, else None."""
        s, period = self.summary, state.period_ns
        lo, hi = (s.period_ns, s.period_ns) if self._active else (MIN_PERIOD_NS, MAX_PERIOD_NS)
        rejection = self.gate.check_period(period, lo, hi) or self.gate.check(
            state, self._q_prev if self._active else None, gap * period * 1e-9, g_robot)
        if rejection is None:
            return None
        s.gate = dict(self.gate.counts)  # the state never reaches the controller
        if self.gate.exhausted:
            return self._stop(state, self._gate_reason())
        cmd = self._held(state)
        if self.telemetry is not None and self._active:
            self._push_telemetry(state, 0, (self._n + gap) * period * 1e-9)
        return cmd

    def _enter_or_advance(self, state: JointState, gap: int, g: np.ndarray
                          ) -> TorqueCommand | None:
        """Entering CMD: the entry hook (the start guard may refuse: the stop), a clean
        controller, its clock from 0. Commanding on: the clock advances by the gap, the W/y
        filters restart or skip a sample over what they cannot know. None unless refused."""
        ctrl, s = self.controller, self.summary
        if not self._active:
            if self.on_enter is not None:
                refusal = self.on_enter(ctrl, state.q)
                if refusal is not None:
                    return self._stop(state, refusal)
            ctrl.reset()
            # the rate limiter ramps tau_add from what the robot applies now above its gravity
            # (on the KUKA box: its hold, about 0), not from zero total torque
            self.safety.reset(np.clip(state.tau_msr - g, -self._tau_max, self._tau_max))
            self._applied[:] = 0.0
            self._n = 0
            self._active = True
        else:
            self._n += gap
            if gap > FILTER_RESTART_CYCLES:
                ctrl.restart_filters()
                s.filter_restarts += 1
            elif self._held_while_active:  # the robot held the arm over part of this span
                ctrl.skip_filter_sample()
        self._held_while_active = False
        self._ctrl_seq = state.seq
        self._q_prev = state.q
        return None

    def _check_limits(self, state: JointState, tau: np.ndarray, t: float
                      ) -> TorqueCommand | None:
        """The controller's raw torque against the robot's limits: the stop (a HOLD) when the
        policy says so, else None (the safety chain clamps). A non-finite torque is no limit."""
        s, w = self.summary, self._work
        np.abs(tau, out=w)
        w -= self._tau_max
        if w.max() <= 0.0:  # False for NaN too (max propagates it)
            self._nonfinite_in_row = 0
            return None
        bad = ~np.isfinite(tau)
        if bad.any():  # a broken controller (NaN does not clamp)
            self._nonfinite_in_row += 1
            if self.on_limit == "stop" or self._nonfinite_in_row >= self.gate.max_in_row:
                j = int(np.argmax(bad))
                return self._stop(state, f"controller torque not finite on {JOINT_NAMES[j]} "
                                         f"(joint {j + 1}) for {self._nonfinite_in_row} "
                                         "tick(s): stopped (hold)")
        elif self.shadow:  # would have hit a limit: counted, the shadow goes on (clamped)
            s.shadow_violations += 1
            if not s.shadow_first_violation:
                j = int(np.argmax(w))
                s.shadow_first_violation = (
                    f"{JOINT_NAMES[j]} (joint {j + 1}) torque |tau| = {abs(tau[j]):.4g} Nm "
                    f"> {self._tau_max[j]:.4g} Nm at t = {t:.3f} s")
        else:
            s.limit_exceeded = True
            if self.on_limit == "stop":
                return self._stop(state, "controller torque above the robot's limits: "
                                         "stopped (hold)")
        return None

    def _command(self, state: JointState, tau: np.ndarray, g: np.ndarray, dt: float,
                 span_ns: int) -> TorqueCommand:
        """The safety chain on tau, then the TORQUE command (in shadow mode: the HOLD, the
        would-be command in the trace)."""
        s = self.summary
        safe = self.safety.apply(tau, state.q, state.dq, g, dt)
        self._applied[:] = safe
        if self.trace is not None:
            self.trace.record_command(safe, self.safety.last_flags)
        s.commanded_ns += span_ns
        if self.shadow:
            s.shadowed += 1
            cmd = self._hold(state)
        else:
            cmd = TorqueCommand(seq=self._seq, state_seq=state.seq, tau=safe,
                                mode=CommandMode.TORQUE)
            self._seq += 1
            s.commanded += 1
        self.flight.record(state, cmd)
        return cmd

    def tick(self, state: JointState) -> TorqueCommand:
        """Answer one state (the loop's body; also usable directly in lockstep tests):
        clock and sequence checks, the session state, the gate, the entry into CMD, the
        controller, the limit check, the safety chain, the command."""
        t0 = self.clock()
        held = self._admit(state)
        if held is not None:
            return held
        s, period = self.summary, state.period_ns
        if not (state.state == SessionState.CMD
                or (self.shadow and state.state == SessionState.MON)) or s.stopped:
            if self._active:
                self._active = False
                self.gate.reset_run()
                self._nonfinite_in_row = 0
            return self._held(state)
        gap = (state.seq - self._ctrl_seq) & 0xFFFF if self._active else 1
        if gap > MAX_BRIDGED_CYCLES:  # too long to integrate: start over, as after MON
            self._active = False
            s.reentries += 1
            gap = 1
        g_robot = self._endpoint_gravity()
        held = self._gate(state, gap, g_robot)
        if held is not None:
            return held
        g = g_robot if g_robot is not None else self._nominal_gravity(state.q)
        refused = self._enter_or_advance(state, gap, g)
        if refused is not None:
            return refused
        ctrl = self.controller
        dt = gap * period * 1e-9
        t = self._n * period * 1e-9  # controller time: robot cycles since commanding started
        tau = ctrl.step(t, state.q, state.dq, self._applied, dt=dt)
        if self.trace is not None:
            self.trace.record(t, state.q, state.dq, ctrl.diag, state.tau_ext)
        stopped = self._check_limits(state, tau, t)
        if stopped is not None:
            return stopped
        cmd = self._command(state, tau, g, dt, gap * period)
        compute_ns = self.clock() - t0
        self.stats.record(compute_ns)
        if self.telemetry is not None:
            self._push_telemetry(state, compute_ns, t)
        return cmd

    def _gate_reason(self) -> str:
        last = self.gate.last
        what = last.describe() if last is not None else "?"
        return (f"plausibility gate: {self.gate.in_row} states in a row rejected, the last: "
                f"{what}: stopped (hold)")

    def _push_telemetry(self, state: JointState, compute_ns: int, t: float) -> None:
        """One record: t [s] is the controller's time (cycles since CMD x period)."""
        self.telemetry.push(telemetry_record(
            t, state, self.controller.diag, self.gate.counts,
            # rtt_us: the daemon's side of the round trip (state received -> command sent) of
            # the previous tick; the full round trip is measured by the robot server
            compute_us=compute_ns * 1e-3, rtt_us=self._answer_ns * 1e-3, late=0,
            missed=self.summary.watchdog_faults, safety_flags=self.safety.last_flags,
            gate_rejected=self.gate.rejected,
        ))

    # --- the loop --------------------------------------------------------------------------

    def run(self, max_ticks: int | None = None, until: Callable[[], bool] | None = None,
            stop_when_stopped: bool = True) -> LoopSummary:
        """Serve states until max_ticks commands, ``until()`` is true, or the session stopped."""
        s = self.summary
        faults_in_row = 0
        if self.lifecycle.state.value == "finalized":
            raise LifecycleError("finalized", "active", "run")
        try:
            while max_ticks is None or s.ticks < max_ticks:
                if until is not None and until():
                    s.reason = s.reason or "asked to stop"
                    break
                state = self.endpoint.read(self.watchdog_s)
                if state is None:
                    s.watchdog_faults += 1
                    faults_in_row += 1
                    self._active = False  # no fresh state: re-enter CMD from a clean state
                    self.gate.reset_run()
                    self._last_state_seq = None  # and serve a restarted robot (seq, t from 0)
                    self._last_t_ns = None
                    if faults_in_row >= self.watchdog_limit:
                        raise WatchdogTimeout(
                            f"no state for {faults_in_row * self.watchdog_s:.3f} s",
                            self.flight.records(),
                        )
                    continue
                faults_in_row = 0
                t_read = self.clock()
                cmd = self.tick(state)
                self.endpoint.write(cmd)
                self._answer_ns = self.clock() - t_read
                s.ticks += 1
                if s.stopped and stop_when_stopped:
                    break
        except BaseException:
            self.lifecycle.error()  # any state -> finalized
            raise
        finally:
            s.safety = {
                "nonfinite": self.safety.counters.nonfinite,
                "clamped": self.safety.counters.clamped,
                "rate_limited": self.safety.counters.rate_limited,
                "envelope": self.safety.counters.envelope,
            }
            s.endpoint = dict(self.endpoint.stats)
            s.gate = dict(self.gate.counts)
            s.timing = self.stats.summary()
            if self.telemetry is not None:
                s.telemetry_dropped = int(getattr(self.telemetry, "dropped", 0))
        return s
