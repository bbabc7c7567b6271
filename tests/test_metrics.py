"""Per-group and per-joint tracking metrics (experiments/metrics.py) on a synthetic trace whose
errors have closed-form RMS, means and maxima."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.control.model import NominalModel
from experiments import metrics

DT = 1e-3
N = 8000  # 8 s: two 4 s halves of whole sine periods (P = 1 s, 1000 samples per period)
A = np.array([0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07])  # amplitudes for t < 4 s
B = np.array([0.002, 0.001, 0.003, 0.004, 0.2, 0.1, 0.3])  # amplitudes for t >= 4 s


@pytest.fixture(scope="module")
def result() -> dict:
    nominal = NominalModel()
    t = np.arange(N) * DT
    wave = np.sin(2.0 * math.pi * t)[:, None]
    err = np.where((t < 4.0)[:, None], A * wave, B * wave)
    q_d = np.zeros((N, 7))
    pi = np.array(nominal.pi_nominal)
    trace = {
        "t": t, "q": err, "q_d": q_d, "tau": np.zeros((N, 7)), "dDM": np.zeros(N),
        "sigma": np.zeros((N, 7)), "psi_star": np.zeros(N), "pi_hat": np.tile(pi, (N, 1)),
        "pi_true": pi,
    }
    return metrics.compute(trace, experiment="synthetic", controller="ca", a=0.0,
                           adapt_links=np.array([6]), limit_exceeded=False, stopped=False,
                           nominal=nominal)


def test_group_rms_over_whole_periods_is_amplitude_over_root_two(result: dict) -> None:
    """Sum of sin^2 over equally spaced samples of whole periods is N/2, so the RMS of the
    group's norm is sqrt(sum A_j^2 / 2) per half; over both halves sqrt((sum A^2 + sum B^2)/4)."""
    arm, wrist = slice(0, 4), slice(4, 7)
    for name, g in (("arm", arm), ("wrist", wrist)):
        assert result[f"rms_q_err_{name}_first_4s"] == pytest.approx(
            math.sqrt(np.sum(A[g] ** 2) / 2), rel=1e-9)
        assert result[f"rms_q_err_{name}"] == pytest.approx(
            math.sqrt((np.sum(A[g] ** 2) + np.sum(B[g] ** 2)) / 4), rel=1e-9)
    # the groups partition the joints: the squares add up to the whole norm's
    total = result["rms_q_err_arm"] ** 2 + result["rms_q_err_wrist"] ** 2
    assert total == pytest.approx(result["rms_q_err"] ** 2, rel=1e-12)


def test_final_error_per_joint_is_the_mean_of_abs_sine_over_the_last_second(result: dict) -> None:
    """Over n = 1000 equally spaced samples of one period, sum |sin| = 2 cot(pi / n)."""
    n = 1000
    mean_abs_sin = 2.0 / math.tan(math.pi / n) / n
    np.testing.assert_allclose(result["final_q_err_per_joint"], B * mean_abs_sin, rtol=1e-9)
    assert len(result["final_q_err_per_joint"]) == 7


def test_max_error_over_the_last_4s_is_the_second_half_amplitude(result: dict) -> None:
    np.testing.assert_allclose(result["max_q_err_last_4s_per_joint"], B, rtol=1e-12)


def test_group_rms_of_no_tick_is_none() -> None:
    e = np.ones((5, 7))
    assert metrics.group_rms(e, metrics.ARM_JOINTS, np.zeros(5, dtype=bool)) is None
    assert metrics.group_rms(e, metrics.WRIST_JOINTS) == pytest.approx(math.sqrt(3))
