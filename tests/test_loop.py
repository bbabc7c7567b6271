"""The control loop: whatever the controller computes, no torque above a limit leaves it; the
session lifecycle (HOLD outside CMD, clean re-entry), stale states, the watchdog."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from daemon.control.controller import Diagnostics
from daemon.errors import WatchdogTimeout
from daemon.loop import ControlLoop
from protocol.messages import CommandMode, JointState, SessionState, TorqueCommand
from protocol.robot import limits

TAU_MAX = np.asarray(limits().tau_max)
Q0 = np.array([0.0, 0.9, 0.0, -1.2, 0.0, 1.04, 0.0])
wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e300, 1e300))


class StubController:
    """Returns whatever it is told to; counts resets."""

    def __init__(self) -> None:
        self.diag = Diagnostics()
        self.out = np.zeros(7)
        self.resets = 0
        self.restarts = 0
        self.skips = 0
        self.times: list[float] = []
        self.dts: list[float] = []

    def reset(self) -> None:
        self.resets += 1

    def restart_filters(self) -> None:
        self.restarts += 1

    def skip_filter_sample(self) -> None:
        self.skips += 1

    def step(self, t, q, dq, tau_applied=None, dt=None):
        self.times.append(t)
        self.dts.append(dt)
        self.diag.tau = self.out
        return self.out


class ListEndpoint:
    def __init__(self, states) -> None:
        self.states = list(states)
        self.sent: list[TorqueCommand] = []

    def open(self) -> None: ...
    def close(self) -> None: ...

    def read(self, timeout_s):
        return self.states.pop(0) if self.states else None

    def write(self, cmd) -> None:
        self.sent.append(cmd)

    @property
    def stats(self):
        return {}


def _state(seq: int, state=SessionState.CMD, q=Q0, dq=None) -> JointState:
    return JointState(seq=seq, t_ns=seq * 1_000_000, q=q, dq=np.zeros(7) if dq is None else dq,
                      state=state)


@given(arrays(float, 7, elements=wild), arrays(float, 7, elements=st.floats(-3, 3)),
       arrays(float, 7, elements=st.floats(-5, 5)))
def test_no_torque_above_a_limit_ever_leaves_the_loop(tau, q, dq) -> None:
    for on_limit in ("clamp", "stop"):
        ctrl = StubController()
        ctrl.out = tau
        loop = ControlLoop(ListEndpoint([]), ctrl, on_limit=on_limit)
        for k in range(3):
            cmd = loop.tick(_state(k, q=q, dq=dq))
            assert np.all(np.isfinite(cmd.tau))
            assert np.all(np.abs(cmd.tau) <= TAU_MAX)
            if cmd.mode == CommandMode.HOLD:
                assert np.all(cmd.tau == 0)


def test_stop_policy_holds_after_an_over_limit_request() -> None:
    ctrl = StubController()
    ctrl.out = TAU_MAX * 1.5
    loop = ControlLoop(ListEndpoint([_state(k) for k in range(5)]), ctrl, on_limit="stop")
    s = loop.run()
    assert s.stopped and s.limit_exceeded and s.commanded == 0
    assert loop.endpoint.sent[-1].mode == CommandMode.HOLD


def test_clamp_policy_keeps_commanding_at_the_limit() -> None:
    ctrl = StubController()
    ctrl.out = TAU_MAX * 1.5
    ep = ListEndpoint([_state(k) for k in range(300)])
    loop = ControlLoop(ep, ctrl, on_limit="clamp")
    loop.run(max_ticks=300)
    assert loop.summary.limit_exceeded and not loop.summary.stopped
    np.testing.assert_allclose(ep.sent[-1].tau, TAU_MAX)  # after the rate limiter's ramp
    assert loop.summary.safety["clamped"] > 0


def test_outside_cmd_the_loop_holds_and_reentry_resets_the_controller() -> None:
    ctrl = StubController()
    states = ([_state(k, SessionState.MON) for k in range(3)]
              + [_state(k) for k in range(3, 6)]
              + [_state(6, SessionState.MON)]
              + [_state(k) for k in range(7, 9)])
    ep = ListEndpoint(states)
    ControlLoop(ep, ctrl).run(max_ticks=len(states))
    modes = [c.mode for c in ep.sent]
    assert modes[:3] == [CommandMode.HOLD] * 3 and modes[6] == CommandMode.HOLD
    assert modes[3:6] == [CommandMode.TORQUE] * 3
    assert ctrl.resets == 2
    assert ctrl.times[0] == 0.0 and ctrl.times[3] == 0.0  # controller time restarts with CMD
    assert ctrl.times[1] == pytest.approx(1e-3)


def test_stale_and_duplicate_states_are_rejected() -> None:
    ctrl = StubController()
    ep = ListEndpoint([_state(5), _state(5), _state(4), _state(6)])
    loop = ControlLoop(ep, ctrl)
    loop.run(max_ticks=4)
    assert loop.summary.stale == 2
    assert len(ctrl.times) == 2


def test_sequence_wraparound_is_not_stale() -> None:
    ctrl = StubController()
    ep = ListEndpoint([_state(65535), JointState(seq=0, t_ns=65536 * 1_000_000, q=Q0,
                                                 dq=np.zeros(7))])
    loop = ControlLoop(ep, ctrl)
    loop.run(max_ticks=2)
    assert loop.summary.stale == 0 and len(ctrl.times) == 2


def test_watchdog_ends_the_loop_with_a_flight_record() -> None:
    ctrl = StubController()
    loop = ControlLoop(ListEndpoint([_state(0), _state(1)]), ctrl, watchdog_s=0.001,
                       watchdog_limit=5)
    with pytest.raises(WatchdogTimeout) as e:
        loop.run()
    assert len(e.value.flight_record) == 2
    assert loop.summary.watchdog_faults == 5


def test_entering_cmd_ramps_from_the_robots_current_torque() -> None:
    """The rate limiter starts from the measured (hold) torque, so entering CMD does not drop
    the arm to zero torque for the length of the ramp."""
    from daemon.safety import SafetyChain

    ctrl = StubController()
    hold = np.array([0.0, -36.0, 0.0, 9.0, 0.0, 0.0, 0.0])
    ctrl.out = hold + 0.5
    st0 = JointState(seq=0, t_ns=0, q=Q0, dq=np.zeros(7), tau_msr=hold)
    loop = ControlLoop(ListEndpoint([st0]), ctrl, SafetyChain(limits(), rate=1000.0))
    cmd = loop.tick(st0)
    np.testing.assert_allclose(cmd.tau, hold + 0.5)  # within one tick's 1 Nm of the hold torque


def _at(seq: int, t_ns: int) -> JointState:
    return JointState(seq=seq, t_ns=t_ns, q=Q0, dq=np.zeros(7))


def test_backward_clock_jump_is_rejected_and_counted() -> None:
    ctrl = StubController()
    ep = ListEndpoint([_at(0, 10_000_000), _at(1, 11_000_000), _at(2, 5_000_000),
                       _at(3, 12_000_000)])
    loop = ControlLoop(ep, ctrl)
    loop.run(max_ticks=4)
    assert loop.summary.clock_backward == 1
    assert ep.sent[2].mode == CommandMode.HOLD and ep.sent[3].mode == CommandMode.TORQUE
    # the rejected state never reached it; time is the cycle count (seq 3: 3 periods)
    assert ctrl.times == pytest.approx([0.0, 1e-3, 3e-3])


def test_a_forward_clock_jump_is_counted_and_time_stays_the_cycle_count() -> None:
    ctrl = StubController()
    ep = ListEndpoint([_at(0, 0), _at(1, 1_000_000), _at(2, 5_000_000_000), _at(3, 5_001_000_000)])
    loop = ControlLoop(ep, ctrl)
    loop.run(max_ticks=4)
    assert loop.summary.clock_jumps == 1 and ctrl.resets == 1
    assert ctrl.times == pytest.approx([0.0, 1e-3, 2e-3, 3e-3])


def test_lost_states_are_not_a_clock_jump() -> None:
    ctrl = StubController()
    ep = ListEndpoint([_at(0, 0), _at(1, 1_000_000), _at(40, 40_000_000)])
    loop = ControlLoop(ep, ctrl)
    loop.run(max_ticks=3)
    assert loop.summary.clock_jumps == 0
    assert ctrl.times == pytest.approx([0.0, 1e-3, 40e-3])
    assert ctrl.dts == pytest.approx([1e-3, 1e-3, 39e-3])  # the gap integrated once
    assert ctrl.restarts == 1 and loop.summary.filter_restarts == 1  # 39 > 5 lost cycles


def test_a_short_gap_is_integrated_without_restarting_the_filters() -> None:
    ctrl = StubController()
    loop = ControlLoop(ListEndpoint([_at(0, 0), _at(1, 1_000_000), _at(4, 4_000_000)]), ctrl)
    loop.run(max_ticks=3)
    assert ctrl.dts == pytest.approx([1e-3, 1e-3, 3e-3]) and ctrl.restarts == 0


class PeriodEndpoint(ListEndpoint):
    """A robot with its own cycle (in every state it sends) and optionally the gravity it adds."""

    def __init__(self, states, period_ns, gravity=None) -> None:
        super().__init__(states)
        self.period_ns = period_ns
        self.gravity = gravity

    def read(self, timeout_s):
        state = super().read(timeout_s)
        return None if state is None else dataclasses.replace(state, period_ns=self.period_ns)

    def robot_gravity(self):
        return self.gravity


@pytest.mark.parametrize("period_ms", [2, 5, 100])
def test_time_and_dt_follow_the_robots_period(period_ms) -> None:
    ctrl = StubController()
    p = period_ms * 1_000_000
    loop = ControlLoop(PeriodEndpoint([_at(k, k * p) for k in range(4)], p), ctrl)
    loop.run(max_ticks=4)
    assert ctrl.times == pytest.approx([0.0, 1e-3 * period_ms, 2e-3 * period_ms, 3e-3 * period_ms])
    assert ctrl.dts == pytest.approx([1e-3 * period_ms] * 4)


def test_a_day_old_float32_clock_does_not_make_a_staircase() -> None:
    """A box up for 1e5 s: its float32 timestamp steps by 7.8 ms; the endpoint makes it strictly
    increasing; the controller's time still advances exactly one period per tick."""
    ctrl = StubController()
    stamps = [float(np.float32(1e5 + k * 1e-3)) for k in range(20)]
    t_ns, states = 0, []
    for k, ts in enumerate(stamps):
        t_ns = max(round(ts * 1e9), t_ns + 1)
        states.append(_at(k, t_ns))
    loop = ControlLoop(ListEndpoint(states), ctrl)
    loop.run(max_ticks=20)
    np.testing.assert_allclose(np.diff(ctrl.times), 1e-3, rtol=0, atol=1e-15)


