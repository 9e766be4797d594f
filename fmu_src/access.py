"""Variable access of the FMU adapters (``VariableAccess``, a mixin of ``CoreSlave``):
fmi2Get/Set for the four types, the fast paths for the value-reference lists a master
repeats (plans, built from ``fmu_src.accessors``), the checks that refuse a misuse (a
wrong type, a write in the wrong phase, a non-finite value) with a logged message.

Stdlib + pythonfmu only: this module is bundled into every FMU.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING, Any

from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import Boolean, Integer, Real, String

from fmu_src.accessors import reader as _reader
from fmu_src.accessors import writer as _writer
from fmu_src.hot_path import all_finite
from fmu_src.registration import fmi_log, register_table
from fmu_src.slave_common import (
    _PHASE_INITIALIZATION,
    _PHASE_STEPPING,
    _PHASE_TERMINATED,
    Fmi2StatusError,
    shown,
)

if TYPE_CHECKING:
    from fmu_src.vartable import Var

__all__ = ["VariableAccess"]

#: FMI type name -> pythonfmu variable class, and the value a refused read returns
_TYPE_CLASS = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
_REFUSED_VALUE = {"Real": math.nan, "Integer": 0, "Boolean": False, "String": ""}
# value-reference lists with a cached fast-path plan, per instance and direction: a
# master uses a handful; a host sending ever new lists gets the generic path beyond this
_MAX_PLANS = 64
_NO_PLAN = object()


class VariableAccess:
    """fmi2Get*/fmi2Set* of a ``CoreSlave`` (its variable table, inputs, parameters and
    attribute-backed outputs)."""

    # what the classes this mixes into provide: CoreSlave (its table, the names of its
    # Real inputs), pythonfmu's Fmi2Slave (the registered variables by value reference)
    # and PatchedBridgeContract (set by the patched bridge)
    TABLE: tuple[Var, ...]
    vars: dict[int, Any]
    _real_inputs: tuple[str, ...]
    fmi2_status_exceptions: bool

    def _register_variables(self) -> None:
        """Register the table's variables with pythonfmu (getters, setters) and build the
        value-reference maps of the fast paths (called by ``CoreSlave.__init__``)."""
        getters = self._output_getters()
        getters_computed = set(getters)
        self._attr_names = tuple(v.name for v in self.TABLE if v.name not in getters)
        for v in self.TABLE:  # attribute-backed outputs: read through _attr_output_getter
            if v.causality == "output" and v.name not in getters:
                setattr(self, v.name, 0 if v.type == "Integer" else 0.0)
                getters[v.name] = self._attr_output_getter(v.name)
        setters = {}
        for v in self.TABLE:
            if v.causality == "input":
                setters[v.name] = self._input_setter(v.name)
            elif v.causality == "parameter":
                setters[v.name] = self._parameter_setter(v.name)
        register_table(self, self.TABLE, getters=getters, setters=setters)
        # value reference -> getter / setter of the Real variables, for the fast paths
        self._real_get = {vr: var.getter for vr, var in self.vars.items() if isinstance(var, Real)}
        settable = {v.name for v in self.TABLE if v.causality in ("input", "parameter")}
        self._settable = {vr for vr, var in self.vars.items() if var.name in settable}
        self._real_set = {
            vr: var.setter
            for vr, var in self.vars.items()
            if isinstance(var, Real) and vr in self._settable
        }
        real_inputs = set(self._real_inputs)
        self._real_input_vr = {
            vr: var.name for vr, var in self.vars.items() if var.name in real_inputs
        }
        self._attr_real_vr = {
            vr: var.name
            for vr, var in self.vars.items()
            if isinstance(var, Real) and var.name not in getters_computed
        }
        # tuple of value references -> (n, writer) (or (): generic)
        self._set_plans: dict[tuple[int, ...], tuple[Any, ...]] = {}
        # tuple of value references -> reader (or None: generic)
        self._get_plans: dict[tuple[int, ...], Callable[[], list[float]] | None] = {}
        # the last list written and its plan, the last list read in Stepping Mode and its
        # reader: kept by fmu_src.hot_path.HotPath, whose fast paths run them
        self._set_vrs, self._set_n, self._set_writer = None, -1, None
        self._get_vrs, self._get_reader = None, None
        # the same for fmi2GetInteger: value references of the attribute-backed Integer
        # outputs, the plans and the last list read
        int_outputs = {v.name for v in self.TABLE if v.causality == "output"}
        self._attr_int_vr = {
            vr: var.name
            for vr, var in self.vars.items()
            if isinstance(var, Integer)
            and var.name in int_outputs
            and var.name not in getters_computed
        }
        self._get_int_plans: dict[tuple[int, ...], Callable[[], list[int]] | None] = {}
        self._int_vrs, self._int_reader = None, None

    def _get_real_planned(self, vrs):
        """fmi2GetReal off ``HotPath.get_real``'s fast path: the list's plan (built now and
        kept as the last list's), or the generic path."""
        if self._phase == _PHASE_STEPPING:
            key = tuple(vrs)
            plan = self._get_plans.get(key, _NO_PLAN)
            if plan is _NO_PLAN:
                plan = self._get_plan(key)
                if len(self._get_plans) < _MAX_PLANS:
                    self._get_plans[key] = plan
            if plan is not None:
                self._get_vrs, self._get_reader = list(key), plan
                return plan()
        get = self._real_get
        try:
            return [float(get[vr]()) for vr in vrs]
        except KeyError:  # not a Real variable: refused with a message (never Fatal)
            return self._refused_read("fmi2GetReal", "Real", vrs)
        except Exception as exc:  # noqa: BLE001 - an exception here would be fmi2Fatal
            return self._refused_read("fmi2GetReal", "Real", vrs, exc)

    def _get_plan(self, key):
        """Reader of the values of ``key`` in Stepping Mode, or None (generic path)."""
        names = self._attr_real_vr
        if not key or any(vr not in names for vr in key):
            return None
        return partial(_reader([(names[vr], None) for vr in key]), self)

    def _set_real_planned(self, vrs, values):
        """fmi2SetReal off ``HotPath.set_real``'s fast path: the list's plan (built now and
        kept as the last list's), or the generic path."""
        key = tuple(vrs)
        plan = self._set_plans.get(key)
        if plan is None:
            inputs = self._real_input_vr
            plan = (
                (len(key), _writer(tuple(inputs[vr] for vr in key)))
                if key and all(vr in inputs for vr in key)
                else ()
            )
            if len(self._set_plans) < _MAX_PLANS:
                self._set_plans[key] = plan
        if plan:
            self._set_vrs, self._set_n, self._set_writer = list(key), plan[0], plan[1]
        if plan and len(values) == plan[0]:
            plan[1](self, values)
            self._in_ver += 1
            if not all_finite(values):  # a NaN or inf: doStep scans the inputs, names it
                self._check_inputs = True
            return None
        put = self._real_set
        try:
            setters = [put[vr] for vr in vrs]
        except KeyError:  # not a settable Real: refused with a message (never Fatal)
            return self._refused_write("fmi2SetReal", "Real", vrs, values)
        try:
            for setter, value in zip(setters, values, strict=False):  # as pythonfmu does
                setter(value)
        except Fmi2StatusError:
            raise
        except Exception as exc:  # noqa: BLE001 - an exception here would be fmi2Fatal
            self._refused_write("fmi2SetReal", "Real", vrs, values, exc)
        return None

    def _refuse(self, status=Fmi2Status.error) -> None:
        """After a refusal was logged: the host gets ``status`` where the bridge can say
        so (raises Fmi2StatusError), else nothing happens here (the call returns OK)."""
        if self.fmi2_status_exceptions:
            raise Fmi2StatusError(status)

    def _misuse(self, call: str, vrs, type_name: str, writing: bool) -> str | None:
        """What is wrong with ``call`` on ``vrs`` (None: nothing)."""
        cls = _TYPE_CLASS[type_name]
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None:
                return f"unknown value reference {vr}"
            if not isinstance(var, cls):
                kind = type(var).__name__
                return f"value reference {vr} is {var.name} of type {kind}, not {type_name}"
            if writing and vr not in self._settable:
                return (
                    f"value reference {vr} is {var.name} (causality "
                    f"{var.causality.name}, variability {var.variability.name}): "
                    "it cannot be set"
                )
        return None

    def _refused_read(self, call, type_name, vrs, exc=None):
        why = self._misuse(call, vrs, type_name, False) or (
            f"internal error {exc!r}" if exc is not None else "refused"
        )
        fmi_log(
            self,
            f"{self.instance_name}: {call}(valueReferences={shown(list(vrs))}): "
            f"{why}; nothing read (the values returned are "
            f"{_REFUSED_VALUE[type_name]!r})",
            Fmi2Status.error,
        )
        self._refuse()
        return [_REFUSED_VALUE[type_name]] * len(vrs)

    def _refused_write(self, call, type_name, vrs, values, exc=None):
        why = self._misuse(call, vrs, type_name, True) or (
            f"internal error {exc!r}" if exc is not None else "refused"
        )
        fmi_log(
            self,
            f"{self.instance_name}: {call}(valueReferences={shown(list(vrs))}, "
            f"values={shown(list(values))}): {why}; nothing set",
            Fmi2Status.error,
        )
        self._refuse()

    def _typed_get(self, call, type_name, vrs, base):
        if self._misuse(call, vrs, type_name, False):
            return self._refused_read(call, type_name, vrs)
        try:
            return base(vrs)
        except Fmi2StatusError:
            raise
        except Exception as exc:  # noqa: BLE001 - an exception here would be fmi2Fatal
            return self._refused_read(call, type_name, vrs, exc)

    def _typed_set(self, call, type_name, vrs, values, base):
        if self._misuse(call, vrs, type_name, True):
            return self._refused_write(call, type_name, vrs, values)
        try:
            base(vrs, values)
        except Fmi2StatusError:
            raise
        except Exception as exc:  # noqa: BLE001 - an exception here would be fmi2Fatal
            self._refused_write(call, type_name, vrs, values, exc)
        return None

    def _get_integer_planned(self, vrs):
        """fmi2GetInteger off ``HotPath.get_integer``'s fast path, as ``_get_real_planned``."""
        if self._phase == _PHASE_STEPPING:
            key = tuple(vrs)
            plan = self._get_int_plans.get(key, _NO_PLAN)
            if plan is _NO_PLAN:
                plan = self._get_int_plan(key)
                if len(self._get_int_plans) < _MAX_PLANS:
                    self._get_int_plans[key] = plan
            if plan is not None:
                self._int_vrs, self._int_reader = list(key), plan
                return plan()
        return self._typed_get("fmi2GetInteger", "Integer", vrs, super().get_integer)

    def _get_int_plan(self, key):
        """Reader of the Integer outputs ``key`` in Stepping Mode (``int`` of each, as
        pythonfmu's generic read), or None (generic path)."""
        names = self._attr_int_vr
        if not key or any(vr not in names for vr in key):
            return None
        read = partial(_reader([(names[vr], None) for vr in key]), self)
        return lambda: [int(v) for v in read()]

    def get_boolean(self, vrs):
        return self._typed_get("fmi2GetBoolean", "Boolean", vrs, super().get_boolean)

    def get_string(self, vrs):
        return self._typed_get("fmi2GetString", "String", vrs, super().get_string)

    def set_integer(self, vrs, values):
        return self._typed_set("fmi2SetInteger", "Integer", vrs, values, super().set_integer)

    def set_boolean(self, vrs, values):
        return self._typed_set("fmi2SetBoolean", "Boolean", vrs, values, super().set_boolean)

    def set_string(self, vrs, values):
        return self._typed_set("fmi2SetString", "String", vrs, values, super().set_string)

    # --- hooks --------------------------------------------------------------
    def _output_getters(self) -> dict:
        return {}

    def _input_setter(self, name: str):
        def setter(value):
            setattr(self, name, value)
            self._in_ver += 1
            self._check_inputs = True

        return setter

    def _parameter_setter(self, name: str):
        def setter(value):
            if self._phase in (_PHASE_STEPPING, _PHASE_TERMINATED) and value != getattr(self, name):
                fmi_log(
                    self,
                    f"{self.instance_name}: parameter {name} is fixed after initialization; "
                    f"{name}={shown(value)} ignored at t={self._time()!r} "
                    f"(it stays {shown(getattr(self, name))})",
                    Fmi2Status.error,
                )
                self._refuse()
                return
            setattr(self, name, value)

        return setter

    def _attr_output_getter(self, name: str):
        def get():
            if self._phase == _PHASE_INITIALIZATION:
                self._provisional()
            return getattr(self, name)

        return get
