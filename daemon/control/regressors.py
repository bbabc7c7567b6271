"""Regressors of the rigid-body dynamics (eq. 1) in Pinocchio's parameter order.

- ``Y(q, dq, ddq)``: Y pi = M ddq + C(q, dq) dq + g.
- ``slotine_li(q, dq, dq_r, ddq_r)``: Y_r pi = M ddq_r + C(q, dq) dq_r + g (eq. 13), with the
  Christoffel-consistent C. Calling Y(q, dq_r, ddq_r) would give C(q, dq_r) dq_r instead and break
  the passivity argument (eq. 25). C(q, .) . is symmetric bilinear in its two velocity arguments,
  so C(q, dq) dq_r = 1/4 [C(v1) v1 - C(v2) v2] with v1 = dq + dq_r, v2 = dq - dq_r (exact), and
  C(q, lambda v) lambda v = lambda^2 C(q, v) v. Two regressor calls give Y_r:
      Y_r = 2 Y(q, v1 / sqrt(8), ddq_r / 2) - Y(q, v2 / 2, 0)
  (Coriolis 2/8 C(v1) v1 - 1/4 C(v2) v2, inertia 2 M ddq_r / 2, gravity (2 - 1) g).
- ``feedback``, ``slotine_li_with_feedback``: Y_H with Y_H pi = Y_r pi - k M s (eq. 13 with
  H = k M), and Y_r^T s, from the same two calls plus the kinetic-energy regressor.
- ``FilteredRegressor``: W and y of the prediction error (Section III-A), first-order low-pass
  filtered with time constant T, without measured acceleration, for the elapsed time of each tick.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from daemon.control.model import N_PARAMS, NominalModel
from daemon.control.per_dt import checked_dt, per_dt
from protocol.robot import N_JOINTS

_ZERO = np.zeros(N_JOINTS)
_ZERO.setflags(write=False)
# 0-d array operands: numpy takes them faster than Python floats
_INV_SQRT8 = np.array(1.0 / math.sqrt(8.0))
_HALF = np.array(0.5)


class Regressors:
    """Regressor evaluations on one Pinocchio model (reuses its data; not thread-safe).

    Pinocchio's Python bindings return the regressors by value: every call gives a fresh array,
    so no copy is needed to keep one across calls.
    """

    def __init__(self, nominal: NominalModel) -> None:
        self._model = nominal.model
        self._data = nominal.data
        self._k = math.nan  # the gain of the cached 0-d factors of feedback()
        self._half_k = self._two_k = np.array(math.nan)

    def Y(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:  # noqa: N802
        """Y(q, dq, ddq) (7, 70), a fresh array."""
        return pin.computeJointTorqueRegressor(self._model, self._data, q, dq, ddq)

    def _two_calls(
        self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray, half_acc: np.ndarray
    ) -> np.ndarray:
        """Regressor of M(q) acc + C(q, dq) dq_r + g(q), a fresh (7, 70) array, from
        half_acc = acc / 2: 2 Y(q, (dq + dq_r) / sqrt(8), acc / 2) - Y(q, (dq - dq_r) / 2, 0)."""
        reg, m, d = pin.computeJointTorqueRegressor, self._model, self._data
        v = dq + dq_r
        v *= _INV_SQRT8
        y = reg(m, d, q, v, half_acc)
        y += y
        np.subtract(dq, dq_r, out=v)
        v *= _HALF
        y -= reg(m, d, q, v, _ZERO)
        return y

    def slotine_li(
        self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray, ddq_r: np.ndarray
    ) -> np.ndarray:
        """Y_r (7, 70): Y_r pi = M(q) ddq_r + C(q, dq) dq_r + g(q)."""
        return self._two_calls(q, dq, dq_r, ddq_r * _HALF)

    def feedback(
        self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray, ddq_r: np.ndarray,
        s: np.ndarray, k: float,
    ) -> np.ndarray:
        """For H = k M (uniform gain): Y_H (7, 70) with Y_H pi = Y_r pi - k M s, i.e. Y_r with the
        acceleration ddq_r - k s (Y(q, 0, .) is affine in the acceleration). No M_hat is needed."""
        if k != self._k:
            self._k = k
            self._half_k = np.array(0.5 * k)
            self._two_k = np.array(2.0 * k)
        half_acc = ddq_r * _HALF
        half_acc -= s * self._half_k
        return self._two_calls(q, dq, dq_r, half_acc)

    def slotine_li_with_feedback(
        self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray, ddq_r: np.ndarray,
        s: np.ndarray, k: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(Y_H, Y_r^T s): ``feedback`` and the adaptation drive, Y_r^T s = Y_H^T s + k Y_M(s)^T s
        with Y_M(s)^T s = 2 dT/dpi, T = s^T M s / 2 (Pinocchio's kinetic-energy regressor)."""
        y = self.feedback(q, dq, dq_r, ddq_r, s, k)
        yrs = s.dot(y)
        ke = pin.computeKineticEnergyRegressor(self._model, self._data, q, s)
        ke *= self._two_k
        yrs += ke
        return y, yrs