@pytest.mark.parametrize("period_ns", [500_000, 200_000_000, 0])
def test_a_period_outside_1_to_100_ms_is_refused(period_ns) -> None:
    ctrl = StubController()
    ep = PeriodEndpoint([_at(k, (k + 1) * 1_000_000) for k in range(12)], period_ns)
    loop = ControlLoop(ep, ctrl)
    s = loop.run()
    assert s.stopped and "robot period" in s.reason and "[1, 100] ms" in s.reason
    assert ctrl.times == [] and all(c.mode == CommandMode.HOLD for c in ep.sent)
    assert s.gate["period"] == 10


def test_a_state_with_another_period_while_commanding_is_rejected() -> None:
    """One corrupt datagram claiming another cycle: held, counted, the session goes on."""

    class Switching(PeriodEndpoint):
        def read(self, timeout_s):
            self.period_ns = 7_000_000 if len(self.sent) == 2 else 1_000_000
            return super().read(timeout_s)

    ctrl = StubController()
    ep = Switching([_at(k, k * 1_000_000) for k in range(5)], 1_000_000)
    loop = ControlLoop(ep, ctrl)
    s = loop.run(max_ticks=5)
    assert s.gate["period"] == 1 and not s.stopped
    assert ep.sent[2].mode == CommandMode.HOLD and ep.sent[3].mode == CommandMode.TORQUE
    assert ctrl.times == pytest.approx([0.0, 1e-3, 3e-3, 4e-3])


