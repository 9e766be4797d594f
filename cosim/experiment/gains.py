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

:func:`read_gain_file` is the one reader of a gains file: ``--gains``, a scenario's
``[<controller>] file =`` key and ``compare --load`` all go through it, and what it returns
(:class:`Gains`) is checked once, there.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from cosim.base.errors import CosimError
from cosim.base.values import ValueRefused, check_nesting
from cosim.ssp.parameter_sets import read_parameter_set
from emla_spec import registry
from emla_spec.registry import Interface

#: a gains file is a few kB; a larger one is refused before it is read whole
MAX_GAINS_BYTES = 4 * 1024 * 1024


class GainsFileError(CosimError):
    """A gains file that cannot be applied (unreadable, wrong shape, wrong controller)."""


def _parameter_names(key: str) -> set[str]:
    return {f.name for f in fields(registry.parameters_class(key))}


@dataclass(frozen=True)
class Gains:
    """A controller's parameter values as read from a gains file, checked.

    controller  the controller's key (from the file's content)
    values      {parameter: value}: the file's values, each checked against the
                controller's parameter dataclass (name, type, finite)
    source      the file
    interface   the interface the file says it was tuned for (``"interface"`` of our JSON;
                None: it does not say)
    seed        the tuning's seed (``"seed"`` of our JSON; None: it does not say)
    """

    controller: str
    values: Mapping[str, Any]
    source: Path
    interface: Interface | None = None
    seed: int | None = None

    def parameters(self, base: Mapping[str, Any] | None = None) -> Any:
        """The controller's parameter object: its defaults, then *base*, then these
        values (the dataclass checks the whole set)."""
        spec = registry.controller(self.controller)
        return spec.default_parameters(**{**(base or {}), **self.values})


def _read_json(path: Path, what: str):
    try:
        with open(path, "rb") as f:  # bounded by reading, not by stat (a device has size 0)
            blob = f.read(MAX_GAINS_BYTES + 1)
        if len(blob) > MAX_GAINS_BYTES:
            raise GainsFileError(
                f"{what} {path}: more than a gains file's limit of {MAX_GAINS_BYTES} bytes"
            )
        text = blob.decode()
        check_nesting(text, "json")  # before json recurses into it
        return json.loads(text)
    except (ValueRefused, RecursionError) as exc:
        raise GainsFileError(f"{what} {path}: {exc}") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise GainsFileError(f"{what} {path}: {getattr(exc, 'strerror', None) or exc}") from None


def _read(path: Path, what: str) -> tuple[str | None, dict, str | None, int | None]:
    """(the controller the file names or None, {parameter: value}, the interface and the
    seed of its tuning or None)."""
    if path.suffix == ".ssv":
        return None, read_parameter_set(path), None, None
    doc = _read_json(path, what)
    if not isinstance(doc, dict):
        raise GainsFileError(
            f"{what} {path}: expected a JSON object (a tuning's gains "
            f'file, or {{"<parameter>": value}}), not {type(doc).__name__}'
        )
    controller = doc.get("controller")
    if controller is not None and (
        not isinstance(controller, str) or controller not in registry.CONTROLLER_KEYS
    ):
        raise GainsFileError(
            f"{what} {path}: controller {controller!r} is not one of "
            f"{', '.join(registry.CONTROLLER_KEYS)}"
        )
    if "parameters" in doc:  # a tuning's output
        values = doc["parameters"]
        if not isinstance(values, dict):
            raise GainsFileError(
                f'{what} {path}: "parameters" must be a JSON object of '
                f"parameter values, not {type(values).__name__}"
            )
    else:  # a bare {name: value} file: its own keys are the parameters
        values = {k: v for k, v in doc.items() if k != "controller"}
    itf = doc.get("interface") if "parameters" in doc else None
    seed = doc.get("seed") if "parameters" in doc else None
    return (
        controller,
        dict(values),
        itf if isinstance(itf, str) else None,
        seed if isinstance(seed, int) and not isinstance(seed, bool) else None,
    )


def controller_of(path, named: str | None, values: dict, what: str = "--gains") -> str:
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
            f"{what} {path}: its parameters ({', '.join(sorted(names)) or 'none'}) are not "
            f"those of any controller ({', '.join(registry.CONTROLLER_KEYS)})"
        )
    raise GainsFileError(
        f"{what} {path}: its parameters fit several controllers "
        f'({", ".join(fits)}); name one with a "controller" key'
    )


def check_values(path, controller: str, values: dict, what: str = "--gains") -> dict:
    """The values, checked against the controller's parameters (names, types, finite)."""
    known = _parameter_names(controller)
    unknown = sorted(set(values) - known)
    if unknown:
        what = "is not a parameter" if len(unknown) == 1 else "are not parameters"
        raise GainsFileError(f"{what} {path}: {', '.join(unknown)} {what} of {controller}")
    if not values:
        raise GainsFileError(f"{what} {path}: sets no parameter of {controller}")
    defaults = registry.controller(controller).default_parameters()
    for name, v in values.items():
        want = type(getattr(defaults, name))
        if want is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise GainsFileError(
                    f"{what} {path}: {controller} parameter {name} = {v!r}: expected a number"
                )
            if not math.isfinite(v):
                raise GainsFileError(
                    f"{what} {path}: {controller} parameter {name} = {v!r} is not a finite number"
                )
        elif not isinstance(v, want):
            raise GainsFileError(
                f"{what} {path}: {controller} parameter {name} = {v!r}: expected a {want.__name__}"
            )
    return values


def read_gain_file(
    path,
    controllers=None,
    *,
    what: str = "--gains",
    interface: Interface | None = None,
    any_interface: bool = False,
) -> Gains:
    """The gains of a file for one of ``controllers`` (the ones the command runs; None:
    any), checked: GainsFileError naming ``what`` (the option or key that gave the file),
    the file and the value otherwise.

    ``interface``: the interface of the run the gains are for.  A file that says it was
    tuned for another one (our tunings record it) is refused, naming both, unless
    ``any_interface`` (``--any-interface``): the gains of one interface are usually outside
    the other's stability margin."""
    path = Path(path)
    named, values, itf, seed = _read(path, what)
    controller = controller_of(path, named, values, what)
    if controllers is not None and controller not in controllers:
        raise GainsFileError(
            f"{what} {path} holds gains for controller {controller!r}, but "
            f"this command runs {', '.join(repr(c) for c in controllers)}"
        )
    checked = check_values(path, controller, values, what)
    tuned = None
    if itf is not None:
        try:
            tuned = registry.interface(itf)
        except KeyError:
            raise GainsFileError(
                f"{what} {path}: interface {itf!r} is not one of {', '.join(registry.INTERFACES)}"
            ) from None
    if interface is not None and tuned is not None and not any_interface:
        if tuned != interface:
            raise GainsFileError(
                f"{what} {path} holds gains tuned for the {tuned} interface, but this run "
                f"uses the {interface} interface (--any-interface uses them anyway)"
            )
    return Gains(controller, dict(checked), path, tuned, seed)
