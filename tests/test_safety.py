"""Safety chain: each stage on closed-form cases, the chain against the stage composition, and
the invariant that whatever goes in, a finite torque within the limits comes out."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from daemon.errors import ConfigError, SafetyViolation
from daemon.safety import (
    SafetyChain,
    SafetyCounters,
    SafetyFlag,
    clamp,
    damped_fallback,
    envelope_guard,
    finite_check,
    rate_limit,
)
from protocol.robot import DT, N_JOINTS, limits

LIM = limits()
Z = np.zeros(N_JOINTS)
MID = 0.5 * (LIM.q_min + LIM.q_max)
SETTINGS = settings(derandomize=True, database=None, max_examples=200, deadline=None)

any_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e300, -1e300, np.nan, np.inf, -np.inf, 0.0]),
)
any_vec = arrays(np.float64, N_JOINTS, elements=any_float)
finite_vec = arrays(np.float64, N_JOINTS, elements=st.floats(-1e300, 1e300))
torque_vec = arrays(np.float64, N_JOINTS, elements=st.floats(-400.0, 400.0))
q_vec = arrays(np.float64, N_JOINTS, elements=st.floats(-3.5, 3.5))
dq_vec = arrays(np.float64, N_JOINTS, elements=st.floats(-5.0, 5.0))


def guard(tau, q, dq, margin=0.1, damping=2.0, speed_fraction=0.9):
    return envelope_guard(
        tau, q, dq, LIM.q_min, LIM.q_max, LIM.dq_max, margin, damping, speed_fraction
    )


def composed(chain: SafetyChain, tau, q, dq, prev, g=Z, max_delta=None):
    """The chain as the composition of the stage functions (the oracle for the fused loop), in
    the robot's torque frame: (total torque out, tau_add out)."""
    g = np.where(np.isfinite(g), g, 0.0)
    with np.errstate(invalid="ignore", over="ignore"):
        add = np.asarray(tau, dtype=float) - g
    t, zeroed = finite_check(add, q, dq, fallback=damped_fallback(dq, chain.damping))
    if zeroed and not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
        q, dq = MID, Z  # the chain skips the envelope on a non-finite state
    lim = (LIM.q_min, LIM.q_max, LIM.dq_max)
    t, _ = envelope_guard(t, q, dq, *lim, chain.margin, chain.damping, chain.speed_fraction)
    t, _ = rate_limit(t, prev, chain.max_delta if max_delta is None else max_delta)
    out = clamp(g + t, LIM.tau_max)[0]
    return out, out - g


# finite_check


def test_finite_check_passes_finite_torque_unchanged():
    tau = np.arange(7.0)
    out, flag = finite_check(tau)
    assert not flag
    np.testing.assert_array_equal(out, tau)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_finite_check_zeroes_whole_vector_on_one_non_finite_element(bad):
    tau = np.arange(7.0)
    tau[3] = bad
    out, flag = finite_check(tau)
    assert flag
    np.testing.assert_array_equal(out, Z)


def test_finite_check_zeroes_torque_on_non_finite_state():
    q = Z.copy()
    q[0] = np.nan
    out, flag = finite_check(np.ones(7), q, Z)
    assert flag
    np.testing.assert_array_equal(out, Z)


def test_finite_check_does_not_mutate_input():
    tau = np.full(7, np.nan)
    finite_check(tau)
    assert np.all(np.isnan(tau))


# clamp


def test_clamp_limits_each_element_and_counts():
    tau = LIM.tau_max * np.array([2.0, -2.0, 1.0, -1.0, 0.5, 0.0, -0.99])
    out, n = clamp(tau, LIM.tau_max)
    expected = LIM.tau_max * np.array([1.0, -1.0, 1.0, -1.0, 0.5, 0.0, -0.99])
    np.testing.assert_array_equal(out, expected)
    assert n == 2


def test_clamp_handles_huge_values():
    out, n = clamp(np.full(7, -1e300), LIM.tau_max)
    np.testing.assert_array_equal(out, -LIM.tau_max)
    assert n == 7


# rate_limit


def test_rate_limit_limits_step_to_max_delta():
    prev = np.full(7, 10.0)
    tau = np.array([20.0, 0.0, 10.5, 9.5, 11.0, 10.0, 1e300])
    out, n = rate_limit(tau, prev, 1.0)
    np.testing.assert_array_equal(out, [11.0, 9.0, 10.5, 9.5, 11.0, 10.0, 11.0])
    assert n == 3


