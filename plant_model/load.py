"""Piecewise-linear load-force profile F_L(t) (stdlib only; also the LoadProfile FMU's core).

Text form (an FMU String parameter): ``"t:F; t:F; ..."`` with times in s strictly
increasing and forces in N, positive pushing the rod inward.  Before the first point the
first force holds, after the last point the last force holds.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Iterable

PAPER_LOAD = "0:0; 165:0; 166:25000; 330:25000"


def parse_load(text: str) -> list[tuple[float, float]]:
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"load profile string {text!r} is empty")
    points = []
    tokens = text.split(";")
    if not tokens[-1].strip():
        tokens.pop()  # one trailing ";" is allowed
    for k, tok in enumerate(tokens):
        tok = tok.strip()
        parts = tok.split(":")
        if len(parts) != 2:
            raise ValueError(f"load profile entry {k} ({tok!r}) is not 't:F'")
        try:
            t, F = float(parts[0]), float(parts[1])
        except ValueError:
            raise ValueError(f"load profile entry {k} ({tok!r}) is not numeric") from None
        points.append((t, F))
    return points


class LoadProfile:
    """F_L(t) by linear interpolation through (t, F) points."""

    def __init__(self, points: str | Iterable[tuple[float, float]]) -> None:
        if isinstance(points, str):
            points = parse_load(points)
        pts = [(float(t), float(F)) for t, F in points]
        if not pts:
            raise ValueError("load profile needs at least one point")
        for k, (t, F) in enumerate(pts):
            if not math.isfinite(t):
                raise ValueError(f"load profile point {k}: t={t!r} is not finite")
            if not math.isfinite(F):
                raise ValueError(f"load profile point {k}: F={F!r} is not finite")
            if k and not t > pts[k - 1][0]:
                raise ValueError(
                    f"load profile point {k}: t={t!r} is not greater than "
                    f"previous t={pts[k - 1][0]!r}"
                )
        self.points = tuple(pts)
        self._t = [p[0] for p in pts]
        self._F = [p[1] for p in pts]

    def __call__(self, t: float) -> float:
        ts = self._t
        if t <= ts[0]:
            return self._F[0]
        if t >= ts[-1]:
            return self._F[-1]
        k = bisect_right(ts, t) - 1
        t0, t1 = ts[k], ts[k + 1]
        F0, F1 = self._F[k], self._F[k + 1]
        return F0 + (F1 - F0) * (t - t0) / (t1 - t0)

    def text(self) -> str:
        return "; ".join(f"{t!r}:{F!r}" for t, F in self.points)
