"""What is built: one :class:`FmuSpec` per FMU, the capability flags and the default
experiment written into every modelDescription.xml."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import overload

from emla_spec import registry
from fmu_src.vartable import FIXED_STEP, Var

#: The source tree (the project is installed editable): slave scripts and bundled packages
#: are taken from here.
REPO = Path(__file__).resolve().parents[1]

#: Package dirs bundled into every FMU (resources/<name>/, importable in the FMU).
ALWAYS_BUNDLED = ("emla_spec", "fmu_src")

#: CoSimulation capability flags written into every FMU (see docs/fmi-build.md):
#: all project FMUs run at the fixed step FIXED_STEP and reject other steps;
#: pythonfmu 0.7.0 implements fmi2Get/SetFMUstate and (de)serialisation via
#: Fmi2Slave._get_fmu_state/_set_fmu_state + JSON; the FMU needs a Python
#: interpreter (libpython) from the host, hence needsExecutionTool.
DEFAULT_CAPABILITIES: dict[str, bool] = {
    "needsExecutionTool": True,
    "canHandleVariableCommunicationStepSize": False,
    "canBeInstantiatedOnlyOncePerProcess": False,
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
}

#: DefaultExperiment of every FMU: 1 s from t = 0 at the 1 ms step (what fmpy and other
#: tools run without options; the paper scenario the default parameters describe is 330 s)
DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 1.0, "stepSize": FIXED_STEP}


class FmuBuildError(RuntimeError):
    """Building, post-processing or validating an FMU failed."""


def verified_bytes(path) -> bytes:
    """The bytes of a cached binary, checked against the size and SHA-256 recorded when it
    was built (``fmu_build.scratch.read_verified``): what an FMU is packaged with.
    FmuBuildError naming the file when they differ."""
    from .scratch import CacheMismatch, read_verified

    try:
        return read_verified(path)
    except CacheMismatch as exc:
        raise FmuBuildError(str(exc)) from exc


@dataclass(frozen=True)
class FmuSpec:
    """One FMU of the project.

    script:   slave script (path relative to the repo root)
    table:    name of the variable table in the script module, or the table itself
    packages: package dirs (relative to the repo root) bundled into resources/
    capabilities: overrides of DEFAULT_CAPABILITIES
    compiled: the packages whose compiled modules go into resources/, or single compiled
              modules by dotted name (None: every bundled package's)
    """

    script: str
    table: str | Sequence[Var] = "TABLE"
    packages: tuple[str, ...] = ()
    capabilities: Mapping[str, bool] = field(default_factory=dict)
    compiled: tuple[str, ...] | None = None

    @property
    def name(self) -> str:
        return Path(self.script).stem


def product_specs() -> list[FmuSpec]:
    """The product FMUs, built by ``python build_fmu.py`` (and ``emla-cosim build``): one
    per entry of ``emla_spec.registry.FMUS`` as it is at the call, so an FMU registered
    after import (``registry.register``) is built too.  The FMU is named after the slave
    class."""
    return [FmuSpec(e.script, packages=e.packages, compiled=e.compiled) for e in registry.FMUS]


class _ProductSpecs(Sequence[FmuSpec]):
    """A read-only view of :func:`product_specs`: every index, ``len`` and iteration asks
    the registry anew (nothing is copied at import)."""

    @overload
    def __getitem__(self, index: int) -> FmuSpec: ...

    @overload
    def __getitem__(self, index: slice) -> list[FmuSpec]: ...

    def __getitem__(self, index: int | slice) -> FmuSpec | list[FmuSpec]:
        return product_specs()[index]

    def __len__(self) -> int:
        return len(registry.FMUS)

    def __iter__(self) -> Iterator[FmuSpec]:
        return iter(product_specs())

    def __repr__(self) -> str:
        return f"FMUS{product_specs()!r}"


#: The product FMUs (:func:`product_specs`), as a live sequence: ``for spec in FMUS``,
#: ``FMUS[0]`` and ``len(FMUS)`` see the registry as it is then.
FMUS: Sequence[FmuSpec] = _ProductSpecs()

#: Test FMUs: buildable by name (``python build_fmu.py lag_fmu``), not built by default.
TEST_FMUS: list[FmuSpec] = [
    FmuSpec("tests/fixtures/lag_fmu.py"),
]


def all_specs() -> list[FmuSpec]:
    """Product and test FMUs (script stems must be unique across both)."""
    return product_specs() + TEST_FMUS
