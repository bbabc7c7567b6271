"""The paper's claims checked on run directories (experiments/claims.py), on synthetic runs."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from experiments import claims

DT = 1e-3


def _run(metrics: dict, err: float = 0.1, n: int = 8000, m7: float = 1.0) -> claims.RunData:
    t = np.arange(n) * DT
    q_err = np.zeros((n, 7))
    q_err[:, 0] = err * np.sin(2 * math.pi * t)  # RMS err / sqrt(2) over whole periods
    return claims.RunData(metrics, t, q_err, m7 * np.exp(-t))


def test_rms_window_and_time_to_mass_fraction_follow_their_closed_forms() -> None:
    r = _run({}, err=0.3)
    assert r.rms_window(1.0, 5.0) == pytest.approx(0.3 / math.sqrt(2), rel=1e-9)
    assert math.isnan(r.rms_window(100.0, 101.0))
    assert r.rms_window(1.0, 5.0, slice(1, 7)) == 0.0  # the error is on joint 1 only
    # |m err| = exp(-t): below 20 % of its start from t = ln 5, to the next tick
    assert r.time_to_mass_fraction(0.2) == pytest.approx(math.log(5.0), abs=DT)
    assert r.time_to_mass_fraction(0.0) == math.inf


@pytest.mark.parametrize(("controller", "a", "key"), [
    ("ca-eava", 0.2148475458705666, "ca-eava"), ("ca-eava", 0.12, "ca-eava-a0.12"),
    ("ca-eava", 0.04, "ca-eava-a0.04"), ("ca-ava", 0.0, "ca-ava"), ("ca", 0.0, "ca")])
def test_controller_key_separates_the_a_rows(controller: str, a: float, key: str) -> None:
    assert claims.controller_key({"controller": controller, "a": a}) == key


def _exp2b(ca_tau: float, ava_tau: float, sigma: float) -> claims.Group:
    base = {"rms_q_err": 0.02, "max_sigma": sigma, "stopped": False}
    return {
        "ca": _run({**base, "max_tau_norm": ca_tau}),
        "ava": _run({**base, "max_tau_norm": ava_tau, "rms_q_err": 0.2}),
        "ca-ava": _run({**base, "max_tau_norm": 60.0}),
        "ca-eava": _run({**base, "max_tau_norm": 60.0}),
    }


def test_claims_hold_or_fail_per_seed_on_the_thresholds_they_state() -> None:
    groups = {("exp2b", 0): _exp2b(100.0, 50.0, 0.01),  # 2x: holds; sigma flat: holds
              ("exp2b", 1): _exp2b(60.0, 50.0, 0.3),  # 1.2x: fails; sigma grew: fails
              ("exp2b-h-floor", 0): _exp2b(120.0, 50.0, 0.01)}
    verdicts = {(v.claim.id, v.experiment): v for v in claims.evaluate(groups)}
    assert verdicts[("2b-2", "exp2b")].holds == [True, False]
    assert verdicts[("2b-2", "exp2b")].summary == "1/2"
    assert verdicts[("2b-3", "exp2b")].holds == [True, False]
    assert verdicts[("2b-1", "exp2b")].holds == [True, True]
    assert verdicts[("2b-2", "exp2b-h-floor")].holds == [True]  # a variant is its own row
    assert "2.00" in verdicts[("2b-2", "exp2b")].figures[0]
    assert not any(v.claim.experiment != "exp2b" for v in verdicts.values())  # others: no runs


def test_cli_reads_run_directories_and_prints_the_table(tmp_path: Path, capsys) -> None:
    n = 100
    for c, tau in (("ca", 100.0), ("ava", 50.0)):
        run = tmp_path / f"exp2b-{c}-s0"
        run.mkdir()
        np.savez(run / "trace.npz", t=np.arange(n) * DT, q=np.zeros((n, 7)),
                 q_d=np.zeros((n, 7)), pi_hat=np.ones((n, 70)), pi_true=np.ones(70))
        (run / "metrics.json").write_text(json.dumps(
            {"experiment": "exp2b", "controller": c, "a": 0.0, "seed": 0, "max_tau_norm": tau}))
    assert claims.main(argparse.Namespace(dirs=[tmp_path], json=False)) == 0
    out = capsys.readouterr().out
    assert "| 2b-2 | exp2b |" in out and "| 1/1 |" in out
    assert claims.main(argparse.Namespace(dirs=[tmp_path / "none"], json=False)) == 2


def test_two_runs_of_one_experiment_seed_and_controller_are_refused_naming_both(
        tmp_path: Path) -> None:
    n = 10
    for name, ideal in (("default", False), ("ideal", True)):
        run = tmp_path / name / "exp2b-ca-s0"
        run.mkdir(parents=True)
        np.savez(run / "trace.npz", t=np.arange(n) * DT, q=np.zeros((n, 7)),
                 q_d=np.zeros((n, 7)), pi_hat=np.ones((n, 70)), pi_true=np.ones(70))
        (run / "metrics.json").write_text(json.dumps(
            {"experiment": "exp2b", "controller": "ca", "a": 0.0, "seed": 0, "ideal": ideal,
             "max_tau_norm": 1.0}))
    with pytest.raises(ValueError, match="default/exp2b-ca-s0 and .*ideal/exp2b-ca-s0"):
        claims.collect([tmp_path])