def test_rate_limit_per_joint_delta():
    delta = np.arange(1.0, 8.0)
    out, n = rate_limit(np.full(7, 100.0), Z, delta)
    np.testing.assert_array_equal(out, delta)
    assert n == 7


# envelope_guard


def test_envelope_guard_passes_torque_inside_range_at_low_speed():
    tau = np.linspace(-50.0, 50.0, 7)
    out, n = guard(tau, MID, 0.5 * LIM.dq_max)
    np.testing.assert_array_equal(out, tau)
    assert n == 0


def test_envelope_guard_removes_torque_toward_upper_limit():
    q = LIM.q_max - 0.05
    out, n = guard(np.full(7, 30.0), q, Z)
    np.testing.assert_array_equal(out, Z)
    assert n == 7


def test_envelope_guard_keeps_torque_away_from_upper_limit():
    q = LIM.q_max - 0.05
    out, n = guard(np.full(7, -30.0), q, Z)
    np.testing.assert_array_equal(out, np.full(7, -30.0))
    assert n == 0


def test_envelope_guard_removes_torque_toward_lower_limit():
    q = LIM.q_min + 0.05
    out, _ = guard(np.full(7, -30.0), q, Z)
    np.testing.assert_array_equal(out, Z)
    out, _ = guard(np.full(7, 30.0), q, Z)
    np.testing.assert_array_equal(out, np.full(7, 30.0))


def test_envelope_guard_damps_motion_toward_limit_only():
    d = np.arange(1.0, 8.0)
    q = LIM.q_max - 0.05
    toward = np.full(7, 0.2)
    out, _ = guard(Z, q, toward, damping=d)
    np.testing.assert_allclose(out, -d * 0.2)
    out, _ = guard(Z, q, -toward, damping=d)
    np.testing.assert_array_equal(out, Z)
    out, _ = guard(Z, LIM.q_min + 0.05, -toward, damping=d)
    np.testing.assert_allclose(out, d * 0.2)


def test_envelope_guard_applies_beyond_the_limit():
    q = LIM.q_max + 0.2
    out, _ = guard(np.full(7, 30.0), q, np.full(7, 0.1), damping=3.0)
    np.testing.assert_allclose(out, np.full(7, -0.3))


def test_envelope_guard_margin_boundary():
    q = LIM.q_max - 0.1
    out, _ = guard(np.full(7, 5.0), q, Z, margin=0.1)
    np.testing.assert_array_equal(out, Z)
    out, _ = guard(np.full(7, 5.0), np.nextafter(q, -np.inf), Z, margin=0.1)
    np.testing.assert_array_equal(out, np.full(7, 5.0))


def test_envelope_guard_damps_overspeed_anywhere_in_range():
    dq = 0.95 * LIM.dq_max
    out, n = guard(np.full(7, 10.0), MID, dq, damping=2.0)
    np.testing.assert_allclose(out, 10.0 - 2.0 * dq)
    assert n == 7
    out, n = guard(np.full(7, 10.0), MID, -dq, damping=2.0)
    np.testing.assert_allclose(out, 10.0 + 2.0 * dq)
    out, n = guard(np.full(7, 10.0), MID, 0.85 * LIM.dq_max, damping=2.0)
    assert n == 0


# SafetyChain


def test_chain_defaults_come_from_robot_limits():
    chain = SafetyChain(LIM)
    np.testing.assert_array_equal(chain.tau_max, LIM.tau_max)
    np.testing.assert_allclose(chain.max_delta, 1000.0 * DT)
    np.testing.assert_allclose(chain.damping, 0.5 * LIM.tau_max / LIM.dq_max)


def test_chain_passes_small_torque_unchanged():
    chain = SafetyChain(LIM)
    tau = np.linspace(-0.5, 0.5, 7)
    out = chain.apply(tau, MID, Z)
    np.testing.assert_array_equal(out, tau)
    assert chain.last_flags == 0
    assert chain.counters == SafetyCounters()


def test_chain_output_is_read_only():
    out = SafetyChain(LIM).apply(Z, MID, Z)
    with pytest.raises(ValueError):
        out[0] = 1.0


