"""Metrics of a run, computed from its trace (the names are a contract: see README)."""

from __future__ import annotations

from typing import Any

import numpy as np

from daemon.control.model import NominalModel
from daemon.control.pseudo_inertia import pseudo_inertia

#: Joint groups of the per-group metrics (0-based joints): the arm A1, A2, E1, A3 (joints 1-4)
#: and the wrist A4, A5, A6 (joints 5-7).
ARM_JOINTS = slice(0, 4)
WRIST_JOINTS = slice(4, 7)


def mass_error(pi_hat: np.ndarray, pi_true: np.ndarray, links: np.ndarray) -> float:
    """sum_i |m_hat_i - m_i| over the given (0-based) links [kg]."""
    return float(np.abs(pi_hat[10 * links] - pi_true[10 * links]).sum())


def gravity_free_torque_norm(
    trace: dict[str, np.ndarray], nominal: NominalModel, stride: int = 1
) -> float:
    """max_k ||tau_k - g_hat(q_k)|| with g_hat from that tick's estimate pi_hat_k."""
    best = 0.0
    last = None
    for k in range(0, len(trace["t"]), stride):
        pk = trace["pi_hat"][k]
        if last is None or not np.array_equal(pk, last):
            nominal.set_parameters(pk)
            last = pk
        g = nominal.gravity(trace["q"][k])
        best = max(best, float(np.linalg.norm(trace["tau"][k] - g)))
    return best


def group_rms(q_err: np.ndarray, joints: slice, rows: np.ndarray | None = None) -> float | None:
    """RMS over ticks of the Euclidean norm of q_err[:, joints] [rad] (rows: a boolean tick
    mask; None: every tick); None if no tick is selected."""
    e = q_err if rows is None else q_err[rows]
    if not len(e):
        return None
    return float(np.sqrt(np.mean(np.sum(e[:, joints] ** 2, axis=1))))


def compute(
    trace: dict[str, np.ndarray],
    *,
    experiment: str,
    controller: str,
    a: float,
    adapt_links: np.ndarray,
    limit_exceeded: bool,
    stopped: bool,
    nominal: NominalModel | None = None,
) -> dict[str, Any]:
    """The metrics.json dict of a trace. adapt_links: 0-based indices of the adapted links."""
    t = trace["t"]
    q_err = trace["q"] - trace["q_d"]
    err = np.linalg.norm(q_err, axis=1)
    dt = float(t[1] - t[0]) if len(t) > 1 else 1e-3
    duration = float(len(t) * dt)
    first = t < 4.0
    last = t >= t[-1] - 1.0 + 0.5 * dt
    last4 = t >= t[-1] - 4.0 + 0.5 * dt
    links = np.asarray(adapt_links, dtype=int)
    pi_true = trace["pi_true"]
    pi_hat = trace["pi_hat"]
    stride = max(1, len(t) // 2000)  # eigenvalues on a subsample (every tick above 2000 rows)
    sample = pi_hat[::stride].reshape(-1, 7, 10)[:, links]
    min_eig = float(np.linalg.eigvalsh(pseudo_inertia(sample)).min()) if len(links) else float(
        np.linalg.eigvalsh(pseudo_inertia(pi_hat[0].reshape(7, 10))).min()
    )
    tau_norm = np.linalg.norm(trace["tau"], axis=1)
    nominal = nominal if nominal is not None else NominalModel()
    return {
        "experiment": experiment,
        "controller": controller,
        "a": float(a),
        "duration_s": duration,
        "max_tau_norm": float(tau_norm.max()),
        "limit_exceeded": bool(limit_exceeded),
        "stopped": bool(stopped),
        "rms_q_err": float(np.sqrt(np.mean(err**2))),
        "rms_q_err_first_4s": float(np.sqrt(np.mean(err[first] ** 2))) if first.any() else None,
        "final_q_err": float(err[last].mean()),
        "rms_q_err_arm": group_rms(q_err, ARM_JOINTS),
        "rms_q_err_wrist": group_rms(q_err, WRIST_JOINTS),
        "rms_q_err_arm_first_4s": group_rms(q_err, ARM_JOINTS, first),
        "rms_q_err_wrist_first_4s": group_rms(q_err, WRIST_JOINTS, first),
        "final_q_err_per_joint": np.abs(q_err[last]).mean(axis=0).tolist(),
        "max_q_err_last_4s_per_joint": np.abs(q_err[last4]).max(axis=0).tolist(),
        "mass_err_initial": mass_error(pi_hat[0], pi_true, links),
        "mass_err_final": mass_error(pi_hat[-1], pi_true, links),
        "param_drift": float(np.sum(trace["dDM"])),
        "min_pseudo_inertia_eig": min_eig,
        "max_sigma": float(trace["sigma"].max()),
        "max_psi_star": float(trace["psi_star"].max()),
        "max_tau_dyn_norm": gravity_free_torque_norm(trace, nominal),
    }
