"""On the ideal plant the Lyapunov function V (eq. 23) does not increase and s, q~, y~, sigma
converge (Proposition 1). V is computed from the trace with the plant's true parameters and
Pinocchio's mass matrix (an independent oracle for M)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from daemon.control.model import NominalModel
from daemon.control.pseudo_inertia import pseudo_distance
from experiments.config import load
from experiments.runner import run_experiment


@pytest.fixture(scope="module")
def ideal_run() -> dict[str, np.ndarray]:
    exp = load("exp1")
    # eq. 12 exactly as printed (no sigma floor), so that sigma -> 0 is what the proof promises
    exp = dataclasses.replace(exp, controller={**exp.controller, "sigma_floor": 0.0})
    return run_experiment(exp, "ca-eava", ideal=True, duration=16.0, progress=False).trace


def _lyapunov(trace: dict[str, np.ndarray]) -> np.ndarray:
    model = NominalModel()
    model.set_parameters(trace["pi_true"])
    pi = trace["pi_true"].reshape(7, 10)
    gamma = float(trace["gamma"])
    v = np.empty(len(trace["t"]))
    for k in range(len(v)):
        s = trace["s"][k]
        kinetic = 0.5 * s @ model.mass_matrix(trace["q"][k]) @ s
        v[k] = kinetic + pseudo_distance(pi, trace["pi_hat"][k].reshape(7, 10)).sum() / gamma
    return v


def test_lyapunov_function_does_not_increase(ideal_run) -> None:
    v = _lyapunov(ideal_run)
    dv = np.diff(v)
    # discretization error of a 1 ms step: a tiny fraction of V per tick
    assert dv.max() <= 1e-6 * v[0], (dv.max(), v[0])
    assert v[-1] < v[0]


def test_errors_and_internal_states_converge(ideal_run) -> None:
    """s and q~ in the energy norm of the true M (the norm of eq. 23), y~, sigma, psi*.

    Joint A6 alone converges slowly: the payload's inertia about the flange axis is not excited
    and H = K M_hat gives A6 almost no damping, so its small oscillation decays over tens of
    seconds; in the M-norm it weighs what it weighs physically."""
    tr = ideal_run
    t = tr["t"]
    model = NominalModel()
    model.set_parameters(tr["pi_true"])

    def m_norm(x: np.ndarray, k: int) -> float:
        return float(np.sqrt(x[k] @ model.mass_matrix(tr["q"][k]) @ x[k]))

    early = range(0, 1000, 10)
    late = range(len(t) - 1000, len(t), 10)
    q_tilde = tr["q"] - tr["q_d"]
    for name, x in (("s", tr["s"]), ("q_tilde", q_tilde)):
        e0 = max(m_norm(x, k) for k in early)
        e1 = max(m_norm(x, k) for k in late)
        assert e1 < 0.05 * e0, (name, e0, e1)
    assert np.abs(q_tilde[-1000:, :6]).max() < 0.01 * np.abs(q_tilde[0]).max()
    assert np.abs(tr["y_tilde"][-1000:]).max() < 1e-3 * np.abs(tr["y_tilde"][:1000]).max()
    assert tr["sigma"][-1000:].max() < 0.01 * tr["sigma"].max()
    assert tr["psi_star"][-1000:].max() < 1e-3 * tr["psi_star"].max()
