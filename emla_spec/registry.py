"""The product's FMUs and controllers, listed once.

Every place that needs the list of FMUs or a controller asks here: the build
(``fmu_build.specs``), the cross-check generation, the CLI, the master's closed loop (and
through it the SSP export, the runs, the tuning and the campaigns) and
``tools/gen_fmu_docs.py``.  A controller is a :class:`Controller`: no module outside this
package branches on a controller's key.

Standard library only and nothing imported at import time: the cores and their parameter
dataclasses are named as ``"module:attribute"`` and imported on demand (:func:`resolve`).
What the layers above own (a controller's linearised law, design values and search boxes)
they register under the controller's key themselves (``cosim.design.catalog``): nothing
here names them.  The tables are updated in place by :func:`register` and
:func:`unregister`, so a registration made after import is seen by every reader.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

__all__ = [
    "CONTROLLERS",
    "CONTROLLER_FMUS",
    "CONTROLLER_KEYS",
    "FMUS",
    "LABELS",
    "MODELS",
    "CONTROLLER_INPUTS",
    "DEFAULT_INTERFACE",
    "INTERFACES",
    "Interface",
    "CONTROLLER_OUTPUTS",
    "Controller",
    "FmuEntry",
    "controller",
    "core_class",
    "fmu",
    "gain_names",
    "interface",
    "interface_of",
    "TORQUE",
    "VOLTAGE",
    "model_of",
    "of_fmu",
    "of_key",
    "paper",
    "register",
    "unregister",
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
    compiled:   the bundled packages whose compiled modules (``fmu_build.compiled``) the FMU
                runs and carries, or single compiled modules by their dotted names
                (None: every bundled package's; ``()``: none)
    """

    model: str
    script: str
    packages: tuple[str, ...]
    role: str
    core: str
    parameters: str | None = None
    compiled: tuple[str, ...] | None = None


#: what every controller reads (references, then measurements) and writes (the voltage
#: commands, the torque and current references, the errors e_1..e_4 measured minus reference)
CONTROLLER_INPUTS = ("x_ref", "v_ref", "x", "v", "i_q", "i_d")
CONTROLLER_OUTPUTS = ("u_q", "u_d", "tau_ref", "i_q_ref", "e_1", "e_2", "e_3", "e_4")


@dataclass(frozen=True)
class Interface:
    """How a controller drives the plant (docs/controller.md, "Interfaces").

    The value every layer above passes around from the moment a scenario's ``interface``
    key or ``--interface`` is read (:func:`interface` turns a key into it); no module
    outside this package compares interface names.

    key          ``"voltage"`` or ``"torque"`` (scenario key ``interface``, ``--interface``);
                 also the interface's name in files (gain files, recordings, folders)
    description  one line for messages and help
    commands     (controller output, plant input) pairs connected each step
    plant        plant parameters the interface sets (the voltage interface is the FMUs'
                 default and sets none, so it also drives a user's plant without the switch)
    controller   controller parameters it sets (the controllers' ``current_loop`` switch)
    drive        True where the plant's servo drive closes the current loop (the controller
                 writes a torque reference); False where the controller does (it writes
                 the voltages)
    """

    key: str
    description: str
    commands: tuple[tuple[str, str], ...]
    plant: tuple[tuple[str, object], ...] = ()
    controller: tuple[tuple[str, object], ...] = ()
    drive: bool = False

    def __str__(self) -> str:
        return self.key


#: voltage: the controller closes the current loop itself at the exchange rate and writes
#: u_q, u_d to the inverter (the paper's law as written); torque: it writes the torque
#: reference to a servo drive whose own fast current loop, inside the plant FMU, closes it
#: (the law as deployed on a drive, as on the paper's Unidrive M700: docs/controller.md,
#: "Interfaces")
VOLTAGE = Interface(
    "voltage", "the controller's u_q, u_d drive the inverter", (("u_q", "u_q"), ("u_d", "u_d"))
)
TORQUE = Interface(
    "torque",
    "the controller's tau_ref drives the servo drive's current loop",
    (("tau_ref", "tau_ref"),),
    plant=(("torque_interface", True),),
    controller=(("current_loop", False),),
    drive=True,
)
INTERFACES: dict[str, Interface] = {i.key: i for i in (VOLTAGE, TORQUE)}
DEFAULT_INTERFACE: Interface = VOLTAGE


def interface(key: str | Interface) -> Interface:
    """The interface *key* (an :class:`Interface` is returned as it is); KeyError naming
    the known ones otherwise."""
    if isinstance(key, Interface):
        return key
    try:
        return INTERFACES[key]
    except (KeyError, TypeError):
        raise KeyError(f"interface={key!r}: expected one of {', '.join(INTERFACES)}") from None


