"""eava run --transport: real `eava sim` and `eava daemon` processes on 127.0.0.1 in lockstep.

Experiment 1 runs to convergence over both transports. Over Zenoh the trace equals the
in-process trace (float64 on the wire, same loop, same plant). Over FRI 1.x it matches within
the effect of float32 on the wire and of the velocity estimated from positions."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.config import load
from experiments.runner import run_experiment
from experiments.transport import run_over_transport

DURATION = 10.0


@pytest.fixture(scope="module")
def inproc() -> dict[str, np.ndarray]:
    return run_experiment(load("exp1"), "ca-eava", duration=DURATION, progress=False).trace


@pytest.fixture(scope="module")
def zenoh_run():
    return run_over_transport(load("exp1"), "ca-eava", "zenoh", duration=DURATION)


@pytest.fixture(scope="module")
def fri_run(exp1_over_fri):
    assert len(exp1_over_fri.trace["t"]) == int(DURATION * 1000)
    return exp1_over_fri


def _converged(m: dict) -> None:
    assert not m["stopped"], m.get("violation")
    assert m["final_q_err"] < 0.03  # rad, from 0.24 at the start
    assert m["mass_err_final"] < 0.05 * m["mass_err_initial"]


def test_zenoh_run_converges(zenoh_run) -> None:
    _converged(zenoh_run.metrics)
    assert zenoh_run.metrics["server"]["cycles"] == int(DURATION * 1000)
    assert zenoh_run.metrics["server"]["truth_published"] == 0  # nobody listened to the truth


def test_zenoh_trace_equals_inproc_trace(zenoh_run, inproc) -> None:
    tr = zenoh_run.trace
    for k in ("t", "q", "dq", "q_d", "s", "tau", "E", "E_star", "sigma", "y_tilde", "psi",
              "psi_star", "pi_hat", "pi_true", "tau_ext"):
        assert tr[k].shape == inproc[k].shape, k
        np.testing.assert_allclose(tr[k], inproc[k], rtol=0, atol=1e-12, err_msg=k)


def test_fri_run_converges(fri_run) -> None:
    _converged(fri_run.metrics)


def test_fri_trace_matches_within_float32_and_velocity_estimation(fri_run, inproc) -> None:
    """Bounds: positions 5 mrad, torque 3 Nm (about 5 % of the peak), mass estimate 0.03 kg,
    final error within 5 mrad of the in-process run."""
    tr = fri_run.trace
    assert tr["t"].shape == inproc["t"].shape
    assert np.abs(tr["q"] - inproc["q"]).max() < 5e-3
    assert np.abs(tr["tau"] - inproc["tau"]).max() < 3.0
    assert abs(tr["pi_hat"][-1, 60] - inproc["pi_hat"][-1, 60]) < 0.03
    e_fri = np.linalg.norm(tr["q"][-1000:] - tr["q_d"][-1000:], axis=1).mean()
    e_in = np.linalg.norm(inproc["q"][-1000:] - inproc["q_d"][-1000:], axis=1).mean()
    assert abs(e_fri - e_in) < 5e-3
