"""W pi_true = y along a trajectory of the ideal MuJoCo plant (the plant is the oracle)."""

from __future__ import annotations

import numpy as np

from daemon.control.model import NominalModel
from daemon.control.regressors import FilteredRegressor, Regressors
from sim_server.plant import Plant
from sim_server.scenarios import Payload, PlantConfig


def _drive(plant: Plant, filt: FilteredRegressor, pi_true: np.ndarray, n: int) -> list[float]:
    """Drive the plant along a sinusoid with a PD around gravity; return relative errors."""
    rel = []
    tau = np.zeros(7)
    w = np.arange(1, 8) * 0.9
    q0 = plant.q.copy()
    m_diag = np.diag(NominalModel().mass_matrix(q0)) + 0.02  # payload and margin
    for k in range(n):
        q, dq, _, _ = plant.measure()
        filt.update(q, dq, tau)
        if k > 10:
            rel.append(np.linalg.norm(filt.W @ pi_true - filt.y) / np.linalg.norm(filt.y))
        t = k * 1e-3
        q_ref = q0 + 0.3 * np.sin(w * t)
        tau = plant.box_gravity(q) + m_diag * (100.0 * (q_ref - q) - 20.0 * dq)
        plant.step(tau)
        assert not plant.limit_exceeded, plant.violation
    return rel


def test_filtered_prediction_matches_filtered_torque_on_ideal_plant() -> None:
    cfg = PlantConfig(payload=Payload())
    plant = Plant(cfg, q0=np.array([0, 0.9, 0, -1.0, 0, 0.6, 0]), stop_on_limit=False)
    nominal = NominalModel()
    filt = FilteredRegressor(Regressors(nominal), T=1 / 6, dt=1e-3)
    rel = _drive(plant, filt, plant.pi_true, 2000)
    assert max(rel) < 1e-6, max(rel)


def test_prediction_with_wrong_parameters_does_not_match() -> None:
    plant = Plant(PlantConfig(payload=Payload()), q0=np.array([0, 0.9, 0, -1.0, 0, 0.6, 0]),
                  stop_on_limit=False)
    nominal = NominalModel()
    filt = FilteredRegressor(Regressors(nominal), T=1 / 6, dt=1e-3)
    rel = _drive(plant, filt, nominal.pi_nominal, 500)  # nominal: payload missing
    assert rel[-1] > 1e-2
