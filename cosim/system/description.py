"""System description as data: components (FMUs + parameter values) and connections.

The same data drives the fmpy master (``cosim.engine.master``) and is exported as SSP
(``cosim.ssp.export``).  ``algorithm`` says how values cross a communication point
(docs/cosim.md, "Timing"):

* ``"jacobi"`` (the default, what ecos, libcosim and fmpy's SSP runner do): every
  component's inputs are set from the outputs all components hold at t_k, then every
  component steps.  A controller's held command of t_{k-1} so drives the plant over
  [t_k, t_k+1]: the drive's one-sample computation delay.
* ``"gauss-seidel"``: components in list order, each one's inputs set from the latest
  outputs of its sources (a direct-feedthrough output read again at once), so the plant
  integrates [t_k, t_k+1] with the command computed from the samples of t_k: zero delay,
  the idealisation no digital drive has.

Components are listed in execution order (used by Gauss-Seidel, and at t_0 by both).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from cosim.base.errors import CosimError
from emla_spec import registry
from emla_spec.registry import DEFAULT_INTERFACE, Interface


class SystemError_(CosimError):
    """The system description is inconsistent (unknown component/variable, bad units...)."""


ALGORITHMS = ("jacobi", "gauss-seidel")
DEFAULT_ALGORITHM = "jacobi"


def check_algorithm(algorithm: object, where: str = "algorithm") -> str:
    if not isinstance(algorithm, str) or algorithm not in ALGORITHMS:
        raise SystemError_(f"{where}={algorithm!r}: expected one of {', '.join(ALGORITHMS)}")
    return algorithm


@dataclass(frozen=True)
class Component:
    name: str
    fmu: Path
    parameters: dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").isalnum():
            raise SystemError_(f"component name {self.name!r} must be a non-empty identifier")


@dataclass(frozen=True)
class Connection:
    """``src_component.src_var`` -> ``dst_component.dst_var``.

    A Real destination receives ``factor * u + offset``, where ``u`` is the source value
    converted to the destination's unit (SSP's ``LinearTransformation``, applied after
    the unit conversion).  Integer, Enumeration and Boolean connections pass the value,
    through ``mapping`` if given.  Units that differ are converted through their SI base units
    (``cosim.base.units``) unless ``convert_units`` is False (SSP's ``suppressUnitConversion``).
    """

    src: str
    src_var: str
    dst: str
    dst_var: str
    factor: float = 1.0
    offset: float = 0.0
    convert_units: bool = True
    #: Integer/Boolean connections: ((source value, destination value), ...), SSP's
    #: Integer/BooleanMappingTransformation; values not listed pass unchanged
    mapping: tuple[tuple[int, int], ...] = ()

    def __post_init__(self) -> None:
        for key in ("factor", "offset"):
            value = getattr(self, key)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
            ):
                raise SystemError_(f"connection {self}: {key}={value!r} must be a finite number")

    @classmethod
    def parse(cls, text: str) -> Connection:
        try:
            a, b = (s.strip() for s in text.split("->"))
            sc, sv = a.split(".", 1)
            dc, dv = b.split(".", 1)
        except ValueError:
            raise SystemError_(f"connection {text!r} is not 'comp.var -> comp.var'") from None
        return cls(sc, sv, dc, dv)

    def __str__(self) -> str:
        return f"{self.src}.{self.src_var} -> {self.dst}.{self.dst_var}"


@dataclass(frozen=True)
class Injection:
    """The master writes ``schedule(t)`` to ``component.variable`` every step (load)."""

    component: str
    variable: str
    schedule: Callable[[float], float]  # with a .text() describing it

    def value(self, t: float) -> float:
        return self.schedule(t)


@dataclass
class SystemDescription:
    components: list[Component]
    connections: list[Connection]
    step_size: float = 1e-3
    injections: list[Injection] = field(default_factory=list)
    algorithm: str = DEFAULT_ALGORITHM

    def __post_init__(self) -> None:
        check_algorithm(self.algorithm)
        if not (
            isinstance(self.step_size, (int, float))
            and math.isfinite(self.step_size)
            and self.step_size > 0
        ):
            raise SystemError_(f"step_size={self.step_size!r} must be a positive number")
        names = [c.name for c in self.components]
        if len(set(names)) != len(names):
            raise SystemError_(f"duplicate component names in {names}")
        known = set(names)
        for con in self.connections:
            for comp in (con.src, con.dst):
                if comp not in known:
                    raise SystemError_(
                        f"connection {con}: unknown component {comp!r} "
                        f"(components: {', '.join(names)})"
                    )
        seen: dict[tuple[str, str], Connection] = {}
        for con in self.connections:
            key = (con.dst, con.dst_var)
            if key in seen:
                raise SystemError_(
                    f"input {con.dst}.{con.dst_var} is driven twice: {seen[key]} and {con}"
                )
            seen[key] = con
        for inj in self.injections:
            if inj.component not in known:
                raise SystemError_(f"injection into unknown component {inj.component!r}")
            if (inj.component, inj.variable) in seen:
                raise SystemError_(
                    f"input {inj.component}.{inj.variable} is both connected and injected"
                )

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise SystemError_(f"unknown component {name!r}")


# --- the closed loop of the paper ---------------------------------------------

#: controller key -> model of its FMU (``emla_spec.registry``)
CONTROLLER_FMUS = registry.CONTROLLER_FMUS


def closed_loop(
    fmu_dir: Path,
    controller: str | None = None,
    *,
    plant_parameters: Mapping[str, object] | None = None,
    controller_parameters: Mapping[str, object] | None = None,
    trajectory_parameters: Mapping[str, object] | None = None,
    load: Callable[[float], float] | None = None,
    load_fmu: bool = False,
    load_parameters: Mapping[str, object] | None = None,
    step_size: float = 1e-3,
    algorithm: str = DEFAULT_ALGORITHM,
    interface: Interface = DEFAULT_INTERFACE,
) -> SystemDescription:
    """trajectory -> controller -> plant, the load injected by the master (or an FMU).

    ``controller``: a registry key (None: the paper's law).  ``interface``: how the
    controller drives the plant (``emla_spec.registry.INTERFACES``): its commands'
    connections and the switches it sets on both (a value the caller gives wins)."""
    fmu_dir = Path(fmu_dir)
    controller = controller or registry.paper().key
    if controller not in CONTROLLER_FMUS:
        raise SystemError_(
            f"controller={controller!r}: expected one of {', '.join(CONTROLLER_FMUS)}"
        )
    try:
        itf = registry.controller(controller).check_interface(interface)
    except KeyError as exc:
        raise SystemError_(exc.args[0]) from None
    comps = [
        Component(
            "trajectory",
            fmu_dir / f"{registry.model_of('trajectory')}.fmu",
            dict(trajectory_parameters or {}),
        ),
        Component(
            "controller",
            fmu_dir / f"{CONTROLLER_FMUS[controller]}.fmu",
            _interface_values(itf.controller, controller_parameters, controller),
        ),
    ]
    cons = [
        Connection.parse(s)
        for s in (
            "trajectory.x_ref -> controller.x_ref",
            "trajectory.v_ref -> controller.v_ref",
            "plant.x -> controller.x",
            "plant.v -> controller.v",
            "plant.i_q -> controller.i_q",
            "plant.i_d -> controller.i_d",
        )
    ]
    cons += [Connection("controller", out, "plant", inp) for out, inp in itf.commands]
    injections: list[Injection] = []
    if load_fmu:
        comps.append(
            Component(
                "load", fmu_dir / f"{registry.model_of('load')}.fmu", dict(load_parameters or {})
            )
        )
        cons.append(Connection.parse("load.F_L -> plant.F_L"))
    elif load is not None:
        injections.append(Injection("plant", "F_L", load))
    comps.append(
        Component(
            "plant",
            fmu_dir / f"{registry.model_of('plant')}.fmu",
            _interface_values(itf.plant, plant_parameters),
        )
    )
    return SystemDescription(
        comps, cons, step_size=step_size, injections=injections, algorithm=algorithm
    )


def _interface_values(
    switches: Iterable[tuple[str, object]],
    given: Mapping[str, object] | None,
    controller: str | None = None,
) -> dict[str, object]:
    """The component's parameters: the interface's switches, then the caller's values (a
    value the caller gives wins).  A controller's switch is set only where its parameter
    dataclass has it (a third controller without a current loop has no such switch)."""
    out: dict[str, object] = {}
    if controller is not None:
        names = {f for f in registry.parameters_class(controller).__dataclass_fields__}
        switches = [(k, v) for k, v in switches if k in names]
    out.update(switches)
    out.update(given or {})
    return out
