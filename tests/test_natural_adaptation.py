"""Natural adaptation (eq. 6): positive definiteness, accuracy of the step, Delta D_M."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from daemon.control.natural import MAX_LOG_STEP, NaturalAdaptation, exp_step
from daemon.control.pseudo_inertia import l_to_L, parameters, pseudo_distance, pseudo_inertia


def _expm_oracle(x: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(x)
    return (v * np.exp(w)[..., None, :]) @ np.swapaxes(v, -1, -2)


def test_exp_step_matches_eigendecomposition(rng) -> None:
    x = rng.normal(size=(7, 4, 4))
    x = x + np.swapaxes(x, -1, -2)
    for scale in (1e-7, 1e-4, 1e-2, 0.05, 0.25):  # series path and exact path (|X| > 0.25)
        assert np.abs(np.linalg.eigvalsh(scale * x)).max() < MAX_LOG_STEP
        e, _ = exp_step(scale * x)
        ref = _expm_oracle(scale * x)
        assert np.abs(e - ref).max() <= 1e-13 * np.abs(ref).max()


def test_absurd_steps_are_clipped_to_a_finite_nonsingular_factor(rng) -> None:
    x = rng.normal(size=(3, 4, 4)) * 1e8
    e, d_m = exp_step(x + np.swapaxes(x, -1, -2))
    w = np.linalg.eigvalsh(e)
    assert np.all(np.isfinite(e)) and np.isfinite(d_m)
    assert w.min() >= np.exp(-MAX_LOG_STEP) * (1 - 1e-9)
    assert w.max() <= np.exp(MAX_LOG_STEP) * (1 + 1e-9)


@given(
    arrays(float, 70, elements=st.floats(-1e6, 1e6, allow_nan=False)),
    st.floats(1e-4, 50.0),
)
def test_estimates_stay_positive_definite_under_adversarial_updates(l, gamma_dt) -> None:
    from daemon.control.model import NominalModel

    pi0 = NominalModel().pi_nominal
    na = NaturalAdaptation(pi0, np.ones(7, dtype=bool), gamma=gamma_dt, dt=1.0)
    for k in range(5):
        na.step(l * (-1.0) ** k)
        P = na.pseudo_inertias()
        assert np.all(np.isfinite(P))
        assert np.all(np.linalg.eigvalsh(P) > 0)
        np.linalg.cholesky(P)  # raises if any Pi_hat_i is not positive definite


def test_small_step_follows_the_continuous_law(nominal, rng) -> None:
    pi0 = nominal.pi_nominal
    gamma, dt = 0.3, 1e-3
    na = NaturalAdaptation(pi0, np.ones(7, dtype=bool), gamma, dt)
    l = rng.normal(size=70)
    P = pseudo_inertia(pi0.reshape(7, 10))
    L = l_to_L(l.reshape(7, 10))
    expected = P - gamma * dt * P @ L @ P  # Euler step of eq. 6
    na.step(l)
    err = np.abs(na.pseudo_inertias() - expected).max()
    step = np.abs(gamma * dt * P @ L @ P).max()
    assert err < 1e-3 * step  # second order in the step


def test_step_distance_equals_pseudo_distance(nominal, rng) -> None:
    na = NaturalAdaptation(nominal.pi_nominal, np.ones(7, dtype=bool), 0.3, 1e-3)
    for scale in (1e1, 1e3, 1e4):
        before = na.pi_hat.copy()
        d = na.step(scale * rng.normal(size=70))
        ref = pseudo_distance(before.reshape(7, 10), na.pi_hat.reshape(7, 10)).sum()
        assert abs(d - ref) <= 1e-6 * ref


def test_masked_links_keep_their_estimate(nominal, rng) -> None:
    mask = np.zeros(7, dtype=bool)
    mask[6] = True
    na = NaturalAdaptation(nominal.pi_nominal, mask, 0.3, 1e-3)
    na.step(rng.normal(size=70) * 100)
    np.testing.assert_array_equal(na.pi_hat[:60], nominal.pi_nominal[:60])
    assert np.abs(na.pi_hat[60:] - nominal.pi_nominal[60:]).max() > 0


def test_descent_direction_reduces_pseudo_distance_to_target(nominal) -> None:
    """With l = -(grad of D_M w.r.t. pi_hat) the law moves pi_hat toward the target."""
    target = nominal.pi_nominal.copy()
    start = target * 0.5
    na = NaturalAdaptation(start, np.ones(7, dtype=bool), 1.0, 1e-2)
    d0 = pseudo_distance(target.reshape(7, 10), na.pi_hat.reshape(7, 10)).sum()
    for _ in range(200):
        P_hat = na.pseudo_inertias()
        P = pseudo_inertia(target.reshape(7, 10))
        # tr(L dPi) = pi~^T l: choose L = Pi_hat^-1 - Pi_hat^-1 Pi Pi_hat^-1 (gradient of D_M)
        inv = np.linalg.inv(P_hat)
        grad = inv - inv @ P @ inv
        na.F = na.F  # keep API; feed through l: l is phi-dual of grad
        l = _dual(grad)
        na.step(l)
    d1 = pseudo_distance(target.reshape(7, 10), na.pi_hat.reshape(7, 10)).sum()
    assert d1 < 0.1 * d0


def _dual(G: np.ndarray) -> np.ndarray:
    """l with l_to_L(l) = G (G symmetric), solved column by column from the linear map."""
    basis = l_to_L(np.eye(10)).reshape(10, 16)
    sol, *_ = np.linalg.lstsq(basis.T, G.reshape(G.shape[0], 16).T, rcond=None)
    return sol.T.reshape(-1)


def test_initial_estimate_must_be_physically_consistent(nominal) -> None:
    bad = nominal.pi_nominal.copy()
    bad[60] = -1.0
    try:
        NaturalAdaptation(bad, np.ones(7, dtype=bool), 0.3, 1e-3)
    except ValueError as e:
        assert "link 7" in str(e)
    else:
        raise AssertionError("accepted a negative mass")


def test_parameters_of_pseudo_inertias_are_consistent(nominal, rng) -> None:
    na = NaturalAdaptation(nominal.pi_nominal, np.ones(7, dtype=bool), 0.3, 1e-3)
    na.step(rng.normal(size=70) * 1e3)
    np.testing.assert_allclose(parameters(na.pseudo_inertias()).reshape(-1), na.pi_hat)


def test_one_adapted_link_steps_like_the_batched_form(nominal, rng) -> None:
    """The plain 4x4 path (one adapted link) agrees with the batched path on that link."""
    one = np.zeros(7, dtype=bool)
    one[6] = True
    single = NaturalAdaptation(nominal.pi_nominal, one, 0.3, 1e-3)
    batched = NaturalAdaptation(nominal.pi_nominal, np.ones(7, dtype=bool), 0.3, 1e-3)
    for scale in (1e1, 1e3, 1e4, 1e5):  # 1e5: |X| > 0.25, the eigendecomposition path
        l = np.zeros(70)
        l[60:] = scale * rng.normal(size=10)  # other links: L = 0, so their step is exp(0) = I
        d_single, d_batched = single.step(l), batched.step(l)
        assert abs(d_single - d_batched) <= 1e-12 * abs(d_batched)
        np.testing.assert_allclose(single.pi_hat, batched.pi_hat, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(single.pseudo_inertias()[0], batched.pseudo_inertias()[6],
                                   rtol=1e-13, atol=1e-15)


def _sqrtm(p: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(p)
    return (v * np.sqrt(w)[..., None, :]) @ np.swapaxes(v, -1, -2)


@pytest.mark.parametrize("links", [[6], [0, 3, 6]])
def test_step_takes_the_dt_of_the_tick(nominal, rng, links) -> None:
    """Pi <- Pi^1/2 exp(-gamma dt Pi^1/2 L Pi^1/2) Pi^1/2 for the dt given to step (closed form
    by eigendecomposition); None keeps the last dt."""
    mask = np.zeros(7, dtype=bool)
    mask[links] = True
    gamma = 0.3
    na = NaturalAdaptation(nominal.pi_nominal, mask, gamma, 1e-3)
    for dt in (5e-3, None, 2e-3):
        l = rng.normal(size=70) * 50.0
        P = na.pseudo_inertias()
        S = _sqrtm(P)
        L = l_to_L(l.reshape(7, 10)[links])
        expected = S @ _expm_oracle(-gamma * (dt or 5e-3) * S @ L @ S) @ S
        na.step(l, dt)
        np.testing.assert_allclose(na.pseudo_inertias(), expected, rtol=1e-10, atol=1e-14)
    assert na.dt == 2e-3


def test_two_half_steps_agree_with_one_step_to_second_order(nominal, rng) -> None:
    """With l held, one step of dt and two of dt/2 differ by O(dt^2) (the step is first-order
    exact), and both approach the exact solution (Pi0^-1 + gamma t L)^-1 of eq. 6."""
    mask = np.zeros(7, dtype=bool)
    mask[6] = True
    l = rng.normal(size=70) * 50.0
    gamma, dt = 0.3, 4e-3
    P0 = pseudo_inertia(nominal.pi_nominal.reshape(7, 10)[6])
    L = l_to_L(l.reshape(7, 10)[6])
    exact = np.linalg.inv(np.linalg.inv(P0) + gamma * dt * L)
    one = NaturalAdaptation(nominal.pi_nominal, mask, gamma, 1e-3)
    two = NaturalAdaptation(nominal.pi_nominal, mask, gamma, 1e-3)
    one.step(l.copy(), dt)
    two.step(l.copy(), dt / 2)
    two.step(l.copy())
    change = np.abs(exact - P0).max()
    err_one = np.abs(one.pseudo_inertias()[0] - exact).max()
    err_two = np.abs(two.pseudo_inertias()[0] - exact).max()
    assert err_one < 1e-2 * change and err_two < 0.6 * err_one  # first order: halves the error


def test_bad_dt_is_refused(nominal) -> None:
    na = NaturalAdaptation(nominal.pi_nominal, np.ones(7, dtype=bool), 0.3, 1e-3)
    with pytest.raises(ValueError, match="dt"):
        na.set_dt(-1.0)
