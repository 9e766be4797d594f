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
    # depth-first, iterative (a chain of thousands of components is no recursion): the
    # path from the root, and beside each node of it the iterator over its successors
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for root in list(graph):
        if root in state:
            continue
        state[root] = 1
        path = [root]
        todo = [iter(graph.get(root, ()))]
        while todo:
            nxt = next(todo[-1], None)
            if nxt is None:  # every successor seen: the node is done
                state[path.pop()] = 2
                todo.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            elif nxt not in state:
                state[nxt] = 1
                path.append(nxt)
                todo.append(iter(graph.get(nxt, ())))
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
