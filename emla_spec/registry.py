"""The product's FMUs and controllers, listed once.

Every place that needs the list of FMUs or a controller asks here: the build
(``fmu_build.specs``), the cross-check generation, the CLI, the closed loop of
``cosim.system`` (and through it the SSP export and the campaigns), ``cosim.experiment``,
``cosim.tuning``, ``cosim.stability`` and ``tools/gen_fmu_docs.py``.  A controller is a
:class:`Controller`: no module outside this package branches on a controller's key.

Standard library only and nothing imported at import time: the cores, their parameter
dataclasses and the controllers' linear laws, designs and search boxes are named as
``"module:attribute"`` and imported on demand (:func:`resolve`).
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
                runs and carries (None: every bundled package's; ``()``: none)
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

    key          ``"voltage"`` or ``"torque"`` (scenario key ``interface``, ``--interface``)
    commands     (controller output, plant input) pairs connected each step
    plant        plant parameters the interface sets (the voltage interface is the FMUs'
                 default and sets none, so it also drives a user's plant without the switch)
    controller   controller parameters it sets (the controllers' ``current_loop`` switch)
    """

    key: str
    description: str
    commands: tuple[tuple[str, str], ...]
    plant: tuple[tuple[str, object], ...] = ()
    controller: tuple[tuple[str, object], ...] = ()


#: voltage: the controller closes the current loop itself at the exchange rate and writes
#: u_q, u_d to the inverter (the paper's law as written); torque: it writes the torque
#: reference to a servo drive whose own fast current loop, inside the plant FMU, closes it
#: (the law as deployed on a drive, as on the paper's Unidrive M700: DESIGN.md section 9)
INTERFACES: dict[str, Interface] = {
    "voltage": Interface(
        "voltage", "the controller's u_q, u_d drive the inverter", (("u_q", "u_q"), ("u_d", "u_d"))
    ),
    "torque": Interface(
        "torque",
        "the controller's tau_ref drives the servo drive's current loop",
        (("tau_ref", "tau_ref"),),
        plant=(("torque_interface", True),),
        controller=(("current_loop", False),),
    ),
}
DEFAULT_INTERFACE = "voltage"


