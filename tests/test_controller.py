"""The control law (eq. 13) and the four controllers, called with synthetic states."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from daemon.control.config import ControllerConfig
from daemon.control.controller import AdaptiveController
from daemon.control.trajectory import Trajectory
from daemon.errors import ConfigError

Q0 = np.array([0.0, 0.9, 0.0, -1.2, 0.0, 1.04, 0.0])
BASE = {"K": 10, "K_g": 1, "K_sigma_low": 5, "gamma": 0.3, "kappa": 0.05, "adapt_links": [7]}


def _dynamics(nominal, q: np.ndarray, dq: np.ndarray):
    """M, C (Christoffel), g from Pinocchio directly: the oracle."""
    m, d = nominal.model, nominal.model.createData()
    M = pin.crba(m, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    return M, pin.computeCoriolisMatrix(m, d, q, dq), pin.computeGeneralizedGravity(m, d, q)


def _ctrl(kind: str, **over) -> AdaptiveController:
    return AdaptiveController(ControllerConfig.from_dict({**BASE, **over}, kind),
                              Trajectory.regulation(Q0))


@pytest.mark.parametrize("kind", ["ca", "ava", "ca-ava", "ca-eava"])
def test_at_rest_on_target_the_torque_is_gravity(kind: str, nominal) -> None:
    c = _ctrl(kind)
    tau = c.step(0.0, Q0, np.zeros(7))
    g = pin.computeGeneralizedGravity(nominal.model, nominal.model.createData(), Q0)
    np.testing.assert_allclose(tau, g, atol=1e-9)


def test_control_law_matches_independent_dynamics(nominal, rng) -> None:
    """tau = M q''_r + C(q, q') q'_r + g - K M s with Pinocchio's CRBA, Coriolis matrix, gravity."""
    c = _ctrl("ca")  # constant gains: q'_r = -K q~, q''_r = -K q~'
    q = Q0 + rng.uniform(-0.1, 0.1, 7)
    dq = rng.uniform(-0.5, 0.5, 7)
    tau = c.step(0.0, q, dq)
    M, C, g = _dynamics(nominal, q, dq)
    dq_r, ddq_r = -10 * (q - Q0), -10 * dq
    s = dq - dq_r
    np.testing.assert_allclose(tau, M @ ddq_r + C @ dq_r + g - 10 * M @ s, atol=1e-9)
    np.testing.assert_allclose(c.diag.s, s)


def test_ava_does_not_adapt_and_ca_does() -> None:
    ava, ca = _ctrl("ava"), _ctrl("ca")
    q, dq = Q0 + 0.1, np.full(7, 0.2)
    for k in range(20):
        ava.step(k * 1e-3, q, dq)
        ca.step(k * 1e-3, q, dq)
    np.testing.assert_array_equal(ava.pi_hat, ava.pi0)
    assert np.abs(ca.pi_hat - ca.pi0).max() > 0
    np.testing.assert_array_equal(ca.pi_hat[:60], ca.pi0[:60])  # only link 7 adapts


def test_blending_weights_by_kind() -> None:
    q, dq = Q0 + 0.3, np.zeros(7)
    ca, eava = _ctrl("ca"), _ctrl("ca-eava")
    ca.step(0.0, q, dq)
    eava.step(0.0, q, dq)
    np.testing.assert_array_equal(ca.diag.E_star, 1.0)
    assert np.all(eava.diag.E_star < 0.01)  # |q~| = 0.3 >> sigma_bar
    assert eava.cfg.a[0] == pytest.approx(0.2148, abs=1e-4)
    assert _ctrl("ca-ava").cfg.a[0] == 0.0


def test_reset_restores_the_initial_estimate_and_states() -> None:
    c = _ctrl("ca-eava")
    for k in range(50):
        c.step(k * 1e-3, Q0 + 0.2, np.full(7, 0.1))
    c.reset()
    np.testing.assert_array_equal(c.pi_hat, c.pi0)
    np.testing.assert_array_equal(c.blending.sigma, c.cfg.sigma0)
    assert c.blending.psi_star == 0.0


def test_initial_mass_scale_halves_every_link(nominal) -> None:
    c = _ctrl("ca", initial_mass_scale=0.5)
    np.testing.assert_allclose(c.pi0, 0.5 * nominal.pi_nominal)


@pytest.mark.parametrize(
    "over,field",
    [({"K": -1}, "controller.K"), ({"gamma": "x"}, "controller.gamma"),
     ({"nu": 1.5}, "controller.nu"), ({"adapt_links": [8]}, "controller.adapt_links"),
     ({"bogus": 1}, "controller.bogus"), ({"nu_star": 0.1}, "controller.nu_star"),
     ({"v_g": {"type": "saturated", "K_g_bar": 5}}, "controller.v_g.K_g_bar"),
     ({"psi_bar_sqrt": 1e200}, "controller.psi_bar_sqrt"),
     ({"psi_bar_sqrt": 1e-200}, "controller.psi_bar_sqrt")],
)
def test_bad_config_names_the_field(over, field) -> None:
    with pytest.raises(ConfigError) as e:
        ControllerConfig.from_dict({**BASE, **over}, "ca-eava")
    assert e.value.field == field


def test_unknown_controller_kind_is_refused() -> None:
    with pytest.raises(ConfigError, match="controller"):
        ControllerConfig.from_dict(BASE, "pid")


def test_per_joint_gains_use_symmetric_h(nominal, rng) -> None:
    """With non-uniform K, H = K^1/2 M_hat K^1/2 (symmetric positive definite)."""
    K = np.array([10.0, 12, 8, 10, 5, 4, 3])
    c = _ctrl("ca", K=K.tolist())
    q = Q0 + rng.uniform(-0.1, 0.1, 7)
    dq = rng.uniform(-0.5, 0.5, 7)
    tau = c.step(0.0, q, dq)
    M, C, g = _dynamics(nominal, q, dq)
    dq_r, ddq_r = -K * (q - Q0), -K * dq
    s = dq - dq_r
    ks = np.sqrt(K)
    np.testing.assert_allclose(tau, M @ ddq_r + C @ dq_r + g - ks * (M @ (ks * s)), atol=1e-9)


def test_adaptation_drive_equals_slotine_li_regressor_transpose(nominal, rng) -> None:
    """The folded feedback path's Y_r^T s equals the explicit regressor's."""
    from daemon.control.regressors import Regressors

    reg = Regressors(nominal)
    q, dq, dq_r, ddq_r, s = (rng.normal(size=7) for _ in range(5))
    y_h, yr_s = reg.slotine_li_with_feedback(q, dq, dq_r, ddq_r, s, 10.0)
    y_r = reg.slotine_li(q, dq, dq_r, ddq_r)
    np.testing.assert_allclose(yr_s, y_r.T @ s, atol=1e-9)
    M = nominal.mass_matrix(q)
    np.testing.assert_allclose(y_h @ nominal.pi_nominal,
                               y_r @ nominal.pi_nominal - 10.0 * M @ s, atol=1e-9)


@pytest.mark.parametrize("kind", ["ca", "ava", "ca-eava"])
def test_arrays_handed_out_are_not_mutated_by_later_ticks(kind: str) -> None:
    """The Diagnostics contract: arrays are replaced, never mutated, so holders keep a tick."""
    c = _ctrl(kind)
    names = ("q_d", "dq_d", "s", "tau", "E", "E_star", "sigma", "y_tilde", "y", "pi_hat")
    held = []
    for k in range(30):
        tau = c.step(k * 1e-3, Q0 + 0.2 * np.sin(k), np.full(7, 0.1 * np.cos(k)))
        arrays = [tau] + [getattr(c.diag, n) for n in names]
        held.append((arrays, [a.copy() for a in arrays]))
        if k == 20:
            c.reset()
    for arrays, copies in held:
        for a, b in zip(arrays, copies, strict=True):
            np.testing.assert_array_equal(a, b)
