"""Algebraic loops: cycles of direct-feedthrough connections, found from the ModelStructure.

A connection ``a.y -> b.u`` is instantaneous where ``b`` declares, in its ModelStructure
``<Outputs>``, an output that depends on ``u`` (no ``dependencies`` attribute: on every
input).  A cycle of such links, ``a.y -> b.u -> b.z -> a.v -> a.y``, is an algebraic loop:
each value at t_k needs the others at t_k.

* Gauss-Seidel (zero delay) would resolve it in the components' order, silently giving a
  result that depends on that order: the system is refused, naming the cycle.
* Jacobi delays every connection by one step, which breaks the loop: the run goes on with
  a warning naming the cycle (the result holds that delay).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from typing import Any, Protocol

from cosim.system.description import Connection, SystemDescription, SystemError_

log = logging.getLogger(__name__)


class Feedthrough(Protocol):
    """What the loop search reads of an FMU: a ``cosim.engine.fmi.FmuComponent``."""

    @property
    def vars(self) -> Mapping[str, Any]:  # fmpy ScalarVariables by name
        ...

    @property
    def md(self) -> Any:  # its fmpy ModelDescription
        ...


def _feedthrough_map(fc: Feedthrough) -> dict[str, list[str]]:
    """{input name: [output names that depend on it directly]} of an FmuComponent."""
    inputs = [n for n, v in fc.vars.items() if v.causality == "input"]
    out: dict[str, list[str]] = {i: [] for i in inputs}
    for unknown in fc.md.outputs:
        name = unknown.variable.name
        deps = unknown.dependencies
        sources = inputs if deps is None else [d.name for d in deps if d.causality == "input"]
        for i in sources:
            out.setdefault(i, []).append(name)
    return out


def find_cycle(
    components: Mapping[str, Feedthrough], connections: Iterable[Connection]
) -> list[str] | None:
    """The first cycle of direct-feedthrough links as ["a.y", "b.u", "b.z", "a.v", "a.y"],
    or None.  ``components``: {name: FmuComponent}; ``connections``: cosim.system.description
    Connections."""
    ft = {name: _feedthrough_map(fc) for name, fc in components.items()}
    graph: dict[str, list[str]] = {}
    for con in connections:
        src, dst = f"{con.src}.{con.src_var}", f"{con.dst}.{con.dst_var}"
        graph.setdefault(src, []).append(dst)
        for o in ft.get(con.dst, {}).get(con.dst_var, ()):
            graph.setdefault(dst, []).append(f"{con.dst}.{o}")
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in graph.get(node, ()):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in list(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def check(system: SystemDescription, components: Mapping[str, Feedthrough]) -> list[str] | None:
    """Refuse (Gauss-Seidel) or warn about (Jacobi) an algebraic loop of ``system``."""
    cycle = find_cycle(components, system.connections)
    if cycle is None:
        return None
    text = " -> ".join(cycle)
    if system.algorithm == "gauss-seidel":
        raise SystemError_(
            f"algebraic loop of direct-feedthrough connections: {text}; "
            "Gauss-Seidel cannot run it (its result would depend on the "
            "component order): use algorithm jacobi, which delays every "
            "connection by one step, or break the loop"
        )
    log.warning(
        "algebraic loop of direct-feedthrough connections: %s; Jacobi delays each "
        "connection by one step, which breaks it: the result holds that delay",
        text,
    )
    return cycle
