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


def _ca_step(c: AdaptiveController, nominal, rng):
    """One CA step at a random state near Q0: (q, dq, tau, (M, C, g) from Pinocchio, q'_r,
    q''_r, s) with CA's constant K = 10: q'_r = -K q~, q''_r = -K q~'."""
    q = Q0 + rng.uniform(-0.1, 0.1, 7)
    dq = rng.uniform(-0.5, 0.5, 7)
    tau = c.step(0.0, q, dq)
    dq_r, ddq_r = -10 * (q - Q0), -10 * dq
    return q, dq, tau, _dynamics(nominal, q, dq), dq_r, ddq_r, dq - dq_r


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
    q, dq, tau, (M, C, g), dq_r, ddq_r, s = _ca_step(c, nominal, rng)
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


def _run(c: AdaptiveController, n: int, dt: float | None, k0: int = 0) -> list[np.ndarray]:
    """n ticks on a synthetic smooth motion; t advances by dt (1 ms if None)."""
    out = []
    for k in range(k0, k0 + n):
        t = k * (dt or 1e-3)
        out.append(c.step(t, Q0 + 0.2 * np.sin(t + np.arange(7)), 0.2 * np.cos(t + np.arange(7)),
                          dt=dt))
    return out


@pytest.mark.parametrize("kind", ["ca", "ca-eava"])
def test_default_dt_is_the_configured_period(kind: str) -> None:
    a, b = _ctrl(kind), _ctrl(kind)
    for ta, tb in zip(_run(a, 50, None), _run(b, 50, b.cfg.dt), strict=True):
        np.testing.assert_array_equal(ta, tb)
    np.testing.assert_array_equal(a.pi_hat, b.pi_hat)


@pytest.mark.parametrize("kind", ["ca", "ava", "ca-eava"])
def test_every_discrete_part_takes_the_dt_of_the_tick(kind: str) -> None:
    c = _ctrl(kind)
    _run(c, 3, 5e-3)
    assert c.filtered.dt == c.blending.dt == 5e-3
    assert c.adaptation.dt == (5e-3 if c.adaptation.active else c.cfg.dt)  # AVA: never steps
    assert c.filtered.alpha == pytest.approx(np.exp(-5e-3 / c.cfg.T_filter), rel=1e-15)
    assert c.blending.beta == pytest.approx(np.exp(-5e-3 / c.cfg.T_psi), rel=1e-15)
    _run(c, 1, None, k0=3)  # None: back to cfg.dt
    assert c.filtered.dt == c.blending.dt == c.adaptation.dt == c.cfg.dt


def test_restart_filters_forgets_the_history() -> None:
    """W = 0, y = 0, the next tick only records (q, dq) (y~ = 0, nothing from the gap); the
    estimate and the blending states stay."""
    c = _ctrl("ca-eava")
    _run(c, 30, 1e-3)
    assert np.abs(c.filtered.W).max() > 0 and np.abs(c.filtered.y).max() > 0
    pi_hat, sigma, psi_star = c.pi_hat.copy(), c.blending.sigma.copy(), c.blending.psi_star
    c.restart_filters()
    assert not c.filtered.W.any() and not c.filtered.y.any()
    np.testing.assert_array_equal(c.pi_hat, pi_hat)
    np.testing.assert_array_equal(c.blending.sigma, sigma)
    assert c.blending.psi_star == psi_star
    _run(c, 1, 1e-3, k0=500)  # after a gap of 470 ms
    assert not c.filtered.W.any() and not c.filtered.y.any()
    assert not c.diag.y_tilde.any() and c.diag.psi == 0.0
    _run(c, 1, 1e-3, k0=501)
    assert np.abs(c.filtered.W).max() > 0


# --- options beyond the paper (off by default; reference path only) ----------------------------

B_ROTOR = np.array([0.01, 0.01, 0.005, 0.005, 0.002, 0.001, 0.001])


def test_options_are_off_by_default() -> None:
    cfg = ControllerConfig.from_dict(BASE, "ca-eava")
    assert not cfg.departs and not np.any(cfg.H_floor) and not np.any(cfg.rotor_inertia)


@pytest.mark.parametrize("over", [{"H_floor": 0.03}, {"rotor_inertia": list(B_ROTOR)}])
def test_an_option_runs_the_numpy_reference(over: dict) -> None:
    from daemon.control.ava import Blending
    from daemon.control.natural import NaturalAdaptation
    from daemon.control.regressors import FilteredRegressor

    c = _ctrl("ca-eava", **over)
    assert type(c.adaptation) is NaturalAdaptation and type(c.blending) is Blending
    assert type(c.filtered) is FilteredRegressor
    assert "step" not in vars(c)  # not the fused compiled step


def test_rotor_inertia_and_h_floor_follow_their_closed_form(nominal, rng) -> None:
    """With B and the floor h: tau = M q''_r + C q'_r + g + B q''_r - K (M + B + D) s, D_ii =
    max(0, h_i - M_ii - B_i); M, C, g from Pinocchio (the oracle), CA's q'_r = -K q~."""
    h = np.array([0.03] * 6 + [0.001])
    c = _ctrl("ca", rotor_inertia=list(B_ROTOR), H_floor=list(h))
    _, _, tau, (M, C, g), dq_r, ddq_r, s = _ca_step(c, nominal, rng)
    Mh = M + np.diag(B_ROTOR)
    Mh[np.diag_indices(7)] = np.maximum(np.diag(Mh), h)
    assert np.any(np.diag(M) + B_ROTOR < h)  # the floor is active on some joint (the wrist)
    assert np.any(np.diag(M) + B_ROTOR > h)  # and not on others
    expected = M @ ddq_r + C @ dq_r + g + B_ROTOR * ddq_r - 10 * Mh @ s
    np.testing.assert_allclose(tau, expected, atol=1e-9)


def test_known_rotor_inertia_makes_the_prediction_error_vanish_on_a_plant_with_it() -> None:
    """MuJoCo plant with armature B and the exact link parameters: y~ ~ 0 when the controller
    knows B (y = filtered tau - B q''), and clearly not when it does not."""
    from sim_server.plant import Plant
    from sim_server.scenarios import PlantConfig

    worst = {}
    for known in (True, False):
        plant = Plant(PlantConfig(armature=tuple(B_ROTOR)), q0=Q0)
        over = {"rotor_inertia": list(B_ROTOR)} if known else {"H_floor": 1e-9}
        cfg = ControllerConfig.from_dict({**BASE, **over, "gamma": 0.0}, "ca")
        traj = Trajectory(Q0, np.full(7, 0.2), 3.0)
        c = AdaptiveController(cfg, traj, pi0=plant.pi_true)
        tau = np.zeros(7)
        ratio = []
        for k in range(300):
            q, dq, _, _ = plant.measure()
            tau = c.step(k * 1e-3, q, dq, tau)
            plant.step(tau)
            if k > 50:
                ratio.append(np.linalg.norm(c.diag.y_tilde) / np.linalg.norm(c.diag.y))
        worst[known] = max(ratio)
    assert worst[True] < 1e-6
    assert worst[False] > 100 * worst[True] and worst[False] > 1e-4
