"""The simulated LWR IV+ at 1 kHz, as the KUKA controller box runs it in torque mode.

One ``step(tau)`` is one 1 ms physics step: the limit monitor checks the command, the command is
clipped to the torque limits, the scenario's disturbances (impulses, pushes) are added, MuJoCo
applies the joint friction, and one 1 ms ``mj_step`` integrates. After a limit violation the box
stops commanding and holds the arm itself (``stop_on_limit``).

Two ways to command (the torque monitor checks the total motor torque in both):

- plain torque (the default, the Zenoh front-end): ``step(tau)`` applies tau, the full torque.
- the box's joint impedance (``command_impedance(q_ref, k, damping)``, the FRI box in CMD): every
  step applies tau = tau_add + g_box(q) + k (q_ref - q) - D dq with the step's own q, dq, where
  tau_add is ``step``'s argument; g_box(q) is re-evaluated per step and the spring-damper is
  written into MuJoCo's joint stiffness, qpos_spring and dof_damping (on top of the scenario's
  friction) so the damping is integrated implicitly. It lasts until ``command_torque``, a stop
  or a reset. With k = D = 0 it is pure torque control with gravity compensation. The spring is
  explicit, the damping implicit: a step is stable while DT^2 k < 4 I + 2 DT D (I the joint's
  true inertia). Without armature A6 (joint 7, I = 4.7e-5 kg m^2 bare) needs D > DT k / 2,
  e.g. D = 0.14 Nm s/rad at k = 200 (damping ratio 0.7): an undamped k = 200 diverges there.

Hold (the box's fallback, also ``stop()``): tau = g_box(q) + K (q_stop - q) - D dq, with
g_box the gravity of the *nominal* robot (no payload: the box knows only its configured load),
K = ``HOLD_STIFFNESS``, D = ``HOLD_DAMPING``. The spring to the stopped pose is what the box's
position hold does; without it the unmodelled payload (up to ~12 Nm at A2 for the paper's
1.37 kg at ~0.9 m) would make the arm sag under damping alone. K and D are written into MuJoCo's
joint stiffness and damping so the implicit integrator treats the damping implicitly: stable at
1 ms even for A6, whose inertia (2.5e-5 kg m^2) would make an explicit D dq term diverge.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from protocol.robot import DT, JOINT_NAMES, N_JOINTS, limits
from sim_server.plant_model import build_model, true_parameters
from sim_server.scenarios import PlantConfig

HOLD_STIFFNESS = 1000.0  # [Nm/rad] position hold after a stop (KRC joint-impedance order)
HOLD_DAMPING = 30.0  # [Nm s/rad] added to the joints' viscous friction while holding


def _readonly(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.setflags(write=False)
    return a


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


class Plant:
    """MuJoCo LWR IV+ plant. ``cfg``: scenario; ``seed``: measurement-noise seed; ``q0``: initial
    pose [rad] (zeros if None); ``stop_on_limit``: stop and hold on the first limit violation
    (otherwise violations are only flagged and torques clipped); ``hold_stiffness`` [Nm/rad] and
    ``hold_damping`` [Nm s/rad]: the hold gains, scalar or (7,).

    Time: ``tick`` counts steps, ``t = tick * DT`` [s]. Disturbances are scheduled on ticks:
    one is active during the step from tick k when round(t0 / DT) <= k < that + round(duration / DT)
    (at least one tick).
    """

    def __init__(
        self,
        cfg: PlantConfig | None = None,
        seed: int = 0,
        q0: np.ndarray | None = None,
        *,
        stop_on_limit: bool = True,
        hold_stiffness: float | np.ndarray = HOLD_STIFFNESS,
        hold_damping: float | np.ndarray = HOLD_DAMPING,
    ) -> None:
        self.cfg = cfg if cfg is not None else PlantConfig()
        self.stop_on_limit = stop_on_limit
        self.limits = limits()
        self.model = build_model(self.cfg)
        self.data = mujoco.MjData(self.model)
        # The box's own model: the nominal robot, no payload, no friction.
        self.box_model = build_model(PlantConfig())
        self.box_data = mujoco.MjData(self.box_model)
        self._pi_true = _readonly(true_parameters(self.model))

        self._hold_k = np.broadcast_to(np.asarray(hold_stiffness, float), (N_JOINTS,)).copy()
        self._hold_d = np.broadcast_to(np.asarray(hold_damping, float), (N_JOINTS,)).copy()
        if np.any(self._hold_k < 0) or np.any(self._hold_d < 0):
            raise ValueError("Plant: hold_stiffness and hold_damping must be >= 0")
        self._damping0 = self.model.dof_damping.copy()  # the scenario's viscous friction
        self._stiffness0 = self.model.jnt_stiffness.copy()
        self._spring0 = self.model.qpos_spring.copy()
        # The box's joint impedance (command_impedance): off, or its stiffness and damping.
        self._imp = False
        self._imp_k = np.zeros(N_JOINTS)
        self._imp_d = np.zeros(N_JOINTS)
        self._imp_q = np.zeros(N_JOINTS)
        self._tau_cmd = np.zeros(N_JOINTS)  # total motor torque of the step (impedance mode)

        # Disturbance schedules on the tick grid.
        self._impulses = [
            (
                imp.joint - 1,
                round(imp.t0 / DT),
                round(imp.t0 / DT) + max(1, round(imp.duration / DT)),
                imp.torque,
            )
            for imp in self.cfg.impulses
        ]
        self._pushes = [
            (
                self.model.body(p.body).id,
                round(p.t0 / DT),
                max(1, round(p.duration / DT)),
                np.array(p.force, dtype=float),
                p.profile == "half_sine",
            )
            for p in self.cfg.pushes
        ]

        # Preallocated work buffers (the hot path allocates as little as possible).
        self._tau_max = np.array(self.limits.tau_max)
        self._tau_min = -self._tau_max
        self._tau_msr = np.zeros(N_JOINTS)
        self._tau_ext = np.zeros(N_JOINTS)
        self._g_box = np.zeros(N_JOINTS)
        self._jacp = np.zeros((3, self.model.nv))
        self._work7 = np.zeros(N_JOINTS)
        self._f3, self._r3, self._m3 = np.zeros(3), np.zeros(3), np.zeros(3)
        self._work21 = np.zeros(3 * N_JOINTS)
        lim = self.limits
        self._state_bound = np.concatenate([lim.q_max, -lim.q_min, lim.dq_max])
        self._clip_now = False
        # Views into MjData (stable for the life of self.data).
        self._qpos, self._qvel, self._ctrl = self.data.qpos, self.data.qvel, self.data.ctrl
        self._qfrc = self.data.qfrc_applied
        self._xpos, self._xipos, self._xfrc = (
            self.data.xpos,
            self.data.xipos,
            self.data.xfrc_applied,
        )
        self._q_noise = np.zeros(N_JOINTS)
        self._dq_noise = np.zeros(N_JOINTS)
        self._xfrc_dirty = False
        self._rng = np.random.default_rng(seed)
        self.reset(np.zeros(N_JOINTS) if q0 is None else q0)

    # --- lifecycle ---------------------------------------------------------------------------

    def reset(self, q0: np.ndarray, dq0: np.ndarray | None = None, seed: int | None = None) -> None:
        """Restart at pose q0 [rad], speed dq0 [rad/s] (zero if None), t = 0; flags, counters and
        the hold cleared. ``seed``: reseed the noise (otherwise the noise stream continues)."""
        q0 = np.asarray(q0, dtype=float)
        dq0 = np.zeros(N_JOINTS) if dq0 is None else np.asarray(dq0, dtype=float)
        for name, v in (("q0", q0), ("dq0", dq0)):
            if v.shape != (N_JOINTS,) or not np.all(np.isfinite(v)):
                raise ValueError(f"Plant.reset: {name} must be 7 finite numbers, got {v}")
        if np.any(q0 < self.limits.q_min) or np.any(q0 > self.limits.q_max):
            raise ValueError(f"Plant.reset: q0 outside the joint range: {q0}")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._release_hold()
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = q0
        self.data.qvel[:] = dq0
        mujoco.mj_forward(self.model, self.data)
        self.tick = 0
        self.stopped = False
        self.stop_tick: int | None = None
        self.limit_exceeded = False
        self.violation: str | None = None
        self.saturated_ticks = 0
        self._q_stop = q0.copy()
        self._clip_now = False
        self._tau_msr[:] = 0.0
        self._tau_ext[:] = 0.0
        self._draw_noise()

    def stop(self, reason: str = "stop requested") -> None:
        """Stop commanding and hold the current pose (also what a limit violation does)."""
        if self.stopped:
            return
        self.stopped = True
        self.stop_tick = self.tick
        self._imp = False  # the hold replaces the commanded impedance
        self._q_stop = self.data.qpos.copy()
        self.model.jnt_stiffness[:] = self._stiffness0 + self._hold_k
        self.model.qpos_spring[:] = self._q_stop
        self.model.dof_damping[:] = self._damping0 + self._hold_d
        self._stop_reason = reason

    def resume(self) -> None:
        """Leave the hold; commands are applied again. Flags and the violation record stay."""
        self._release_hold()
        self.stopped = False

    def _release_hold(self) -> None:
        self._imp = False
        self.model.jnt_stiffness[:] = self._stiffness0
        self.model.qpos_spring[:] = self._spring0
        self.model.dof_damping[:] = self._damping0

    # --- command modes -----------------------------------------------------------------------

    def command_impedance(
        self, q_ref: np.ndarray, stiffness: np.ndarray, damping: np.ndarray
    ) -> None:
        """The box's joint impedance for the steps that follow (module docstring): each step
        applies step's tau + g_box(q) + stiffness (q_ref - q) - damping dq. q_ref [rad],
        stiffness [Nm/rad], damping [Nm s/rad]: (7,), finite, stiffness and damping >= 0.
        Ignored while stopped (the hold owns the joints); cleared by a stop, a reset or
        ``command_torque``."""
        q_ref = np.asarray(q_ref, dtype=float)
        k = np.asarray(stiffness, dtype=float)
        d = np.asarray(damping, dtype=float)
        for name, v in (("q_ref", q_ref), ("stiffness", k), ("damping", d)):
            if v.shape != (N_JOINTS,) or not np.isfinite(v).all():
                raise ValueError(f"Plant.command_impedance: {name} must be 7 finite numbers")
        if not (k.min() >= 0.0 and d.min() >= 0.0):
            raise ValueError("Plant.command_impedance: stiffness and damping must be >= 0")
        if self.stopped:
            return
        self._imp = True
        self._imp_q[:] = q_ref
        self._imp_k[:] = k
        self._imp_d[:] = d
        m, k0 = self.model, self._stiffness0
        k_total = k0 + k
        m.jnt_stiffness[:] = k_total
        # One spring with the scenario's: k0 (s0 - q) + k (q_ref - q) = (k0 + k) (s - q).
        has = k_total > 0.0
        m.qpos_spring[:] = np.where(
            has, (k0 * self._spring0 + k * q_ref) / np.where(has, k_total, 1.0), self._spring0
        )
        m.dof_damping[:] = self._damping0 + d

    def command_torque(self) -> None:
        """Plain torque control (the default): step(tau) applies tau, the full torque."""
        if self._imp:
            self._release_hold()

    @property
    def impedance(self) -> bool:
        """Whether the box's joint impedance is commanded (``command_impedance``)."""
        return self._imp

    # --- the cycle ---------------------------------------------------------------------------

    def step(self, tau: np.ndarray) -> None:
        """One 1 ms physics step with commanded joint torque tau [Nm]: the full torque, gravity
        included, or with ``command_impedance`` the torque added to the box's impedance law
        (tau_FRI); ignored while stopped."""
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (N_JOINTS,):
            raise ValueError(f"Plant.step: tau shape {tau.shape}, expected ({N_JOINTS},)")
        m, d, k = self.model, self.data, self.tick

        if self._imp and not self.stopped:
            # The box's joint impedance at this step's state: tau + g_box(q) + K (q_ref - q)
            # - D dq; the monitor below checks this total.
            g, qpos, total = self._g_box, self._qpos, self._tau_cmd
            gravity_at(self.box_model, self.box_data, qpos, g)
            np.subtract(self._imp_q, qpos, out=total)
            total *= self._imp_k
            np.multiply(self._imp_d, self._qvel, out=self._work7)
            total -= self._work7
            total += g
            total += tau
            tau = total

        if not self.stopped:
            # Torque monitor on the command before clipping. One reduction on the fast path:
            # max(|tau| - tau_max) <= 0; `not <=` also catches NaN (max propagates it).
            w = self._work7
            np.abs(tau, out=w)
            w -= self._tau_max
            if not w.max() <= 0.0:
                self._torque_violation(tau, k)

        mujoco.mj_step1(m, d)  # position/velocity stages at the current state

        msr = self._tau_msr
        if self.stopped:
            # Hold: the motor torque is g_box(q) + K (q_stop - q) - D dq; MuJoCo applies the
            # spring-damper part as joint stiffness/damping (implicit), the actuators g_box(q).
            g, qpos = self._g_box, self._qpos
            gravity_at(self.box_model, self.box_data, qpos, g)
            np.minimum(g, self._tau_max, out=g)
            np.maximum(g, self._tau_min, out=g)
            self._ctrl[:] = g
            np.subtract(self._q_stop, qpos, out=msr)
            msr *= self._hold_k
            np.multiply(self._hold_d, self._qvel, out=self._work7)
            msr -= self._work7
            msr += g
        else:
            if self._clip_now:
                # Saturation: clip to +-tau_max; a non-finite command becomes 0 (only reachable
                # with stop_on_limit=False; a stopping plant holds instead).
                np.minimum(tau, self._tau_max, out=msr)
                np.maximum(msr, self._tau_min, out=msr)
                msr[~np.isfinite(msr)] = 0.0
            else:
                msr[:] = tau
            self._ctrl[:] = msr
            if self._imp:
                # MuJoCo applies the spring-damper as joint stiffness/damping (implicit): the
                # actuators apply the rest of the motor torque.
                w = self._work7
                np.subtract(self._imp_q, self._qpos, out=w)
                w *= self._imp_k
                self._ctrl -= w
                np.multiply(self._imp_d, self._qvel, out=w)
                self._ctrl += w
        self._clip_now = False

        self._apply_disturbances(k)
        mujoco.mj_step2(m, d)
        self.tick = k + 1

        if not self.stopped:
            self._check_state()
        self._draw_noise()

    def _apply_disturbances(self, k: int) -> None:
        """Impulses into qfrc_applied, pushes into xfrc_applied; their joint-space sum (impulses +
        J^T F) into tau_ext, using the kinematics mj_step1 just computed."""
        d, ext = self.data, self._tau_ext
        if not (self._impulses or self._pushes):
            return  # tau_ext stays zero, as does qfrc_applied
        ext[:] = 0.0
        for j, k0, k1, torque in self._impulses:
            if k0 <= k < k1:
                ext[j] += torque
        self._qfrc[:] = ext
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
            mujoco.mj_jacBody(self.model, d, self._jacp, None, body)
            ext += self._jacp.T @ f  # tau_ext = J^T F, J: translational Jacobian at the origin
            self._xfrc_dirty = True

    def _torque_violation(self, tau: np.ndarray, k: int) -> None:
        """Slow path of the torque monitor: count the saturated tick, flag, maybe stop."""
        self.saturated_ticks += 1
        self._clip_now = True
        if self.limit_exceeded and not self.stop_on_limit:
            return  # already recorded; keep clipping without re-describing every tick
        over = ~(np.abs(tau) <= self._tau_max)
        j = int(np.argmax(over))
        self._flag(
            f"{JOINT_NAMES[j]} (joint {j + 1}) torque: |tau| = {abs(tau[j]):.4g} Nm "
            f"> tau_max = {self._tau_max[j]:.4g} Nm at t = {k * DT:.3f} s"
        )

    def _flag(self, violation: str) -> None:
        self.limit_exceeded = True
        if self.violation is None:
            self.violation = violation
        if self.stop_on_limit:
            self.stop(violation)

    def _check_state(self) -> None:
        """Range and speed monitor on the true state after the step (stop acts from next tick).

        Fast path: one reduction over the 21 margins [q - q_max, q_min - q, |dq| - dq_max].
        """
        q, dq, w = self._qpos, self._qvel, self._work21
        w[:7] = q
        np.negative(q, out=w[7:14])
        np.abs(dq, out=w[14:])
        w -= self._state_bound
        if w.max() <= 0.0 or (self.limit_exceeded and not self.stop_on_limit):
            return
        lim, t = self.limits, self.tick * DT
        out_of_range = (q < lim.q_min) | (q > lim.q_max)
        if out_of_range.any():
            j = int(np.argmax(out_of_range))
            self._flag(
                f"{JOINT_NAMES[j]} (joint {j + 1}) position: q = {q[j]:.4g} rad outside "
                f"[{lim.q_min[j]:.4g}, {lim.q_max[j]:.4g}] rad at t = {t:.3f} s"
            )
        else:
            j = int(np.argmax(np.abs(dq) > lim.dq_max))
            self._flag(
                f"{JOINT_NAMES[j]} (joint {j + 1}) speed: |dq| = {abs(dq[j]):.4g} rad/s "
                f"> dq_max = {lim.dq_max[j]:.4g} rad/s at t = {t:.3f} s"
            )

    def _draw_noise(self) -> None:
        """Noise for the current tick's measurement (drawn once per tick)."""
        n = self.cfg.noise
        if n.q_std > 0.0:
            self._rng.standard_normal(out=self._q_noise)
            self._q_noise *= n.q_std
        if n.dq_std > 0.0:
            self._rng.standard_normal(out=self._dq_noise)
            self._dq_noise *= n.dq_std

    # --- what the box reports ----------------------------------------------------------------

    def measure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q [rad], dq [rad/s], tau_msr [Nm], tau_ext [Nm]), read-only copies.

        q, dq: current state plus the tick's Gaussian noise; tau_msr: motor torque applied in the
        last step (clipped command, total impedance torque or hold torque); tau_ext: disturbance
        torque of the last step (impulses + J^T F), the ground truth external torque. Torques are
        zero before the first step.
        """
        return (
            _readonly(self._qpos + self._q_noise),
            _readonly(self._qvel + self._dq_noise),
            _readonly(self._tau_msr),
            _readonly(self._tau_ext),
        )

    def box_gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torque [Nm] at pose q [rad] from the box's nominal model (no payload).
        Uses the plant's box_data scratch: call from the thread that steps the plant."""
        out = np.zeros(N_JOINTS)
        gravity_at(self.box_model, self.box_data, np.asarray(q, dtype=float), out)
        return out

    @property
    def t(self) -> float:
        """Plant time [s]."""
        return self.tick * DT

    @property
    def q(self) -> np.ndarray:
        """True joint position [rad] (no noise)."""
        return _readonly(self.data.qpos)

    @property
    def dq(self) -> np.ndarray:
        """True joint speed [rad/s] (no noise)."""
        return _readonly(self.data.qvel)

    @property
    def q_stop(self) -> np.ndarray | None:
        """Pose held since the stop [rad]; None while commanding."""
        return _readonly(self._q_stop) if self.stopped else None

    @property
    def tau_ext_true(self) -> np.ndarray:
        """Disturbance torque applied in the last step [Nm] (what measure() reports)."""
        return _readonly(self._tau_ext)

    @property
    def pi_true(self) -> np.ndarray:
        """The plant's true inertial parameters (70,), see ``scenarios.true_parameters``."""
        return self._pi_true
