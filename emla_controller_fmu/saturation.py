"""Saturation (paper eqs 7-10) and small validation helpers, stdlib only."""

from __future__ import annotations

import math


def sat(u: float, lo: float, hi: float) -> float:
    """Sat(u) of eq 7: clamp to [lo, hi].

    Eqs 8-10 rewrite the same function as S1 u + S2 for the stability proof; the value
    is identical, so the clamp is what runs.
    """
    if u > hi:
        return hi
    if u < lo:
        return lo
    return u


def sat_split(u: float, lo: float, hi: float) -> tuple[float, float]:
    """(S1, S2) of eqs 9-10, with Sat(u) = S1 u + S2 (used by tests to check eq 8)."""
    if u >= hi:
        return 1.0 / (abs(u) + 1.0), hi - u / (abs(u) + 1.0)
    if u <= lo:
        return 1.0 / (abs(u) + 1.0), lo - u / (abs(u) + 1.0)
    return 1.0, 0.0


def check_finite(owner: str, **values: float) -> None:
    for name, val in values.items():
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not math.isfinite(val):
            raise ValueError(f"{owner} parameter {name}={val!r} must be a finite number")


def check_positive(owner: str, **values: float) -> None:
    check_finite(owner, **values)
    for name, val in values.items():
        if not val > 0:
            raise ValueError(f"{owner} parameter {name}={val!r} must be > 0")


def check_limits(owner: str, lo_name: str, lo: float, hi_name: str, hi: float) -> None:
    check_finite(owner, **{lo_name: lo, hi_name: hi})
    if not hi > lo:
        raise ValueError(f"{owner} limits inverted or empty: {hi_name}={hi!r} must be greater "
                         f"than {lo_name}={lo!r}")
