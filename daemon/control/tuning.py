"""The eAVA tuning procedure of Section III-C (eqs. 20-21).

From nu = K_sigma^l / K_sigma^h in (0, 1), the threshold q_check [rad], the retained weight
nu* in [nu, 1) and the uncertainty threshold psi_bar*:
    sigma_bar = q_check / sqrt(2 |ln nu|)                                         (20)
    a = (q_check^2 - 2 sigma_bar^2 |ln nu*|) / (2 psi_bar* |ln nu*|)              (21)
    K_sigma^h = K_sigma^l / nu
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Tuning:
    """Result of eqs. 20-21: sigma_bar [rad], K_sigma^h [1/s] (None without K_sigma^l),
    a [rad^2]."""

    sigma_bar: float
    k_sigma_high: float | None
    a: float


def tune(
    nu: float, q_check: float, nu_star: float, psi_bar: float, k_sigma_low: float | None = None
) -> Tuning:
    """Eqs. 20-21. ValueError naming the parameter when it is out of its range."""
    if not 0.0 < nu < 1.0:
        raise ValueError(f"nu: must be in (0, 1), got {nu}")
    if not q_check > 0.0:
        raise ValueError(f"q_check: must be > 0, got {q_check}")
    if not nu <= nu_star < 1.0:
        raise ValueError(f"nu_star: must be in [nu, 1) = [{nu}, 1), got {nu_star}")
    if not psi_bar > 0.0:
        raise ValueError(f"psi_bar: must be > 0, got {psi_bar}")
    if k_sigma_low is not None and not k_sigma_low > 0.0:
        raise ValueError(f"k_sigma_low: must be > 0, got {k_sigma_low}")
    ln_nu = abs(math.log(nu))
    ln_nu_star = abs(math.log(nu_star))
    sigma_bar = q_check / math.sqrt(2.0 * ln_nu)  # (20)
    a = (q_check**2 - 2.0 * sigma_bar**2 * ln_nu_star) / (2.0 * psi_bar * ln_nu_star)  # (21)
    k_high = None if k_sigma_low is None else k_sigma_low / nu
    return Tuning(sigma_bar=sigma_bar, k_sigma_high=k_high, a=a)
