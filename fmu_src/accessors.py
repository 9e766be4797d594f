"""The FMU adapters' hot-path accessors: generated source, in this one labelled place.

A master reads and writes the same variable lists every step.  For each such list the
adapters (``fmu_src.access``, ``fmu_src.feedthrough``) build an accessor once:

  ``reader(specs)``  ``o -> [o.a, o.b[1], ...]``, a generated list display
  ``writer(names)``  ``(o, values) -> None``, a generated ``o.a, o.b, = values``

The interpreter specializes these attribute accesses.  Measured on the paper scenario
through the FMUs with the compiled step, law and loop (callgrind, steps 2000-12000
differenced, the patched FMU binary): with the readable forms below (``plain_reader``:
``operator.attrgetter`` per value; ``plain_writer``: ``setattr`` per value) a
co-simulation step takes 127.8 k instructions against 102.0 k in the voltage interface
(25 % more) and 161.6 k against 143.9 k in the torque interface (12 % more); with the
interpreted step it was 300.3 k against 276.3 k (8.7 %).  So the generated ones are used.
Names are checked to be attribute paths and indices integers before any source text is
built; ``tests/test_fmu_runtime.py`` holds each generated accessor equal to its readable
form.  Standard library only (bundled in FMUs).
"""

from __future__ import annotations

from operator import attrgetter


def getter(name: str, index=None):
    """``o -> o.name`` (or ``o.name[index]``), ``name`` an attribute path ("a" or "a.b")."""
    get = attrgetter(name)
    if index is None:
        return get
    return lambda o: get(o)[index]


def _path(name: str, index=None) -> str:
    if not all(part.isidentifier() for part in name.split(".")):
        raise ValueError(f"not an attribute path: {name!r}")
    if index is not None and (not isinstance(index, int) or isinstance(index, bool)):
        raise ValueError(f"not an index: {index!r}")
    return f"o.{name}" if index is None else f"o.{name}[{index}]"


def reader(specs: list):
    """``o -> [values]`` for ``specs`` = [(attribute path, index or None), ...]."""
    exprs = [_path(name, index) for name, index in specs]
    return eval(f"lambda o: [{', '.join(exprs)}]", {})  # noqa: S307 - checked names


def writer(names: tuple[str, ...]):
    """``(o, values) -> None``: the attributes ``names`` set from ``values``."""
    targets = "".join(_path(n) + ", " for n in names)
    namespace: dict = {}
    exec(f"def put(o, values):\n    {targets}= values\n", namespace)  # noqa: S102
    return namespace["put"]


# --- the readable forms (the reference the tests hold the generated ones to) ----------


def plain_reader(specs: list):
    getters = [getter(name, index) for name, index in specs]
    return lambda o: [g(o) for g in getters]


def plain_writer(names: tuple[str, ...]):
    def put(o, values):
        if len(values) != len(names):
            raise ValueError(f"{len(values)} values for {len(names)} names")
        for name, value in zip(names, values, strict=True):
            setattr(o, name, value)

    return put
