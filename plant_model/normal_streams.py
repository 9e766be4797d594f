"""The plant's seeded noise: standard normals drawn ahead, as ``random.gauss`` draws them.

Every noise stream of the plant (inverter voltage, sensors, the drive's own sensors) is
one ``random.Random`` seeded from ``params.seed`` and the stream's name, so that switching
one non-ideality off leaves the others' sequences unchanged.  :class:`_NormalStream` holds
such a generator and hands out its standard normals in order from blocks of
:data:`NOISE_BLOCK` drawn ahead (into the step module's ``NormalStream``), either with
:func:`_standard_normals` over the ``random.Random`` itself or with the compiled step
module's ``Normals`` (CPython's generator and ``gauss`` compiled): the values of one
``rng.gauss`` call each, in the same sequence, to the last bit
(tests/test_plant_physics.py).  Its state (generator and unread values) is what the
plant's snapshot keeps.  Standard library only: it runs inside the FMUs.
"""

from __future__ import annotations

import functools
import math
import random
from collections.abc import Callable
from typing import Any

from . import fast

_TWOPI = fast.TWOPI  # random.TWOPI, as random.gauss uses it (fast.Normals too)
NOISE_BLOCK = 128  # standard normals drawn ahead per noise stream (_NormalStream)

#: what ``_NormalStream.state`` returns: the generator's state in
#: ``random.Random.getstate()``'s form, and the values drawn ahead but not read yet
StreamState = tuple[tuple[Any, ...], tuple[float, ...]]


def _standard_normals(rng: random.Random, n: int) -> list[float]:
    """The next ``n`` values z of ``rng.gauss`` (mu 0, sigma 1), drawn as ``n`` calls of
    ``rng.gauss`` would draw them, ``rng.gauss_next`` included: ``rng.gauss(0.0, s)`` is
    then ``0.0 + z * s``, bit for bit (tests/test_plant_physics.py), in one call.

    CPython's ``random.gauss`` (unchanged since Python 2) draws Box-Muller pairs and
    keeps the second value for the next call.
    """
    out: list[float] = []
    # gauss_next: CPython's random.Random keeps the pair's second value there (the
    # attribute is not in typeshed's stub, hence the ignores)
    z = rng.gauss_next  # type: ignore[attr-defined]
    rng.gauss_next = None  # type: ignore[attr-defined]
    if z is not None and n > 0:
        out.append(z)
        n -= 1
    elif z is not None:
        rng.gauss_next = z  # type: ignore[attr-defined]  # CPython's, not in typeshed
    draw = rng.random
    append = out.append
    cos, sin, sqrt, log = math.cos, math.sin, math.sqrt, math.log
    for _ in range(n // 2):
        x2pi = draw() * _TWOPI
        g2rad = sqrt(-2.0 * log(1.0 - draw()))
        append(cos(x2pi) * g2rad)
        append(sin(x2pi) * g2rad)
    if n % 2:
        x2pi = draw() * _TWOPI
        g2rad = sqrt(-2.0 * log(1.0 - draw()))
        append(cos(x2pi) * g2rad)
        rng.gauss_next = sin(x2pi) * g2rad  # type: ignore[attr-defined]  # not in typeshed
    return out


class _NormalStream:
    """The standard normals of one seeded ``random.Random``, drawn ahead in blocks of
    ``NOISE_BLOCK`` and handed out in order (``stream``, the step module's
    ``NormalStream``): the values are those of one ``rng.gauss`` call each, in the same
    sequence, at a fraction of the cost.

    The blocks come from ``_standard_normals`` over the ``random.Random`` itself, or, with
    ``normals`` (the compiled step module's ``Normals``: CPython's generator and
    ``gauss`` compiled, continued from the ``random.Random``'s state), from that: the same
    values to the last bit, for a twentieth of the instructions.  SPEED: the interpreted
    step keeps ``random.Random``, whose generator is C already; ``fast.Normals``
    interpreted gives the same numbers, slowly.

    ``take(k)``: the next ``k`` values; ``state()``/``restore()``: the
    generator's state (``random.Random.getstate()``'s form either way) and the unread
    values.  ``stream_type`` and ``normals`` are the step module's classes
    (``plant_model.step_choice``): ``fast``'s, or their compiled forms, which have the
    same interface.
    """

    __slots__ = ("rng", "gen", "stream")

    def __init__(
        self,
        seed: str,
        stream_type: type[fast.NormalStream],
        normals: type[fast.Normals] | None = None,
    ):
        self.rng = random.Random(seed)
        self.gen = None if normals is None else normals(self.rng.getstate())
        self.stream = stream_type(self._fill(), NOISE_BLOCK, self.gen)

    def _fill(self) -> Callable[[int], list[float]] | None:
        """The stream's fill function where it has no ``Normals`` generator."""
        return functools.partial(_standard_normals, self.rng) if self.gen is None else None

    def take(self, k: int) -> tuple[float, ...]:
        """The next ``k`` values."""
        return self.stream.take(k)

    def state(self) -> StreamState:
        rng_state = self.rng.getstate() if self.gen is None else self.gen.state()
        return rng_state, self.stream.unread()

    def restore(self, state: StreamState) -> None:
        rng_state, unread = state
        self.rng.setstate(rng_state)
        if self.gen is not None:
            self.gen = type(self.gen)(self.rng.getstate())
        stream = self.stream
        stream.fill = self._fill()
        stream.gen = self.gen
        stream.load(unread)
