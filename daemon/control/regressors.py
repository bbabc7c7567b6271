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
  filtered with time constant T, without measured acceleration.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from daemon.control.model import N_PARAMS, NominalModel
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

    Discrete form at period dt, filter coefficient alpha = exp(-dt / T) (exact for a
    piecewise-constant input). Over one period [t_{k-1}, t_k] the torque tau_{k-1} held by the
    robot satisfies, for the Euler step the plant and the sampling make,
        M(q_{k-1}) (dq_k - dq_{k-1}) / dt + C(q_{k-1}, dq_{k-1}) dq_{k-1} + g(q_{k-1}) = tau_{k-1},
    i.e. Y(q_{k-1}, dq_{k-1}, (dq_k - dq_{k-1}) / dt) pi = tau_{k-1}: the momentum balance
    d/dt(M dq) = tau + C^T dq - g integrated over the period, so no measured acceleration enters
    (only the velocity increment, which the filter then smooths). Both W and y pass through the
    same filter, so W pi = y holds at every tick for the true pi, up to the plant's discretization.
    """

    def __init__(self, regressors: Regressors, T: float, dt: float) -> None:  # noqa: N803
        if T <= 0 or dt <= 0:
            raise ValueError("FilteredRegressor: T and dt must be > 0")
        self._reg = regressors
        self.dt = float(dt)
        self.alpha = math.exp(-dt / T)
        # 0-d array operands: numpy takes them faster than Python floats
        self._alpha = np.array(self.alpha)
        self._beta = np.array(1.0 - self.alpha)
        self._dt = np.array(self.dt)
        self.W = np.zeros((N_JOINTS, N_PARAMS))
        self.y = np.zeros(N_JOINTS)
        self._q_prev: np.ndarray | None = None
        self._dq_prev = np.zeros(N_JOINTS)

    def reset(self) -> None:
        """Forget the history (filters back to zero)."""
        self.W[:] = 0.0
        self.y = np.zeros(N_JOINTS)
        self._q_prev = None

    def update(self, q: np.ndarray, dq: np.ndarray, tau_prev: np.ndarray) -> None:
        """Advance to tick k with the state (q_k, dq_k) and the torque tau_{k-1} applied since.

        W is updated in place; y is replaced by a fresh array (earlier ones may be held)."""
        if self._q_prev is not None:
            ddq = dq - self._dq_prev
            ddq /= self._dt
            yk = pin.computeJointTorqueRegressor(  # a fresh array (returned by value)
                self._reg._model, self._reg._data, self._q_prev, self._dq_prev, ddq
            )
            W = self.W
            W -= yk
            W *= self._alpha  # W <- alpha W + (1 - alpha) Y = alpha (W - Y) + Y
            W += yk
            y = self.y * self._alpha
            y += tau_prev * self._beta
            self.y = y
        self._q_prev = q.copy()
        self._dq_prev = dq.copy()