def _bad(seq: int) -> JointState:
    q = Q0.copy()
    q[1] = 1e30
    return JointState(seq=seq, t_ns=seq * 1_000_000, q=q, dq=np.zeros(7))


def test_an_implausible_state_never_reaches_the_controller_and_is_held() -> None:
    ctrl = StubController()
    states = [_at(0, 0), _at(1, 1_000_000), _bad(2), _at(3, 3_000_000)]
    ep = ListEndpoint(states)
    loop = ControlLoop(ep, ctrl)
    s = loop.run(max_ticks=4)
    assert [c.mode for c in ep.sent] == [CommandMode.TORQUE] * 2 + [CommandMode.HOLD,
                                                                    CommandMode.TORQUE]
    assert ctrl.times == pytest.approx([0.0, 1e-3, 3e-3]) and ctrl.dts[-1] == pytest.approx(2e-3)
    assert s.gate["position"] == 1 and not s.stopped and ctrl.resets == 1


def test_ten_implausible_states_in_a_row_stop_naming_the_joint() -> None:
    ctrl = StubController()
    ep = ListEndpoint([_at(0, 0)] + [_bad(k) for k in range(1, 11)] + [_at(11, 11_000_000)])
    loop = ControlLoop(ep, ctrl)
    s = loop.run()
    assert s.stopped and s.gate["position"] == 10
    assert "A2 (joint 2)" in s.reason and "1e+30" in s.reason
    assert "controller" not in s.reason
    assert ep.sent[-1].mode == CommandMode.HOLD


