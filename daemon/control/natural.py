"""Natural adaptation law (eq. 6) with a discrete step that keeps every Pi_hat_i in S+(4).

Continuous law: d/dt Pi_i = -gamma Pi_i L_i Pi_i. With any factor F_i, F_i F_i^T = Pi_i, the step

    F_i <- F_i exp(X_i),   X_i = -gamma dt / 2 * F_i^T L_i F_i   (symmetric)

gives Pi_i <- F_i exp(2 X_i) F_i^T = Pi^1/2 exp(-gamma dt Pi^1/2 L Pi^1/2) Pi^1/2 (the same matrix
for every factor). It is first-order exact and positive definite for any step size: F stays
nonsingular because the exponential of a symmetric matrix is SPD. Typical steps are tiny
(|X| ~ 1e-5), so exp(X) is a short Taylor series whose order is chosen from |X| for a truncation
error below 1e-17; a step with |X| > 0.25 takes the exact eigendecomposition path, whose
eigenvalues are clipped to +-MAX_LOG_STEP so that F stays finite and nonsingular in floating point.

The per-tick update D_M(pi(t_{k-1}), pi(t_k)) of eq. 5 follows from the same step without
inverses: D_M = tr(2X) + tr(exp(-2X)) - 4 = sum_{j>=2} (-2)^j tr(X^j) / j!.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from daemon.control.per_dt import checked_dt, per_dt
from daemon.control.pseudo_inertia import _LMAP, _PHI_INV, pseudo_inertia

_EPS = 1e-17  # truncation error target of the series
# Largest |eigenvalue| of X in one step. Pi changes by at most exp(2 * 2) along any direction per
# tick; only absurd steps (gamma dt |F^T L F| > 4) reach it. It keeps F finite and nonsingular in
# floating point, so Pi_hat = F F^T stays positive definite for any step size.
MAX_LOG_STEP = 2.0
_SERIES_MAX_NORM = 0.25
_MAX_ORDER = int(next(k for k in range(2, 40) if 0.25 ** (k + 1) / math.factorial(k + 1) < _EPS))


# order K suffices below norm (_EPS (K+1)!)^(1/(K+1)); increasing in K
_ORDER_BOUNDS = [(_EPS * math.factorial(k + 1)) ** (1.0 / (k + 1)) for k in range(2, _MAX_ORDER)]


def _series_order(norm: float) -> int:
    """Smallest K >= 2 with norm^(K+1) / (K+1)! < _EPS (at most _MAX_ORDER)."""
    return 2 + bisect.bisect_right(_ORDER_BOUNDS, norm)


_EYE4 = np.eye(4)
_EYE4.setflags(write=False)
# 1 / j! as 0-d arrays (numpy multiplies by them faster than by Python floats)
_INV_FACT = [np.array(1.0 / math.factorial(j)) for j in range(_MAX_ORDER + 1)]
_DM_COEF = [(-2.0) ** j / math.factorial(j) for j in range(_MAX_ORDER + 1)]  # of tr(X^j) in D_M


def exp_step(x: np.ndarray) -> tuple[np.ndarray, float]:
    """exp(X) for symmetric X, a batch (n, 4, 4) or one (4, 4), and sum_i D_M of the step
    Pi -> F e^{2X} F^T.

    Frobenius norm bounds the spectral norm, so the series bound holds per matrix.
    """
    norm2 = float(np.vdot(x, x))  # = tr(X^2) summed over the batch (X symmetric)
    norm = math.sqrt(norm2)
    if norm > _SERIES_MAX_NORM:  # exact path for large steps
        w, v = np.linalg.eigh(x)
        w = np.clip(w, -MAX_LOG_STEP, MAX_LOG_STEP)
        e = (v * np.exp(w)[..., None, :]) @ np.swapaxes(v, -1, -2)
        return e, float(np.sum(2.0 * w + np.expm1(-2.0 * w)))
    order = _series_order(norm)
    two_d = x.ndim == 2  # ndarray.dot costs half of matmul on one 4x4; a batch needs matmul
    e = (_EYE4 if x.shape[-1] == 4 else np.eye(x.shape[-1])) + x
    power = x.dot(x) if two_d else x @ x  # X^2
    d_m = 2.0 * norm2  # j = 2 term of (-2)^j tr(X^j) / j!
    e += power * _INV_FACT[2]
    for j in range(3, order + 1):
        d_m += _DM_COEF[j] * float(np.vdot(power, x))  # tr(X^j) = <X^(j-1), X>
        power = power.dot(x) if two_d else power @ x
        e += power * _INV_FACT[j]
    return e, d_m


class NaturalAdaptation:
    """Natural adaptation of the links selected by ``mask``; the others keep their estimate.

    pi0: initial estimate (70,) [Pinocchio order], physically consistent on adapted links;
    mask: (7,) bool, which links adapt; gamma: adaptation gain; dt: step [s] (changed by
    ``set_dt`` or per step).
    ``pi_hat`` (70,) is updated in place by ``step``.
    """

    def __init__(self, pi0: np.ndarray, mask: np.ndarray, gamma: float, dt: float) -> None:
        pi0 = np.asarray(pi0, dtype=float).reshape(-1, 10)
        self.n_links = pi0.shape[0]
        self.mask = np.asarray(mask, dtype=bool).reshape(self.n_links)
        self.links = np.flatnonzero(self.mask)
        # a contiguous run of links is addressed by a slice (cheaper than fancy indexing)
        contiguous = len(self.links) > 0 and np.all(np.diff(self.links) == 1)
        self._sel: slice | np.ndarray = (
            slice(int(self.links[0]), int(self.links[-1]) + 1) if contiguous else self.links
        )
        self.gamma = float(gamma)
        self.dt = float(dt)
        self._dt_cache: dict[float, np.ndarray] = {}
        self.pi_hat = pi0.reshape(-1).copy()
        self._pi_links = self.pi_hat.reshape(self.n_links, 10)
        self.F = np.zeros((0, 4, 4))
        if len(self.links):
            P0 = pseudo_inertia(pi0[self.links])
            eig = np.linalg.eigvalsh(P0).min(axis=-1)
            if eig.min() <= 0.0:
                bad = int(self.links[np.argmin(eig)]) + 1
                raise ValueError(
                    f"initial estimate of link {bad} is not physically consistent "
                    f"(pseudo-inertia eigenvalue {eig.min():.3g} <= 0)"
                )
            self.F = np.linalg.cholesky(P0)
        self._lmap = _LMAP * (-0.5 * self.gamma * self.dt)  # l -> -gamma dt / 2 L (set_dt)
        # columns of l that belong to the adapted links (a slice when contiguous)
        self._lsel: slice | np.ndarray = (
            slice(10 * self._sel.start, 10 * self._sel.stop)
            if isinstance(self._sel, slice)
            else (10 * self.links[:, None] + np.arange(10)).reshape(-1)
        )
        self._n_sel = len(self.links)
        self._L = np.empty((4, 4))  # scratch of the one-link step
        self._L16 = self._L.reshape(16)  # a view
        self._pi_one = self.pi_hat[self._lsel] if self._n_sel == 1 else None  # a view

    def set_dt(self, dt: float) -> None:
        """The step [s] from now on (the map l -> -gamma dt / 2 L recomputed once per distinct
        dt; the same dt again costs one comparison)."""
        self.dt = dt = checked_dt("NaturalAdaptation", dt)
        self._lmap = per_dt(self._dt_cache, dt, lambda dt: _LMAP * (-0.5 * self.gamma * dt))

    @property
    def active(self) -> bool:
        """Whether anything adapts."""
        return self.gamma > 0.0 and len(self.links) > 0

    def pseudo_inertias(self) -> np.ndarray:
        """Current Pi_hat of the adapted links (n_adapted, 4, 4)."""
        return self.F @ np.swapaxes(self.F, -1, -2)

    def step(self, l: np.ndarray, dt: float | None = None) -> float:
        """One step of eq. 6 over dt [s] (None: the last one) with l (70,) = Y_r^T s + kappa W^T
        y_tilde (eq. 15); returns the summed pseudo-distance Delta D_M between the estimates
        before and after the step.

        One adapted link (the usual case) takes plain 4x4 products (ndarray.dot costs half of a
        batched matmul at this size); several take the batched (n, 4, 4) form."""
        if dt is not None and dt != self.dt:
            self.set_dt(dt)
        if not self.active:
            return 0.0
        # X = -gamma dt / 2 F^T L F with the factor folded into the map l -> L; X is symmetric
        # up to rounding, and Pi = F F^T stays SPD for any nonsingular F regardless
        if self._n_sel == 1:
            F = self.F[0]
            l[self._lsel].dot(self._lmap, out=self._L16)  # fills self._L
            x = F.T.dot(self._L).dot(F)
            e, d_m = exp_step(x)
            F = F.dot(e)
            self.F = F[None]
            F.dot(F.T).ravel().dot(_PHI_INV, out=self._pi_one)  # written into pi_hat
            return d_m
        L = (l[self._lsel].reshape(self._n_sel, 10).dot(self._lmap)).reshape(self._n_sel, 4, 4)
        F = self.F
        x = (F.transpose(0, 2, 1) @ L) @ F
        e, d_m = exp_step(x)
        F = F @ e
        self.F = F
        P = F @ F.transpose(0, 2, 1)
        self._pi_links[self._sel] = P.reshape(self._n_sel, 16).dot(_PHI_INV)
        return d_m
