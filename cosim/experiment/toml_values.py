"""Values of a scenario file checked one by one: numbers, integers, strings, tables and
names, each error naming the file, the key and the value (``ScenarioError``), and a
section's values checked against a parameter dataclass's declared types.
"""

from __future__ import annotations

import math
import re

from cosim.base.errors import CosimError


class ScenarioError(CosimError):
    """A scenario file is missing, malformed or inconsistent."""


_NAME_OK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def _kind(value) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a float",
        str: "a string",
        list: "a list",
        dict: "a table",
    }.get(type(value), type(value).__name__)


def _expect(where: str, key: str, value, what: str):
    return ScenarioError(f"{where}: {key} = {value!r} ({_kind(value)}): expected {what}")


def _number(where: str, key: str, value, *, positive: bool = False) -> float:
    """A TOML float or integer (not a boolean, not a string), finite."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _expect(where, key, value, "a number" + (" > 0" if positive else ""))
    value = float(value)
    if not math.isfinite(value) or (positive and not value > 0):
        raise _expect(where, key, value, "a finite number" + (" > 0" if positive else ""))
    return value


def _integer(where: str, key: str, value, *, minimum=None) -> int:
    """A TOML integer (1.0, 2.5 and true are refused, not converted)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise _expect(
            where, key, value, "an integer" + (f" >= {minimum}" if minimum is not None else "")
        )
    if minimum is not None and value < minimum:
        raise _expect(where, key, value, f"an integer >= {minimum}")
    return value


def _string(where: str, key: str, value) -> str:
    if not isinstance(value, str):
        raise _expect(where, key, value, "a string")
    return value


def _table(where: str, key: str, value) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _expect(where, key, value, f"a table ([{key}])")
    return dict(value)


def check_name(where: str, name) -> str:
    """A scenario name is the stem of every result file: it must stay inside --out."""
    name = _string(where, "name", name)
    if not _NAME_OK.match(name) or ".." in name:
        raise ScenarioError(
            f"{where}: name = {name!r}: expected letters, digits, '.', '_' or '-', starting "
            "with a letter or digit (no path separators, no '..', not absolute): the name "
            "is the stem of the result files in --out"
        )
    return name


def _typed_parameters(where: str, section: str, values: dict, dataclass_type) -> dict:
    """Check parameter values against the types of ``dataclass_type``'s fields (the FMU's
    Real/Integer/Boolean parameters); names the dataclass does not know are left to the
    FMU's variable table (checked when the system is set up)."""
    from dataclasses import fields

    types = {f.name: type(f.default) for f in fields(dataclass_type)}
    for k, v in values.items():
        key = f"[{section}] {k}"
        t = types.get(k)
        if t is bool:
            if not isinstance(v, bool):
                raise _expect(where, key, v, "true or false")
        elif t is int:
            _integer(where, key, v)
        elif t is float:
            _number(where, key, v)
        elif isinstance(v, (list, dict)):
            raise _expect(where, key, v, "a number, a boolean or a string")
    return values


def whole_steps(where: str, key: str, value, step: float) -> float:
    """A delay in seconds: a finite number >= 0 that is a whole number of ``step`` steps."""
    from plant_model.links import whole_steps as plant_steps  # the plant's own rule

    v = _number(where, key, value)
    if v < 0:
        raise _expect(where, key, value, "a number of seconds >= 0")
    try:
        plant_steps(key, v, step)
    except ValueError:
        what = f"a whole number of step_size = {step!r} s steps"
        raise _expect(where, key, value, what) from None
    return v


def velocity_source(where: str, key: str, value) -> int:
    """The plant's ``v_source`` by name ("encoder", "linear-sensor") or number (0, 1)."""
    from plant_model.links import V_SOURCES

    if isinstance(value, str):
        if value not in V_SOURCES:
            raise _expect(where, key, value, "one of " + ", ".join(repr(k) for k in V_SOURCES))
        return V_SOURCES[value]
    if isinstance(value, bool) or value not in V_SOURCES.values():
        raise _expect(where, key, value, "one of " + ", ".join(repr(k) for k in V_SOURCES))
    return int(value)