class FilteredRegressor:
    """W and y: the dynamics Y pi = tau and the torque, both low-pass filtered (time constant T).

    Each tick k brings the state (q_k, dq_k) and the torque tau_{k-1} the robot held over the
    elapsed time dt [s] since tick k-1. The filter coefficient is alpha = exp(-dt / T) (exact
    for an input held over dt). The sample Phi_k with Phi_k pi = tau_{k-1} needs no measured
    acceleration; it assumes the plant integrates with semi-implicit Euler steps of ``substep``
    h [s] (MuJoCo's 1 ms step; h = 0: a continuous-time plant), N = dt / h of them per tick:
        M(q_j) (dq_{j+1} - dq_j) / h + C(q_j, dq_j) dq_j + g(q_j) = tau,
        q_{j+1} = q_j + h dq_{j+1}.
    - dt = h (one step): Phi = Y(q_{k-1}, dq_{k-1}, (dq_k - dq_{k-1}) / dt), exact.
    - dt > h: the unseen sub-steps lie on a smooth curve; dq(s) = dq_{k-1} + b s + c s^2 is fitted
      to dq_k and to sum_j h dq_j = q_k - q_{k-1} (both exact). Every sub-step satisfies the
      relation above, so any weights summing to 1 give tau; the curve's error is a cubic whose
      difference quotient vanishes at s = (dt - h) / 2 -+ sqrt((dt^2 - h^2) / 12) (two-point
      Gauss-Legendre nodes as h -> 0), so Phi = (Y(node 1) + Y(node 2)) / 2 there, with
      (q, dq, (dq(s + h) - dq(s)) / h) from the curve. Two regressor calls; exact for N = 2,
      ~1e-10 relative on the ideal plant for N = 5.
    Both W and y pass through the same filter, so W pi = y holds at every tick for the true pi,
    up to the plant's discretization. ``reset`` forgets the history (after a gap in the ticks).
    """

    def __init__(
        self, regressors: Regressors, T: float, dt: float, substep: float | None = None,  # noqa: N803
    ) -> None:
        h = dt if substep is None else substep
        if T <= 0 or dt <= 0 or h < 0:
            raise ValueError("FilteredRegressor: T and dt must be > 0, substep >= 0")
        self._reg = regressors
        self.T = float(T)
        self.substep = float(h)
        self.W = np.zeros((N_JOINTS, N_PARAMS))
        self.y = np.zeros(N_JOINTS)
        self._q_prev: np.ndarray | None = None
        self._dq_prev = np.zeros(N_JOINTS)
        self._x = np.empty((3, N_JOINTS))  # scratch: rows dq_{k-1}, q_k - q_{k-1}, dq_k - dq_{k-1}
        self._dt_cache: dict[float, tuple] = {}
        self._set_dt(float(dt))

    def _set_dt(self, dt: float) -> None:
        """The per-dt constants: filter coefficients and the node map of the two-node form
        (kept per distinct dt: a robot's ticks span one or a few periods, so a dt comes back)."""
        self.dt = dt
        (self.alpha, self._alpha, self._beta, self._dt, self._one_step,
         self._nodes) = per_dt(self._dt_cache, dt, self._constants)

    def _constants(self, dt: float) -> tuple:
        alpha = math.exp(-dt / self.T)
        h = self.substep
        one_step = abs(dt - h) <= 1e-9 * dt  # Euler form, exact for one step
        nodes = _node_map(dt, h) if dt > h and not one_step else None
        # 0-d array operands: numpy takes them faster than Python floats
        return alpha, np.array(alpha), np.array(1.0 - alpha), np.array(dt), one_step, nodes

    def skip_sample(self) -> None:
        """Keep W and y, but take no sample over the span to the next update (the torque over it
        is not known, e.g. the robot held the arm meanwhile): the next update only records."""
        self._q_prev = None

    def reset(self) -> None:
        """Forget the history: W = 0 (in place), y = 0 (a fresh array); the next update only
        records its state, so no sample spans the gap."""
        self.W[:] = 0.0
        self.y = np.zeros(N_JOINTS)
        self._q_prev = None

    def update(
        self, q: np.ndarray, dq: np.ndarray, tau_prev: np.ndarray, dt: float | None = None
    ) -> None:
        """Advance to tick k with the state (q_k, dq_k) and the torque tau_{k-1} applied over the
        dt [s] since tick k-1 (None: the last dt).

        W is updated in place; y is replaced by a fresh array (earlier ones may be held)."""
        if dt is not None and dt != self.dt:
            self._set_dt(checked_dt("FilteredRegressor", dt))
        q_prev = self._q_prev
        if q_prev is not None:
            reg, m, d = pin.computeJointTorqueRegressor, self._reg._model, self._reg._data
            dq_prev = self._dq_prev
            nodes = self._nodes
            if nodes is None:  # one step (or dt < substep): Euler
                ddq = dq - dq_prev
                ddq /= self._dt
                yk = reg(m, d, q_prev, dq_prev, ddq)  # a fresh array (returned by value)
            else:  # two nodes on the fitted curve, (q, dq, ddq) of both from one product
                x = self._x
                x[0] = dq_prev
                np.subtract(q, q_prev, out=x[1])
                np.subtract(dq, dq_prev, out=x[2])
                z = nodes.dot(x)  # (6, 7): q - q_{k-1}, dq, ddq at node 1, then node 2
                z[0] += q_prev
                z[3] += q_prev
                yk = reg(m, d, z[0], z[1], z[2])
                yk += reg(m, d, z[3], z[4], z[5])
                yk *= _HALF
            W = self.W
            W -= yk
            W *= self._alpha  # W <- alpha W + (1 - alpha) Y = alpha (W - Y) + Y
            W += yk
            y = self.y * self._alpha
            y += tau_prev * self._beta
            self.y = y
        self._q_prev = q.copy()
        self._dq_prev = dq.copy()


