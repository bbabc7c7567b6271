"""experiments.sweep: the combinations, parallel runs in worker processes, sweep.json, the
report, failures reported (never dropped) with a non-zero exit."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from experiments import sweep
from experiments.config import load
from experiments.runner import run_experiment

ROOT = Path(__file__).resolve().parent.parent


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sweep.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_a_values_apply_to_ca_eava_only_and_every_controller_runs_per_seed(
    tmp_path: Path,
) -> None:
    specs = sweep.combinations("exp1", "exp1", ["ca", "ca-eava", "ava"], [0.04, 0.21], [0, 1],
                               out=tmp_path)
    got = [(s.controller, s.a, s.seed) for s in specs]
    assert got == [("ca", None, 0), ("ca", None, 1),
                   ("ca-eava", 0.04, 0), ("ca-eava", 0.04, 1),
                   ("ca-eava", 0.21, 0), ("ca-eava", 0.21, 1),
                   ("ava", None, 0), ("ava", None, 1)]
    assert len({s.out for s in specs}) == len(specs)
    assert specs[2].out == tmp_path / "exp1-ca-eava-a0.04-s0"


def test_arguments_default_to_all_controllers_and_the_papers_a_values() -> None:
    args = _args("exp2a")
    assert args.controllers == ["ca", "ava", "ca-ava", "ca-eava"]
    assert args.a == [0.04, 0.08, 0.12, 0.21] and args.seeds == [0]
    assert args.jobs == (os.cpu_count() or 1) and args.out is None and not args.ideal


@pytest.mark.parametrize("argv", [("exp1", "--controllers", "ca,pid"), ("exp1", "--a", "x"),
                                  ("exp1", "--seeds", "0,0"), ("exp1", "--a", ",")])
def test_bad_lists_are_rejected_by_the_parser(argv: tuple[str, ...]) -> None:
    with pytest.raises(SystemExit):
        _args(*argv)


def test_summary_table_lists_a_failed_run_with_its_error() -> None:
    ok = sweep.RunOutcome("exp1-ca-s0", "ca", None, 0, True, "exp1-ca-s0", pid=1, wall_s=1.0,
                          metrics={"a": 0.0, "max_tau_norm": 70.7, "rms_q_err": 0.116,
                                   "stopped": False})
    bad = sweep.RunOutcome("exp1-ca-eava-a-1-s0", "ca-eava", -1.0, 0, False,
                           "exp1-ca-eava-a-1-s0", error="ConfigError: a must be >= 0")
    lines = sweep.summary_table([ok, bad]).splitlines()
    assert lines[0].startswith("run") and len(lines) == 3
    assert "70.7" in lines[1] and "0.1160" in lines[1]
    assert lines[2].startswith("exp1-ca-eava-a-1-s0") and "FAILED: ConfigError" in lines[2]


def _without_wall(m: dict[str, Any]) -> str:
    """The metrics but wall_s, as canonical JSON (so that NaN compares equal to NaN)."""
    return json.dumps({k: v for k, v in m.items() if k != "wall_s"}, sort_keys=True)


def test_sweep_runs_every_combination_in_parallel_worker_processes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sweep"
    rc = sweep.main(_args("exp2a", "--controllers", "ca,ca-eava", "--a", "0.04,0.21",
                          "--duration", "0.3", "--jobs", "2", "--out", str(out)))
    assert rc == 0
    doc = json.loads((out / "sweep.json").read_text())
    runs = doc["runs"]
    assert [(r["controller"], r["a"], r["seed"]) for r in runs] == [
        ("ca", None, 0), ("ca-eava", 0.04, 0), ("ca-eava", 0.21, 0)]
    assert all(r["ok"] and r["error"] is None for r in runs) and doc["failed"] == 0
    # in worker processes, not this one, and spread over both (the workers start together)
    pids = {r["pid"] for r in runs}
    assert os.getpid() not in pids and doc["parent_pid"] == os.getpid()
    assert len(pids) == 2 and doc["jobs"] == 2
    for r in runs:
        assert (out / r["dir"] / "trace.npz").is_file()
        metrics = json.loads((out / r["dir"] / "metrics.json").read_text())
        assert _without_wall(metrics) == _without_wall(r["metrics"])
        assert metrics["experiment"] == "exp2a" and metrics["controller"] == r["controller"]
        assert metrics["duration_s"] == pytest.approx(0.3, abs=2e-3) or metrics["stopped"]
    assert [r["metrics"]["a"] for r in runs[1:]] == [0.04, 0.21]
    assert runs[0]["metrics"]["stopped"]  # CA cannot be started in exp2a (first torque > limit)
    # the report compares all three runs
    report = out / doc["report"]
    assert report == out / "report" / "report.md" and report.is_file()
    text = report.read_text()
    assert all(r["name"] in text for r in runs)
    assert len(list((out / "report").glob("exp2a_*.png"))) >= 2
    # the summary table names every run
    printed = capsys.readouterr().out
    assert all(r["name"] in printed for r in runs)
    # a worker computes what an in-process run computes
    direct = run_experiment(load("exp2a"), "ca-eava", a=0.21, duration=0.3, progress=False)
    assert _without_wall(direct.metrics) == _without_wall(runs[2]["metrics"])


def test_a_failing_run_is_reported_with_its_error_and_fails_the_sweep(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    r = subprocess.run(
        [sys.executable, "-m", "experiments.sweep", "exp2a", "--controllers", "ca,ca-eava",
         "--a=-1", "--duration", "0.05", "--jobs", "2", "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=180,
    )
    assert r.returncode == 1, r.stderr
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["failed"] == 1 and len(doc["runs"]) == 2
    ok, bad = doc["runs"]
    assert ok["ok"] and ok["controller"] == "ca"
    assert not bad["ok"] and bad["metrics"] is None
    assert "ConfigError" in bad["error"] and "controller.a" in bad["error"]
    assert "FAILED: ConfigError" in r.stdout
    assert (out / "report" / "report.md").is_file()  # the run that worked is still reported


def test_an_unknown_experiment_exits_2_before_any_run(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "experiments.sweep", "nope", "--out",
                        str(tmp_path / "s")], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2 and "nope" in r.stderr
    assert not (tmp_path / "s").exists()
