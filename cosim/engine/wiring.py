"""The master's set-up, checked before any step: each component instantiated
(``cosim.engine.fmi.FmuComponent``), every connection resolved to value references with its
unit conversion or its Integer/Boolean mapping, the recorded channels and the injected
schedules checked against the components' variables.
"""

from __future__ import annotations

import ctypes

from cosim.base.units import UnitMismatch, conversion
from cosim.engine.fmi import (  # the raw FMU layer
    FmuComponent,
    unit_of,
)
from cosim.engine.plan import (
    Discrete,
    _Plan,
)
from cosim.system.description import SystemDescription, SystemError_
from cosim.system.loops import check as check_algebraic_loops


class Wiring:
    """The set-up part of :class:`cosim.engine.master.Master` (a mixin: it fills the
    master's attributes)."""

    # the master's attributes it reads and fills
    system: SystemDescription
    components: list[FmuComponent]
    discrete: list[Discrete]
    plans: list[_Plan]
    channels: list[str]
    inj_channels: list[str]
    int_channels: list[str]

    # --- set-up: everything checked before any step -------------------------
    def _open(self, record) -> None:
        sys_ = self.system
        for c in sys_.components:
            self.components.append(FmuComponent(c.name, c.fmu))
        by_name = {c.name: c for c in self.components}
        # every step is the constant self.h: what an FMU without
        # canHandleVariableCommunicationStepSize needs; its DefaultExperiment stepSize is
        # a default, not a requirement (FMI 2.0), so another constant step is the FMU's call
        for c in sys_.components:
            fc = by_name[c.name]
            for pname in c.parameters:
                v = fc.vars.get(pname)
                if v is None:
                    raise SystemError_(f"component {c.name!r}: unknown parameter name {pname!r}")
                fc.check_value(pname, c.parameters[pname])  # e.g. an Integer past 32 bits
        plans = {fc.name: _Plan(fc) for fc in self.components}
        order = [fc.name for fc in self.components]
        for con in sys_.connections:
            src, dst = by_name[con.src], by_name[con.dst]
            try:
                sv = src.var(con.src_var, causality="output")
                dv = dst.var(con.dst_var, causality="input")
            except SystemError_ as exc:
                raise SystemError_(f"connection {con}: {exc}") from None
            if sv.type != dv.type:
                raise SystemError_(f"connection {con}: types {sv.type} and {dv.type} differ")
            if sv.type != "Real":  # Integer, Enumeration, Boolean: exchanged by value
                self._discrete_connection(con, src, sv, dst, dv)
                continue
            if con.mapping:
                raise SystemError_(
                    f"connection {con}: a mapping transformation applies to "
                    "Integer and Boolean connections, this one is Real"
                )
            su, du = unit_of(sv), unit_of(dv)
            a, b = 1.0, 0.0
            if con.convert_units and (su or du) and su != du:
                try:
                    a, b = conversion(su, src.unit_defs, du, dst.unit_defs)
                except UnitMismatch as exc:
                    raise SystemError_(
                        f"connection {con}: incompatible units {su!r} -> {du!r} ({exc})"
                    ) from None
            a, b = con.factor * a, con.factor * b + con.offset  # SSP: conversion first
            sp, dp = plans[con.src], plans[con.dst]
            if con.src_var not in sp.out_names:
                sp.out_names.append(con.src_var)
            dp.in_names.append(con.dst_var)
            link = (len(dp.in_names) - 1, order.index(con.src), sp.out_names.index(con.src_var))
            if (a, b) == (1.0, 0.0):
                dp.links.append(link)
            else:
                dp.scaled_links.append((*link, a, b))

        check_algebraic_loops(sys_, by_name)  # Gauss-Seidel refuses a cycle, Jacobi warns
        for inj in sys_.injections:
            dp = plans[inj.component]
            try:
                dv = dp.comp.var(inj.variable, causality="input")
            except SystemError_ as exc:
                raise SystemError_(
                    f"the master's load schedule goes into {inj.component}.{inj.variable}: {exc}"
                ) from None
            if dv.type != "Real":
                raise SystemError_(
                    f"injection into {inj.component}.{inj.variable}: only Real "
                    "inputs can be injected"
                )
            dp.in_names.append(inj.variable)
            dp.injections.append((len(dp.in_names) - 1, inj.schedule))
        for item in record:
            cname, _, vname = str(item).partition(".")
            if cname not in plans:
                raise SystemError_(f"record {item!r}: unknown component {cname!r}")
            v = plans[cname].comp.var(vname)
            if v.causality != "output":
                raise SystemError_(f"record {item!r}: only outputs can be recorded")
            if v.type == "Real":
                if vname not in plans[cname].out_names:
                    plans[cname].out_names.append(vname)
            elif v.type == "Boolean":
                if vname not in plans[cname].bool_out_names:
                    plans[cname].bool_out_names.append(vname)
            elif v.type in ("Integer", "Enumeration"):
                if vname not in plans[cname].int_out_names:
                    plans[cname].int_out_names.append(vname)
            else:
                raise SystemError_(
                    f"record {item!r}: {v.type} outputs cannot be recorded "
                    "(Real, Integer, Enumeration, Boolean)"
                )
        self.plans = [plans[n] for n in order]
        for p in self.plans:
            fc = p.comp
            p.in_vr = (ctypes.c_uint * len(p.in_names))(
                *[fc.vars[n].valueReference for n in p.in_names]
            )
            p.in_buf = (ctypes.c_double * len(p.in_names))()
            p.out_vr = (ctypes.c_uint * len(p.out_names))(
                *[fc.vars[n].valueReference for n in p.out_names]
            )
            p.int_vr = (ctypes.c_uint * len(p.int_out_names))(
                *[fc.vars[n].valueReference for n in p.int_out_names]
            )
            p.int_buf = (ctypes.c_int * len(p.int_out_names))()
            p.bool_vr = (ctypes.c_uint * len(p.bool_out_names))(
                *[fc.vars[n].valueReference for n in p.bool_out_names]
            )
            p.bool_buf = (ctypes.c_int * len(p.bool_out_names))()
        self.channels = ["time"]
        for p in self.plans:
            self.channels += [f"{p.comp.name}.{n}" for n in p.out_names]
        self.inj_channels = [f"{inj.component}.{inj.variable}" for inj in sys_.injections]
        self.int_channels = [
            f"{p.comp.name}.{n}" for p in self.plans for n in (*p.int_out_names, *p.bool_out_names)
        ]

    def _discrete_connection(self, con, src, sv, dst, dv) -> None:
        """An Integer, Enumeration or Boolean connection: the destination's input is set
        from the source's output at the start of every step (values after the previous
        step, in both algorithms), through the connection's mapping (SSP's
        Integer/BooleanMappingTransformation; values not mapped pass unchanged)."""
        if sv.type not in ("Integer", "Enumeration", "Boolean"):
            raise SystemError_(
                f"connection {con}: {sv.type} connections are not supported "
                "(Real, Integer, Enumeration, Boolean)"
            )
        if (con.factor, con.offset) != (1.0, 0.0):
            raise SystemError_(
                f"connection {con}: a linear transformation applies to Real "
                f"connections, this one is {sv.type}"
            )
        mapping = {}
        for a, b in con.mapping:
            if sv.type == "Boolean":
                if not (isinstance(a, bool) and isinstance(b, bool)):
                    raise SystemError_(
                        f"connection {con}: Boolean mapping {a!r} -> {b!r}: expected true/false"
                    )
                mapping[int(a)] = int(b)
            else:
                if (
                    isinstance(a, bool)
                    or isinstance(b, bool)
                    or not (isinstance(a, int) and isinstance(b, int))
                ):
                    raise SystemError_(
                        f"connection {con}: Integer mapping {a!r} -> {b!r}: expected integers"
                    )
                mapping[a] = b
        self.discrete.append((con, src, sv, dst, dv, mapping or None))
