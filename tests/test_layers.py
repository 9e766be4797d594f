"""The house: which package may import which (docs/fmi-build.md, "Layers").

    emla_spec            the product's declarations; standard library only
    plant_model,         the cores: emla_spec and the standard library only (they run
    emla_controller_fmu  inside the FMUs)
    fmu_src              the FMU adapters: the cores, emla_spec, pythonfmu
    fmu_build            the build: everything above, never cosim
    cosim                the master: everything

Checked on every import of every module, also those inside functions (an AST scan), and
the rules of the controller interface: no module outside ``emla_spec`` compares a value
with a controller's key.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PROJECT = ("emla_spec", "plant_model", "emla_controller_fmu", "fmu_src", "fmu_build", "cosim")
#: package -> the project packages it may import
ALLOWED = {
    "emla_spec": set(),
    "plant_model": {"emla_spec"},
    "emla_controller_fmu": {"emla_spec"},
    "fmu_src": {"emla_spec", "plant_model", "emla_controller_fmu"},
    "fmu_build": {"emla_spec", "plant_model", "emla_controller_fmu", "fmu_src"},
    "cosim": set(PROJECT),
}


def imports_of(path: Path, package: str) -> list[tuple[int, str]]:
    """(line, top-level module) of every import in *path*, also inside functions; a
    relative import is its own package."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name.partition(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            top = package if node.level else (node.module or "").partition(".")[0]
            found.append((node.lineno, top))
    return found


@pytest.mark.parametrize("package", PROJECT)
def test_no_upward_import(package):
    wrong = []
    for p in sorted((REPO / package).rglob("*.py")):
        for line, mod in imports_of(p, package):
            if mod in PROJECT and mod != package and mod not in ALLOWED[package]:
                wrong.append(f"{p.relative_to(REPO)}:{line} imports {mod}")
    assert wrong == []


@pytest.mark.parametrize("package", ["emla_spec"])
def test_the_bottom_layer_is_standard_library_only(package):
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    wrong = [
        f"{p.relative_to(REPO)}:{line} imports {mod}"
        for p in sorted((REPO / package).rglob("*.py"))
        for line, mod in imports_of(p, package)
        if mod not in stdlib | {package}
    ]
    assert wrong == []


def test_the_scanner_sees_imports_inside_functions(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        "def f():\n    from cosim.direct_loop import run_direct\n    from . import x\n"
    )
    assert imports_of(probe, "plant_model") == [(2, "cosim"), (3, "plant_model")]


#: a comparison with a controller's key
KEY_TEST = re.compile(
    r"""(==|!=)\s*["'](drs-blf|drs-blf-i|pid)["']|"""
    r"""["'](drs-blf|drs-blf-i|pid)["']\s*(==|!=)"""
)


def test_no_module_outside_the_registry_branches_on_a_controller_key():
    from emla_spec import registry

    assert set(registry.CONTROLLER_KEYS) >= {"drs-blf", "pid"}
    wrong = []
    for package in PROJECT + ("tools",):
        if package == "emla_spec":
            continue
        for p in sorted((REPO / package).rglob("*.py")):
            for k, line in enumerate(p.read_text().splitlines(), 1):
                if KEY_TEST.search(line):
                    wrong.append(f"{p.relative_to(REPO)}:{k}: {line.strip()}")
    assert wrong == []
    assert KEY_TEST.search('if controller == "drs-blf":')
    assert KEY_TEST.search("if 'pid' != c:")
    assert KEY_TEST.search('for c in ("drs-blf", "pid"):') is None  # data, not a branch


def test_no_third_party_source_in_the_tree():
    assert not (REPO / "fmu_build" / "pythonfmu_export" / "upstream").exists()


def test_fmu_adapter_modules_stay_small():
    """fmu_src is cut where its rooms are: no module of it is over 400 lines."""
    long = {
        p.name: n
        for p in (REPO / "fmu_src").glob("*.py")
        if (n := len(p.read_text().splitlines())) > 400
    }
    assert long == {}


def _module_graph(package: str) -> dict[str, set[str]]:
    """module -> the modules of *package* it imports (top level or inside functions)."""
    root = REPO / package
    mods = {p.stem for p in root.glob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for p in root.glob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level == 1:
                    names = (
                        [node.module.partition(".")[0]]
                        if node.module
                        else [a.name for a in node.names]
                    )
                elif (node.module or "").startswith(package + "."):
                    names = [node.module.split(".")[1]]
                else:
                    continue
                graph[p.stem].update(n for n in names if n in mods and n != p.stem)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


@pytest.mark.parametrize("package", PROJECT)
def test_no_import_cycle(package):
    """No circle of imports inside a package, local imports included (the component
    swap, cosim.components, is one layer below the scenario and the experiment)."""
    assert _cycles(_module_graph(package)) == []
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c"]]
