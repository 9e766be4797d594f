"""The Python API of emla-cosim.

A small, typed surface over the command line's machinery, for scripts and notebooks::

    import emla_cosim

    result = emla_cosim.run("short", controller="drs-blf")
    result.metrics["position_error_unloaded"]  # a figure of the comparison table, in m
    result.recording["plant.x"]  # a recorded channel, as a numpy array

Everything here runs the same FMUs, through the same master, as ``emla-cosim run``: the
numbers are those of the command line to the last bit.  The building blocks stay
importable under their own packages (``cosim``, ``plant_model``, ``emla_controller_fmu``,
``emla_spec``, ``fmu_src``, ``fmu_build``: docs/architecture.md); this package is the one
whose names are kept stable between versions (docs/api.md).
"""

from __future__ import annotations

from cosim import version
from emla_cosim.api import (
    Result,
    build_fmus,
    export_ssp,
    load_scenario,
    run,
    run_all,
)

__version__ = version()

__all__ = [
    "Result",
    "__version__",
    "build_fmus",
    "export_ssp",
    "load_scenario",
    "run",
    "run_all",
    "version",
]