def test_chain_ramps_with_rate_limit_and_counts():
    chain = SafetyChain(LIM, rate=2000.0)
    for k in range(1, 4):
        out = chain.apply(np.full(7, 30.0), MID, Z)
        np.testing.assert_allclose(out, np.full(7, 2.0 * k))
    assert chain.last_flags == SafetyFlag.RATE_LIMITED
    assert chain.counters.rate_limited == 21


def test_chain_clamps_last_even_from_a_prev_at_the_limit():
    chain = SafetyChain(LIM, rate=1e6)
    chain.reset(LIM.tau_max)
    out = chain.apply(np.full(7, 1e300), MID, Z)
    np.testing.assert_array_equal(out, LIM.tau_max)
    assert chain.last_flags & SafetyFlag.CLAMPED
    assert chain.counters.clamped == 7


def test_chain_zeroes_non_finite_torque_then_ramps_down():
    chain = SafetyChain(LIM)
    chain.reset(np.full(7, 10.0))
    tau = np.full(7, 5.0)
    tau[2] = np.nan
    out = chain.apply(tau, MID, Z)
    np.testing.assert_allclose(out, np.full(7, 9.0))
    assert chain.last_flags & SafetyFlag.NONFINITE
    assert chain.counters.nonfinite == 1


def test_chain_zeroes_torque_above_gravity_on_non_finite_state():
    chain = SafetyChain(LIM, rate=1e6)
    q = MID.copy()
    q[4] = np.inf
    out = chain.apply(np.full(7, 5.0), q, np.full(7, np.nan))
    np.testing.assert_array_equal(out, Z)
    assert chain.last_flags == SafetyFlag.NONFINITE


def test_non_finite_torque_keeps_gravity_and_damps_instead_of_dropping_the_arm():
    """The fallback is tau_add = -D dq: the total torque is the robot's gravity minus damping."""
    chain = SafetyChain(LIM, rate=1e6)
    g = np.array([0.0, 40.0, 1.0, -12.0, 0.5, 1.0, 0.0])
    dq = np.array([0.1, -0.2, 0.0, 0.3, 0.0, 0.0, -0.1])
    out = chain.apply(np.full(7, np.nan), MID, dq, g)
    np.testing.assert_allclose(out, g - chain.damping * dq)
    assert chain.last_flags & SafetyFlag.NONFINITE
    np.testing.assert_allclose(chain.tau_prev, -chain.damping * dq)


def test_envelope_removes_only_the_torque_above_gravity():
    """Near the upper limit a torque pushing on is cut to the robot's gravity, not to zero."""
    chain = SafetyChain(LIM, rate=1e6)
    q = MID.copy()
    q[1] = LIM.q_max[1] - 0.05
    g = np.full(7, 3.0)
    out = chain.apply(np.full(7, 10.0), q, Z, g)
    assert out[1] == pytest.approx(3.0)
    assert out[0] == pytest.approx(10.0)


def test_rate_limit_is_a_rate_over_the_tick_span():
    chain = SafetyChain(LIM, rate=1000.0)
    g = np.full(7, 20.0)
    out = chain.apply(np.full(7, 50.0), MID, Z, g, 5e-3)  # 5 Nm in 5 ms, above gravity
    np.testing.assert_allclose(out, g + 5.0)
    out = chain.apply(np.full(7, 50.0), MID, Z, g, 1e-3)
    np.testing.assert_allclose(out, g + 6.0)


def test_clamp_holds_on_the_total_torque():
    chain = SafetyChain(LIM, rate=1e6)
    g = 0.9 * LIM.tau_max
    out = chain.apply(2.0 * LIM.tau_max, MID, Z, g)
    np.testing.assert_array_equal(out, LIM.tau_max)
    np.testing.assert_allclose(chain.tau_prev, LIM.tau_max - g)


def test_chain_envelope_flag_and_counter():
    chain = SafetyChain(LIM, rate=1e6)
    q = MID.copy()
    q[1] = LIM.q_max[1]
    chain.apply(np.full(7, 5.0), q, Z)
    assert chain.last_flags == SafetyFlag.ENVELOPE
    assert chain.counters.envelope == 1


