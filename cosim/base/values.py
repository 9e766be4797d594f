"""Values from the command line and from gains files, checked before any work.

* ``positive_number`` / ``positive_integer``: argparse types of ``--stop-time``,
  ``--step-size``, ``--generations``, ``--population``, ``--workers``, ``--samples``: a
  bad value is argparse's usage error naming the option (exit 2), never a traceback;
* ``check_int32``: an FMI 2.0 Integer is 32 bits (``fmi2Integer`` is ``int``); a value
  outside [-2**31, 2**31 - 1] is refused naming the parameter, not wrapped;
* ``steps_of``: a stop time and step that give a countable number of steps;
* ``check_nesting``: a TOML or JSON text nested at most ``MAX_NESTING`` arrays and tables
  deep, checked before it is parsed (the parsers recurse once per level: a file nested
  thousands deep is refused with a message, never a RecursionError).

Gains files are checked in ``cosim.experiment.gains``.
"""

from __future__ import annotations

import argparse
import math
import re

from cosim.base.errors import CosimError
from emla_spec import registry
from emla_spec.registry import Interface

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1


class ValueRefused(CosimError):
    """A value given by the user is refused (the message names where and what)."""


def positive_number(text: str, what: str = "a positive finite number") -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected {what}")
    return value


def positive_integer(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer (>= 1)")
    return value


def non_negative_integer(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 0") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 0")
    return value


def fraction(text: str) -> float:
    """A command-line fraction in [0, 1) (a margin)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a fraction in [0, 1)") from None
    if not 0.0 <= value < 1.0:  # NaN fails here too
        raise argparse.ArgumentTypeError(f"{text!r}: expected a fraction in [0, 1)")
    return value


def check_int32(where: str, name: str, value: object) -> int:
    """``value`` as an FMI 2.0 Integer, or ``ValueRefused`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ValueRefused(f"{where}: {name} = {value!r}: expected an integer")
    if not INT32_MIN <= value <= INT32_MAX:
        raise ValueRefused(
            f"{where}: {name} = {value!r} is outside the 32-bit range of an "
            f"FMI Integer [{INT32_MIN}, {INT32_MAX}]"
        )
    return value


#: the most steps a run may have: a count a float holds exactly (far beyond any run)
MAX_STEPS = 2**53


def steps_of(where: str, duration: float, h: float) -> int:
    """round(duration / h), refused when it is not a finite number of steps we can count."""
    ratio = duration / h if h > 0 else math.inf
    if not math.isfinite(ratio) or ratio > MAX_STEPS:
        raise ValueRefused(
            f"{where}: a stop time of {duration!r} s with a step of {h!r} s is "
            f"{ratio:.3g} steps: not a number of steps this master can take"
        )
    return int(round(ratio))


def interface_value(text: str) -> Interface:
    """``--interface``: the interface named *text* (``emla_spec.registry.INTERFACES``), as
    the value every later step takes; argparse's message otherwise."""
    try:
        return registry.interface(text)
    except KeyError:
        raise argparse.ArgumentTypeError(
            f"invalid choice: {text!r} (choose from {', '.join(registry.INTERFACES)})"
        ) from None


#: the largest scenario file read (a million waypoints are about 16 MiB)
MAX_SCENARIO_BYTES = 64 * 1024**2
#: how deep arrays and tables (``[``, ``{``) of a scenario or gains file may nest: no
#: legitimate file comes near it (the deepest of ours: 3)
MAX_NESTING = 64
_TOKENS = {
    "toml": re.compile(r'"""|\'\'\'|[\[\]{}"\'#\\\n]'),
    "json": re.compile(r'[\[\]{}"\\]'),
}


def nesting(text: str, syntax: str = "toml") -> int:
    """The deepest nesting of arrays and tables (inline or ``[header]``) in *text*, strings
    and comments skipped; a scan that does not recurse (*syntax*: "toml" or "json")."""
    depth = deepest = 0
    quote: str | None = None  # the string (or "#": comment) the scan is in
    skip = -1  # the position of a character a backslash escapes
    for m in _TOKENS[syntax].finditer(text):
        tok = m.group()
        if m.start() <= skip:
            continue
        if quote is None:
            if tok in "[{":
                depth += 1
                deepest = max(deepest, depth)
            elif tok in "]}":
                depth -= 1
            elif tok in ('"', "'", '"""', "'''", "#"):
                quote = tok
        elif quote == "#":
            quote = None if tok == "\n" else quote
        elif tok == "\\" and quote in ('"', '"""'):
            skip = m.end()  # the escaped character
        elif tok == quote:
            quote = None
    return deepest


def check_nesting(text: str, syntax: str = "toml") -> None:
    """ValueRefused (the caller names the file) when *text* nests deeper than
    ``MAX_NESTING``."""
    deepest = nesting(text, syntax)
    if deepest > MAX_NESTING:
        raise ValueRefused(f"arrays or tables nested {deepest} deep; the limit is {MAX_NESTING}")
