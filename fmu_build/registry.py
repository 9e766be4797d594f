"""The product's FMUs and controllers, listed once.

Every place that needs the list of FMUs or the controller keys looks them up here: the
build (``fmu_build.specs``), the cross-check generation, the CLI, the closed loop of
``cosim.system`` (and through it the SSP export and the campaigns), ``cosim.experiment``
and ``cosim.tuning``, and ``tools/gen_fmu_docs.py``.

Standard library only and nothing imported at import time: the cores and their parameter
dataclasses are named as ``"module:attribute"`` and imported on demand
(:func:`core_class`, :func:`parameters_class`, :func:`gain_names`).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

__all__ = [
    "CONTROLLERS",
    "CONTROLLER_FMUS",
    "CONTROLLER_KEYS",
    "FMUS",
    "LABELS",
    "MODELS",
    "ControllerEntry",
    "FmuEntry",
    "controller",
    "core_class",
    "fmu",
    "gain_names",
    "model_of",
    "parameters_class",
    "resolve",
]


@dataclass(frozen=True)
class FmuEntry:
    """One product FMU.

    model:      FMU name = slave class = ``modelName`` = file ``<model>.fmu``
    script:     pythonfmu slave script, relative to the repository root
    packages:   project packages bundled into ``resources/`` (besides ``fmu_src``)
    role:       its place in the closed loop (``plant``, ``controller``, ``trajectory``,
                ``load``)
    core:       ``"module:Class"`` of the pure-Python core the FMU wraps
    parameters: ``"module:Class"`` of the core's parameter dataclass (None: none)
    """

    model: str
    script: str
    packages: tuple[str, ...]
    role: str
    core: str
    parameters: str | None = None


@dataclass(frozen=True)
class ControllerEntry:
    """One controller: the key of scenarios, gain files and ``--controller``.

    label: the name in tables and plots; fmu: the model of its FMU (an entry of
    :data:`FMUS`); gains: ``"module:NAME"`` of its tuned gain names, in vector order.
    """

    key: str
    label: str
    fmu: str
    gains: str


#: The product FMUs, in build order.  Adding an FMU = adding an entry here.
FMUS: tuple[FmuEntry, ...] = (
    FmuEntry("EmlaPlant", "fmu_src/emla_plant_fmu.py", ("plant_model",), "plant",
             "plant_model:EmlaPlant", "plant_model:EmlaParameters"),
    FmuEntry("DrsBlfController", "fmu_src/drs_blf_fmu.py", ("emla_controller_fmu",),
             "controller", "emla_controller_fmu:DrsBlfController",
             "emla_controller_fmu:DrsBlfParameters"),
    FmuEntry("PidController", "fmu_src/pid_fmu.py", ("emla_controller_fmu",), "controller",
             "emla_controller_fmu:PidController", "emla_controller_fmu:PidParameters"),
    FmuEntry("QuinticTrajectory", "fmu_src/quintic_trajectory_fmu.py",
             ("emla_controller_fmu",), "trajectory", "emla_controller_fmu:QuinticTrajectory"),
    FmuEntry("LoadProfile", "fmu_src/load_profile_fmu.py", ("plant_model",), "load",
             "plant_model.load:LoadProfile"),
)

#: The controllers, the paper's first.
CONTROLLERS: tuple[ControllerEntry, ...] = (
    ControllerEntry("drs-blf", "DRS-BLF", "DrsBlfController", "emla_controller_fmu:GAIN_NAMES"),
    ControllerEntry("pid", "PID", "PidController", "emla_controller_fmu:PID_GAIN_NAMES"),
)

MODELS: tuple[str, ...] = tuple(e.model for e in FMUS)
CONTROLLER_KEYS: tuple[str, ...] = tuple(c.key for c in CONTROLLERS)
#: controller key -> model of its FMU
CONTROLLER_FMUS: dict[str, str] = {c.key: c.fmu for c in CONTROLLERS}
#: controller key -> label
LABELS: dict[str, str] = {c.key: c.label for c in CONTROLLERS}


def fmu(model: str) -> FmuEntry:
    """The entry of FMU *model*; KeyError naming the known models otherwise."""
    for e in FMUS:
        if e.model == model:
            return e
    raise KeyError(f"unknown FMU {model!r} (known: {', '.join(MODELS)})")


def model_of(role: str) -> str:
    """The model of the one FMU with *role* (``plant``, ``trajectory``, ``load``)."""
    found = [e.model for e in FMUS if e.role == role]
    if len(found) != 1:
        raise KeyError(f"role {role!r} names {len(found)} FMUs: {found}")
    return found[0]


def controller(key: str) -> ControllerEntry:
    """The entry of controller *key*; KeyError naming the known keys otherwise."""
    for c in CONTROLLERS:
        if c.key == key:
            return c
    raise KeyError(f"controller={key!r}: expected one of {', '.join(CONTROLLER_KEYS)}")


def resolve(ref: str):
    """Import ``"module:attribute"`` and return the attribute."""
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def _entry(name: str) -> FmuEntry:
    return fmu(CONTROLLER_FMUS[name]) if name in CONTROLLER_FMUS else fmu(name)


def core_class(name: str):
    """The core class of an FMU model or controller key (e.g. ``DrsBlfController``)."""
    return resolve(_entry(name).core)


def parameters_class(name: str):
    """The parameter dataclass of an FMU model or controller key."""
    ref = _entry(name).parameters
    if ref is None:
        raise KeyError(f"{name!r} has no parameter dataclass")
    return resolve(ref)


def gain_names(key: str) -> tuple[str, ...]:
    """The tuned gains of controller *key*, in the order of a gain vector."""
    return tuple(resolve(controller(key).gains))
