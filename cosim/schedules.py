"""Schedules: the values a master injects into an FMU input, as functions of time.

A schedule is a callable ``t -> float``.  The master evaluates it on the whole time grid
t_k = k h before the first step (``on_grid``), so the run loop only copies numbers; a
schedule that can do that faster than one call per step says so with a method
``on_grid(n_steps, h)`` returning the same floats as ``schedule(k h)`` would (the
scenario loads of ``cosim.scenario`` do, with numpy).  The master knows no schedule
class: this is its whole interface.
"""

from __future__ import annotations

import array

import numpy as np


def on_grid(schedule, n_steps: int, h: float) -> array.array:
    """``schedule(k h)`` for k = 0 .. n_steps - 1 as 8-byte floats (raises ValueError
    naming the time for a schedule that raises or returns no number)."""
    fast = getattr(schedule, "on_grid", None)
    if fast is not None:
        out = np.asarray(fast(n_steps, h), dtype=np.float64)
        if out.shape != (n_steps,):
            raise ValueError(
                f"on_grid({n_steps}, {h!r}) gave {out.shape[0] if out.ndim else 0} "
                f"values, not {n_steps}"
            )
        values = array.array("d")
        values.frombytes(out.tobytes())
        return values
    values = array.array("d")
    for k in range(n_steps):
        t = k * h
        try:
            values.append(float(schedule(t)))
        except Exception as exc:
            raise ValueError(f"schedule(t={t!r}) raised {exc!r}") from exc
    return values


def piecewise_linear_on_grid(points, n_steps: int, h: float) -> np.ndarray:
    """A piecewise-linear table [(t, F), ...] on t_k = k h: held before the first and after
    the last point, F0 + (F1 - F0) (t - t0) / (t1 - t0) in between -- operation for
    operation as ``plant_model.load.LoadProfile.__call__``, so the same floats
    (tests/test_master.py)."""
    times = np.arange(n_steps, dtype=np.float64) * h
    ts = np.array([p[0] for p in points], dtype=np.float64)
    Fs = np.array([p[1] for p in points], dtype=np.float64)
    if len(ts) == 1:
        return np.full(n_steps, Fs[0])
    k = np.clip(np.searchsorted(ts, times, side="right") - 1, 0, len(ts) - 2)
    t0, t1, F0, F1 = ts[k], ts[k + 1], Fs[k], Fs[k + 1]
    mid = F0 + (F1 - F0) * (times - t0) / (t1 - t0)
    return np.where(times <= ts[0], Fs[0], np.where(times >= ts[-1], Fs[-1], mid))
