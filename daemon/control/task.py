"""The task section of a config: the desired pose q0, the initial error, the trajectory q_d(t).

Shared by the daemon (which needs q_d(t)) and the experiments (which also set the plant's initial
pose q(0) = q_d(0) + initial_error).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from daemon.control.trajectory import Trajectory
from daemon.errors import ConfigError
from protocol.robot import N_JOINTS, limits


def _joint_list(d: dict[str, Any], key: str, prefix: str) -> np.ndarray:
    raw = d.get(key)
    try:
        a = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (N_JOINTS,) or not np.all(np.isfinite(a)):
        raise ConfigError(f"{prefix}.{key}", f"expected {N_JOINTS} finite numbers, got {raw!r}")
    return a


@dataclass(frozen=True)
class Task:
    """q0: desired pose at t = 0 [rad]; initial_error: q(0) - q_d(0) [rad]; trajectory: q_d(t)."""

    q0: np.ndarray
    initial_error: np.ndarray
    trajectory: Trajectory

    @staticmethod
    def from_dict(d: Any, prefix: str = "task") -> Task:
        if not isinstance(d, dict):
            raise ConfigError(prefix, "expected a mapping")
        unknown = sorted(set(d) - {"q0", "initial_error", "trajectory"})
        if unknown:
            raise ConfigError(f"{prefix}.{unknown[0]}", "unknown key")
        q0 = _joint_list(d, "q0", prefix)
        lim = limits()
        if np.any(q0 <= lim.q_min) or np.any(q0 >= lim.q_max):
            raise ConfigError(f"{prefix}.q0", "outside the joint range")
        err = np.zeros(N_JOINTS)
        if "initial_error" in d:
            err = _joint_list(d, "initial_error", prefix)
        tr = d.get("trajectory", {"type": "regulation"})
        if not isinstance(tr, dict):
            raise ConfigError(f"{prefix}.trajectory", "expected a mapping")
        kind = tr.get("type")
        if kind == "regulation":
            traj = Trajectory.regulation(q0)
        elif kind == "cosine":
            omega = tr.get("omega")
            if isinstance(omega, bool) or not isinstance(omega, int | float) or omega <= 0:
                raise ConfigError(f"{prefix}.trajectory.omega", f"must be > 0, got {omega!r}")
            traj = Trajectory(q0, _joint_list(tr, "q_dev", f"{prefix}.trajectory"), float(omega))
        else:
            raise ConfigError(
                f"{prefix}.trajectory.type", f"must be 'regulation' or 'cosine', got {kind!r}"
            )
        return Task(q0=q0, initial_error=err, trajectory=traj)
