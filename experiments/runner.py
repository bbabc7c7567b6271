"""Headless runner: controller and MuJoCo plant in lockstep in one process, deterministic.

Each tick: the plant measures (q, dq), the controller steps, the command goes to the plant,
which saturates, monitors limits and integrates 1 ms. The run ends at the duration or when the
plant stops on a limit violation (as the KUKA box stops commanding).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from daemon.control.controller import AdaptiveController
from daemon.control.model import N_PARAMS
from experiments import metrics as metrics_mod
from experiments.config import Experiment
from protocol.robot import DT, N_JOINTS, limits
from sim_server.plant import Plant

VEC_FIELDS = ("q", "dq", "q_d", "dq_d", "s", "tau", "E", "E_star", "sigma", "y_tilde", "tau_ext")
SCALAR_FIELDS = ("psi", "psi_star", "dDM")


class TraceRecorder:
    """Preallocated trace arrays, one row per control tick (the trace.npz contract)."""

    def __init__(self, n: int) -> None:
        self.n = 0
        self.t = np.zeros(n)
        self.vec = {k: np.zeros((n, N_JOINTS)) for k in VEC_FIELDS}
        self.scalar = {k: np.zeros(n) for k in SCALAR_FIELDS}
        self.pi_hat = np.zeros((n, N_PARAMS))

    def record(self, t: float, q: np.ndarray, dq: np.ndarray, ctrl: AdaptiveController,
               tau_ext: np.ndarray) -> None:
        k = self.n
        d = ctrl.diag
        self.t[k] = t
        v = self.vec
        v["q"][k] = q
        v["dq"][k] = dq
        v["q_d"][k] = d.q_d
        v["dq_d"][k] = d.dq_d
        v["s"][k] = d.s
        v["tau"][k] = d.tau
        v["E"][k] = d.E
        v["E_star"][k] = d.E_star
        v["sigma"][k] = d.sigma
        v["y_tilde"][k] = d.y_tilde
        v["tau_ext"][k] = tau_ext
        self.scalar["psi"][k] = d.psi
        self.scalar["psi_star"][k] = d.psi_star
        self.scalar["dDM"][k] = d.dDM
        self.pi_hat[k] = d.pi_hat
        self.n += 1

    def arrays(self, pi_true: np.ndarray, gamma: float) -> dict[str, np.ndarray]:
        n = self.n
        out: dict[str, np.ndarray] = {"t": self.t[:n].copy()}
        out.update({k: a[:n].copy() for k, a in self.vec.items()})
        out.update({k: a[:n].copy() for k, a in self.scalar.items()})
        out["pi_hat"] = self.pi_hat[:n].copy()
        out["pi_true"] = np.asarray(pi_true, dtype=float).copy()
        out["gamma"] = np.asarray(float(gamma))
        return out


@dataclass
class RunResult:
    """A finished run: the trace arrays, the metrics dict, and where they were written."""

    trace: dict[str, np.ndarray]
    metrics: dict[str, Any]
    out_dir: Path | None
    wall_s: float


def _progress(stream: Any) -> Callable[[float, float], None] | None:
    if not getattr(stream, "isatty", lambda: False)():
        return None

    def show(t: float, total: float) -> None:
        width = 30
        done = int(width * t / total)
        stream.write(f"\r  [{'#' * done}{'.' * (width - done)}] {t:6.2f} / {total:.2f} s")
        stream.flush()

    return show


def run_experiment(
    exp: Experiment,
    controller: str,
    *,
    a: float | None = None,
    ideal: bool = False,
    duration: float | None = None,
    seed: int = 0,
    out: Path | None = None,
    progress: bool = True,
) -> RunResult:
    """Run ``exp`` with ``controller`` in process; write trace.npz and metrics.json to ``out``."""
    cfg = exp.controller_config(controller, a)
    plant_cfg = exp.plant.ideal() if ideal else exp.plant
    total = float(duration if duration is not None else exp.duration_s)
    n_ticks = int(round(total / DT))
    traj = exp.task.trajectory
    q_init = traj(0.0)[0] + exp.task.initial_error
    plant = Plant(plant_cfg, seed=seed, q0=q_init)
    ctrl = AdaptiveController(cfg, traj)
    rec = TraceRecorder(n_ticks)
    tau_max = np.asarray(limits().tau_max)
    show = _progress(sys.stderr) if progress else None
    applied = np.zeros(N_JOINTS)
    wall0 = time.perf_counter()
    for k in range(n_ticks):
        q, dq, _tau_msr, tau_ext = plant.measure()
        t = k * DT
        tau = ctrl.step(t, q, dq, applied)
        rec.record(t, q, dq, ctrl, tau_ext)
        plant.step(tau)
        if plant.stopped:
            break
        np.clip(tau, -tau_max, tau_max, out=applied)  # what the box applied over the period
        if show is not None and k % 250 == 0:
            show(t, total)
    wall = time.perf_counter() - wall0
    if show is not None:
        show(rec.n * DT, total)
        sys.stderr.write("\n")
    trace = rec.arrays(plant.pi_true, cfg.gamma)
    m = metrics_mod.compute(
        trace,
        experiment=exp.name,
        controller=controller,
        a=float(cfg.a[0]),
        adapt_links=np.flatnonzero(cfg.adapt_mask),
        limit_exceeded=plant.limit_exceeded,
        stopped=plant.stopped,
        nominal=ctrl.nominal,
    )
    m["violation"] = plant.violation
    m["ideal"] = bool(ideal)
    m["seed"] = int(seed)
    m["wall_s"] = wall
    if out is not None:
        write_run(out, trace, m)
    return RunResult(trace=trace, metrics=m, out_dir=out, wall_s=wall)


def write_run(out: Path, trace: dict[str, np.ndarray], metrics: dict[str, Any]) -> None:
    """Write DIR/trace.npz and DIR/metrics.json."""
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "trace.npz", **trace)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
