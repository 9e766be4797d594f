"""``FeedthroughSlave``: a ``CoreSlave`` whose outputs depend directly on its inputs (the
controllers), with the held outputs of a digital controller between samples.

Stdlib + pythonfmu only: this module is bundled into every FMU.
"""

from __future__ import annotations

import math

from fmu_src.accessors import getter as _getter
from fmu_src.accessors import reader as _reader
from fmu_src.base import CoreSlave
from fmu_src.slave_common import _PHASE_INITIALIZATION, StepError, from_json

__all__ = ["FeedthroughSlave"]


class FeedthroughSlave(CoreSlave):
    """A ``CoreSlave`` whose outputs depend directly on its inputs (the controllers).

    Convention (docs/fmus/README.md, "Timing"): the outputs read at communication point
    t_k are the command the core computes from the inputs set at t_k and its state at t_k
    -- exactly what the direct loop (cosim/engine/direct_loop.py) feeds the plant at t_k.  The
    core's ``command(inputs)`` computes the outputs and the state of t_k+1 they lead to
    without committing anything; it runs lazily, on the first output read after an input
    write (and again after the next write).  ``doStep(t_k)`` runs it if nothing was read,
    then ``commit()``s, which advances the adaptive estimates, integrators and event
    counters to t_k+1.  FMU state holds the committed state.

    Between samples the outputs are *held*, as a digital controller's are: after
    ``doStep(t_k)`` and before the next input write they still read the command of t_k.
    A Jacobi master (ecos, libcosim, ``cosim.engine.master`` with ``algorithm="jacobi"``) reads
    them there, so the plant integrates [t_k+1, t_k+2] with the command computed from the
    samples of t_k: the drive's one-sample computation delay.  A ``doStep`` without an
    input write since the previous one computes the next command from the held inputs.

    Subclasses set ``READERS`` ({output name: core attribute ``"a"`` or ``("a", i)`` for
    ``core.a[i]``}; the outputs in table order) and implement ``_command()`` (run
    ``core.command`` on the input attributes).  Integer outputs are read as ``int``.
    """

    READERS: dict = {}

    def __init__(self, **kwargs):
        self._pending = False  # the core holds a command not yet committed
        self._out_ver = None  # input version the core's outputs belong to (None: stale)
        self._out_nan = False  # the last evaluation failed: Real outputs read NaN
        self._out_error = ""  # ... and why
        self._int_outputs = {
            v.name for v in self.TABLE if v.name in self.READERS and v.type == "Integer"
        }
        self._readers = {
            name: self._reader(spec, name in self._int_outputs)
            for name, spec in self.READERS.items()
        }
        super().__init__(**kwargs)

    @staticmethod
    def _reader(spec, integer: bool):
        """``core -> value`` for one reader spec (``int`` for Integer outputs)."""
        read = _getter(*FeedthroughSlave._spec(spec))
        if integer:
            return lambda core: int(read(core))
        return read

    @staticmethod
    def _spec(spec) -> tuple:
        """A READERS entry as (attribute path, index or None)."""
        return (spec, None) if isinstance(spec, str) else tuple(spec)

    def _output_getters(self) -> dict:
        return {name: self._output_getter(name) for name in self.READERS}

    def _output_getter(self, name: str):
        read = self._readers[name]
        integer = name in self._int_outputs

        def get():
            if self._phase == _PHASE_INITIALIZATION:
                self._provisional()
            self._evaluate()
            core = self._core
            if core is None:
                return 0 if integer else 0.0
            if self._out_nan and not integer:
                return math.nan
            return read(core)

        return get

    def _get_plan(self, key):
        """Outputs only: evaluate if the inputs changed, then read them from the core."""
        names = {vr: v.name for vr, v in self.vars.items()}
        wanted = [names.get(vr) for vr in key]
        if not key or any(n not in self.READERS or n in self._int_outputs for n in wanted):
            return super()._get_plan(key)
        read = _reader([self._spec(self.READERS[n]) for n in wanted])
        generic = [self._output_getter(n) for n in wanted]

        def plan():
            if self._out_ver != self._in_ver:
                self._evaluate()
            core = self._core
            if core is None or self._out_nan:
                return [float(g()) for g in generic]
            return read(core)

        return plan

    def _get_int_plan(self, key):
        """Integer outputs only: as ``_get_plan``, each value ``int`` (as their getters)."""
        names = {vr: v.name for vr, v in self.vars.items()}
        wanted = [names.get(vr) for vr in key]
        if not key or any(n not in self._int_outputs for n in wanted):
            return super()._get_int_plan(key)
        read = _reader([self._spec(self.READERS[n]) for n in wanted])
        generic = [self._output_getter(n) for n in wanted]

        def plan():
            if self._out_ver != self._in_ver:
                self._evaluate()
            core = self._core
            if core is None:
                return [int(g()) for g in generic]
            return [int(v) for v in read(core)]

        return plan

    def _core_changed(self) -> None:
        self._pending = False
        self._out_ver = None
        self._out_nan = False

    def _command(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _evaluate(self) -> None:
        """Make the core's outputs the command for the current inputs (not committed)."""
        if self._core is None or self._out_ver == self._in_ver:
            return
        try:
            self._command()
        except (ValueError, ArithmeticError) as exc:
            # an input the core refused before changing anything (non-finite, or finite
            # but beyond its arithmetic); Real outputs are NaN until the inputs are fixed,
            # doStep reports why
            self._out_nan = True
            self._pending = False
            self._out_error = str(exc) or type(exc).__name__
        else:
            self._out_nan = False
            self._pending = True
        self._out_ver = self._in_ver

    def _step(self, t_end: float) -> None:
        if not self._pending:  # nothing computed since the last commit: compute it now
            self._out_ver = None
        self._evaluate()
        if not self._pending:
            raise StepError(
                f"the command for the current inputs could not be evaluated: {self._out_error}"
            )
        # the core now holds the state at t_end; its outputs (the command of this step)
        # stay valid for the current inputs, i.e. are held until the next write
        self._core.commit()
        self._pending = False

    def _core_restore(self, snap) -> None:
        self._core.set_snapshot(from_json(snap))
        self._pending = False
        self._out_ver = None
        self._out_nan = False

    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        # outputs held from the last doStep (no input write since): restored as held
        state["held"] = not self._pending and self._out_ver == self._in_ver
        return state

    def _apply_fmu_state(self, state):
        self._core_changed()
        super()._apply_fmu_state(state)
        if state.get("held") and self._core is not None:
            self._out_ver = self._in_ver
