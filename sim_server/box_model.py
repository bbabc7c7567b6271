"""The box's own model of the robot: the nominal LWR IV+ (no payload, no friction) the KUKA box
computes with, which is all it knows of the arm beyond its configured load.

``gravity_at`` is g(q) of any MuJoCo model (the plant's hold and joint impedance use it on the
nominal model); ``BoxModel`` is what the FRI box reports from the nominal model at a pose:
gravity, the flange Jacobian, the mass matrix and the flange frame.
"""

from __future__ import annotations

import mujoco
import numpy as np

from protocol.robot import FLANGE_BODY


def gravity_at(m: mujoco.MjModel, d: mujoco.MjData, q: np.ndarray, out: np.ndarray) -> None:
    """g(q) of model ``m`` into ``out`` (nv,), using ``d`` as scratch: RNE without the inertial
    term at zero velocity, C(q, 0) 0 + g(q) = g(q). Leaves d's kinematics and COM positions at q
    (what mj_makeM and mj_jacBody need next)."""
    d.qpos[:] = q
    d.qvel[:] = 0.0
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_comVel(m, d)
    mujoco.mj_rne(m, d, 0, out)


class BoxModel:
    """The box's nominal model at a pose, on its own MjData. model: the box's model
    (``Plant.box_model``: the nominal robot, no payload)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self._m = model
        self._d = mujoco.MjData(model)
        self._flange = model.body(FLANGE_BODY).id
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._mass = np.zeros((model.nv, model.nv))
        self._grav = np.zeros(model.nv)

    def at(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(gravity (7,) [Nm], jacobian (42,) at the flange origin, base frame, rows X Y Z RZ RY
        RX, mass matrix (49,), flange frame (12,): 3x4, base frame) at q [rad]."""
        m, d = self._m, self._d
        gravity_at(m, d, q, self._grav)
        mujoco.mj_makeM(m, d)
        mujoco.mj_jacBody(m, d, self._jacp, self._jacr, self._flange)
        mujoco.mj_fullM(m, d, self._mass)
        r = self._jacr
        jac = np.concatenate([self._jacp.ravel(), r[2], r[1], r[0]])  # X Y Z RZ RY RX
        frame = np.empty(12)
        frame.reshape(3, 4)[:, :3] = d.xmat[self._flange].reshape(3, 3)
        frame.reshape(3, 4)[:, 3] = d.xpos[self._flange]
        return self._grav.copy(), jac, self._mass.ravel().copy(), frame
