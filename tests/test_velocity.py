"""daemon.endpoints.fri_velocity: backward difference + first-order low-pass, on closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.endpoints.fri_velocity import VelocityEstimator
from protocol.robot import N_JOINTS

DT = 1e-3


def run(est: VelocityEstimator, q: np.ndarray, seq0: int = 0) -> np.ndarray:
    """Estimates for the rows of q (n, 7), consecutive sequence numbers from seq0."""
    return np.array([est.update((seq0 + k) & 0xFFFF, row) for k, row in enumerate(q)])


def sinusoid(n: int, amp: np.ndarray, omega: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) * DT
    return t, amp * np.sin(omega * t)[:, None]


def test_delay_and_error_on_a_sinusoid_match_the_closed_form() -> None:
    est = VelocityEstimator(cutoff_hz=100.0, period_s=DT)
    amp = np.linspace(0.1, 0.7, N_JOINTS)
    omega = 2 * math.pi * 2.0  # 2 Hz, well below the cutoff
    t, q = sinusoid(4000, amp, omega)
    dq = run(est, q)[500:]  # past the start-up transient
    t = t[500:]
    # The oracle delay: dt/2 (backward difference) + 1/(2 pi f_c) (first-order low-pass).
    delay = DT / 2 + 1 / (2 * math.pi * 100.0)
    assert est.delay_s == pytest.approx(delay, rel=1e-12)
    delayed = amp * omega * np.cos(omega * (t - delay))[:, None]
    assert np.max(np.abs(dq - delayed)) < 1e-3 * np.max(amp * omega)
    # The same estimate against the undelayed truth is off by about omega * delay.
    truth = amp * omega * np.cos(omega * t)[:, None]
    assert np.max(np.abs(dq - truth)) > 0.5 * omega * delay * np.max(amp * omega)
    # The delay that best explains the estimate is the predicted one.
    grid = np.arange(0.0, 5e-3, 2e-5)
    err = [np.abs(dq - amp * omega * np.cos(omega * (t - d))[:, None]).max() for d in grid]
    assert abs(grid[int(np.argmin(err))] - delay) < 5e-5


def test_white_position_noise_gives_the_predicted_velocity_noise() -> None:
    rng = np.random.default_rng(7)
    sigma = 1e-5
    est = VelocityEstimator(cutoff_hz=100.0)
    dq = run(est, sigma * rng.standard_normal((40_000, N_JOINTS)))[100:]
    assert np.std(dq) == pytest.approx(est.noise_gain * sigma, rel=0.05)
    assert est.noise_gain < math.sqrt(2) / DT / 3  # three times quieter than the raw difference


def test_lower_cutoff_is_quieter_and_slower() -> None:
    fast, slow = VelocityEstimator(100.0), VelocityEstimator(20.0)
    assert slow.noise_gain < fast.noise_gain
    assert slow.delay_s > fast.delay_s


def test_constant_position_gives_exactly_zero() -> None:
    q = np.tile(np.linspace(-1.0, 1.0, N_JOINTS), (50, 1))
    dq = run(VelocityEstimator(), q)
    assert np.all(dq == 0.0)


def test_ramp_is_exact_from_the_second_sample() -> None:
    v = np.linspace(-0.5, 0.5, N_JOINTS)
    q = 0.3 + np.arange(30)[:, None] * DT * v
    dq = run(VelocityEstimator(), q)
    np.testing.assert_array_equal(dq[0], 0.0)  # one sample: no velocity yet
    np.testing.assert_allclose(dq[1:], np.tile(v, (29, 1)), atol=1e-9)


def test_gap_restarts_from_the_mean_velocity_over_the_gap() -> None:
    est = VelocityEstimator()
    v1, v2 = np.full(N_JOINTS, 0.4), np.full(N_JOINTS, -0.2)
    q = np.arange(50)[:, None] * DT * v1
    run(est, q)
    q_last = q[-1]
    q_after = q_last + 3 * DT * v2  # seq 49 -> 52: two samples lost
    dq = est.update(52, q_after)
    np.testing.assert_allclose(dq, v2, atol=1e-9)  # nothing left of v1
    assert est.gaps == 1
    np.testing.assert_allclose(est.update(53, q_after + DT * v2), v2, atol=1e-9)


def test_long_gap_restarts_from_zero() -> None:
    est = VelocityEstimator(max_gap=5)
    v = np.full(N_JOINTS, 0.4)
    run(est, np.arange(20)[:, None] * DT * v)
    np.testing.assert_array_equal(est.update(19 + 6, np.full(N_JOINTS, 1.0)), 0.0)
    assert est.gaps == 1
    np.testing.assert_allclose(est.update(26, 1.0 + DT * v), v, atol=1e-9)


def test_sequence_wraps_at_16_bits_without_a_gap() -> None:
    est = VelocityEstimator()
    v = np.full(N_JOINTS, 0.1)
    dq = run(est, np.arange(10)[:, None] * DT * v, seq0=65530)
    assert est.gaps == 0
    np.testing.assert_allclose(dq[-1], v, atol=1e-9)


def test_repeated_or_older_sample_leaves_the_estimate_unchanged() -> None:
    est = VelocityEstimator()
    v = np.full(N_JOINTS, 0.3)
    dq = run(est, np.arange(10)[:, None] * DT * v)[-1]
    np.testing.assert_array_equal(est.update(9, np.full(N_JOINTS, 5.0)), dq)
    np.testing.assert_array_equal(est.update(3, np.full(N_JOINTS, 5.0)), dq)
    assert est.gaps == 0


def test_reset_and_period_change_forget_the_state() -> None:
    est = VelocityEstimator()
    run(est, np.arange(10)[:, None] * DT * np.full(N_JOINTS, 0.3))
    est.reset()
    np.testing.assert_array_equal(est.update(10, np.ones(N_JOINTS)), 0.0)
    est.update(11, np.ones(N_JOINTS) + 0.001)
    est.set_period(2e-3)
    np.testing.assert_array_equal(est.update(12, np.ones(N_JOINTS)), 0.0)


def test_estimate_is_read_only() -> None:
    dq = VelocityEstimator().update(0, np.zeros(N_JOINTS))
    with pytest.raises(ValueError):
        dq[0] = 1.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"cutoff_hz": 0.0}, "cutoff_hz"),
        ({"cutoff_hz": math.nan}, "cutoff_hz"),
        ({"period_s": -1e-3}, "period_s"),
        ({"max_gap": 0}, "max_gap"),
    ],
)
def test_bad_parameters_are_rejected(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        VelocityEstimator(**kwargs)
