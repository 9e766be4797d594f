"""FMU state of the adapters (``FmuState``, a mixin of ``CoreSlave``):
fmi2Get/SetFMUstate and their serialised form = inputs, parameters, attribute-backed
outputs, the step bookkeeping and the core's snapshot as JSON-encodable lists, checked
on the way back in (a state of another FMU, another format or an impossible phase is
refused with a message).

Stdlib + pythonfmu only: this module is bundled into every FMU.
"""

from __future__ import annotations

import json
from math import isfinite

from pythonfmu.enums import Fmi2Status

from fmu_src.registration import fmi_log
from fmu_src.slave_common import _PHASE_STEPPING, _PHASES, _is_type, shown
from fmu_src.vartable import FIXED_STEP

__all__ = ["STATE_FORMAT", "FmuState"]

#: version of the layout of ``_get_fmu_state`` (checked by ``_set_fmu_state``)
STATE_FORMAT = 1
_INVALID_STATE = "invalid FMU state"  # key of the marker of undecodable serialized bytes


class FmuState:
    """fmi2Get/SetFMUstate of a ``CoreSlave``."""

    # what the classes this mixes into provide: VariableAccess (the attribute-backed
    # variables) and CoreSlave (its table's types)
    _attr_names: tuple[str, ...]
    _var_types: dict[str, str]

    def _get_fmu_state(self):
        return {
            "model": type(self).__name__,
            "format": STATE_FORMAT,
            "vars": {name: getattr(self, name) for name in self._attr_names},
            "fmu": {
                "phase": self._phase,
                "start_time": self._start_time,
                "t_next": self._t_next,
                "n": self._n,
                "k": self._k,
                "h": self._h,
                "H": self._H,
                "m": self._m,
                "init_error": self._init_error,
            },
            "core": (
                self._core_snapshot()
                if self._core is not None and self._phase == _PHASE_STEPPING
                else None
            ),
        }

    @staticmethod
    def _fmu_state_from_bytes(state: bytes):
        """fmi2DeSerializeFMUstate: JSON, or a marker naming what is wrong (reported by
        fmi2SetFMUstate: this class-level call has no instance to log to)."""
        try:
            return json.loads(bytes(state).decode("utf-8"))
        except Exception as exc:  # noqa: BLE001 - an exception here would be fmi2Fatal
            return {
                _INVALID_STATE: f"fmi2DeSerializeFMUstate got {len(state)} bytes that "
                f"are not a serialized FMU state ({exc})"
            }

    def _state_problem(self, state) -> str | None:
        """Why *state* cannot be restored into this instance (None: it can)."""
        if not isinstance(state, dict):
            return f"the state is a {type(state).__name__}, not a state of this FMU"
        if _INVALID_STATE in state:
            return str(state[_INVALID_STATE])
        model = state.get("model")
        if model != type(self).__name__:
            return f"the state belongs to model {shown(model)}, not {type(self).__name__}"
        if state.get("format") != STATE_FORMAT:
            return (
                f"state format {shown(state.get('format'))} is not {STATE_FORMAT} "
                "(another version of the FMU)"
            )
        if not isinstance(state.get("vars"), dict) or not isinstance(state.get("fmu"), dict):
            return "the state has no 'vars' and 'fmu' tables"
        missing = sorted(set(self._attr_names) - set(state["vars"]))
        extra = sorted(set(state["vars"]) - set(self._attr_names))
        if missing or extra:
            return (
                f"the state's variables differ (missing {shown(missing)}, unknown {shown(extra)})"
            )
        types = self._var_types
        for name, value in state["vars"].items():
            if not _is_type(value, types[name]):
                return f"variable {name}={shown(value)} in the state is not a {types[name]}"
        fmu = state["fmu"]
        if fmu.get("phase") not in _PHASES:
            return f"phase {shown(fmu.get('phase'))} in the state is not one of {_PHASES}"
        for key, ok in (
            ("start_time", lambda v: _is_type(v, "Real") and isfinite(v)),
            ("t_next", lambda v: v is None or _is_type(v, "Real")),
            ("n", lambda v: _is_type(v, "Integer") and v >= 0),
            ("init_error", lambda v: v is None or isinstance(v, str)),
        ):
            if key not in fmu or not ok(fmu[key]):
                return f"{key}={shown(fmu.get(key))} in the state is not valid"
        if "core" not in state:
            return "the state has no 'core' entry"
        return None

    def _set_fmu_state(self, state):
        problem = self._state_problem(state)
        if problem:
            fmi_log(
                self,
                f"{self.instance_name}: fmi2SetFMUstate: {problem}; the state "
                f"is refused and the instance keeps its own (t={self._time()!r})",
                Fmi2Status.error,
            )
            self._refuse()
            return
        backup = self._get_fmu_state()
        try:
            self._apply_fmu_state(state)
        except Exception as exc:  # noqa: BLE001 - an exception here would be fmi2Fatal
            self._apply_fmu_state(backup)
            fmi_log(
                self,
                f"{self.instance_name}: fmi2SetFMUstate: the model's part of the "
                f"state cannot be restored ({exc!r}); the state is refused and the "
                f"instance keeps its own (t={self._time()!r})",
                Fmi2Status.error,
            )
            self._refuse()

    def _apply_fmu_state(self, state):
        for name, value in state["vars"].items():
            setattr(self, name, value)
        fmu = state["fmu"]
        self._phase = fmu["phase"]
        self._start_time = fmu["start_time"]
        self._t_next = fmu["t_next"]
        self._n = fmu["n"]
        self._k = fmu.get("k", self._n)
        self._h = fmu.get("h", FIXED_STEP)
        self._H = fmu.get("H", FIXED_STEP if self._n else None)
        self._m = fmu.get("m", 1)
        self._init_error = fmu["init_error"]
        self._in_ver += 1
        self._check_inputs = True
        self._provisional_key = None
        if state["core"] is None:
            self._core = None
            self._core_changed()
            return
        params = (self._params(), self._h)
        if self._core is None or params != self._built_from:
            try:
                self._core = self._build()
            except Exception as exc:  # noqa: BLE001
                self._core = None
                self._core_changed()
                self._init_error = f"cannot rebuild the model for fmi2SetFMUstate: {exc!r}"
                fmi_log(self, f"{self.instance_name}: {self._init_error}", Fmi2Status.error)
                return
            self._core_changed()
            self._built_from = params
        self._core_restore(state["core"])
        self._publish()
