"""Paper-style figures and a markdown report from run directories (trace.npz + metrics.json).

Runs of one experiment are compared side by side, as in Figs. 3–6 of the paper: tracking error
norm ‖q̃‖ and |q̃_j| per joint (with a table of each joint's largest error over the last 4 s),
commanded torque norm ‖τ‖, E* and σ per joint, ψ*, m̂ of the adapted links against the true
mass, ΔD_M. ``eava report RUN_DIR... [--out DIR]`` calls ``main``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure  # Agg canvas, no pyplot state

from daemon.diagnostics import JOINT_COLORS
from protocol.robot import JOINT_NAMES, N_JOINTS

#: metrics.json keys, in table order (the contract's names).
METRIC_KEYS = (
    "experiment",
    "controller",
    "a",
    "duration_s",
    "max_tau_norm",
    "limit_exceeded",
    "stopped",
    "rms_q_err",
    "rms_q_err_first_4s",
    "rms_q_err_arm",
    "rms_q_err_wrist",
    "rms_q_err_arm_first_4s",
    "rms_q_err_wrist_first_4s",
    "final_q_err",
    "mass_err_initial",
    "mass_err_final",
    "param_drift",
    "min_pseudo_inertia_eig",
    "max_sigma",
    "max_psi_star",
    "max_tau_dyn_norm",
)

_JOINT_COLORS = tuple("#{:02x}{:02x}{:02x}".format(*rgb) for rgb in JOINT_COLORS)  # the viewer's
_RUN_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf")
_DPI = 120


@dataclass(frozen=True)
class Run:
    """One run directory: its name, metrics.json and trace.npz arrays."""

    name: str
    metrics: dict[str, Any]
    trace: dict[str, np.ndarray]

    @property
    def label(self) -> str:
        """Controller name, with a_i for eAVA runs (as in the paper's legends)."""
        ctrl = str(self.metrics.get("controller", self.name))
        a = self.metrics.get("a")
        if "eava" in ctrl.lower() and isinstance(a, int | float) and not isinstance(a, bool):
            return f"{ctrl} (a={a:g})"
        return ctrl


def load_run(run_dir: Path) -> Run:
    """Read ``run_dir/metrics.json`` and ``run_dir/trace.npz``; FileNotFoundError if absent."""
    run_dir = Path(run_dir)
    for name in ("metrics.json", "trace.npz"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"{run_dir}: no {name}")
    metrics = json.loads((run_dir / "metrics.json").read_text())
    with np.load(run_dir / "trace.npz") as npz:
        trace = {k: np.asarray(npz[k]) for k in npz.files}
    for key in ("t", "q", "q_d", "tau"):
        if key not in trace:
            raise ValueError(f"{run_dir / 'trace.npz'}: no {key!r}")
    return Run(run_dir.name, metrics, trace)


# --- table ----------------------------------------------------------------------------------


def _cell(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "—" if math.isnan(value) else f"{value:.4g}"
    return str(value).replace("|", "\\|")


def metrics_table(metrics: Sequence[dict[str, Any]], runs: Sequence[str] | None = None) -> str:
    """Markdown table, one row per metrics dict, columns METRIC_KEYS (plus ``run`` if given)."""
    keys = list(METRIC_KEYS)
    header = (["run"] if runs is not None else []) + keys
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for i, m in enumerate(metrics):
        cells = ([runs[i]] if runs is not None else []) + [_cell(m.get(k)) for k in keys]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# --- figures --------------------------------------------------------------------------------


def _q_err_norm(tr: dict[str, np.ndarray]) -> np.ndarray:
    return np.linalg.norm(tr["q"] - tr["q_d"], axis=1)


def _masses(tr: dict[str, np.ndarray]) -> np.ndarray | None:
    if "pi_hat" not in tr:
        return None
    return tr["pi_hat"].reshape(len(tr["t"]), N_JOINTS, 10)[:, :, 0]


def adapted_links(runs: Sequence[Run]) -> list[int]:
    """0-based links whose m̂ changes during any run (link 7 if none does)."""
    moving: set[int] = set()
    for run in runs:
        m = _masses(run.trace)
        if m is not None and len(m):
            span = m.max(axis=0) - m.min(axis=0)
            moving |= set(np.flatnonzero(span > 1e-9 * np.maximum(1.0, np.abs(m[0]))).tolist())
    return sorted(moving) or [N_JOINTS - 1]


def _psi_rise(tr: dict[str, np.ndarray]) -> tuple[float, float] | None:
    """Interval in which ψ* rises from zero to its maximum (the paper's shaded rectangles)."""
    if "psi_star" not in tr or not len(tr["psi_star"]):
        return None
    p, t = tr["psi_star"], tr["t"]
    k_max = int(np.argmax(p))
    if p[k_max] <= 0:
        return None
    above = np.flatnonzero(p[: k_max + 1] > 0.01 * p[k_max])
    return float(t[above[0]]), float(t[k_max])


def _overlay(
    ax: Axes, runs: Sequence[Run], fn: Any, ylabel: str, title: str, log: bool = False
) -> None:
    positive = True
    for i, run in enumerate(runs):
        y = fn(run.trace)
        if y is not None:
            ax.plot(
                run.trace["t"], y, color=_RUN_COLORS[i % len(_RUN_COLORS)], lw=1.2, label=run.label
            )
            positive = positive and bool(np.all(np.asarray(y) > 0))
    if log and ax.lines and positive:
        ax.set_yscale("log")
    ax.set(title=title, xlabel="t [s]", ylabel=ylabel)
    ax.grid(alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=7)


def _save(fig: Figure, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    return path.name


def _fig_tracking(runs: Sequence[Run], path: Path) -> str:
    fig = Figure(figsize=(7, 3.2))
    _overlay(fig.add_subplot(), runs, _q_err_norm, "‖q̃‖ [rad]", "Tracking error norm")
    return _save(fig, path)


def _fig_joint_errors(runs: Sequence[Run], path: Path) -> str:
    """|q̃_j| per joint (one panel per joint A1 … A6), every run overlaid."""
    fig = Figure(figsize=(10, 5.6))
    axes = fig.subplots(2, 4, sharex=True)
    for j, ax in enumerate(axes.flat[:N_JOINTS]):
        for i, run in enumerate(runs):
            tr = run.trace
            ax.plot(tr["t"], np.abs(tr["q"][:, j] - tr["q_d"][:, j]),
                    color=_RUN_COLORS[i % len(_RUN_COLORS)], lw=1, label=run.label)
        group = "arm" if j < 4 else "wrist"
        ax.set(title=f"{JOINT_NAMES[j]} ({group})", ylabel="|q̃| [rad]")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    axes.flat[N_JOINTS].set_visible(False)
    axes.flat[0].legend(fontsize=6)
    return _save(fig, path)


def joint_error_table(runs: Sequence[Run], window: float = 4.0) -> str:
    """Markdown table: per run, max |q̃_j| [rad] over the last ``window`` seconds, per joint."""
    lines = ["| run | " + " | ".join(JOINT_NAMES) + " |", "|" + "---|" * (N_JOINTS + 1)]
    for run in runs:
        t, e = run.trace["t"], np.abs(run.trace["q"] - run.trace["q_d"])
        rows = t >= t[-1] - window + 0.5 * (t[1] - t[0] if len(t) > 1 else 0.0)
        cells = [_cell(float(v)) for v in e[rows].max(axis=0)]
        lines.append(f"| {run.name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _fig_torque(runs: Sequence[Run], path: Path) -> str:
    fig = Figure(figsize=(7, 3.2))

    def norm(tr: dict[str, np.ndarray]) -> np.ndarray:
        return np.linalg.norm(tr["tau"], axis=1)

    _overlay(fig.add_subplot(), runs, norm, "‖τ_cmd‖ [Nm]", "Commanded torque norm")
    return _save(fig, path)


def _fig_blending(runs: Sequence[Run], path: Path) -> str:
    """E* (top) and σ (bottom) per joint; one column per controller."""
    n = len(runs)
    fig = Figure(figsize=(3.4 * n + 0.8, 5.2))
    axes = fig.subplots(2, n, squeeze=False, sharex="col")
    for c, run in enumerate(runs):
        for r, (key, sym) in enumerate((("E_star", "E*"), ("sigma", "σ"))):
            ax = axes[r, c]
            if key in run.trace:
                for j in range(N_JOINTS):
                    ax.plot(
                        run.trace["t"],
                        run.trace[key][:, j],
                        color=_JOINT_COLORS[j],
                        lw=1,
                        label=JOINT_NAMES[j],
                    )
            ax.set(title=f"{run.label}: {sym}" if r == 0 else sym, ylabel=sym)
            ax.grid(alpha=0.3)
            if r == 1:
                ax.set_xlabel("t [s]")
        axes[0, c].set_ylim(-0.05, 1.05)
    axes[0, 0].legend(fontsize=6, ncol=2)
    return _save(fig, path)


def _fig_psi_star(runs: Sequence[Run], path: Path) -> str:
    fig = Figure(figsize=(7, 3.2))
    ax = fig.add_subplot()
    _overlay(ax, runs, lambda tr: tr.get("psi_star"), "ψ*", "Uncertainty measure ψ*")
    for i, run in enumerate(runs):
        rise = _psi_rise(run.trace) if "eava" in run.label.lower() else None
        if rise is not None:
            ax.axvspan(*rise, color=_RUN_COLORS[i % len(_RUN_COLORS)], alpha=0.12, lw=0)
    return _save(fig, path)


def _fig_mass(runs: Sequence[Run], links: list[int], path: Path) -> str:
    cols = min(len(links), 4)
    rows = math.ceil(len(links) / cols)
    fig = Figure(figsize=(3.4 * cols + 0.6, 2.9 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, link in zip(axes.flat, links, strict=False):
        for i, run in enumerate(runs):
            m = _masses(run.trace)
            if m is not None:
                ax.plot(
                    run.trace["t"],
                    m[:, link],
                    color=_RUN_COLORS[i % len(_RUN_COLORS)],
                    lw=1.2,
                    label=run.label,
                )
        truth = next((r.trace["pi_true"] for r in runs if "pi_true" in r.trace), None)
        if truth is not None:
            ax.axhline(float(truth[10 * link]), color="k", ls="--", lw=1, label="true")
        ax.set(title=f"m̂{link + 1}", xlabel="t [s]", ylabel="[kg]")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(links) :]:
        ax.set_visible(False)
    axes[0, 0].legend(fontsize=7)
    return _save(fig, path)


def _fig_ddm(runs: Sequence[Run], path: Path) -> str:
    fig = Figure(figsize=(7, 3.2))
    _overlay(
        fig.add_subplot(),
        runs,
        lambda tr: tr.get("dDM"),
        "ΔD_M",
        "Parameter update ΔD_M (eq. 5)",
        log=True,
    )
    return _save(fig, path)


def _fig_tau_ext(run: Run, path: Path) -> str:
    fig = Figure(figsize=(7, 3.2))
    ax = fig.add_subplot()
    for j in range(N_JOINTS):
        ax.plot(
            run.trace["t"],
            run.trace["tau_ext"][:, j],
            color=_JOINT_COLORS[j],
            lw=1,
            label=JOINT_NAMES[j],
        )
    ax.set(title=f"External torque τ_ext ({run.label})", xlabel="t [s]", ylabel="[Nm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=4)
    return _save(fig, path)


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text) or "experiment"


def experiment_figures(runs: Sequence[Run], out_dir: Path, prefix: str) -> list[str]:
    """Write the figures comparing ``runs`` (one experiment); returns their file names."""
    names = [
        _fig_tracking(runs, out_dir / f"{prefix}_q_err.png"),
        _fig_joint_errors(runs, out_dir / f"{prefix}_q_err_joints.png"),
        _fig_torque(runs, out_dir / f"{prefix}_tau.png"),
    ]
    if any("E_star" in r.trace or "sigma" in r.trace for r in runs):
        names.append(_fig_blending(runs, out_dir / f"{prefix}_E_star_sigma.png"))
    if any("psi_star" in r.trace for r in runs):
        names.append(_fig_psi_star(runs, out_dir / f"{prefix}_psi_star.png"))
    if any("pi_hat" in r.trace for r in runs):
        names.append(_fig_mass(runs, adapted_links(runs), out_dir / f"{prefix}_m_hat.png"))
    if any("dDM" in r.trace for r in runs):
        names.append(_fig_ddm(runs, out_dir / f"{prefix}_dDM.png"))
    with_ext = [r for r in runs if "tau_ext" in r.trace and np.any(r.trace["tau_ext"] != 0)]
    if with_ext:
        names.append(_fig_tau_ext(with_ext[0], out_dir / f"{prefix}_tau_ext.png"))
    return names


# --- report ---------------------------------------------------------------------------------


def make_report(run_dirs: Sequence[Path], out_dir: Path) -> Path:
    """Write figures per experiment and ``report.md`` into out_dir; returns report.md's path."""
    if not run_dirs:
        raise ValueError("make_report: no run directories")
    runs = [load_run(Path(d)) for d in run_dirs]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    by_exp: dict[str, list[Run]] = {}
    for run in runs:
        by_exp.setdefault(str(run.metrics.get("experiment", "experiment")), []).append(run)

    md = [f"# eava report: {', '.join(by_exp)}", "", "## Metrics", ""]
    md.append(metrics_table([r.metrics for r in runs], runs=[r.name for r in runs]))
    for exp, exp_runs in by_exp.items():
        md += [f"## {exp}", "", "Controllers: " + ", ".join(r.label for r in exp_runs), ""]
        md += ["max |q̃_j| [rad] over the last 4 s:", "", joint_error_table(exp_runs)]
        for name in experiment_figures(exp_runs, out_dir, _slug(exp)):
            md += [f"![{name}]({name})", ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(md))
    return path


def default_out_dir(run_dirs: Sequence[Path]) -> Path:
    """The run directories' common parent / ``report``."""
    parents = [str(Path(d).resolve().parent) for d in run_dirs]
    return Path(os.path.commonpath(parents)) / "report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``eava report``: RUN_DIR... [--out DIR]."""
    parser.add_argument(
        "runs",
        nargs="+",
        type=Path,
        metavar="RUN_DIR",
        help="run directories holding trace.npz and metrics.json",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output directory (default: the runs' common parent / report)",
    )


def main(args: argparse.Namespace) -> int:
    """Run ``eava report``; prints report.md's path. 0 on success, 2 on bad input."""
    out = args.out if args.out is not None else default_out_dir(args.runs)
    try:
        path = make_report(args.runs, out)
    except (FileNotFoundError, ValueError) as exc:
        print(f"eava report: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0