def interface_of(parameters: dict[str, object], side: str = "plant") -> Interface:
    """The interface a plant (``side="plant"``) or a controller (``"controller"``) was set
    up for, from its parameter values (as recorded with a run, or as a scenario sets them):
    the one whose settings on that side all hold, the voltage interface (which sets none)
    otherwise.  The one place that reads the FMUs' switches back into an interface."""
    if side not in ("plant", "controller"):
        raise ValueError(f"side={side!r}: expected 'plant' or 'controller'")
    for itf in INTERFACES.values():
        settings = itf.plant if side == "plant" else itf.controller
        if settings and all(
            name in parameters and bool(parameters[name]) == bool(value) for name, value in settings
        ):
            return itf
    return VOLTAGE


_interface = interface


@dataclass(frozen=True)
class Controller:
    """One controller, as everything above this layer sees it: the typed controller
    interface.  The master, the experiment, the tuning, the stability module, the CLI and
    the SSP export ask this object; none of them names a controller.

    key         the key of scenarios, gain files and ``--controller``
    label       the name in tables and plots
    fmu         the model of its FMU (an entry of :data:`FMUS`)
    core        ``"module:Class"`` of its pure-Python law (``step``/``command``/``commit``)
    parameters  ``"module:Class"`` of its parameter dataclass (gains, bounds, limits)
    gains       ``"module:NAME"`` of its tuned gain names, in the order of a gain vector
    law_parameters  parameters its linearised law reads besides the gains (the law itself,
                its design values and search boxes are registered under its key by the
                layer that owns them, the master's design wing: this package names none)
    limited     its loop gains: the gains whose sampled-data stability limit is reported
                and checked with the gain margin
    safety_bounds  its parameters that are the user's safety bounds on e_1..e_4 (the
                barrier's rho_j); () for a law without them
    records     outputs recorded besides the connected ones (adaptive estimates, counters)
    events      the output that counts constraint events (None: it has none)
    inputs, outputs  the signals it reads and writes (references, measurements; commands)
    paper       True for the paper's law: the rows named after the paper are its own
    interfaces  the interfaces it can drive the plant through (:data:`INTERFACES`)
    color, line its colour and line style in plots (matplotlib names; None: the next free
                colour of the plots' palette, so a controller registered later gets its own)
    drive_gains its gains that belong to its own current loop: not tuned, not limited, in
                the torque interface, where the drive closes that loop
    """

    key: str
    label: str
    fmu: str
    core: str
    parameters: str
    gains: str
    limited: tuple[str, ...]
    law_parameters: tuple[str, ...] = ("k_tau",)
    safety_bounds: tuple[str, ...] = ()
    records: tuple[str, ...] = ()
    events: str | None = None
    inputs: tuple[str, ...] = CONTROLLER_INPUTS
    outputs: tuple[str, ...] = CONTROLLER_OUTPUTS
    paper: bool = False
    interfaces: tuple[str, ...] = ("voltage",)
    drive_gains: tuple[str, ...] = ()
    color: str | None = None
    line: str = "-"

    # --- what the references resolve to (imported on demand) ---------------
    def core_class(self) -> type[Any]:
        cls: type[Any] = resolve(self.core)
        return cls

    def parameters_class(self) -> type[Any]:
        cls: type[Any] = resolve(self.parameters)
        return cls

    def gain_names(self, interface: Interface | str | None = None) -> tuple[str, ...]:
        """Its tuned gains in vector order; where the drive closes the current loop (the
        torque interface) without its ``drive_gains`` (None: all of them)."""
        names = tuple(resolve(self.gains))
        if interface is None or not _interface(interface).drive:
            return names
        return tuple(n for n in names if n not in self.drive_gains)

    def limited_gains(self, interface: Interface | str = DEFAULT_INTERFACE) -> tuple[str, ...]:
        """Its loop gains with a stability limit in that interface."""
        if not _interface(interface).drive:
            return self.limited
        return tuple(n for n in self.limited if n not in self.drive_gains)

    def check_interface(self, key: Interface | str) -> Interface:
        """The interface *key* if this controller can drive the plant through it."""
        itf = _interface(key)
        if itf.key not in self.interfaces:
            raise KeyError(
                f"controller {self.key!r} has no {itf.key} interface (it has: "
                f"{', '.join(self.interfaces)})"
            )
        return itf

    def model_parameter_names(self) -> tuple[str, ...]:
        """What the linear model reads: the gains, then ``law_parameters``."""
        return self.gain_names() + tuple(
            n for n in self.law_parameters if n not in self.gain_names()
        )

    def default_parameters(self, **overrides: Any) -> Any:
        """An instance of its parameter dataclass (the defaults, with ``overrides``)."""
        return self.parameters_class()(**overrides)

    def record_channels(self) -> tuple[str, ...]:
        """Its own outputs to record besides the connected ones, as ``controller.<name>``."""
        own = self.records + ((self.events,) if self.events else ())
        return tuple(f"controller.{n}" for n in own)


