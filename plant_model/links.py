"""The plant's links to the controller: the command's transport delay and the rig's
measurement chain (docs/plant.md, "Command delay" and "Measurement chain").

Both sit outside the physics: ``EmlaPlant.step`` passes the command it receives through
``CommandDelay`` before the drive or inverter sees it, and the sensors' readings through
``MeasurementChain`` before the controller sees them.  With their defaults (no extra
delay, velocity from the motor encoder, no position latency) neither exists and the
plant's step is what it was without them, to the last bit.

Standard library only: this module runs inside the plant FMU in any host.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

#: velocity sources of ``EmlaParameters.v_source``
V_ENCODER = 0  # the motor encoder's speed through the gear (the default)
V_LINEAR = 1  # the rod's linear sensor differenced over one step, then low-pass filtered
V_SOURCES = {"encoder": V_ENCODER, "linear-sensor": V_LINEAR}


def whole_steps(name: str, seconds: float, step_size: float) -> int:
    """``seconds`` as a whole number of ``step_size`` steps; ValueError naming ``name`` and
    the value when it is negative, not finite or not a whole number of steps."""
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds >= 0):
        raise ValueError(f"EMLA parameter {name}={seconds!r} must be a finite number >= 0 s")
    n = round(seconds / step_size)
    if abs(n * step_size - seconds) > 1e-9 * max(step_size, abs(seconds)):
        raise ValueError(
            f"EMLA parameter {name}={seconds!r} s is not a whole number of the plant's "
            f"{step_size!r} s steps"
        )
    return int(n)


class CommandDelay:
    """``n`` whole steps of transport delay on the command (u_q, u_d, tau_ref): the plant
    integrates step k with the command it received at step k - n.  Before n commands have
    arrived it uses the first one (the loop's own convention at t_0, docs/cosim.md
    "Timing")."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._queue: deque[tuple[float, float, float]] = deque()

    def reset(self) -> None:
        self._queue.clear()

    def through(self, u_q: float, u_d: float, tau_ref: float) -> tuple[float, float, float]:
        """The command to apply now, given the one received now."""
        q = self._queue
        if not q:
            q.extend([(u_q, u_d, tau_ref)] * self.n)
        q.append((u_q, u_d, tau_ref))
        return q.popleft()

    def state(self) -> tuple[Any, ...]:
        return tuple(self._queue)

    def restore(self, state: tuple[Any, ...]) -> None:
        self._queue = deque((float(a), float(b), float(c)) for a, b, c in state)


class MeasurementChain:
    """What the controller reads of the rod, after the sensors (``fast.Sensors``):

    * ``latency`` whole steps of delay on the position reading (the linear sensor's
      conversion and transmission);
    * the velocity from ``source``: the motor encoder's (the sensors' v, unchanged) or the
      position reading differenced over one step, (x_k - x_k-1) / h, then a first-order
      low-pass of time constant ``tau`` (exact for a held input: y += (1 - exp(-h/tau))
      (raw - y); ``tau`` = 0: no filter).  The differenced velocity starts at 0.
    """

    def __init__(self, step_size: float, latency: int, source: int, tau: float) -> None:
        self.h = step_size
        self.latency = latency
        self.source = source
        self.alpha = 1.0 - math.exp(-step_size / tau) if tau > 0.0 else 1.0
        self._xs: deque[float] = deque()
        self._x_prev = math.nan
        self._v = 0.0

    def reset(self) -> None:
        self._xs.clear()
        self._x_prev = math.nan
        self._v = 0.0

    def read(self, x: float, v: float) -> tuple[float, float]:
        """(x, v) the controller reads, from the sensors' x and v of this step."""
        if self.latency:
            xs = self._xs
            if not xs:
                xs.extend([x] * self.latency)
            xs.append(x)
            x = xs.popleft()
        if self.source == V_LINEAR:
            prev = self._x_prev
            raw = 0.0 if prev != prev else (x - prev) / self.h  # prev is NaN at the start
            self._x_prev = x
            self._v += self.alpha * (raw - self._v)
            v = self._v
        return x, v

    def state(self) -> tuple[Any, ...]:
        return (tuple(self._xs), self._x_prev, self._v)

    def restore(self, state: tuple[Any, ...]) -> None:
        xs, x_prev, v = state
        self._xs = deque(float(x) for x in xs)
        self._x_prev = float(x_prev)
        self._v = float(v)
