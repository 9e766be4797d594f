"""The adapters' hot path, typed: ``doStep``'s bookkeeping and the fast paths of
``fmi2SetReal``/``fmi2GetReal``/``fmi2GetInteger`` for the value-reference lists a master
repeats (``HotPath``, the first base of ``fmu_src.base.CoreSlave``).

Plain Python that runs as it is; ``fmu_build.compiled`` also compiles this same file with
Cython (pure-Python mode, the C types in ``hot_path.pxd`` beside it) into
``fmu_src._hot_path_compiled``, an extension type whose step counters, times and the last
lists' plans are C fields instead of entries of the instance's dictionary.  The adapter
classes take the compiled ``HotPath`` where it imports and was compiled from this file
(``hot_path_module``, ``$EMLA_COSIM_HOT_PATH`` forces either form); the FMUs give the same
results either way, bit for bit (tests/test_compiled_hot_path.py): the times are the
same IEEE operations in the same order (built without contraction into fused
multiply-adds).

What stays with the adapters (``fmu_src.base``, ``fmu_src.access``): everything off the
fast path -- a first or changed step size, a communication point off the expected one,
a non-finite input, a refused call, a list read or written for the first time (its
plan is built there and cached here).  Standard library and pythonfmu's enums only
(bundled in every FMU).
"""

from __future__ import annotations

import math

from pythonfmu.enums import Fmi2Status

from fmu_src.registration import check_communication_point, nonfinite
from fmu_src.slave_common import (
    _PHASE_STEPPING,
    _PHASE_TERMINATED,
    Fmi2StatusError,
    StepError,
)

__all__ = ["HotPath", "all_finite"]


def all_finite(values) -> bool:
    """Whether every value written is finite (where one is not, doStep names it)."""
    for v in values:
        if not math.isfinite(v):
            return False
    return True


def _named(bad) -> str:
    """``name=value, ...`` of ``[(name, value), ...]`` (the refusal's message)."""
    return ", ".join(f"{n}={v!r}" for n, v in bad)


class HotPath:
    """``do_step`` and the repeated-list fast paths of a ``CoreSlave``.

    The fields (C fields in the compiled form, declared in ``hot_path.pxd``) are set by
    ``CoreSlave.__init__`` and its FMI callbacks: the core, the phase, the start time, the
    next expected communication point, the internal steps done (``_n``), the doSteps done
    (``_k``), the internal step ``_h`` and the communication step ``_H`` (None before the
    first doStep), what an internal step calls (``_advance``: the adapter's ``_step``, or
    the core's own compiled step where the adapter has nothing to add to it), the
    internal steps per doStep ``_m``, the input version ``_in_ver``, whether an input
    write may have been non-finite (``_check_inputs``), whether the class publishes
    outputs (``_publishes``), and the plans of the last lists written and read.
    """

    def do_step(self, current_time, step_size):
        try:
            if self._phase == _PHASE_TERMINATED:
                return self._fail(
                    f"fmi2DoStep(currentCommunicationPoint={current_time!r}, "
                    f"communicationStepSize={step_size!r}) after fmi2Terminate "
                    "refused (fmi2Reset or a new instance starts again)",
                    Fmi2Status.error,
                )
            if self._core is None:
                why = self._init_error or (
                    "the model is not initialized (no fmi2ExitInitializationMode)"
                )
                return self._fail(f"{why}; doStep at t={current_time!r} refused")
            H = self._H
            if step_size != H:  # also the first step (H is None)
                problem = self._check_step_size(current_time, step_size)
                if problem:
                    return problem[0]
                H = self._H
            # fast path: exactly the expected point (a host counting t_k = t0 + k H, or one
            # accumulating t += H); otherwise the tolerant check, which names the problem
            if current_time != self._t_next and current_time != (self._start_time + self._k * H):
                problem = check_communication_point(current_time, step_size, self._t_next, H)
                if problem:
                    return self._fail(problem)
            if self._check_inputs:  # an input write since the last scan may be non-finite
                bad = nonfinite(self, self.TABLE, ("input",))
                if bad:
                    return self._fail(f"non-finite input {_named(bad)} at t={current_time!r}")
                self._check_inputs = False
            if self._m == 1:
                n = self._n + 1
                self._advance(self._start_time + n * self._h)
            else:  # m internal steps of h
                n = self._n
                t0 = self._start_time
                h = self._h
                for _i in range(self._m):
                    n += 1
                    self._advance(t0 + n * h)
            self._n = n
            self._k += 1
            self._t_next = current_time + step_size
            if self._publishes:
                self._publish()
            return True
        except Fmi2StatusError:
            raise
        except StepError as exc:
            return self._fail(f"{exc} (doStep at t={current_time!r})", Fmi2Status.error)
        except Exception as exc:  # noqa: BLE001 - an exception here would be fmi2Fatal
            return self._fail(
                f"internal error {exc!r} in doStep at t={current_time!r}", Fmi2Status.error
            )

    # --- the lists a master repeats -------------------------------------------------
    # The plan of the last list read or written (``fmu_src.access``: a generated reader
    # or writer) is kept here with that list; the same list again runs it at once.
    def set_real(self, vrs, values):
        if self._set_n >= 0 and vrs == self._set_vrs and len(values) == self._set_n:
            self._set_writer(self, values)
            self._in_ver += 1
            if not all_finite(values):  # a NaN or inf: doStep scans the inputs, names it
                self._check_inputs = True
            return None
        return self._set_real_planned(vrs, values)

    def get_real(self, vrs):
        if self._get_reader is not None and self._phase == _PHASE_STEPPING and vrs == self._get_vrs:
            return self._get_reader()
        return self._get_real_planned(vrs)

    def get_integer(self, vrs):
        if self._int_reader is not None and self._phase == _PHASE_STEPPING and vrs == self._int_vrs:
            return self._int_reader()
        return self._get_integer_planned(vrs)
