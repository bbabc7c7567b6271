"""The controller's nominal model: Pinocchio loaded from the robot description's MJCF."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from protocol.robot import LWR4PLUS_XML, N_JOINTS

N_PARAMS = 10 * N_JOINTS
_LOWER = np.tril_indices(N_JOINTS, -1)


class NominalModel:
    """Pinocchio model of the arm; link parameters in Pinocchio's order (70,).

    The base is fixed, so links 1..7 are Pinocchio joints 1..7 and the regressor is (7, 70).
    """

    def __init__(self, mjcf: Path = LWR4PLUS_XML) -> None:
        self.model = pin.buildModelFromMJCF(str(mjcf))
        if self.model.nv != N_JOINTS or self.model.njoints != N_JOINTS + 1:
            raise ValueError(f"{mjcf}: expected a fixed-base {N_JOINTS}-joint chain")
        self.data = self.model.createData()
        self.pi_nominal = np.concatenate(
            [self.model.inertias[i].toDynamicParameters() for i in range(1, N_JOINTS + 1)]
        )
        self.pi_nominal.setflags(write=False)

    def regressor(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """Y(q, dq, ddq) (7, 70) with Y pi = M ddq + C dq + g (a fresh copy)."""
        return pin.computeJointTorqueRegressor(self.model, self.data, q, dq, ddq).copy()

    def set_parameters(self, pi: np.ndarray, links: np.ndarray | None = None) -> None:
        """Use ``pi`` (70,) as the model's link parameters (for M_hat, g_hat); ``links``
        (0-based) restricts the update to those links."""
        for i in range(N_JOINTS) if links is None else links.tolist():
            self.model.inertias[i + 1] = pin.Inertia.FromDynamicParameters(pi[10 * i : 10 * i + 10])

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) (7, 7) with the current parameters (CRBA fills the upper triangle)."""
        m = pin.crba(self.model, self.data, q).copy()
        m[_LOWER] = m.T[_LOWER]
        return m

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q) (7,) with the current parameters."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """C(q, dq) (7, 7), Christoffel-consistent (Pinocchio), current parameters."""
        return pin.computeCoriolisMatrix(self.model, self.data, q, dq).copy()
