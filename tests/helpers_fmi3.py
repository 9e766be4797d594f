"""A small closed loop over FMI 2.0 or FMI 3.0 FMUs through fmpy's raw instance classes
(``FMU2Slave``, ``FMU3Slave``): the same calls in the same order for both standards, so
that two runs can be compared bit for bit (tests/test_fmi3.py).

The scheme is the master's (``cosim.engine.master``, Jacobi): at step 0 each component's
inputs are set in component order from the values read after initialization, a
direct-feedthrough component's outputs read back at once; from then on every input is
set from the outputs read after the previous doStep, then every component steps, then
every output is read.  The load is the scenario's schedule written into ``plant.F_L``.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description


class Unit:
    """One FMU instance (FMI 2.0 or 3.0) with typed parameter setting by name."""

    def __init__(self, fmu: Path, name: str, messages: list):
        self.md = read_model_description(str(fmu))
        self.fmi3 = self.md.fmiVersion.startswith("3")
        self.dir = extract(str(fmu), tempfile.mkdtemp(prefix=f"{name}-"))
        self.vars = {v.name: v for v in self.md.modelVariables}
        ident = self.md.coSimulation.modelIdentifier
        if self.fmi3:
            from fmpy.fmi3 import FMU3Slave

            self.inst = FMU3Slave(
                guid=self.md.guid,
                unzipDirectory=self.dir,
                modelIdentifier=ident,
                instanceName=name,
            )
            self.inst.instantiate(
                logMessage=lambda env, status, cat, msg: messages.append((name, status, msg))
            )
        else:
            from fmpy.fmi2 import FMU2Slave

            self.inst = FMU2Slave(
                guid=self.md.guid,
                unzipDirectory=self.dir,
                modelIdentifier=ident,
                instanceName=name,
            )
            self.inst.instantiate()

    def vr(self, names) -> list[int]:
        return [self.vars[n].valueReference for n in names]

    def set_parameters(self, values: dict) -> None:
        for name, value in values.items():
            v = self.vars[name]
            kind = v.type
            if kind in ("Real", "Float64"):
                self.set_reals([v.valueReference], [float(value)])
            elif kind in ("Integer", "Int32"):
                (self.inst.setInt32 if self.fmi3 else self.inst.setInteger)(
                    [v.valueReference], [int(value)]
                )
            elif kind == "Boolean":
                self.inst.setBoolean([v.valueReference], [bool(value)])
            else:
                self.inst.setString([v.valueReference], [str(value)])

    def init(self, stop_time: float) -> None:
        if self.fmi3:
            self.inst.enterInitializationMode(startTime=0.0, stopTime=stop_time)
        else:
            self.inst.setupExperiment(startTime=0.0, stopTime=stop_time)
            self.inst.enterInitializationMode()
        self.inst.exitInitializationMode()

    def get_reals(self, vrs):
        return (self.inst.getFloat64 if self.fmi3 else self.inst.getReal)(vrs)

    def set_reals(self, vrs, values):
        (self.inst.setFloat64 if self.fmi3 else self.inst.setReal)(vrs, values)

    def step(self, t: float, h: float) -> None:
        self.inst.doStep(t, h)

    def close(self) -> None:
        self.inst.terminate()
        self.inst.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


def outputs_of(md) -> list[str]:
    return [
        v.name
        for v in md.modelVariables
        if v.causality == "output" and v.type in ("Real", "Float64")
    ]


def run_loop(system, fmu_dir: Path, duration: float, messages: list | None = None) -> dict:
    """Run *system* (a ``cosim.system.description.SystemDescription``, its FMUs taken by
    file name from *fmu_dir*) for *duration*: {"comp.output": array over the steps}, the
    values at t_0 .. t_n (n = duration / step)."""
    messages = [] if messages is None else messages
    h = system.step_size
    n = int(round(duration / h))
    units = {
        c.name: Unit(Path(fmu_dir) / Path(c.fmu).name, c.name, messages) for c in system.components
    }
    try:
        for c in system.components:
            units[c.name].set_parameters(c.parameters)
            units[c.name].init(n * h)
        outs = {name: outputs_of(u.md) for name, u in units.items()}
        out_vr = {name: u.vr(outs[name]) for name, u in units.items()}
        vals: dict[str, float] = {}

        def read(name, u):
            names = [f"{name}.{o}" for o in outs[name]]
            vals.update(zip(names, u.get_reals(out_vr[name]), strict=True))

        for name, u in units.items():
            read(name, u)
        links: dict[str, list] = {name: [] for name in units}
        for con in system.connections:
            links[con.dst].append((con.dst_var, f"{con.src}.{con.src_var}", con.factor, con.offset))
        injected = {(i.component, i.variable): i for i in system.injections}
        inputs = {}
        for name, u in units.items():
            dsts = [d for d, *_ in links[name]] + [v for (c, v) in injected if c == name]
            inputs[name] = (dsts, u.vr(dsts))
        feedthrough = {
            name for name, u in units.items() if any(o.dependencies for o in u.md.outputs)
        }
        record = {k: np.empty(n + 1) for k in vals}
        for k in range(n):
            t = k * h
            for name, u in units.items():
                dsts, vrs = inputs[name]
                values = [a * vals[src] + b for _, src, a, b in links[name]]
                values += [injected[(c, v)].value(t) for (c, v) in injected if c == name]
                if vrs:
                    u.set_reals(vrs, values)
                if k == 0 and name in feedthrough:
                    read(name, u)
            for key in record:
                record[key][k] = vals[key]
            for u in units.values():
                u.step(t, h)
            for name, u in units.items():
                read(name, u)
        for key in record:
            record[key][n] = vals[key]
        return record
    finally:
        for u in units.values():
            u.close()


def build_fmi3(dest: Path, kind: str | None = None) -> Path:
    """The six FMI 3.0 FMUs into *dest* with the binary of *kind* (None: the default)."""
    import fmu_build
    from fmu_build.builder3 import build_fmu3, fmi3_binary

    binary = fmi3_binary(kind).read()
    for spec in fmu_build.FMUS:
        build_fmu3(spec, dest, binary)
    return dest
