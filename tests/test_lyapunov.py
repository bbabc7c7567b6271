"""On the ideal plant the Lyapunov function V (eq. 23) does not increase and s, q~, y~, sigma
converge (Proposition 1), for a robot period of 1, 2 and 5 ms (the plant taking that many 1 ms
physics steps per tick, the torque held). V is computed from the trace with the plant's true
parameters and Pinocchio's mass matrix (an independent oracle for M)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from daemon.control.model import NominalModel
from daemon.control.pseudo_inertia import pseudo_distance
from experiments.config import load
from experiments.runner import run_experiment


@pytest.fixture(scope="module", params=[1, 2, 5], ids=lambda ms: f"{ms}ms")
def ideal_run(request) -> dict[str, np.ndarray]:
    exp = load("exp1")
    # eq. 12 exactly as printed (no sigma floor), so that sigma -> 0 is what the proof promises
    exp = dataclasses.replace(exp, controller={**exp.controller, "sigma_floor": 0.0})
    return run_experiment(exp, "ca-eava", ideal=True, duration=16.0, progress=False,
                          cycle_ms=request.param).trace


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
    # discretization error of a 1..5 ms step: a tiny fraction of V per tick
    assert dv.max() <= 1e-6 * v[0], (dv.max(), v[0])
    assert v[-1] < v[0]


def test_errors_and_internal_states_converge(ideal_run) -> None:
    """s and q~ in the energy norm of the true M (the norm of eq. 23), y~, sigma, psi*.

    Joint A6 alone converges slowly: the payload's inertia about the flange axis is not excited
    and H = K M_hat gives A6 almost no damping, so its small oscillation decays over tens of
    seconds; in the M-norm it weighs what it weighs physically."""
    tr = ideal_run
    t = tr["t"]
    n = int(round(1.0 / (t[1] - t[0])))  # ticks in 1 s
    stride = max(1, n // 100)
    model = NominalModel()
    model.set_parameters(tr["pi_true"])

    def m_norm(x: np.ndarray, k: int) -> float:
        return float(np.sqrt(x[k] @ model.mass_matrix(tr["q"][k]) @ x[k]))

    early = range(0, n, stride)
    late = range(len(t) - n, len(t), stride)
    q_tilde = tr["q"] - tr["q_d"]
    for name, x in (("s", tr["s"]), ("q_tilde", q_tilde)):
        e0 = max(m_norm(x, k) for k in early)
        e1 = max(m_norm(x, k) for k in late)
        assert e1 < 0.05 * e0, (name, e0, e1)
    assert np.abs(q_tilde[-n:, :6]).max() < 0.01 * np.abs(q_tilde[0]).max()
    assert np.abs(tr["y_tilde"][-n:]).max() < 1e-3 * np.abs(tr["y_tilde"][:n]).max()
    assert tr["sigma"][-n:].max() < 0.01 * tr["sigma"].max()
    assert tr["psi_star"][-n:].max() < 1e-3 * tr["psi_star"].max()


def test_one_tick_per_robot_period(ideal_run) -> None:
    t = ideal_run["t"]
    period = t[1] - t[0]
    assert round(period * 1e3) in (1, 2, 5)
    np.testing.assert_allclose(np.diff(t), period, atol=1e-9)
    assert len(t) * period == pytest.approx(16.0)