#: the DRS-BLF FMUs' compiled module (their package's other one is the trajectory FMU's)
DRS_BLF_LAW = "emla_controller_fmu._drs_blf_law_compiled"

#: The product FMUs, in build order.  Adding an FMU = adding an entry here (or
#: :func:`register`, which appends to this list in place).
FMUS: list[FmuEntry] = [
    FmuEntry(
        "EmlaPlant",
        "fmu_src/emla_plant_fmu.py",
        ("plant_model",),
        "plant",
        "plant_model:EmlaPlant",
        "plant_model:EmlaParameters",
    ),
    FmuEntry(
        "DrsBlfController",
        "fmu_src/drs_blf_fmu.py",
        ("emla_controller_fmu",),
        "controller",
        "emla_controller_fmu:DrsBlfController",
        "emla_controller_fmu:DrsBlfParameters",
        compiled=(DRS_BLF_LAW,),
    ),
    FmuEntry(
        "DrsBlfIController",
        "fmu_src/drs_blf_i_fmu.py",
        ("emla_controller_fmu",),
        "controller",
        "emla_controller_fmu:DrsBlfIController",
        "emla_controller_fmu:DrsBlfIParameters",
        compiled=(DRS_BLF_LAW,),
    ),
    # the PID and the load profile run no compiled module of the packages they bundle (the
    # DRS-BLF law, the planner's evaluation, the plant's step): they do not carry them
    FmuEntry(
        "PidController",
        "fmu_src/pid_fmu.py",
        ("emla_controller_fmu",),
        "controller",
        "emla_controller_fmu:PidController",
        "emla_controller_fmu:PidParameters",
        compiled=(),
    ),
    FmuEntry(
        "QuinticTrajectory",
        "fmu_src/quintic_trajectory_fmu.py",
        ("emla_controller_fmu",),
        "trajectory",
        "emla_controller_fmu:QuinticTrajectory",
        compiled=("emla_controller_fmu._quintic_eval_compiled",),
    ),
    FmuEntry(
        "LoadProfile",
        "fmu_src/load_profile_fmu.py",
        ("plant_model",),
        "load",
        "plant_model.load:LoadProfile",
        compiled=(),
    ),
]

_BLF = tuple(f"{s}_{j}" for s in ("rho", "theta0") for j in (1, 2, 3, 4))

#: The controllers, the paper's first.  Adding a controller = its module (core, parameter
#: dataclass, FMU script, linear law, design, boxes) + one entry here (or :func:`register`).
CONTROLLERS: list[Controller] = [
    Controller(
        "drs-blf",
        "DRS-BLF",
        "DrsBlfController",
        core="emla_controller_fmu:DrsBlfController",
        parameters="emla_controller_fmu:DrsBlfParameters",
        gains="emla_controller_fmu:GAIN_NAMES",
        limited=("epsilon_1", "epsilon_2", "epsilon_3", "epsilon_4"),
        law_parameters=_BLF + ("k_tau", "tau_max"),
        safety_bounds=("rho_1", "rho_2", "rho_3", "rho_4"),
        records=tuple(f"theta_hat_{j}" for j in (1, 2, 3, 4)),
        events="constraint_events",
        paper=True,
        interfaces=("voltage", "torque"),
        drive_gains=tuple(f"{g}_{j}" for g in ("beta", "kappa", "zeta", "epsilon") for j in (3, 4)),
        color="tab:blue",
    ),
    Controller(
        "pid",
        "PID",
        "PidController",
        core="emla_controller_fmu:PidController",
        parameters="emla_controller_fmu:PidParameters",
        gains="emla_controller_fmu:PID_GAIN_NAMES",
        limited=("Kp_x", "Ki_x", "Kd_x", "Kp_i", "Ki_i"),
        interfaces=("voltage", "torque"),
        drive_gains=("Kp_i", "Ki_i"),
        color="tab:orange",
        line="--",
    ),
    # ours, not the paper's: the DRS-BLF plus an integral in subsystem 2 (docs/controller.md)
    Controller(
        "drs-blf-i",
        "DRS-BLF-I",
        "DrsBlfIController",
        core="emla_controller_fmu:DrsBlfIController",
        parameters="emla_controller_fmu:DrsBlfIParameters",
        gains="emla_controller_fmu:DRS_BLF_I_GAIN_NAMES",
        limited=("epsilon_1", "epsilon_2", "epsilon_3", "epsilon_4", "ki_2"),
        law_parameters=_BLF + ("k_tau", "tau_max"),
        safety_bounds=("rho_1", "rho_2", "rho_3", "rho_4"),
        records=(*(f"theta_hat_{j}" for j in (1, 2, 3, 4)), "tau_i"),
        events="constraint_events",
        interfaces=("voltage", "torque"),
        drive_gains=tuple(f"{g}_{j}" for g in ("beta", "kappa", "zeta", "epsilon") for j in (3, 4)),
        color="tab:green",
        line="-.",
    ),
]

