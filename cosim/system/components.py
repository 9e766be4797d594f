"""Bring your own FMU, the component swap: a scenario's ``[components.<role>]`` tables
parsed (``parse_components``) and put in place of ours in the closed loop
(``apply_components``).  One layer: it knows the system description and the FMU layer,
no experiment (docs/scenarios.md, "Your own FMU").

    [components.load]
    fmu = "../build/hydraulic/HydraulicLoad.fmu"   # relative to the scenario file
    parameters = { p_set = 8.02e6, t_on = 10.0 }   # optional: its parameter values
    inputs = { v = "plant.v_true" }                # this FMU's input <- an output
    outputs = { F_L = "plant.F_L" }                # this FMU's output -> an input

Without ``inputs``/``outputs`` a replaced component keeps the closed loop's connections
by name (``controller.u_q -> plant.u_q``, ...); with them, its connections are exactly
those given (a load FMU without them gets ``load.F_L -> plant.F_L``).  The master checks
every connection by name, causality, type and unit when it opens the system.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from cosim.base.errors import CosimError
from cosim.system.description import Component, Connection, SystemDescription

ROLES = ("trajectory", "controller", "load", "plant")
_KEYS = {"fmu", "parameters", "inputs", "outputs"}


class ComponentSpecError(CosimError):
    """A ``[components.<role>]`` table is malformed (the message names file and key)."""


@dataclass(frozen=True)
class ComponentSpec:
    """A user's FMU for one role of the closed loop."""

    role: str
    fmu: Path
    parameters: dict[str, object] = field(default_factory=dict)
    inputs: dict[str, str] | None = None  # {own input: "component.output"}
    #: {own output: "component.input" or [several]}
    outputs: dict[str, str | list[str]] | None = None

    @property
    def key(self) -> str:
        """The name of a run with this controller (the FMU's file stem)."""
        return self.fmu.stem


def _endpoint(where: str, key: str, text: object) -> str:
    if (
        not isinstance(text, str)
        or text.count(".") < 1
        or text.startswith(".")
        or text.endswith(".")
    ):
        raise ComponentSpecError(f'{where}: {key} = {text!r}: expected "component.variable"')
    return text


def parse_components(where: str, table: object, base: Path) -> dict[str, ComponentSpec]:
    """{role: ComponentSpec} from a scenario's ``[components]`` table."""
    if table is None:
        return {}
    if not isinstance(table, dict):
        raise ComponentSpecError(
            f"{where}: components = {table!r}: expected tables [components.<role>]"
        )
    out: dict[str, ComponentSpec] = {}
    for role, spec in table.items():
        w = f"{where}: [components.{role}]"
        if role not in ROLES:
            raise ComponentSpecError(f"{w}: unknown role {role!r} (one of {', '.join(ROLES)})")
        if not isinstance(spec, dict):
            raise ComponentSpecError(f'{w}: expected a table with fmu = "..."')
        extra = set(spec) - _KEYS
        if extra:
            raise ComponentSpecError(
                f"{w}: unknown keys {sorted(extra)} (fmu, parameters, inputs, outputs)"
            )
        fmu = spec.get("fmu")
        if not isinstance(fmu, str) or not fmu:
            raise ComponentSpecError(
                f"{w}: fmu = {fmu!r}: expected the path of an .fmu "
                "file (relative to the scenario file)"
            )
        path = (base / fmu).resolve()
        if path.suffix != ".fmu":
            raise ComponentSpecError(f"{w}: fmu = {fmu!r}: expected an .fmu file")
        if not path.is_file():
            raise ComponentSpecError(f"{w}: fmu = {fmu!r}: {path} does not exist")
        params = spec.get("parameters", {})
        if not isinstance(params, dict):
            raise ComponentSpecError(f"{w}: parameters = {params!r}: expected a table")
        for k, v in params.items():
            if isinstance(v, (list, dict)):
                raise ComponentSpecError(
                    f"{w}: parameters.{k} = {v!r}: expected a number, a boolean or a string"
                )
            if isinstance(v, float) and not math.isfinite(v):
                raise ComponentSpecError(f"{w}: parameters.{k} = {v!r} is not finite")
        ins, outs = spec.get("inputs"), spec.get("outputs")
        for name, value in (("inputs", ins), ("outputs", outs)):
            if value is not None and not isinstance(value, dict):
                raise ComponentSpecError(
                    f'{w}: {name} = {value!r}: expected a table {{variable = "component.variable"}}'
                )
        if ins is not None:
            for k, v in ins.items():
                _endpoint(w, f"inputs.{k}", v)
        if outs is not None:
            for k, v in outs.items():
                for t in v if isinstance(v, list) else [v]:
                    _endpoint(w, f"outputs.{k}", t)
        out[role] = ComponentSpec(
            role,
            path,
            dict(params),
            dict(ins) if ins is not None else None,
            dict(outs) if outs is not None else None,
        )
    return out


def apply_components(
    system: SystemDescription, specs: Mapping[str, ComponentSpec]
) -> SystemDescription:
    """The closed loop with the components of ``specs`` replaced or added (see above)."""
    if not specs:
        return system
    comps = list(system.components)
    cons = list(system.connections)
    injections = list(system.injections)
    for role, spec in specs.items():
        names = [c.name for c in comps]
        new = Component(role, spec.fmu, dict(spec.parameters))
        if role in names:
            comps[names.index(role)] = new
        else:  # a load: before the plant (the order of the exported SSP)
            comps.insert(names.index("plant") if "plant" in names else len(comps), new)
        explicit = spec.inputs is not None or spec.outputs is not None
        if explicit:
            cons = [c for c in cons if role not in (c.src, c.dst)]
            for var, src in (spec.inputs or {}).items():
                sc, _, sv = src.partition(".")
                cons.append(Connection(sc, sv, role, var))
            for var, dsts in (spec.outputs or {}).items():
                for dst in dsts if isinstance(dsts, list) else [dsts]:
                    dc, _, dv = dst.partition(".")
                    cons.append(Connection(role, var, dc, dv))
        elif role == "load":
            cons.append(Connection("load", "F_L", "plant", "F_L"))
        if role == "load":
            injections = [
                i
                for i in injections
                if (i.component, i.variable)
                not in {(c.dst, c.dst_var) for c in cons if c.src == "load"}
            ]
    return replace(system, components=comps, connections=cons, injections=injections)
