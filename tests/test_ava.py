"""AVA/eAVA (eqs. 8-12, 14, 16-19, 31) against closed forms and finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.control.ava import Blending, GlobalAction, uncertainty
from daemon.control.tuning import tune

N = 7
TUNED = tune(0.3, 0.07, 0.7, 0.15**2, 5.0)


def _blending(a: float = 0.21, constant: bool = False, vg: GlobalAction | None = None,
              sigma0: float = 0.02, floor: float = 0.0, dt: float = 1e-3) -> Blending:
    return Blending(
        sigma_bar=np.full(N, TUNED.sigma_bar), K=np.full(N, 10.0), K_sl=np.full(N, 5.0),
        K_sh=np.full(N, TUNED.k_sigma_high), a=np.full(N, a),
        v_g=vg or GlobalAction(np.full(N, 1.0)), T_psi=1 / 3.14, dt=dt, sigma0=sigma0,
        sigma_floor=floor, constant=constant,
    )


def test_weights_are_the_gaussians_of_eqs_10_11_16_17() -> None:
    b = _blending(a=0.2)
    b.psi_star = 0.03
    q = np.linspace(-0.3, 0.3, N)
    b.reference(q, np.zeros(N), np.zeros(N), np.zeros(N), psi=0.03)
    sb2, s2 = TUNED.sigma_bar**2, 0.02**2
    np.testing.assert_allclose(b.E, np.exp(-q**2 / (2 * (sb2 + s2))))
    np.testing.assert_allclose(b.E_star, np.exp(-q**2 / (2 * (sb2 + s2 + 0.2 * 0.03))))
    assert np.all(b.E_star >= b.E)


def test_without_uncertainty_eava_reduces_to_ava() -> None:
    b1, b2 = _blending(a=0.21), _blending(a=0.0)
    q = np.full(N, 0.1)
    r1 = b1.reference(q, np.ones(N), np.zeros(N), np.zeros(N), psi=0.0)
    r2 = b2.reference(q, np.ones(N), np.zeros(N), np.zeros(N), psi=0.0)
    np.testing.assert_allclose(r1[0], r2[0])
    np.testing.assert_allclose(r1[1], r2[1])


def test_reference_acceleration_is_the_time_derivative_of_reference_velocity() -> None:
    """Eq. 14 with eq. 31: ddq_r = d/dt dq_r along a trajectory with sigma and psi* moving."""
    dt = 1e-6
    vg = GlobalAction(np.full(N, 2.0), tau_bar=np.full(N, 0.3), K_g_bar=np.full(N, 0.2))
    b = _blending(a=0.21, vg=vg, sigma0=0.05, dt=dt)
    b.psi_star = 0.01

    def q_tilde(t: float) -> tuple[np.ndarray, np.ndarray]:
        w = np.arange(1, N + 1)
        return 0.12 * np.sin(w * t + 0.3), 0.12 * w * np.cos(w * t + 0.3)

    def qd(t: float):
        return 0.2 * np.cos(t) * np.ones(N), -0.2 * np.sin(t) * np.ones(N)

    def psi(t: float) -> float:
        return 0.05 + 0.02 * np.sin(3 * t)

    t0 = 0.4
    qt, dqt = q_tilde(t0)
    dq_d, ddq_d = qd(t0)
    state = (b.sigma.copy(), b.psi_star)
    dq_r0, ddq_r0 = b.reference(qt, dqt, dq_d, ddq_d, psi(t0))
    b.advance(psi(t0))
    qt1, dqt1 = q_tilde(t0 + dt)
    dq_d1, ddq_d1 = qd(t0 + dt)
    dq_r1, _ = b.reference(qt1, dqt1, dq_d1, ddq_d1, psi(t0 + dt))
    fd = (dq_r1 - dq_r0) / dt
    np.testing.assert_allclose(ddq_r0, fd, rtol=1e-4, atol=1e-4)
    assert not np.allclose(state[0], b.sigma)  # sigma actually moved


def test_sigma_grows_while_error_is_large_and_decays_when_small() -> None:
    b = _blending(sigma0=0.01)
    big = np.full(N, 0.3)  # E << nu
    for _ in range(200):
        b.reference(big, np.zeros(N), np.zeros(N), np.zeros(N), 0.0)
        b.advance(0.0)
    assert np.all(b.sigma > 0.01 * np.exp(0.2 * (5 - 16.7 * 0.01)))
    grown = b.sigma.copy()
    for _ in range(200):
        b.reference(np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N), 0.0)
        b.advance(0.0)
    # E = 1: d/dt sigma = (K_l - K_h) sigma -> exponential decay, closed form
    np.testing.assert_allclose(b.sigma, grown * np.exp(0.2 * (5 - TUNED.k_sigma_high)), rtol=1e-9)


def test_sigma_floor_keeps_sigma_from_vanishing() -> None:
    b = _blending(sigma0=0.01, floor=1e-3)
    for _ in range(3000):
        b.reference(np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N), 0.0)
        b.advance(0.0)
    np.testing.assert_allclose(b.sigma, 1e-3)


def test_psi_star_is_first_order_filter_of_psi() -> None:
    b = _blending()
    for _ in range(1000):
        b.advance(0.5)
    np.testing.assert_allclose(b.psi_star, 0.5 * (1 - np.exp(-1.0 * 3.14)), rtol=1e-9)


def test_constant_gains_ca_reference() -> None:
    b = _blending(constant=True)
    q, dq = np.full(N, 0.3), np.full(N, 0.1)
    dq_r, ddq_r = b.reference(q, dq, np.ones(N), np.zeros(N), 1.0)
    np.testing.assert_allclose(dq_r, 1 - 10 * q)
    np.testing.assert_allclose(ddq_r, -10 * dq)


def test_global_action_satisfies_assumption_2() -> None:
    vg = GlobalAction(np.full(N, 2.0), tau_bar=np.full(N, 0.3), K_g_bar=np.full(N, 0.2))
    q = np.linspace(-3, 3, N)
    v, slope = vg.value_and_slope(q)
    assert np.all(q * v <= 0)
    assert np.all(slope <= -0.2 + 1e-12)
    h = 1e-7
    np.testing.assert_allclose(slope, (vg.value_and_slope(q + h)[0] - vg.value_and_slope(q - h)[0])
                               / (2 * h), rtol=1e-6)


def test_uncertainty_measure_eq_19() -> None:
    yt, y = np.full(N, 1.0), np.full(N, 2.0)
    Q = np.ones(N)
    assert uncertainty(yt, y, Q, 1.0) == pytest.approx(7.0 / (28.0 + 1.0))
    assert uncertainty(np.zeros(N), y, Q, 1.0) == 0.0


@pytest.mark.parametrize("with_reference", [True, False])
def test_advance_takes_the_exact_step_of_eq_12(with_reference: bool) -> None:
    """sigma <- max(sigma exp(dt (K_sl - E K_sh)), floor) with the E of the last reference() (or
    the held E when advance runs alone)."""
    b = _blending(sigma0=0.01, floor=0.009, dt=0.05)
    q = np.linspace(0.0, 0.3, N)  # E from 1 (sigma decays) to << 5 / K_sh (sigma grows)
    if with_reference:
        b.reference(q, np.ones(N), np.zeros(N), np.zeros(N), psi=0.02)
    E, sigma = b.E.copy(), b.sigma.copy()
    b.advance(0.02)
    expected = np.maximum(sigma * np.exp(0.05 * (5.0 - E * TUNED.k_sigma_high)), 0.009)
    np.testing.assert_allclose(b.sigma, expected, rtol=1e-14)
    if with_reference:
        assert np.any(b.sigma > 0.01) and np.any(b.sigma == 0.009)  # grown, and floored


def test_psi_star_one_step_of_2dt_equals_two_of_dt() -> None:
    """(18) with psi held: beta(2 dt) = beta(dt)^2, so the step is exact for any dt."""
    one, two = _blending(), _blending()
    for b in (one, two):
        b.psi_star = 0.1
    one.advance(0.7, dt=4e-3)
    two.advance(0.7, dt=2e-3)
    two.advance(0.7)  # None keeps the last dt
    assert one.psi_star == pytest.approx(two.psi_star, rel=1e-14)
    assert one.psi_star == pytest.approx(0.7 + (0.1 - 0.7) * np.exp(-4e-3 * 3.14), rel=1e-14)
    assert one.beta == pytest.approx(np.exp(-4e-3 * 3.14), rel=1e-15)


@pytest.mark.parametrize("with_reference", [True, False])
def test_sigma_step_follows_the_tick_dt(with_reference: bool) -> None:
    """(12) with E held: sigma exp(dt r) for the dt of the tick; one step of 2 dt equals two of
    dt (advance alone holds E)."""
    b = _blending(sigma0=0.01, dt=1e-3)
    q = np.linspace(0.0, 0.3, N)
    if with_reference:
        b.reference(q, np.ones(N), np.zeros(N), np.zeros(N), psi=0.02, dt=7e-3)
    E, sigma = b.E.copy(), b.sigma.copy()
    b.advance(0.02, dt=7e-3)
    r = 5.0 - E * TUNED.k_sigma_high
    np.testing.assert_allclose(b.sigma, sigma * np.exp(7e-3 * r), rtol=1e-14)
    held = _blending(sigma0=0.01, dt=1e-3)
    held.E = E
    held.sigma = sigma.copy()
    held.advance(0.02, dt=3.5e-3)
    held.advance(0.02, dt=3.5e-3)
    np.testing.assert_allclose(held.sigma, b.sigma, rtol=1e-14)


def test_advance_with_another_dt_than_reference_takes_its_own_step() -> None:
    b = _blending(sigma0=0.01)
    q = np.linspace(0.0, 0.3, N)
    b.reference(q, np.ones(N), np.zeros(N), np.zeros(N), psi=0.0, dt=1e-3)
    E, sigma = b.E.copy(), b.sigma.copy()
    b.advance(0.0, dt=5e-3)
    np.testing.assert_allclose(b.sigma, sigma * np.exp(5e-3 * (5.0 - E * TUNED.k_sigma_high)),
                               rtol=1e-14)


def test_bad_dt_is_refused() -> None:
    with pytest.raises(ValueError, match="dt"):
        _blending().set_dt(0.0)