#: the models of :data:`FMUS`, in the same order (kept in step with it in place)
MODELS: list[str] = [e.model for e in FMUS]
#: controller keys, controller key -> model of its FMU, controller key -> label: kept in
#: step with :data:`CONTROLLERS` by :func:`register` / :func:`unregister` (updated in place)
CONTROLLER_KEYS: list[str] = [c.key for c in CONTROLLERS]
CONTROLLER_FMUS: dict[str, str] = {c.key: c.fmu for c in CONTROLLERS}
LABELS: dict[str, str] = {c.key: c.label for c in CONTROLLERS}


def register(entry: Controller, fmu_entry: FmuEntry | None = None) -> Controller:
    """Add a controller (and, if given, its FMU) to the product: from then on every command
    offers it.  ValueError if its key, label or FMU is already taken."""
    if not isinstance(entry, Controller):
        raise TypeError(f"register({entry!r}): expected an emla_spec.registry.Controller")
    if entry.key in CONTROLLER_FMUS:
        raise ValueError(f"controller key {entry.key!r} is already registered")
    if fmu_entry is not None:
        if fmu_entry.model in MODELS:
            raise ValueError(f"FMU {fmu_entry.model!r} is already registered")
        FMUS.append(fmu_entry)
        MODELS.append(fmu_entry.model)
    CONTROLLERS.append(entry)
    CONTROLLER_KEYS.append(entry.key)
    CONTROLLER_FMUS[entry.key] = entry.fmu
    LABELS[entry.key] = entry.label
    return entry


def unregister(key: str) -> None:
    """Remove controller *key* again (and an FMU that only it used)."""
    entry = controller(key)
    CONTROLLERS.remove(entry)
    CONTROLLER_KEYS.remove(key)
    del CONTROLLER_FMUS[key]
    del LABELS[key]
    if (
        entry.fmu not in CONTROLLER_FMUS.values()
        and entry.fmu in MODELS
        and entry.fmu not in _PRODUCT_MODELS
    ):
        FMUS[:] = [e for e in FMUS if e.model != entry.fmu]
        MODELS[:] = [e.model for e in FMUS]


#: the built-in FMUs, which :func:`unregister` never removes
_PRODUCT_MODELS = frozenset(MODELS)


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


def controller(key: str) -> Controller:
    """The controller *key*; KeyError naming the known keys otherwise."""
    for c in CONTROLLERS:
        if c.key == key:
            return c
    raise KeyError(f"controller={key!r}: expected one of {', '.join(CONTROLLER_KEYS)}")


def of_key(key: str) -> Controller | None:
    """The controller *key*, or None where it is not one of ours (a user's FMU)."""
    return next((c for c in CONTROLLERS if c.key == key), None)


def paper() -> Controller:
    """The paper's law (the controller whose safety bounds a scenario's rho_j are)."""
    return next(c for c in CONTROLLERS if c.paper)


def of_fmu(model: str) -> Controller | None:
    """The controller whose FMU is *model* (None: not one of ours)."""
    return next((c for c in CONTROLLERS if c.fmu == model), None)


def resolve(ref: str) -> Any:
    """Import ``"module:attribute"`` and return the attribute."""
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def core_class(name: str) -> type[Any]:
    """The core class of a controller key or an FMU model (e.g. ``DrsBlfController``)."""
    spec = of_key(name)
    return spec.core_class() if spec is not None else resolve(fmu(name).core)


def parameters_class(name: str) -> type[Any]:
    """The parameter dataclass of a controller key or an FMU model."""
    spec = of_key(name)
    if spec is not None:
        return spec.parameters_class()
    ref = fmu(name).parameters
    if ref is None:
        raise KeyError(f"{name!r} has no parameter dataclass")
    cls: type[Any] = resolve(ref)
    return cls


def gain_names(key: str) -> tuple[str, ...]:
    """The tuned gains of controller *key*, in the order of a gain vector."""
    return controller(key).gain_names()
