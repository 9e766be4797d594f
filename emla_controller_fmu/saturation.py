"""Saturation (paper eqs 7-10), stdlib only."""

from __future__ import annotations

from .drs_blf_law import clamp

#: Sat(u) of eq 7: clamp to [lo, hi].  Eqs 8-10 rewrite the same function as S1 u + S2
#: for the stability proof; the value is identical, so the clamp is what runs.  Written
#: once, in the typed law (``drs_blf_law.clamp``).
sat = clamp


def sat_split(u: float, lo: float, hi: float) -> tuple[float, float]:
    """(S1, S2) of eqs 9-10, with Sat(u) = S1 u + S2 (used by tests to check eq 8)."""
    if u >= hi:
        return 1.0 / (abs(u) + 1.0), hi - u / (abs(u) + 1.0)
    if u <= lo:
        return 1.0 / (abs(u) + 1.0), lo - u / (abs(u) + 1.0)
    return 1.0, 0.0
