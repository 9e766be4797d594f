"""Shared FMI behaviour of the project's pythonfmu adapters (``CoreSlave``).

Each product FMU (``fmu_src/*_fmu.py``) is a thin subclass that wraps one pure-Python
core object (plant, controller, planner, load profile) and declares its interface as one
``Var`` table.  This base class implements what is the same for all of them, following
docs/fmi-build.md:

* Parameters are read when the core is built, in ``fmi2ExitInitializationMode``.  A
  ``ValueError`` of the core (or a non-finite parameter) is logged with status
  ``fmi2Error``, naming the instance, the variable, its value and the time (the patched
  bridge passes errors to the host's logger also with debug logging off), and written
  to standard error;
  ``fmi2ExitInitializationMode`` returns ``fmi2Error`` (patched bridge: Fmi2StatusError;
  pythonfmu's stock bridge can only return ``fmi2OK``).  The instance then refuses every
  ``fmi2DoStep`` with ``fmi2Discard`` (repeating the message) and can still be
  terminated and freed.
* Communication step: the first ``doStep`` fixes the step H of the run (any positive
  finite value; a non-positive or non-finite one gets ``fmi2Error``); every later step
  must have the same H and start where the previous one ended (``fmi2Discard`` with a
  message otherwise: a constant step, ``canHandleVariableCommunicationStepSize="false"``).
  ``internal_step`` (vartable) splits H into ``m`` internal steps of ``h``: ``h = 1 ms``
  where H is a whole number of milliseconds, ``h = H / ceil(H / 1 ms)`` otherwise.
  Sub-stepping FMUs (``SUBSTEPS = True``: plant, trajectory, load) take ``m`` internal
  steps per ``doStep``; the controllers (``SUBSTEPS = False``) run their discrete law at
  ``h = H``.  At H = 1 ms this is one internal step of 1 ms, as before.  The core is
  rebuilt for ``h`` at the first ``doStep`` if ``h`` is not 1 ms (nothing has been stepped
  yet).  ``do_step`` (``fmu_src.hot_path.HotPath``, compiled where the build could) also
  rejects NaN/inf inputs (``fmi2Discard`` and a log message naming variable, value and
  time) and never lets an exception reach pythonfmu.
* Time inside the FMU is ``start_time + n * h`` from an integer count ``n`` of internal
  steps, never the host's accumulated ``currentCommunicationPoint`` (results are then
  bit-identical across hosts).
* FMU state (fmi2Get/SetFMUstate, serialisation) = inputs, parameters, attribute-backed
  outputs, the step bookkeeping and the core's snapshot, all converted to JSON-encodable
  lists (``to_json``) and back to tuples (``from_json``) -- ``random.getstate()`` tuples
  included.  Restoring is exact; a state taken with other parameter values rebuilds the
  core first.
* Parameters have variability ``fixed``: setting one after initialization is logged as
  an error and ignored (the core was built from the old value).

Stdlib + pythonfmu only: this module is bundled into every FMU.
"""

from __future__ import annotations

import math
from math import isfinite
from typing import TYPE_CHECKING

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Status

from emla_spec.compiled_forms import choose, file_sha256
from fmu_src import hot_path
from fmu_src.access import VariableAccess
from fmu_src.bridge_contract import PatchedBridgeContract
from fmu_src.registration import fmi_log, nonfinite, report_error
from fmu_src.slave_common import (
    _PHASE_CALL,
    _PHASE_INITIALIZATION,
    _PHASE_INSTANTIATED,
    _PHASE_STEPPING,
    _PHASE_TERMINATED,
    Fmi2StatusError,
    StepError,
    from_json,
    shown,
    to_json,
)
from fmu_src.start_values import START_VALUES_FILE, StartValues
from fmu_src.state import FmuState
from fmu_src.vartable import FIXED_STEP, Var, internal_step

#: "interpreted" runs fmu_src/hot_path.py as Python even where its compiled form is there;
#: "compiled" makes a missing compiled form an error; unset or "auto": compiled if there.
#: Read once, when this module is first imported in a process (the classes' base is chosen
#: then: every FMU of a process shares it)
HOT_PATH_ENV = "EMLA_COSIM_HOT_PATH"
#: the hash of the hot_path.py this module runs, taken when it is imported
_HOT_PATH_SHA256 = file_sha256(hot_path.__file__)


