"""Gain files: a tuning's output (our JSON, or an SSP .ssv parameter set) read, checked and
attributed to the controller it is for.

The controller of a file is taken from its own content, never from its name:

* a JSON file of ours names it (``"controller": "<key>"``);
* otherwise (an .ssv, or a JSON without that key) it is the controller whose parameters
  include every name the file sets; where several do (drs-blf-i's parameters include the
  DRS-BLF's), the one with the fewest parameters if its set lies inside every other's.  A
  file whose names fit none, or several that way unrelated, is an error that says so.

Every value must be a finite number, or a boolean/string where the controller's parameter
is one; the file must set at least one parameter of its controller.
"""

from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path

from emla_spec import registry

from .errors import CosimError
from .ssp import read_parameter_set

#: a gains file is a few kB; a larger one is refused before it is read whole
MAX_GAINS_BYTES = 4 * 1024 * 1024


class GainsFileError(CosimError):
    """A gains file that cannot be applied (unreadable, wrong shape, wrong controller)."""


def _parameter_names(key: str) -> set[str]:
    return {f.name for f in fields(registry.parameters_class(key))}


def _read_json(path: Path):
    try:
        size = path.stat().st_size
        if size > MAX_GAINS_BYTES:
            raise GainsFileError(
                f"--gains {path}: {size} bytes, more than a gains file's "
                f"limit of {MAX_GAINS_BYTES} bytes"
            )
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise GainsFileError(f"--gains {path}: {getattr(exc, 'strerror', None) or exc}") from None


def read_gains(path) -> tuple[str | None, dict]:
    """(the controller the file names or None, {parameter: value}) of a gains file."""
    path = Path(path)
    if path.suffix == ".ssv":
        return None, read_parameter_set(path)
    doc = _read_json(path)
    if not isinstance(doc, dict):
        raise GainsFileError(
            f"--gains {path}: expected a JSON object (a tuning's gains "
            f'file, or {{"<parameter>": value}}), not {type(doc).__name__}'
        )
    controller = doc.get("controller")
    if controller is not None and (
        not isinstance(controller, str) or controller not in registry.CONTROLLER_KEYS
    ):
        raise GainsFileError(
            f"--gains {path}: controller {controller!r} is not one of "
            f"{', '.join(registry.CONTROLLER_KEYS)}"
        )
    if "parameters" in doc:  # a tuning's output
        values = doc["parameters"]
        if not isinstance(values, dict):
            raise GainsFileError(
                f'--gains {path}: "parameters" must be a JSON object of '
                f"parameter values, not {type(values).__name__}"
            )
    else:  # a bare {name: value} file: its own keys are the parameters
        values = {k: v for k, v in doc.items() if k != "controller"}
    return controller, dict(values)


def controller_of(path, named: str | None, values: dict) -> str:
    """The controller the file is for: the one it names, else the one whose parameters
    include every name it sets."""
    if named is not None:
        return named
    names = set(values)
    fits = [k for k in registry.CONTROLLER_KEYS if names and names <= _parameter_names(k)]
    if len(fits) == 1:
        return fits[0]
    if fits:  # the tightest fit, where the others' parameters contain it
        tight = min(fits, key=lambda k: len(_parameter_names(k)))
        if all(_parameter_names(tight) <= _parameter_names(k) for k in fits):
            return tight
    if not fits:
        raise GainsFileError(
            f"--gains {path}: its parameters ({', '.join(sorted(names)) or 'none'}) are not "
            f"those of any controller ({', '.join(registry.CONTROLLER_KEYS)})"
        )
    raise GainsFileError(
        f"--gains {path}: its parameters fit several controllers "
        f'({", ".join(fits)}); name one with a "controller" key'
    )


def check_values(path, controller: str, values: dict) -> dict:
    """The values, checked against the controller's parameters (names, types, finite)."""
    known = _parameter_names(controller)
    unknown = sorted(set(values) - known)
    if unknown:
        what = "is not a parameter" if len(unknown) == 1 else "are not parameters"
        raise GainsFileError(f"--gains {path}: {', '.join(unknown)} {what} of {controller}")
    if not values:
        raise GainsFileError(f"--gains {path}: sets no parameter of {controller}")
    defaults = registry.controller(controller).default_parameters()
    for name, v in values.items():
        want = type(getattr(defaults, name))
        if want is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise GainsFileError(
                    f"--gains {path}: {controller} parameter {name} = {v!r}: expected a number"
                )
            if not math.isfinite(v):
                raise GainsFileError(
                    f"--gains {path}: {controller} parameter {name} = {v!r} is not a finite number"
                )
        elif not isinstance(v, want):
            raise GainsFileError(
                f"--gains {path}: {controller} parameter {name} = {v!r}: expected a {want.__name__}"
            )
    return values


def load_gain_file(path, controllers) -> tuple[str, dict]:
    """(controller, values) of a gains file for one of ``controllers`` (the ones the
    command runs), checked."""
    named, values = read_gains(path)
    controller = controller_of(path, named, values)
    if controller not in controllers:
        raise GainsFileError(
            f"--gains {path} holds gains for controller {controller!r}, but "
            f"this command runs {', '.join(repr(c) for c in controllers)}"
        )
    return controller, check_values(path, controller, values)
