"""Start values carried by an FMU (``StartValues``, a mixin of ``CoreSlave``).

An FMU copy that ``cosim.ssp.export.export_ssp`` parameterised for a scenario holds the
scenario's parameter values in ``resources/START_VALUES_FILE`` (and as the ``start``
attributes of its model description), so that a host which sets no parameters runs the
scenario.

Stdlib + pythonfmu only: this module is bundled into every FMU.
"""

from __future__ import annotations

import json
import os
from typing import Any

from fmu_src.slave_common import _type_ok, shown

__all__ = ["START_VALUES_FILE", "StartValues"]

#: file in an FMU's resources folder whose {name: value} replace the parameters' start
#: values (``StartValues._apply_start_values``; written by ``cosim.ssp.export.export_ssp``)
START_VALUES_FILE = "start_values.json"


class StartValues:
    """Applies ``START_VALUES_FILE`` at instantiation (``CoreSlave.__init__``)."""

    # what the classes this mixes into provide: pythonfmu's Fmi2Slave (the resources
    # folder, the registered variables by value reference) and CoreSlave (its table's
    # types and parameter names)
    resources: str | None
    vars: dict[int, Any]
    _var_types: dict[str, str]
    _param_names: tuple[str, ...]

    def _apply_start_values(self) -> None:
        """Parameter start values from ``resources/START_VALUES_FILE``, if the FMU has one.

        An FMU copy that ``cosim.ssp.export.export_ssp`` parameterised for a scenario carries the
        scenario's values there (and as the ``start`` attributes of its model
        description), so a host that sets no parameters runs the scenario.  Applied at
        instantiation (and at fmi2Reset, which instantiates again), before any value the
        host sets; a bad file or entry makes initialization fail with a message.
        """
        folder = self.resources
        if not folder:
            return
        path = os.path.join(str(folder), START_VALUES_FILE)
        if not os.path.isfile(path):
            return
        try:
            with open(path, encoding="utf-8") as fh:
                values = json.load(fh)
            if not isinstance(values, dict):
                raise ValueError("expected a JSON object {name: value}")
        except (OSError, ValueError) as exc:
            self._start_error = f"start values {START_VALUES_FILE}: {exc}"
            return
        by_name = {var.name: var for var in self.vars.values()}
        for name, value in values.items():
            var_type = self._var_types.get(name)
            if name not in self._param_names:
                self._start_error = (
                    f"start values {START_VALUES_FILE}: {name!r} is not a "
                    f"parameter of {type(self).__name__}"
                )
                return
            if not _type_ok(var_type, value):  # type: ignore[arg-type]  # a parameter: typed
                self._start_error = (
                    f"start values {START_VALUES_FILE}: {name}={shown(value)} is not a {var_type}"
                )
                return
            by_name[name].setter(float(value) if var_type == "Real" else value)