def _import_compiled():
    # the guarded import: built by fmu_build.compiled, may be missing (no module to check)
    from fmu_src import _hot_path_compiled  # type: ignore[attr-defined]

    return _hot_path_compiled


def hot_path_module():
    """(module, kind): the module whose ``HotPath`` the adapters run, "compiled"
    (``fmu_src._hot_path_compiled``, built by ``fmu_build.compiled`` from ``hot_path.py``;
    in every FMU's resources) or "interpreted (why)": the same results to the last bit
    either way.  ``$EMLA_COSIM_HOT_PATH`` forces either."""
    return choose(
        hot_path,
        _import_compiled,
        _HOT_PATH_SHA256,
        HOT_PATH_ENV,
        "hot path",
        "fmu_src/hot_path.py",
    )


_hot_path, HOT_PATH_KIND = hot_path_module()
if TYPE_CHECKING:  # the same class either way; the checker reads the interpreted file
    from fmu_src.hot_path import HotPath
else:
    HotPath = _hot_path.HotPath

__all__ = [
    "HOT_PATH_KIND",
    "HotPath",
    "START_VALUES_FILE",
    "CoreSlave",
    "Fmi2StatusError",
    "StepError",
    "from_json",
    "shown",
    "to_json",
]


class CoreSlave(HotPath, VariableAccess, FmuState, StartValues, PatchedBridgeContract, Fmi2Slave):
    """Base of the product FMUs; subclasses set ``TABLE`` and implement the hooks.

    Hooks (all optional except ``_build`` and ``_step``):
      _build()            -> core object from the parameter attributes (raise ValueError);
                          before the first doStep (``_step_is_known()`` False) the step is
                          not known yet: a check that needs it may be left to the first
                          doStep by setting ``_deferred`` (the core is rebuilt there)
      _step(t_end)        advance the core over one internal step [t_end - h, t_end]
      _step_warning(h)    a message to log (Warning) when the core runs at step h, or None
      _publish()          copy the core's outputs into the output attributes
      _core_snapshot()    JSON-encodable state of the core (default: core.get_snapshot())
      _core_restore(s)    inverse (default: core.set_snapshot(from_json(s)))
      _output_getters()   {name: callable} for outputs that are computed on read
    """

    TABLE: tuple[Var, ...] = ()
    #: True: a communication step H is covered by internal steps of ``internal_step(H)``;
    #: False: the core runs one step of H per doStep (its sample time is H)
    SUBSTEPS = True
    author = "emla-cosim"
    version = "0.1.0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._core = None
        self._built_from = None
        self._init_error = None
        self._phase = _PHASE_INSTANTIATED
        self._start_time = 0.0
        self._t_next = None  # host time at which the next step must start
        self._n = 0  # internal steps done since the start time
        self._h = FIXED_STEP  # internal step the core is built for [s]
        # True while the core is built for the first doStep's step (``_rebuild``); a build
        # before it that left a check of the step to it sets ``_deferred``
        self._rebuilding = False
        self._deferred = False
        self._H = None  # communication step of this run (set by the first doStep) [s]
        self._m = 1  # internal steps per doStep
        self._k = 0  # doSteps done since the start time
        self._in_ver = 0  # bumped on every input write (direct-feedthrough caches)
        self._provisional_key = None  # parameters of the core built in initialization mode
        self._param_names = tuple(v.name for v in self.TABLE if v.causality == "parameter")
        self._var_types = {v.name: v.type for v in self.TABLE}
        self._input_names = tuple(v.name for v in self.TABLE if v.causality == "input")
        self._real_inputs = tuple(
            v.name for v in self.TABLE if v.causality == "input" and v.type == "Real"
        )
        self._register_variables()
        self._check_inputs = True  # inputs may be non-finite: scan them at the next doStep
        self._publishes = type(self)._publish is not CoreSlave._publish  # a no-op otherwise
        self._advance = self._step  # an internal step (HotPath.do_step); see _core_changed
        self._start_error = None  # a bad START_VALUES_FILE, reported at initialization
        self._apply_start_values()

    # --- fast Real access (the 1 kHz hot path of a master) --------------------
    # A master asks for the same value-reference lists every step.  Each distinct list
    # gets a plan once (docs/fmi-build.md): for input writes a generated unpacking
    # assignment, for reads a generated list display; the previous call's plan is reused
    # without hashing.  Lists mixing other variables take pythonfmu's per-variable path
    # (same results, slower).
    # --- typed access of the other types, and refused calls ---------------------
    # A misuse (unknown value reference, wrong type, an output or a constant written) is
    # logged with status fmi2Error naming the call, the value reference and the value, and
    # changes nothing.  With the patched bridge the call then returns fmi2Error
    # (Fmi2StatusError, docs/fmi-build.md, "Misuse: what a host gets back").  pythonfmu's
    # stock 0.7.0 bridge turns every exception into fmi2Fatal and has no way to return
    # fmi2Error, so there the call returns fmi2OK: reads give NaN / 0 / false / "" for the
    # whole list, writes change nothing.
    def _core_changed(self) -> None:
        """Called whenever ``self._core`` is replaced (caches of subclasses)."""

    def _build(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def _step(self, t_end: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _publish(self) -> None:
        pass

    def _core_snapshot(self):
        return to_json(self._core.get_snapshot())

    def _core_restore(self, snap) -> None:
        self._core.set_snapshot(from_json(snap))

    # --- helpers ------------------------------------------------------------
    def _time(self, n: int | None = None) -> float:
        """Internal time after ``n`` steps (default: the current step count)."""
        return self._start_time + (self._n if n is None else n) * self._h

    def _params(self) -> dict:
        return {name: getattr(self, name) for name in self._param_names}

    def _provisional(self) -> None:
        """In Initialization Mode: a core built from the current parameters, so that the
        initial outputs (InitialUnknowns) can be read before fmi2ExitInitializationMode.
        Errors are not reported here (they are at fmi2ExitInitializationMode)."""
        key = tuple(self._params().items())
        if key == self._provisional_key:
            return
        self._provisional_key = key
        self._core = None
        self._core_changed()
        try:
            core = self._build()
            self._core = core
            self._core_changed()
            self._publish()
        except Exception:  # noqa: BLE001 - reported at fmi2ExitInitializationMode
            self._core = None
            self._core_changed()

    def _fail(self, msg: str, status=Fmi2Status.discard) -> bool:
        """Log *msg*; a doStep refused with it returns fmi2Discard (False), or with an
        Error status fmi2Error where the bridge can say so (``_refuse``)."""
        fmi_log(self, f"{self.instance_name}: {msg}", status)
        if status >= Fmi2Status.error:
            self._refuse(status)
        return False

    # --- FMI callbacks --------------------------------------------------------
    def _out_of_order(self, call: str, detail: str = "") -> bool:
        """Log a call the FMI state machine does not allow in the current phase."""
        fmi_log(
            self,
            f"{self.instance_name}: {call}{detail} is not allowed after "
            f"{_PHASE_CALL[self._phase]}; ignored",
            Fmi2Status.error,
        )
        self._refuse()
        return False

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._phase != _PHASE_INSTANTIATED:
            self._out_of_order("fmi2SetupExperiment", f"(startTime={start_time!r})")
            return
        if not isfinite(start_time):
            fmi_log(
                self,
                f"{self.instance_name}: fmi2SetupExperiment(startTime="
                f"{start_time!r}): the start time must be finite; 0.0 is used",
                Fmi2Status.error,
            )
            start_time = 0.0
        self._start_time = float(start_time)
        self._t_next = float(start_time)

    def enter_initialization_mode(self):
        if self._phase != _PHASE_INSTANTIATED:
            self._out_of_order("fmi2EnterInitializationMode")
            return
        self._phase = _PHASE_INITIALIZATION

    def exit_initialization_mode(self):
        if self._phase in (_PHASE_STEPPING, _PHASE_TERMINATED):
            self._out_of_order("fmi2ExitInitializationMode")
            return
        self._phase = _PHASE_STEPPING
        self._n = 0
        self._k = 0
        self._H = None
        self._m = 1
        self._h = FIXED_STEP
        self._core = None  # a provisional core of initialization mode is discarded
        self._core_changed()
        self._provisional_key = None
        self._init_error = None
        self._deferred = False
        t0 = self._start_time
        bad = nonfinite(self, self.TABLE, ("parameter",))
        if self._start_error:
            self._init_error = self._start_error
        elif bad:
            what = ", ".join(f"{n}={v!r}" for n, v in bad)
            self._init_error = f"non-finite parameter {what}"
        else:
            try:
                core = self._build()
            except ValueError as exc:
                self._init_error = f"invalid parameters: {exc}"
            except Exception as exc:  # noqa: BLE001 - never let it reach pythonfmu (Fatal)
                self._init_error = f"cannot build the model: {exc!r}"
            else:
                self._core = core
                self._core_changed()
                self._built_from = (self._params(), self._h)
                try:
                    self._publish()
                except Exception as exc:  # noqa: BLE001
                    self._core = None
                    self._core_changed()
                    self._init_error = f"cannot evaluate the initial outputs: {exc!r}"
        if self._init_error:
            msg = (
                f"{self.instance_name}: {self._init_error} (fmi2ExitInitializationMode, "
                f"t={t0!r}); every doStep will be refused"
            )
            fmi_log(self, msg, Fmi2Status.error)
            # also on standard error: for a host without a logger, and under pythonfmu's
            # stock bridge, which passes no message to the host with debug logging off
            report_error(msg)
            self._refuse()  # fmi2Error where the bridge can say so (patched bridge)

    def _check_step_size(self, current_time, step_size):
        """None if ``step_size`` may be taken now; otherwise ``(False,)`` after logging why.

        The first doStep fixes the run's step (and rebuilds the core for its internal step
        if that is not the 1 ms it was built for); later ones must repeat it."""
        if not (isinstance(step_size, (int, float)) and math.isfinite(step_size) and step_size > 0):
            return (
                self._fail(
                    f"communicationStepSize={step_size!r} at t={current_time!r} "
                    "must be a positive finite number",
                    Fmi2Status.error,
                ),
            )
        if self._H is not None:
            if abs(step_size - self._H) <= 1e-6 * self._H:
                return None
            return (
                self._fail(
                    f"communicationStepSize={step_size!r} at t={current_time!r} differs from "
                    f"the step of this run, {self._H!r} s (set by the first doStep): this FMU "
                    "needs a constant communication step "
                    "(canHandleVariableCommunicationStepSize=false)"
                ),
            )
        m, h = internal_step(step_size)
        if not self.SUBSTEPS:  # one step of H (exactly 1 ms for a 1 ms step)
            m, h = 1, (h if m == 1 and h == FIXED_STEP else float(step_size))
        if h != self._h or self._deferred:  # deferred: a check that needed the step
            try:
                core = self._rebuild(h)
            except ValueError as exc:
                return (
                    self._fail(f"communicationStepSize={step_size!r}: {exc}", Fmi2Status.error),
                )
            self._core = core
            self._core_changed()
            self._h = h
            self._built_from = (self._params(), h)
            self._publish()
        self._H = float(step_size)
        self._m = m
        warning = self._step_warning(h)
        if warning:
            fmi_log(self, f"{self.instance_name}: {warning}", Fmi2Status.warning)
        return None

    def _rebuild(self, h: float):
        """The core built from the parameters for internal step ``h`` (at the first
        doStep: the step counter is still 0)."""
        saved = self._h
        self._h = h
        self._rebuilding = True
        try:
            core = self._build()
            self._deferred = False
            return core
        finally:
            self._h = saved
            self._rebuilding = False

    def _step_is_known(self) -> bool:
        """True once the communication step is known: after the first doStep (a state
        restored from then on too), or while the core is rebuilt for it."""
        return self._H is not None or self._rebuilding

    def _step_warning(self, h: float) -> str | None:
        return None

    def terminate(self):
        self._phase = _PHASE_TERMINATED

    # --- FMU state ----------------------------------------------------------
    # A state is checked before anything is changed (its model, layout version, the
    # variables and bookkeeping it holds and their types); a state that is not one of this
    # model (corrupt bytes, another FMU's state, a hand-made object) is refused with a
    # message at fmi2SetFMUstate and the instance keeps its state; fmi2SetFMUstate returns
    # fmi2Error (fmi2OK under pythonfmu's stock bridge, which cannot return it).
    # fmi2DeSerializeFMUstate returns fmi2OK with a marker, reported by fmi2SetFMUstate:
    # a failed deserialization would leave the host without a state to free.
