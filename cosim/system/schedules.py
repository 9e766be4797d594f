"""Schedules: the values a master injects into an FMU input, as functions of time.

A schedule is a callable ``t -> float``.  The master evaluates it on the whole time grid
t_k = k h before the first step (``on_grid``), so the run loop only copies numbers; a
schedule that can do that faster than one call per step says so with a method
``on_grid(n_steps, h)`` returning the same floats as ``schedule(k h)`` would (the
scenario loads of ``cosim.experiment.scenario`` do, with numpy).  The master knows no schedule
class: this is its whole interface.
"""

from __future__ import annotations

import array
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from plant_model.load import LoadProfile


def on_grid(schedule: Callable[[float], float], n_steps: int, h: float) -> array.array[float]:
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


def piecewise_linear_on_grid(
    points: Sequence[tuple[float, float]], n_steps: int, h: float
) -> npt.NDArray[np.float64]:
    """A piecewise-linear table [(t, F), ...] on t_k = k h: held before the first and after
    the last point, F0 + (F1 - F0) (t - t0) / (t1 - t0) in between -- operation for
    operation as ``plant_model.load.LoadProfile.__call__``, so the same floats
    (tests/test_master_recording_and_schedules.py)."""
    times = np.arange(n_steps, dtype=np.float64) * h
    ts = np.array([p[0] for p in points], dtype=np.float64)
    Fs = np.array([p[1] for p in points], dtype=np.float64)
    if len(ts) == 1:
        return np.full(n_steps, Fs[0])
    k = np.clip(np.searchsorted(ts, times, side="right") - 1, 0, len(ts) - 2)
    t0, t1, F0, F1 = ts[k], ts[k + 1], Fs[k], Fs[k + 1]
    mid = F0 + (F1 - F0) * (times - t0) / (t1 - t0)
    return np.where(times <= ts[0], Fs[0], np.where(times >= ts[-1], Fs[-1], mid))


# --- the load schedules of a scenario ([load]; cosim.experiment.loads) --------------


class StepLoad:
    def __init__(self, time: float, value: float, before: float = 0.0) -> None:
        self.time, self.value, self.before = float(time), float(value), float(before)

    def __call__(self, t: float) -> float:
        return self.value if t >= self.time else self.before

    def on_grid(self, n_steps: int, h: float) -> npt.NDArray[np.float64]:
        """The step on t_k = k h : the same floats as calls."""
        import numpy as np

        times = np.arange(n_steps, dtype=np.float64) * h
        return np.where(times >= self.time, self.value, self.before)

    def points(self) -> list[tuple[float, float]]:
        # a table with a 1 us edge reproduces the step for any master that interpolates
        return [(0.0, self.before), (self.time - 1e-6, self.before), (self.time, self.value)]

    def text(self) -> str:
        return f"step to {self.value} N at t={self.time} s"


class TableLoad(LoadProfile):
    def on_grid(self, n_steps: int, h: float) -> npt.NDArray[np.float64]:
        """The table on t_k = k h : the same floats as calls."""

        return piecewise_linear_on_grid(self.points, n_steps, h)

    def text(self) -> str:
        return "table " + super().text()


#: what a scenario's [load] may be: F_L(t) the master evaluates on the step grid
Load = StepLoad | TableLoad
