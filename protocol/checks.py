"""Value checks shared by the wire codecs and the front-ends (addresses)."""

from __future__ import annotations

import ipaddress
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


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (``localhost`` counts; other names do not)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def locator_host(endpoint: str) -> str:
    """The host of a Zenoh locator: ``tcp/HOST:PORT``, ``tls/[V6]:PORT#opts`` -> HOST."""
    address = endpoint.split("/", 1)[-1].split("#", 1)[0]
    return address.rsplit(":", 1)[0].strip("[]")
