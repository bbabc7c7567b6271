"""Value checks shared by the wire codecs."""

from __future__ import annotations

import math
import operator

import numpy as np


def checked_int(name: str, value: object, lo: int, hi: int, range_name: str) -> int:
    """``value`` as an int in [lo, hi]; ValueError naming ``name`` otherwise (bools refused)."""
    if isinstance(value, bool):
        raise ValueError(f"{name}: expected int, got bool")
    try:
        i = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{name}: expected int, got {type(value).__name__}") from None
    if not lo <= i <= hi:
        raise ValueError(f"{name}: {i} outside {range_name}")
    return i


def all_finite(a: np.ndarray) -> bool:
    """Every element of ``a`` finite. A sum is finite only if every term is (cheaper than
    np.isfinite on small arrays); an overflowing sum of finite terms falls through to the exact
    check."""
    return math.isfinite(sum(a.ravel().tolist())) or bool(np.isfinite(a).all())