def interface(key: str) -> Interface:
    """The interface *key*; KeyError naming the known ones otherwise."""
    try:
        return INTERFACES[key]
    except (KeyError, TypeError):
        raise KeyError(f"interface={key!r}: expected one of {', '.join(INTERFACES)}") from None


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
    law         ``"module:function"`` of its law linearised around standstill,
                ``law(g, h, k_tau, interface) -> (C, Ac, Bc)`` (``cosim.stability``); numpy
                is imported only when it is called
    law_parameters  parameters the linear model reads besides the gains
    limited     its loop gains: the gains whose sampled-data stability limit is reported
                and checked with the gain margin
    design      ``"module:function"``: ``design(plant, h, algorithm, params, interface)``, the
                design values of its loop gains for the loop's timing (the tuning's start
                and the centre of its boxes)
    boxes       ``"module:function"``: ``boxes(names, design, top, interface)`` ->
                ``{name: (lo, hi)}``,
                the tuning's search interval per gain, ``top(name)`` being a loop gain's
                stability limit over the gain margin
    safety_bounds  its parameters that are the user's safety bounds on e_1..e_4 (the
                barrier's rho_j); () for a law without them
    records     outputs recorded besides the connected ones (adaptive estimates, counters)
    events      the output that counts constraint events (None: it has none)
    inputs, outputs  the signals it reads and writes (references, measurements; commands)
    paper       True for the paper's law: the rows named after the paper are its own
    interfaces  the interfaces it can drive the plant through (:data:`INTERFACES`)
    drive_gains its gains that belong to its own current loop: not tuned, not limited, in
                the torque interface, where the drive closes that loop
    """

    key: str
    label: str
    fmu: str
    core: str
    parameters: str
    gains: str
    law: str
    design: str
    boxes: str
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

    # --- what the references resolve to (imported on demand) ---------------
    def core_class(self):
        return resolve(self.core)

    def parameters_class(self):
        return resolve(self.parameters)

    def gain_names(self, interface: str | None = None) -> tuple[str, ...]:
        """Its tuned gains in vector order; for the torque interface without its
        ``drive_gains`` (None: all of them)."""
        names = tuple(resolve(self.gains))
        if interface is None or interface == "voltage":
            return names
        return tuple(n for n in names if n not in self.drive_gains)

    def limited_gains(self, interface: str = DEFAULT_INTERFACE) -> tuple[str, ...]:
        """Its loop gains with a stability limit in that interface."""
        if interface == "voltage":
            return self.limited
        return tuple(n for n in self.limited if n not in self.drive_gains)

    def check_interface(self, key: str) -> Interface:
        """The interface *key* if this controller can drive the plant through it."""
        itf = interface(key)
        if key not in self.interfaces:
            raise KeyError(
                f"controller {self.key!r} has no {key} interface (it has: "
                f"{', '.join(self.interfaces)})"
            )
        return itf

    def linear_law(self, g: dict, h: float, k_tau: float, interface: str = DEFAULT_INTERFACE):
        """(C, Ac, Bc) of the linearised law (see ``law``)."""
        return resolve(self.law)(g, h, k_tau, interface)

    def design_gains(
        self,
        plant=None,
        h: float = 1e-3,
        algorithm: str = "jacobi",
        params=None,
        interface: str = DEFAULT_INTERFACE,
    ) -> dict:
        return resolve(self.design)(plant, h, algorithm, params, interface)

    def search_boxes(self, names, design: dict, top, interface: str = DEFAULT_INTERFACE) -> dict:
        return resolve(self.boxes)(names, design, top, interface)

    def model_parameter_names(self) -> tuple[str, ...]:
        """What the linear model reads: the gains, then ``law_parameters``."""
        return self.gain_names() + tuple(
            n for n in self.law_parameters if n not in self.gain_names()
        )

    def default_parameters(self, **overrides):
        """An instance of its parameter dataclass (the defaults, with ``overrides``)."""
        return self.parameters_class()(**overrides)

    def record_channels(self) -> tuple[str, ...]:
        """Its own outputs to record besides the connected ones, as ``controller.<name>``."""
        own = self.records + ((self.events,) if self.events else ())
        return tuple(f"controller.{n}" for n in own)


#: The product FMUs, in build order.  Adding an FMU = adding an entry here.
FMUS: tuple[FmuEntry, ...] = (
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
    ),
    FmuEntry(
        "DrsBlfIController",
        "fmu_src/drs_blf_i_fmu.py",
        ("emla_controller_fmu",),
        "controller",
        "emla_controller_fmu:DrsBlfIController",
        "emla_controller_fmu:DrsBlfIParameters",
    ),
    # the PID, the trajectory and the load profile run no compiled module of the packages
    # they bundle (the DRS-BLF law, the plant's step): they do not carry them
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
        compiled=(),
    ),
    FmuEntry(
        "LoadProfile",
        "fmu_src/load_profile_fmu.py",
        ("plant_model",),
        "load",
        "plant_model.load:LoadProfile",
        compiled=(),
    ),
)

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
        law="cosim.stability:drs_blf_law",
        design="cosim.stability:drs_blf_design",
        boxes="cosim.tuning:drs_blf_boxes",
        limited=("epsilon_1", "epsilon_2", "epsilon_3", "epsilon_4"),
        law_parameters=_BLF + ("k_tau", "tau_max"),
        safety_bounds=("rho_1", "rho_2", "rho_3", "rho_4"),
        records=tuple(f"theta_hat_{j}" for j in (1, 2, 3, 4)),
        events="constraint_events",
        paper=True,
        interfaces=("voltage", "torque"),
        drive_gains=tuple(f"{g}_{j}" for g in ("beta", "kappa", "zeta", "epsilon") for j in (3, 4)),
    ),
    Controller(
        "pid",
        "PID",
        "PidController",
        core="emla_controller_fmu:PidController",
        parameters="emla_controller_fmu:PidParameters",
        gains="emla_controller_fmu:PID_GAIN_NAMES",
        law="cosim.stability:pid_law",
        design="cosim.stability:pid_design",
        boxes="cosim.tuning:pid_boxes",
        limited=("Kp_x", "Ki_x", "Kd_x", "Kp_i", "Ki_i"),
        interfaces=("voltage", "torque"),
        drive_gains=("Kp_i", "Ki_i"),
    ),
    # ours, not the paper's: the DRS-BLF plus an integral in subsystem 2 (docs/controller.md)
    Controller(
        "drs-blf-i",
        "DRS-BLF-I",
        "DrsBlfIController",
        core="emla_controller_fmu:DrsBlfIController",
        parameters="emla_controller_fmu:DrsBlfIParameters",
        gains="emla_controller_fmu:DRS_BLF_I_GAIN_NAMES",
        law="cosim.drs_blf_i:law",
        design="cosim.drs_blf_i:design",
        boxes="cosim.drs_blf_i:boxes",
        limited=("epsilon_1", "epsilon_2", "epsilon_3", "epsilon_4", "ki_2"),
        law_parameters=_BLF + ("k_tau", "tau_max"),
        safety_bounds=("rho_1", "rho_2", "rho_3", "rho_4"),
        records=(*(f"theta_hat_{j}" for j in (1, 2, 3, 4)), "tau_i"),
        events="constraint_events",
        interfaces=("voltage", "torque"),
        drive_gains=tuple(f"{g}_{j}" for g in ("beta", "kappa", "zeta", "epsilon") for j in (3, 4)),
    ),
]

MODELS: tuple[str, ...] = tuple(e.model for e in FMUS)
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
        global FMUS, MODELS
        if fmu_entry.model in MODELS:
            raise ValueError(f"FMU {fmu_entry.model!r} is already registered")
        FMUS = (*FMUS, fmu_entry)
        MODELS = (*MODELS, fmu_entry.model)
    CONTROLLERS.append(entry)
    CONTROLLER_KEYS.append(entry.key)
    CONTROLLER_FMUS[entry.key] = entry.fmu
    LABELS[entry.key] = entry.label
    return entry


def unregister(key: str) -> None:
    """Remove controller *key* again (and an FMU that only it used)."""
    global FMUS, MODELS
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
        FMUS = tuple(e for e in FMUS if e.model != entry.fmu)
        MODELS = tuple(e.model for e in FMUS)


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


def resolve(ref: str):
    """Import ``"module:attribute"`` and return the attribute."""
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def core_class(name: str):
    """The core class of a controller key or an FMU model (e.g. ``DrsBlfController``)."""
    spec = of_key(name)
    return spec.core_class() if spec is not None else resolve(fmu(name).core)


def parameters_class(name: str):
    """The parameter dataclass of a controller key or an FMU model."""
    spec = of_key(name)
    if spec is not None:
        return spec.parameters_class()
    ref = fmu(name).parameters
    if ref is None:
        raise KeyError(f"{name!r} has no parameter dataclass")
    return resolve(ref)


def gain_names(key: str) -> tuple[str, ...]:
    """The tuned gains of controller *key*, in the order of a gain vector."""
    return controller(key).gain_names()