def test_chain_reset_sets_prev_and_clears_counters():
    chain = SafetyChain(LIM)
    counters = chain.counters
    chain.apply(np.full(7, np.nan), MID, Z)
    chain.reset(np.full(7, 20.0))
    np.testing.assert_array_equal(chain.tau_prev, np.full(7, 20.0))
    assert counters is chain.counters
    assert chain.counters == SafetyCounters()
    assert chain.last_flags == 0
    np.testing.assert_allclose(chain.apply(np.full(7, 25.0), MID, Z), np.full(7, 21.0))


def test_chain_reset_rejects_prev_beyond_limits():
    with pytest.raises(ConfigError) as e:
        SafetyChain(LIM).reset(2.0 * LIM.tau_max)
    assert e.value.field == "tau_prev"


@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros((7, 1)), np.zeros((2, 7))])
def test_chain_rejects_wrong_shape(bad):
    with pytest.raises(SafetyViolation, match="tau: shape"):
        SafetyChain(LIM).apply(bad, MID, Z)


def test_chain_accepts_lists_and_other_dtypes():
    chain = SafetyChain(LIM)
    out = chain.apply([0, 0, 0, 0, 0, 0, 1], MID.astype(np.float32), tuple(Z))
    np.testing.assert_array_equal(out, [0, 0, 0, 0, 0, 0, 1.0])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"rate": 0.0}, "rate"),
        ({"rate": np.full(7, np.inf)}, "rate"),
        ({"margin": -0.1}, "margin"),
        ({"margin": 2.5}, "margin"),
        ({"margin": np.zeros(3)}, "margin"),
        ({"damping": -1.0}, "damping"),
        ({"speed_fraction": 0.0}, "speed_fraction"),
        ({"speed_fraction": 1.5}, "speed_fraction"),
        ({"dt": 0.0}, "dt"),
    ],
)
def test_chain_rejects_bad_config_naming_the_field(kwargs, field):
    with pytest.raises(ConfigError) as e:
        SafetyChain(LIM, **kwargs)
    assert e.value.field == field
    assert f"config field '{field}'" in str(e.value)


@SETTINGS
@given(
    arrays(np.float64, N_JOINTS, elements=st.floats(-1.0, 1.0)),
    st.sampled_from([1000.0, 1e5, 1e300]),
    st.sampled_from([None, 0.0, 1e6]),
    st.lists(st.tuples(any_vec, any_vec, any_vec), min_size=1, max_size=8),
)
def test_chain_output_is_finite_and_within_limits_whatever_goes_in(prev, rate, damping, ticks):
    chain = SafetyChain(LIM, rate=rate, damping=damping)
    chain.reset(prev * LIM.tau_max)
    for tau, q, dq in ticks:
        out = chain.apply(tau, q, dq)
        assert np.all(np.isfinite(out))
        assert np.all(np.abs(out) <= LIM.tau_max)


@SETTINGS
@given(
    st.lists(
        st.tuples(
            st.one_of(torque_vec, finite_vec, any_vec),
            st.one_of(q_vec, any_vec),
            st.one_of(dq_vec, any_vec),
        ),
        min_size=1,
        max_size=6,
    )
)
def test_chain_equals_composition_of_stages(ticks):
    chain = SafetyChain(LIM, rate=50_000.0)
    prev = Z
    for tau, q, dq in ticks:
        expected, prev = composed(chain, tau, q, dq, prev)
        out = chain.apply(tau, q, dq)
        np.testing.assert_array_equal(out, expected)


@SETTINGS
@given(
    st.lists(
        st.tuples(
            st.one_of(torque_vec, any_vec),
            st.one_of(q_vec, any_vec),
            st.one_of(dq_vec, any_vec),
            torque_vec,
            st.sampled_from([1e-3, 2e-3, 5e-3, 0.1]),
        ),
        min_size=1,
        max_size=6,
    )
)
def test_chain_in_the_robot_frame_equals_composition_of_stages(ticks):
    """With the gravity the robot adds and a per-tick span: the stages act on tau - g."""
    chain = SafetyChain(LIM, rate=20_000.0)
    prev = Z
    for tau, q, dq, g, dt in ticks:
        expected, prev = composed(chain, tau, q, dq, prev, g, chain.rate * dt)
        out = chain.apply(tau, q, dq, g, dt)
        np.testing.assert_array_equal(out, expected)
