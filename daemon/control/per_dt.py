"""Constants that depend on a tick's span dt [s], kept per distinct dt.

A robot's ticks span one period, or a few after lost cycles: the same few dt come back, so each
discrete-time part computes its constants (exponentials, scaled maps) once per distinct dt and
looks them up afterwards (one dict lookup per tick).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

MAX_DTS = 16  # distinct spans kept; more are computed each time (never seen in practice)

_T = TypeVar("_T")


def checked_dt(owner: str, dt: float) -> float:
    """dt as a float [s]; ValueError naming ``owner`` unless it is > 0."""
    dt = float(dt)
    if not dt > 0:
        raise ValueError(f"{owner}: dt must be > 0, got {dt}")
    return dt


def per_dt(cache: dict[float, _T], dt: float, build: Callable[[float], _T]) -> _T:
    """``build(dt)``, computed once per distinct dt while the cache has room."""
    value = cache.get(dt)
    if value is None:
        value = build(dt)
        if len(cache) < MAX_DTS:
            cache[dt] = value
    return value
