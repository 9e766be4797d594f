"""The planner's reference at one time t, typed: the segment lookup and the quintic's
evaluation (``planner.QuinticTrajectory.evaluate``), compiled where it can be.

``QuinticTrajectory`` (``planner``) solves the segments and checks the limits; this file
holds what runs every step: find the segment of t (usually the one of the last call, or
the next) and evaluate x, v and a on it by Horner in local time ``tau = t - t_k``.
Segments are half-open ``[t_k, t_{k+1})``; at ``t == t_end`` the last waypoint's
(x, v, a) is returned; before ``t_start`` ``(x_first, 0, 0)``, after ``t_end``
``(x_last, 0, 0)``.

This file is plain Python and runs as it is.  It is also the source of the compiled form:
``fmu_build.compiled`` compiles it with Cython (pure-Python mode, the C types in
``quintic_eval.pxd``) into ``emla_controller_fmu._quintic_eval_compiled``, which
``planner.evaluation_module`` loads when it is there (the trajectory FMU carries it in its
resources) and falls back from to this file when it is not; both give the same numbers to
the last bit (tests/test_compiled_planner.py).  The segment of the last call is held in
typed attributes, so a call on it reads no Python object.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Sequence

    # Annotation names for the type checker that Cython does not resolve (as in
    # ``plant_model.fast``: Cython would read ``int`` as a Python int, which clashes with the
    # .pxd's C integers, and ``tuple[...]`` as a C tuple): the same types to mypy.
    Int = int
    #: (x, v, a) of ``QuinticSegments.evaluate``
    Reference = tuple[float, float, float]


class QuinticSegments:
    """The segments' records (``planner``: t_k, t_{k+1}, the x-coefficients c0..c5, the
    v-coefficients' d2..d5 = k c_k, the a-coefficients' e3..e5 = k (k - 1) c_k), their
    knot times and the held values at both ends; ``evaluate(t)`` -> (x, v, a)."""

    def __init__(
        self,
        times: list[float],
        segs: tuple[tuple[float, ...], ...],
        x_first: float,
        x_last: float,
        v_last: float,
        a_last: float,
    ) -> None:
        self.times = times
        self.segs = segs
        self.n = len(segs)
        self.x_first = x_first
        self.x_last = x_last
        self.v_last = v_last
        self.a_last = a_last
        self.t_end = times[-1]
        self._load(0)
        # the reference held by ``advance`` (the trajectory FMU reads it with ``read``)
        self.x_held = x_first
        self.v_held = 0.0
        self.a_held = 0.0

    def _load(self, i: Int) -> None:
        """Segment i becomes the current one."""
        s = self.segs[i]
        self.idx = i
        self.t0 = s[0]
        self.t1 = s[1]
        self.c0 = s[2]
        self.c1 = s[3]
        self.c2 = s[4]
        self.c3 = s[5]
        self.c4 = s[6]
        self.c5 = s[7]
        self.d2 = s[8]
        self.d3 = s[9]
        self.d4 = s[10]
        self.d5 = s[11]
        self.e3 = s[12]
        self.e4 = s[13]
        self.e5 = s[14]

    def locate(self, t: float) -> Int:
        """Segment index containing t (it becomes the current one); -1 before t_start, n
        at/after t_end.  Raises ValueError for NaN/inf t."""
        times = self.times
        if not t < self.t_end:
            if t >= self.t_end and t != math.inf:
                return self.n
            raise ValueError(f"t={t!r} is not finite")
        if t < times[0]:
            if t == -math.inf:
                raise ValueError(f"t={t!r} is not finite")
            return -1
        i = self.idx + 1  # monotonic time: usually the next segment
        if not (i < self.n and times[i] <= t < times[i + 1]):
            i = bisect_right(times, t) - 1
        self._load(i)
        return i

    def evaluate(self, t: float) -> Reference:
        """Reference (x, v, a) at time t.  Raises ValueError for NaN/inf t."""
        return self._at(t)

    def advance(self, t: float) -> None:
        """Hold the reference at time t (``read`` gives it): the trajectory FMU's step.
        Raises ValueError for NaN/inf t."""
        x, v, a = self._at(t)
        self.x_held = x
        self.v_held = v
        self.a_held = a

    def read(self, slots: Sequence[int]) -> list[float]:
        """The held reference's values of ``slots`` (0: x, 1: v, 2: a), as a list."""
        values = []
        for j in range(len(slots)):
            k = slots[j]
            if k == 0:
                values.append(self.x_held)
            elif k == 1:
                values.append(self.v_held)
            elif k == 2:
                values.append(self.a_held)
            else:
                raise IndexError(f"held reference {k!r}: 0 (x), 1 (v) or 2 (a)")
        return values

    def _at(self, t: float) -> Reference:
        """Reference (x, v, a) at time t (``evaluate``)."""
        if not (self.t0 <= t < self.t1):  # also taken for NaN
            i = self.locate(t)
            if i < 0:
                return (self.x_first, 0.0, 0.0)
            if i >= self.n:
                if t == self.t_end:
                    return (self.x_last, self.v_last, self.a_last)
                return (self.x_last, 0.0, 0.0)
        tau = t - self.t0
        return (
            self.c0
            + tau * (self.c1 + tau * (self.c2 + tau * (self.c3 + tau * (self.c4 + tau * self.c5)))),
            self.c1 + tau * (self.d2 + tau * (self.d3 + tau * (self.d4 + tau * self.d5))),
            self.d2 + tau * (self.e3 + tau * (self.e4 + tau * self.e5)),
        )
