"""Report: figures and report.md from synthetic run directories that follow the trace contract."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dashboards.report import METRIC_KEYS, add_arguments, main, make_report, metrics_table

N = 400
DT = 0.01


def write_run(
    root: Path,
    name: str,
    controller: str,
    a: float,
    scale: float,
    *,
    dDM: bool = True,
    tau_ext: bool = False,
) -> dict[str, Any]:
    """A run directory with trace.npz and metrics.json; returns the metrics."""
    rng = np.random.default_rng(sum(map(ord, name)))
    t = np.arange(N) * DT
    decay = np.exp(-t / scale)[:, None]
    q_d = np.tile(np.linspace(0, 0.6, 7), (N, 1))
    q = q_d + 0.14 * decay * np.ones(7)
    pi_true = np.linspace(0.01, 2.6, 70)
    pi_true[60] = 1.44  # m7 with payload
    pi_hat = np.tile(pi_true, (N, 1))
    pi_hat[:, 60] = 1.44 - 1.37 * decay[:, 0]  # only link 7 adapts
    trace: dict[str, Any] = {
        "t": t,
        "q": q,
        "dq": np.gradient(q, DT, axis=0),
        "q_d": q_d,
        "dq_d": np.zeros((N, 7)),
        "s": rng.normal(0, 0.01, (N, 7)),
        "tau": 20 * decay * np.ones(7) + rng.normal(0, 1, (N, 7)),
        "E": np.clip(1 - decay, 0, 1) * np.ones(7),
        "E_star": np.clip(1 - 0.5 * decay, 0, 1) * np.ones(7),
        "sigma": 0.01 + 0.05 * decay * np.ones(7),
        "y_tilde": rng.normal(0, 0.1, (N, 7)),
        "psi": 0.2 * decay[:, 0],
        "psi_star": 0.1 * t * decay[:, 0],
        "pi_hat": pi_hat,
        "pi_true": pi_true,
        "gamma": np.float64(0.3),
    }
    if dDM:
        trace["dDM"] = 1e-4 * decay[:, 0] + 1e-9
    if tau_ext:
        trace["tau_ext"] = np.zeros((N, 7))
        trace["tau_ext"][100:110, 2] = 5.0
    run = root / name
    run.mkdir(parents=True)
    np.savez(run / "trace.npz", **trace)
    err = np.linalg.norm(q - q_d, axis=1)
    metrics = {
        "experiment": "exp1",
        "controller": controller,
        "a": a,
        "duration_s": N * DT,
        "max_tau_norm": float(np.linalg.norm(trace["tau"], axis=1).max()),
        "limit_exceeded": controller == "CA",
        "stopped": False,
        "rms_q_err": float(np.sqrt(np.mean(err**2))),
        "rms_q_err_first_4s": None,
        "final_q_err": float(err[-1]),
        "mass_err_initial": 1.37,
        "mass_err_final": float(abs(pi_hat[-1, 60] - 1.44)),
        "param_drift": 0.0123,
        "min_pseudo_inertia_eig": 1.5e-5,
        "max_sigma": float(trace["sigma"].max()),
        "max_psi_star": float(trace["psi_star"].max()),
        "max_tau_dyn_norm": 114.0,
    }
    (run / "metrics.json").write_text(json.dumps(metrics))
    return metrics


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], list[dict[str, Any]]]:
    root = tmp_path_factory.mktemp("runs")
    specs = [
        ("ca", "CA", 0.0, 0.5, {}),
        ("ca_ava", "CA+AVA", 0.0, 1.0, {"dDM": False}),
        ("ca_eava", "CA+eAVA", 0.21, 0.8, {"tau_ext": True}),
    ]
    metrics = [write_run(root, n, c, a, s, **kw) for n, c, a, s, kw in specs]
    return [root / s[0] for s in specs], metrics


@pytest.fixture(scope="module")
def report(runs: tuple, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_report(runs[0], tmp_path_factory.mktemp("out"))


def table_rows(markdown: str, which: int = 0) -> list[list[str]]:
    """Body rows of the ``which``-th markdown table (0: the first)."""
    tables: list[list[str]] = []
    previous = False
    for ln in markdown.splitlines():
        is_row = ln.startswith("|")
        if is_row and not previous:
            tables.append([])
        if is_row:
            tables[-1].append(ln)
        previous = is_row
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in tables[which][2:]]


def test_make_report_writes_figures_and_markdown(report: Path) -> None:
    out = report.parent
    assert report.name == "report.md"
    md = report.read_text()
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    expected = {"q_err", "q_err_joints", "tau", "E_star_sigma", "psi_star", "m_hat", "dDM",
                "tau_ext"}
    assert {f.removeprefix("exp1_").removesuffix(".png") for f in figures} == expected
    for name in figures:
        png = out / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert "CA+eAVA (a=0.21)" in md


def test_report_table_has_one_row_per_run_with_its_metrics(runs: tuple, report: Path) -> None:
    run_dirs, metrics = runs
    rows = table_rows(report.read_text())
    assert len(rows) == 3
    header = ["run", *METRIC_KEYS]
    for row, run_dir, m in zip(rows, run_dirs, metrics, strict=True):
        cells = dict(zip(header, row, strict=True))
        assert cells["run"] == run_dir.name
        assert cells["controller"] == m["controller"]
        assert float(cells["max_tau_norm"]) == pytest.approx(m["max_tau_norm"], rel=1e-3)
        assert float(cells["rms_q_err"]) == pytest.approx(m["rms_q_err"], rel=1e-3)
        assert cells["limit_exceeded"] == ("yes" if m["limit_exceeded"] else "no")
        assert cells["rms_q_err_first_4s"] == "—"


def test_report_lists_each_joints_largest_error_over_the_last_4s(runs: tuple,
                                                                 report: Path) -> None:
    """The synthetic error is 0.14 exp(-t / scale) on every joint over 4 s: its maximum over the
    last 4 s is the value at t = 0, 0.14 rad, for every run and joint."""
    run_dirs, _ = runs
    rows = table_rows(report.read_text(), which=1)
    assert [r[0] for r in rows] == [d.name for d in run_dirs]
    for row in rows:
        assert [float(c) for c in row[1:]] == pytest.approx([0.14] * 7, rel=1e-9)


def test_metrics_table_formats_values() -> None:
    m = {k: None for k in METRIC_KEYS} | {
        "controller": "CA",
        "a": 0.21,
        "max_tau_norm": 114.0,
        "stopped": True,
        "param_drift": 1.23456789e-5,
    }
    table = metrics_table([m, m])
    header, sep, *body = table.strip().splitlines()
    assert header.split("|")[1].strip() == "experiment"
    assert len(body) == 2
    cells = dict(zip(METRIC_KEYS, table_rows(table)[0], strict=True))
    assert cells == cells | {
        "controller": "CA",
        "a": "0.21",
        "max_tau_norm": "114",
        "stopped": "yes",
        "param_drift": "1.235e-05",
        "duration_s": "—",
    }


def test_cli_defaults_to_the_common_parent(runs: tuple, capsys: pytest.CaptureFixture) -> None:
    run_dirs, _ = runs
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert main(parser.parse_args([str(d) for d in run_dirs])) == 0
    report = run_dirs[0].parent / "report" / "report.md"
    assert report.is_file()
    assert capsys.readouterr().out.strip() == str(report.resolve())


def test_cli_reports_a_missing_trace(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "empty").mkdir()
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert main(parser.parse_args([str(tmp_path / "empty"), "--out", str(tmp_path / "o")])) == 2
    assert "metrics.json" in capsys.readouterr().err
