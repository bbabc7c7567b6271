"""Desired joint trajectories q_d(t) with continuous, bounded derivatives."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.robot import N_JOINTS


@dataclass(frozen=True)
class Trajectory:
    """q_d(t) = q0 + q_dev (1 - cos(omega t)) (experiment 2); q_dev = 0 is regulation at q0.

    q0, q_dev: (7,) [rad]; omega [rad/s].
    """

    q0: np.ndarray
    q_dev: np.ndarray
    omega: float = 0.0

    @staticmethod
    def regulation(q0: np.ndarray) -> Trajectory:
        """Constant q_d = q0."""
        return Trajectory(np.asarray(q0, dtype=float), np.zeros(N_JOINTS), 0.0)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_d, dq_d, ddq_d) at time t [s]."""
        if self.omega == 0.0:
            z = np.zeros(N_JOINTS)
            return self.q0 + 0.0, z, z.copy()
        c = np.cos(self.omega * t)
        s = np.sin(self.omega * t)
        return (
            self.q0 + self.q_dev * (1.0 - c),
            self.q_dev * (self.omega * s),
            self.q_dev * (self.omega * self.omega * c),
        )
