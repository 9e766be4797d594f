"""Fixed-step integrators, separate from the model equations (stdlib only)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence


def rk4_steps(
    f: Callable[[float, list[float]], Sequence[float]],
    t0: float,
    y: Iterable[float],
    h: float,
    n: int,
) -> list[float]:
    """``n`` classical Runge-Kutta steps of size ``h`` from (t0, y) for dy/dt = f(t, y).

    ``f`` returns a sequence of the same length as ``y``.  Returns the new state as a list.
    Time inside is ``t0 + k h`` from the step counter.
    """
    y = list(y)
    m = len(y)
    rng = range(m)
    h2 = 0.5 * h
    h6 = h / 6.0
    for k in range(n):
        t = t0 + k * h
        k1 = f(t, y)
        k2 = f(t + h2, [y[i] + h2 * k1[i] for i in rng])
        k3 = f(t + h2, [y[i] + h2 * k2[i] for i in rng])
        k4 = f(t + h, [y[i] + h * k3[i] for i in rng])
        y = [y[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]) for i in rng]
    return y
