"""Shared code of the FMU infrastructure tests on the lag test FMU (test_lag_fmu_*.py,
test_fmu_runtime.py): its script and start values, the analytic solution, an fmpy script
for a subprocess, the probe FMU's build (conftest.py's ``probe_fmu``)."""

from __future__ import annotations

import os
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import fmu_build

REPO = Path(__file__).resolve().parents[1]


LAG_SCRIPT = REPO / "tests" / "fixtures" / "lag_fmu.py"


H = 0.001


T0, K0 = 0.05, 1.0  # start values of the lag FMU


VR = {"u": 0, "y": 1, "T": 2, "K": 3}


def lag_analytic(t, T=T0, K=K0, u=1.0):
    return K * u * (1.0 - np.exp(-np.asarray(t) / T))


def _fmpy_script(fmu, instance: str, body: str) -> str:
    """A Python script that instantiates *fmu* through fmpy's raw ``FMU2Slave`` as ``f``
    (instance name *instance*, logging on), initializes it at t = 0 and then runs *body*;
    ``FMICallException`` is imported."""
    head = textwrap.dedent(
        f"""
        from fmpy import read_model_description, extract
        from fmpy.fmi1 import FMICallException
        from fmpy.fmi2 import FMU2Slave
        md = read_model_description({str(fmu)!r})
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract({str(fmu)!r}),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName={instance!r})
        f.instantiate(loggingOn=True)
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode(); f.exitInitializationMode()
        """
    )
    return head + textwrap.dedent(body)


def _skip_or_fail(reason: str) -> None:
    """Skip on a developer machine without the host; in CI (.ci/run installs it) fail."""
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


def build_probe_fmu(src: Path, dest: Path) -> Path:
    """A second FMU built from a script outside the repo (in *src*) that imports a bundled
    package (probe_pkg) and raises in do_step when u > 0.5; built into *dest*."""
    pkg = src / "probe_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("MAGIC = 42.0\n")
    (src / "probe_fmu.py").write_text(
        textwrap.dedent(
            """
            import probe_pkg
            from pythonfmu import Fmi2Slave

            from fmu_src.vartable import Var
            from fmu_src.registration import register_table

            TABLE = (
                Var("u", "input", "continuous", start=0.0, unit="1", description="trigger"),
                Var("magic", "output", "continuous", unit="1",
                    description="probe_pkg.MAGIC read inside the FMU"),
                Var("origin", "output", "discrete", type="String",
                    description="probe_pkg.__file__ inside the FMU"),
            )


            class ProbeFmu(Fmi2Slave):
                description = "probe"

                def __init__(self, **kwargs):
                    super().__init__(**kwargs)
                    self.magic = probe_pkg.MAGIC
                    self.origin = probe_pkg.__file__
                    register_table(self, TABLE)

                def do_step(self, current_time, step_size):
                    if self.u > 0.5:
                        raise RuntimeError(f"probe raised at t={current_time}")
                    return True
            """
        )
    )
    sys.path.insert(0, str(src))  # pythonfmu's builder imports the script's deps
    try:
        return fmu_build.build_fmu(src / "probe_fmu.py", dest, project_files=[pkg])
    finally:
        sys.path.remove(str(src))
