"""The box's joint spring-damper on the plant: the hold after a stop and the commanded joint
impedance, both written into MuJoCo's joint stiffness, qpos_spring and dof_damping (on top of
the scenario's friction) so the implicit integrator treats the damping implicitly.

Joint impedance (``Plant.command_impedance``, the FRI box in CMD): every step applies
tau = tau_add + g_box(q) + k (q_ref - q) - D dq with the step's own q, dq; g_box(q) is the
nominal model's gravity, re-evaluated per step. With k = D = 0 it is pure torque control with
gravity compensation. The spring is explicit, the damping implicit: a step is stable while
DT^2 k < 4 I + 2 DT D (I the joint's true inertia). Without armature A6 (joint 7, I = 4.7e-5
kg m^2 bare) needs D > DT k / 2, e.g. D = 0.14 Nm s/rad at k = 200 (damping ratio 0.7): an
undamped k = 200 diverges there.

Hold (the box's fallback, ``Plant.stop``): tau = g_box(q) + K (q_stop - q) - D dq, with g_box
the gravity of the *nominal* robot (no payload: the box knows only its configured load),
K = ``HOLD_STIFFNESS``, D = ``HOLD_DAMPING``. The spring to the stopped pose is what the box's
position hold does; without it the unmodelled payload (up to ~12 Nm at A2 for the paper's
1.37 kg at ~0.9 m) would make the arm sag under damping alone. Implicit damping keeps it stable
at 1 ms even for A6, whose inertia (2.5e-5 kg m^2) would make an explicit D dq term diverge.
"""

from __future__ import annotations

import mujoco
import numpy as np

from protocol.robot import N_JOINTS

HOLD_STIFFNESS = 1000.0  # [Nm/rad] position hold after a stop (KRC joint-impedance order)
HOLD_DAMPING = 30.0  # [Nm s/rad] added to the joints' viscous friction while holding


class JointImpedance:
    """The spring-damper of ``model`` (the plant's; its scenario springs and friction are the
    base it adds to). hold_stiffness [Nm/rad], hold_damping [Nm s/rad]: the hold gains, scalar
    or (7,), >= 0. ``active``: whether the commanded impedance is on (not the hold)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        hold_stiffness: float | np.ndarray = HOLD_STIFFNESS,
        hold_damping: float | np.ndarray = HOLD_DAMPING,
    ) -> None:
        self._model = model
        self.hold_k = np.broadcast_to(np.asarray(hold_stiffness, float), (N_JOINTS,)).copy()
        self.hold_d = np.broadcast_to(np.asarray(hold_damping, float), (N_JOINTS,)).copy()
        if np.any(self.hold_k < 0) or np.any(self.hold_d < 0):
            raise ValueError("Plant: hold_stiffness and hold_damping must be >= 0")
        self._damping0 = model.dof_damping.copy()  # the scenario's viscous friction
        self._stiffness0 = model.jnt_stiffness.copy()
        self._spring0 = model.qpos_spring.copy()
        self.active = False
        self._k = np.zeros(N_JOINTS)
        self._d = np.zeros(N_JOINTS)
        self._q_ref = np.zeros(N_JOINTS)
        self._work = np.zeros(N_JOINTS)

    def command(self, q_ref: np.ndarray, k: np.ndarray, d: np.ndarray) -> None:
        """Turn the joint impedance on: spring to q_ref [rad] with stiffness k [Nm/rad], damping
        d [Nm s/rad] ((7,) each, checked by the caller)."""
        self.active = True
        self._q_ref[:] = q_ref
        self._k[:] = k
        self._d[:] = d
        m, k0 = self._model, self._stiffness0
        k_total = k0 + k
        m.jnt_stiffness[:] = k_total
        # One spring with the scenario's: k0 (s0 - q) + k (q_ref - q) = (k0 + k) (s - q).
        has = k_total > 0.0
        m.qpos_spring[:] = np.where(
            has, (k0 * self._spring0 + k * q_ref) / np.where(has, k_total, 1.0), self._spring0
        )
        m.dof_damping[:] = self._damping0 + d

    def hold(self, q_stop: np.ndarray) -> None:
        """The hold's spring to q_stop [rad] and its damping (replaces the commanded impedance)."""
        self.active = False
        m = self._model
        m.jnt_stiffness[:] = self._stiffness0 + self.hold_k
        m.qpos_spring[:] = q_stop
        m.dof_damping[:] = self._damping0 + self.hold_d

    def release(self) -> None:
        """Back to the scenario's springs and friction (no impedance, no hold)."""
        self.active = False
        m = self._model
        m.jnt_stiffness[:] = self._stiffness0
        m.qpos_spring[:] = self._spring0
        m.dof_damping[:] = self._damping0

    def commanded_torque(
        self, q: np.ndarray, dq: np.ndarray, g: np.ndarray, tau: np.ndarray, out: np.ndarray
    ) -> None:
        """The impedance law's motor torque k (q_ref - q) - d dq + g + tau [Nm] into ``out``
        (q [rad], dq [rad/s], g the box's gravity and tau the added torque [Nm])."""
        np.subtract(self._q_ref, q, out=out)
        out *= self._k
        np.multiply(self._d, dq, out=self._work)
        out -= self._work
        out += g
        out += tau

    def hold_torque(
        self, q_stop: np.ndarray, q: np.ndarray, dq: np.ndarray, g: np.ndarray, out: np.ndarray
    ) -> None:
        """The hold's motor torque K (q_stop - q) - D dq + g [Nm] into ``out``."""
        np.subtract(q_stop, q, out=out)
        out *= self.hold_k
        np.multiply(self.hold_d, dq, out=self._work)
        out -= self._work
        out += g

    def leave_to_mujoco(self, ctrl: np.ndarray, q: np.ndarray, dq: np.ndarray) -> None:
        """Take the impedance's spring-damper out of the actuator torque ``ctrl`` (in place):
        MuJoCo applies it as joint stiffness/damping, the actuators the rest."""
        w = self._work
        np.subtract(self._q_ref, q, out=w)
        w *= self._k
        ctrl -= w
        np.multiply(self._d, dq, out=w)
        ctrl += w