def test_the_safety_chain_works_above_the_robots_gravity() -> None:
    """A non-finite controller torque with clamp: the command keeps the robot's gravity and
    damps (tau = g_robot - D dq), it does not drop the arm."""
    ctrl = StubController()
    ctrl.out = np.full(7, np.nan)
    g = np.array([0.0, 30.0, 0.5, -10.0, 0.2, 1.0, 0.0])
    dq = np.array([0.0, 0.05, 0.0, -0.05, 0.0, 0.0, 0.0])
    states = [JointState(seq=k, t_ns=k * 1_000_000, q=Q0, dq=dq, tau_msr=g) for k in range(3)]
    ep = PeriodEndpoint(states, 1_000_000, gravity=g)
    loop = ControlLoop(ep, ctrl, on_limit="clamp")
    loop.run(max_ticks=3)
    np.testing.assert_allclose(ep.sent[-1].tau, g - loop.safety.damping * dq)
    assert loop.summary.safety["nonfinite"] == 3


def test_without_robot_gravity_the_frame_is_the_nominal_gravity() -> None:
    from daemon.control.model import NominalModel

    ctrl = StubController()
    ctrl.out = np.full(7, np.nan)
    g = NominalModel().gravity(Q0)
    ep = ListEndpoint([JointState(seq=k, t_ns=k * 1_000_000, q=Q0, dq=np.zeros(7), tau_msr=g)
                       for k in range(2)])  # the robot holds the arm: tau_msr = g
    loop = ControlLoop(ep, ctrl, on_limit="clamp")
    loop.run(max_ticks=2)
    np.testing.assert_allclose(ep.sent[-1].tau, np.clip(g, -TAU_MAX, TAU_MAX), atol=1e-9)


class GapEndpoint(ListEndpoint):
    """A None in the list is a read that times out (a watchdog fault)."""

    def read(self, timeout_s):
        return self.states.pop(0) if self.states else None


def test_a_restarted_robot_is_served_after_a_watchdog_fault() -> None:
    ctrl = StubController()
    states = [_at(500, 500_000_000), _at(501, 501_000_000), None, _at(0, 0), _at(1, 1_000_000)]
    ep = GapEndpoint(states)
    loop = ControlLoop(ep, ctrl, watchdog_s=0.001)
    loop.run(max_ticks=4)
    assert loop.summary.stale == 0 and loop.summary.clock_backward == 0
    assert [c.mode for c in ep.sent] == [CommandMode.TORQUE] * 4
    assert ctrl.resets == 2 and ctrl.times == pytest.approx([0.0, 1e-3, 0.0, 1e-3])


def test_lifecycle_follows_the_session() -> None:
    ctrl = StubController()
    states = [_state(0, SessionState.MON), _state(1), _state(2, SessionState.MON)]
    loop = ControlLoop(ListEndpoint(states), ctrl)
    assert loop.lifecycle.state.value == "inactive"  # configured: states read, zero torque
    loop.tick(states[0])
    assert loop.lifecycle.state.value == "inactive"
    loop.tick(states[1])
    assert loop.lifecycle.state.value == "active"
    loop.tick(states[2])
    assert loop.lifecycle.state.value == "inactive"
    loop.finalize()
    assert loop.lifecycle.state.value == "finalized"
    from daemon.errors import LifecycleError

    with pytest.raises(LifecycleError):
        loop.run(max_ticks=1)


