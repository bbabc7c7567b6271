"""W pi_true = y along a trajectory of the ideal MuJoCo plant (the plant is the oracle), for a
robot period of one or several 1 ms physics steps with the torque held."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.control.model import NominalModel
from daemon.control.regressors import FilteredRegressor, Regressors
from protocol.robot import DT
from sim_server.plant import Plant
from sim_server.scenarios import Payload, PlantConfig

Q0 = np.array([0, 0.9, 0, -1.0, 0, 0.6, 0])


def _drive(
    plant: Plant, filt: FilteredRegressor, pi_true: np.ndarray, n: int, steps: int = 1,
    dt: float | None = None,
) -> list[float]:
    """Drive the plant along a sinusoid with a PD around gravity, one tick every ``steps``
    physics steps (torque held); return relative errors |W pi - y| / |y|."""
    rel = []
    tau = np.zeros(7)
    w = np.arange(1, 8) * 0.9
    q0 = plant.q.copy()
    m_diag = np.diag(NominalModel().mass_matrix(q0)) + 0.02  # payload and margin
    for k in range(n):
        q, dq, _, _ = plant.measure()
        filt.update(q, dq, tau, dt)
        if k > 10:
            rel.append(np.linalg.norm(filt.W @ pi_true - filt.y) / np.linalg.norm(filt.y))
        t = k * steps * DT
        q_ref = q0 + 0.3 * np.sin(w * t)
        tau = plant.box_gravity(q) + m_diag * (100.0 * (q_ref - q) - 20.0 * dq)
        for _ in range(steps):
            plant.step(tau)
        assert not plant.limit_exceeded, plant.violation
    return rel


def _plant() -> Plant:
    return Plant(PlantConfig(payload=Payload()), q0=Q0, stop_on_limit=False)


def test_filtered_prediction_matches_filtered_torque_on_ideal_plant() -> None:
    plant = _plant()
    filt = FilteredRegressor(Regressors(NominalModel()), T=1 / 6, dt=1e-3)
    rel = _drive(plant, filt, plant.pi_true, 2000)
    assert max(rel) < 1e-6, max(rel)


@pytest.mark.parametrize("steps", [1, 2, 5])
def test_prediction_matches_for_a_period_of_several_physics_steps(steps: int) -> None:
    """dt = steps ms, passed per tick; the filter built for 1 ms (substep: the physics step)."""
    plant = _plant()
    filt = FilteredRegressor(Regressors(NominalModel()), T=1 / 6, dt=DT, substep=DT)
    rel = _drive(plant, filt, plant.pi_true, 2000 // steps, steps, dt=steps * DT)
    assert filt.dt == steps * DT
    assert max(rel) < 1e-6, max(rel)


def test_euler_form_for_several_steps_is_only_first_order() -> None:
    """The Euler form over a 5 ms period (what a filter that assumes one step per tick does)
    misses by ~1e-3: the two-node form is what makes the match above."""
    plant = _plant()
    filt = FilteredRegressor(Regressors(NominalModel()), T=1 / 6, dt=5 * DT, substep=5 * DT)
    rel = _drive(plant, filt, plant.pi_true, 400, 5)
    assert max(rel) > 1e-4


def test_filter_coefficient_follows_dt() -> None:
    filt = FilteredRegressor(Regressors(NominalModel()), T=0.2, dt=1e-3)
    assert filt.alpha == pytest.approx(np.exp(-1e-3 / 0.2), rel=1e-15)
    q, dq = Q0, np.zeros(7)
    filt.update(q, dq, np.zeros(7), 4e-3)
    assert filt.alpha == pytest.approx(np.exp(-4e-3 / 0.2), rel=1e-15)
    filt.update(q, dq, np.ones(7))  # None keeps the last dt
    assert filt.dt == 4e-3
    # y is the exact held-input filter: one tick of 4 ms = alpha(4 ms) applied once
    np.testing.assert_allclose(filt.y, 1.0 - np.exp(-4e-3 / 0.2), rtol=1e-14)


def test_reset_forgets_the_history() -> None:
    """After reset W = 0, y = 0 and the next update only records: no sample spans the gap (one
    that did, as without reset, would miss by far)."""
    plant = _plant()
    filt = FilteredRegressor(Regressors(NominalModel()), T=1 / 6, dt=DT)
    kept = FilteredRegressor(Regressors(NominalModel()), T=1 / 6, dt=DT)
    _drive(plant, filt, plant.pi_true, 50)
    _drive(_plant(), kept, plant.pi_true, 50)  # a twin plant: the same trajectory
    w_ref = filt.W
    filt.reset()
    assert filt.W is w_ref and not filt.W.any() and not filt.y.any()
    for _ in range(30):  # a gap: the arm moves on, unseen
        plant.step(plant.box_gravity(plant.q))
    tau = plant.box_gravity(plant.q) + 0.5
    for f in (filt, kept):
        q, dq, _, _ = plant.measure()
        f.update(q, dq, tau)
    assert not filt.W.any() and not filt.y.any()
    plant.step(tau)
    q, dq, _, _ = plant.measure()
    rel = {}
    for name, f in (("reset", filt), ("kept", kept)):
        f.update(q, dq, tau)
        rel[name] = np.linalg.norm(f.W @ plant.pi_true - f.y) / np.linalg.norm(f.y)
    assert rel["reset"] < 1e-12 and rel["kept"] > 1e-3, rel


def test_prediction_with_wrong_parameters_does_not_match() -> None:
    plant = _plant()
    nominal = NominalModel()
    filt = FilteredRegressor(Regressors(nominal), T=1 / 6, dt=1e-3)
    rel = _drive(plant, filt, nominal.pi_nominal, 500)  # nominal: payload missing
    assert rel[-1] > 1e-2


def test_skip_sample_keeps_the_filters_and_takes_no_sample_over_the_span() -> None:
    nominal = NominalModel()
    filt = FilteredRegressor(Regressors(nominal), T=1 / 6, dt=1e-3)
    q = np.array([0, 0.9, 0, -1.0, 0, 0.6, 0])
    filt.update(q, np.zeros(7), np.zeros(7))
    filt.update(q + 1e-4, np.full(7, 0.1), np.ones(7))
    W, y = filt.W.copy(), filt.y.copy()
    filt.skip_sample()
    filt.update(q + 5e-4, np.full(7, 0.3), np.full(7, 50.0))  # only recorded
    np.testing.assert_array_equal(filt.W, W)
    np.testing.assert_array_equal(filt.y, y)
    filt.update(q + 6e-4, np.full(7, 0.3), np.ones(7))
    assert not np.array_equal(filt.W, W)
