"""The scenario's disturbances on the plant: joint torque impulses and Cartesian pushes,
scheduled on the 1 kHz tick grid and applied into MuJoCo before each step.

A disturbance is active during the step from tick k when round(t0 / DT) <= k < that +
round(duration / DT) (at least one tick). Impulses go into ``qfrc_applied``; pushes into
``xfrc_applied`` at the body frame origin (constant, or a half sine sampled at the tick's
midpoint). Their joint-space sum, impulses + J^T F, is the ground-truth external torque
(``Plant.measure``'s tau_ext).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from protocol.robot import DT
from sim_server.scenarios import PlantConfig


class Disturbances:
    """The impulses and pushes of ``cfg`` on ``model``/``data`` (the plant's MuJoCo model and
    data, whose arrays it writes)."""

    def __init__(self, cfg: PlantConfig, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self._model, self._data = model, data
        self._impulses = [
            (
                imp.joint - 1,
                round(imp.t0 / DT),
                round(imp.t0 / DT) + max(1, round(imp.duration / DT)),
                imp.torque,
            )
            for imp in cfg.impulses
        ]
        self._pushes = [
            (
                model.body(p.body).id,
                round(p.t0 / DT),
                max(1, round(p.duration / DT)),
                np.array(p.force, dtype=float),
                p.profile == "half_sine",
            )
            for p in cfg.pushes
        ]
        self._jacp = np.zeros((3, model.nv))
        self._f3, self._r3, self._m3 = np.zeros(3), np.zeros(3), np.zeros(3)
        # Views into MjData (stable for the life of data).
        self._qfrc = data.qfrc_applied
        self._xpos, self._xipos, self._xfrc = data.xpos, data.xipos, data.xfrc_applied
        self._xfrc_dirty = False

    def apply(self, k: int, tau_ext: np.ndarray) -> None:
        """The disturbances of tick k: impulses into qfrc_applied, pushes into xfrc_applied;
        their joint-space sum (impulses + J^T F) [Nm] into tau_ext (7,), using the kinematics
        mj_step1 just computed. Without any disturbance tau_ext stays as it is (zero)."""
        if not (self._impulses or self._pushes):
            return  # tau_ext stays zero, as does qfrc_applied
        tau_ext[:] = 0.0
        for j, k0, k1, torque in self._impulses:
            if k0 <= k < k1:
                tau_ext[j] += torque
        self._qfrc[:] = tau_ext
        if self._xfrc_dirty:
            self._xfrc[:] = 0.0
            self._xfrc_dirty = False
        f, r, moment = self._f3, self._r3, self._m3
        for body, k0, n, force, half_sine in self._pushes:
            if not k0 <= k < k0 + n:
                continue
            # Half sine sampled at the tick's midpoint: F sin(pi (k - k0 + 1/2) / n).
            np.multiply(force, math.sin(math.pi * (k - k0 + 0.5) / n) if half_sine else 1.0, out=f)
            # xfrc_applied acts at the body's COM; add the moment (x_origin - x_com) x F so the
            # force acts at the body frame origin.
            np.subtract(self._xpos[body], self._xipos[body], out=r)
            mujoco.mju_cross(moment, r, f)
            xfrc = self._xfrc[body]
            xfrc[:3] += f
            xfrc[3:] += moment
            mujoco.mj_jacBody(self._model, self._data, self._jacp, None, body)
            tau_ext += self._jacp.T @ f  # tau_ext = J^T F, J: translational Jacobian at the origin
            self._xfrc_dirty = True