def test_an_error_ending_the_loop_finalizes_it() -> None:
    loop = ControlLoop(ListEndpoint([]), StubController(), watchdog_s=0.001, watchdog_limit=2)
    with pytest.raises(WatchdogTimeout):
        loop.run()
    assert loop.lifecycle.state.value == "finalized"


def test_a_controller_stuck_on_non_finite_torque_stops_even_with_clamp() -> None:
    ctrl = StubController()
    ctrl.out = np.array([0.0, 0.0, np.inf, 0.0, 0.0, 0.0, 0.0])
    ep = ListEndpoint([_state(k) for k in range(15)])
    loop = ControlLoop(ep, ctrl, on_limit="clamp")
    s = loop.run()
    assert s.stopped and "not finite on E1 (joint 3)" in s.reason
    assert s.commanded == 9 and ep.sent[-1].mode == CommandMode.HOLD


def test_a_corrupt_sequence_number_is_rejected_and_does_not_make_the_rest_stale() -> None:
    """seq + 20000 while the clock advanced 1 ms: a corrupt counter, not 20 s of lost cycles."""
    ctrl = StubController()
    states = [_at(0, 0), _at(1, 1_000_000), _at(20001, 2_000_000), _at(2, 2_000_000),
              _at(3, 3_000_000)]
    ep = ListEndpoint(states)
    loop = ControlLoop(ep, ctrl)
    s = loop.run(max_ticks=5)
    assert s.gate["sequence"] == 1 and s.stale == 0 and not s.stopped
    assert [c.mode for c in ep.sent] == [CommandMode.TORQUE] * 2 + [CommandMode.HOLD] + [
        CommandMode.TORQUE] * 2
    assert ctrl.times == pytest.approx([0.0, 1e-3, 2e-3, 3e-3])
    assert max(ctrl.dts) == pytest.approx(1e-3)


def test_a_gap_longer_than_the_bridge_restarts_the_controller_cleanly() -> None:
    ctrl = StubController()
    ep = ListEndpoint([_at(0, 0), _at(1, 1_000_000), _at(300, 300_000_000)])
    loop = ControlLoop(ep, ctrl)
    s = loop.run(max_ticks=3)
    assert s.reentries == 1 and ctrl.resets == 2
    assert ctrl.times == pytest.approx([0.0, 1e-3, 0.0])


def test_after_a_hold_in_cmd_the_next_tick_takes_no_filter_sample() -> None:
    ctrl = StubController()
    ep = ListEndpoint([_at(0, 0), _at(1, 1_000_000), _bad(2), _at(3, 3_000_000),
                       _at(4, 4_000_000)])
    loop = ControlLoop(ep, ctrl)
    loop.run(max_ticks=5)
    assert ctrl.skips == 1 and ctrl.restarts == 0


def test_failures_in_a_row_do_not_carry_over_into_the_next_cmd_episode() -> None:
    ctrl = StubController()
    states = [_at(0, 0)] + [_bad(k) for k in range(1, 10)]
    states += [JointState(seq=10, t_ns=10_000_000, q=Q0, dq=np.zeros(7),
                          state=SessionState.MON)]
    states += [_at(11, 11_000_000), _bad(12), _at(13, 13_000_000)]
    loop = ControlLoop(ListEndpoint(states), ctrl)
    s = loop.run(max_ticks=len(states))
    assert not s.stopped and s.gate["position"] == 10


def test_an_absurd_gravity_from_the_robot_is_rejected() -> None:
    ctrl = StubController()
    g = np.zeros(7)
    g[1] = 1e30
    ep = PeriodEndpoint([_at(k, k * 1_000_000) for k in range(3)], 1_000_000, gravity=g)
    loop = ControlLoop(ep, ctrl)
    s = loop.run(max_ticks=3)
    assert s.gate["gravity"] == 3 and ctrl.times == []
    assert all(c.mode == CommandMode.HOLD for c in ep.sent)
