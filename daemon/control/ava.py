"""AVA (eqs. 8-12, 14) and its extension eAVA (eqs. 16-19, 31).

Per joint i, with q_tilde = q - q_d:
    E_i  = exp(-q~_i^2 / (2 (sb_i^2 + s_i^2)))                       (10)-(11)
    E*_i = exp(-q~_i^2 / (2 (sb_i^2 + s_i^2 + a_i psi*)))            (16)-(17)
    d/dt sigma = (K_s^l - E K_s^h) sigma                             (12)  (E, not E*)
    d/dt psi*  = -(psi* - psi) / T,   psi = y~^T Q y~ / (y^T Q y + y_bar)   (18)-(19)
    dq_r  = dq_d - E* K q~ + (I - E*) v_g(q~)                       (8) with (16)
    ddq_r = ddq_d - dE* (K q~ + v_g) - E* K dq~ + (I - E*) dv_g      (14) with E*, dE* from (31)
AVA is the case a = 0 (E* = E); constant-gain CA is E* = 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.control.per_dt import checked_dt, per_dt


@dataclass(frozen=True)
class GlobalAction:
    """v_g of eq. 9: linear -K_g q~, or the saturated form of footnote 2,
    -tau_bar tanh(K_g q~ / tau_bar) - K_g_bar q~ (needs K_g_bar << K_g << K)."""

    K_g: np.ndarray
    tau_bar: np.ndarray | None = None
    K_g_bar: np.ndarray | None = None

    def value_and_slope(self, q_tilde: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """v_g(q~) and d v_g / d q~ (elementwise)."""
        if self.tau_bar is None or self.K_g_bar is None:
            return -self.K_g * q_tilde, -self.K_g
        th = np.tanh(self.K_g * q_tilde / self.tau_bar)
        slope = -self.K_g * (1.0 - th * th) - self.K_g_bar
        return -self.tau_bar * th - self.K_g_bar * q_tilde, slope


def uncertainty(y_tilde: np.ndarray, y: np.ndarray, Q: np.ndarray, y_bar: float) -> float:  # noqa: N803
    """psi of eq. 19 with diagonal Q given as its diagonal (7,)."""
    return float(np.dot(Q * y_tilde, y_tilde) / (np.dot(Q * y, y) + y_bar))


class Blending:
    """The state of AVA/eAVA: sigma (eq. 12) and psi* (eq. 18), and the blended reference.

    sigma_bar, K (local gain), K_sl, K_sh (K_sigma^l, K_sigma^h), a: (7,) arrays; T_psi [s];
    dt: step [s] (changed by ``set_dt`` or per call); sigma0 > 0 (sigma = 0 is an equilibrium of
    eq. 12); sigma_floor >= 0 keeps sigma from decaying below it (0 = eq. 12 as printed; > 0
    departs from it so sigma can regrow in finite time); constant: True gives constant-gain CA
    (E* = 1, sigma frozen).
    """

    def __init__(
        self,
        sigma_bar: np.ndarray,
        K: np.ndarray,  # noqa: N803
        K_sl: np.ndarray,  # noqa: N803
        K_sh: np.ndarray,  # noqa: N803
        a: np.ndarray,
        v_g: GlobalAction,
        T_psi: float,  # noqa: N803
        dt: float,
        sigma0: float,
        sigma_floor: float = 0.0,
        constant: bool = False,
    ) -> None:
        self.sb2 = np.asarray(sigma_bar, dtype=float) ** 2
        self.K = np.asarray(K, dtype=float)
        self.K_sl = np.asarray(K_sl, dtype=float)
        self.K_sh = np.asarray(K_sh, dtype=float)
        self.a = np.asarray(a, dtype=float)
        self.v_g = v_g
        self.T_psi = float(T_psi)
        self.sigma0 = float(sigma0)
        self.sigma_floor = float(sigma_floor)
        self.constant = constant
        # per-joint Python-float constants for the loop in reference():
        # (sb^2, K, K_s^l, K_s^h, a, K_g, K - K_g, tau_bar, K_g_bar); the last two None if linear
        kg = np.broadcast_to(v_g.K_g, self.K.shape).astype(float)
        tb: list[float | None] = [None] * len(kg)
        kgb: list[float | None] = [None] * len(kg)
        if v_g.tau_bar is not None and v_g.K_g_bar is not None:
            tb = np.broadcast_to(v_g.tau_bar, self.K.shape).tolist()
            kgb = np.broadcast_to(v_g.K_g_bar, self.K.shape).tolist()
        self._joints = list(zip(
            self.sb2.tolist(), self.K.tolist(), self.K_sl.tolist(), self.K_sh.tolist(),
            self.a.tolist(), kg.tolist(), (self.K - kg).tolist(), tb, kgb, strict=True,
        ))
        self._dt_cache: dict[float, tuple] = {}
        self.set_dt(dt)
        n = self.K.shape[0]
        self._n = n
        self.sigma = np.full(n, self.sigma0)
        self.psi_star = 0.0
        self.E = np.ones(n)
        self.E_star = np.ones(n)
        self._sigma_next: np.ndarray | None = None

    def set_dt(self, dt: float) -> None:
        """The step [s] of ``reference``/``advance`` from now on, and its constants (computed
        once per distinct dt; the same dt again costs one comparison)."""
        self.dt = dt = checked_dt("Blending", dt)
        self.beta, self._one_minus_beta, self._dt_ksl, self._dt_ksh = per_dt(
            self._dt_cache, dt, self._constants)
        self._sigma_next = None  # taken for another step

    def _constants(self, dt: float) -> tuple[float, float, np.ndarray, np.ndarray]:
        beta = math.exp(-dt / self.T_psi)  # (18) over one step, psi held
        return beta, 1.0 - beta, dt * self.K_sl, dt * self.K_sh

    def reset(self) -> None:
        """Back to sigma(0) = sigma0, psi*(0) = 0 (fresh arrays: earlier ones may be held)."""
        n = self._n
        self.sigma = np.full(n, self.sigma0)
        self.psi_star = 0.0
        self.E = np.ones(n)
        self.E_star = np.ones(n)
        self._sigma_next = None

    def reference(
        self,
        q_tilde: np.ndarray,
        dq_tilde: np.ndarray,
        dq_d: np.ndarray,
        ddq_d: np.ndarray,
        psi: float,
        dt: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """dq_r (8) and ddq_r (14) at the current sigma, psi*; sets E, E_star (fresh arrays).
        psi: eq. 19 now; dt: the step [s] ``advance`` takes next (None: the last one).

        Per joint on Python floats: for 7-vectors one loop is several times cheaper than the
        ~40 numpy calls the vectorized form needs (tests check it against the closed forms).
        The same loop takes the step of eq. 12 that ``advance`` applies (E is known here); all
        outputs leave in one array.
        """
        if dt is not None and dt != self.dt:
            self.set_dt(dt)
        if self.constant:
            return dq_d - self.K * q_tilde, ddq_d - self.K * dq_tilde
        psi_star = self.psi_star
        half_dpsi_star = 0.5 * (psi - psi_star) / self.T_psi  # (18), halved for (31)
        dt = self.dt
        floor = self.sigma_floor
        exp = math.exp
        E, E_star, dq_r, ddq_r, sigma_next = [], [], [], [], []
        for qt, dqt, sig, dqd, ddqd, (sb2, k, ksl, ksh, a, kg, kmg, tb, kgb) in zip(
            q_tilde.tolist(), dq_tilde.tolist(), self.sigma.tolist(), dq_d.tolist(),
            ddq_d.tolist(), self._joints, strict=True,
        ):
            q2 = qt * qt
            den = sb2 + sig * sig
            e = exp(-0.5 * q2 / den)  # (10)-(11)
            den_s = den + a * psi_star
            es = exp(-0.5 * q2 / den_s)  # (16)-(17)
            r = ksl - e * ksh  # (12): d/dt sigma = r sigma
            # (31): dE*/dt = -E* du, du = q~ dq~ / den* - q~^2 (sigma dsigma + a dpsi*/2) / den*^2
            es_du = es * (qt * dqt - q2 * (r * sig * sig + a * half_dpsi_star) / den_s) / den_s
            if tb is None:  # linear v_g = -K_g q~: (8), (14) with K q~ + v_g = (K - K_g) q~
                g = kg + es * kmg  # E* K + (1 - E*) K_g
                dq_r.append(dqd - g * qt)  # (8)
                ddq_r.append(ddqd + es_du * kmg * qt - g * dqt)  # (14)
            else:  # saturated v_g (footnote 2)
                th = math.tanh(kg * qt / tb)
                vg, dvg = -tb * th - kgb * qt, -kg * (1.0 - th * th) - kgb
                kq = k * qt
                dq_r.append(dqd - es * kq + (1.0 - es) * vg)  # (8)
                ddq_r.append(ddqd + es_du * (kq + vg) - es * k * dqt + (1.0 - es) * dvg * dqt)
            E.append(e)
            E_star.append(es)
            sn = sig * exp(dt * r)  # (12) over one step, E held
            sigma_next.append(floor if sn < floor else sn)
        n = self._n
        out = np.fromiter(E + E_star + dq_r + ddq_r + sigma_next, float, 5 * n).reshape(5, n)
        self.E, self.E_star, self._sigma_next = out[0], out[1], out[4]
        return out[2], out[3]

    def advance(self, psi: float, dt: float | None = None) -> None:
        """Integrate sigma (12) and psi* (18) over one step of dt [s] (None: the last one),
        exactly for E, psi held constant. sigma is replaced by a fresh array (earlier ones may
        be held)."""
        if dt is not None and dt != self.dt:
            self.set_dt(dt)
        if self.constant:
            return
        if self._sigma_next is not None:  # taken by reference() from the same E
            self.sigma = self._sigma_next
            self._sigma_next = None
        else:
            sigma = self.sigma * np.exp(self._dt_ksl - self.E * self._dt_ksh)
            if self.sigma_floor > 0.0:
                np.maximum(sigma, self.sigma_floor, out=sigma)
            self.sigma = sigma
        self.psi_star = self.beta * self.psi_star + self._one_minus_beta * psi  # (18)