def _node_map(dt: float, h: float) -> np.ndarray:
    """(6, 3) map from (dq_{k-1}, q_k - q_{k-1}, dq_k - dq_{k-1}) to (q - q_{k-1}, dq, ddq) at
    the two nodes of the two-node form, for dt > h >= 0 [s].

    Curve dq(s) = dq_{k-1} + b s + c s^2 with dq(dt) = dq_k and h sum_{j=1}^{N} dq(j h) =
    q_k - q_{k-1} (N = dt / h; the sum in closed form, also for h = 0); at a node s:
    q = q_{k-1} + s dq_{k-1} + b s (s + h) / 2 + c s (s + h) (2 s + h) / 6, ddq = b + c (2 s + h).
    """
    # per unit of (dq_{k-1}, dq_q, d_dq): A = d_dq / dt, B = dq_q / dt - dq_{k-1}
    a_coef = np.array([0.0, 0.0, 1.0 / dt])
    b_coef = np.array([-1.0, 1.0 / dt, 0.0])
    c = 6.0 / ((dt + h) * (h - dt)) * (b_coef - 0.5 * (dt + h) * a_coef)
    b = a_coef - dt * c
    v0 = np.array([1.0, 0.0, 0.0])
    half_w = math.sqrt((dt * dt - h * h) / 12.0)
    rows = []
    for s in (0.5 * (dt - h) - half_w, 0.5 * (dt - h) + half_w):
        rows.append(s * v0 + 0.5 * s * (s + h) * b + s * (s + h) * (2.0 * s + h) / 6.0 * c)
        rows.append(v0 + s * b + s * s * c)
        rows.append(b + (2.0 * s + h) * c)
    return np.array(rows)
