"""The house: which package may import which (docs/architecture.md).

    emla_spec            the product's declarations; standard library only
    plant_model,         the cores: emla_spec and the standard library only (they run
    emla_controller_fmu  inside the FMUs)
    fmu_src              the FMU adapters: the cores, emla_spec, pythonfmu
    fmu_build            the build: everything above, never cosim
    cosim                the master: everything below it, in wings (WINGS)
    emla_cosim           the Python API: everything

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
PROJECT = (
    "emla_spec",
    "plant_model",
    "emla_controller_fmu",
    "fmu_src",
    "fmu_build",
    "cosim",
    "emla_cosim",
)
#: package -> the project packages it may import
ALLOWED = {
    "emla_spec": set(),
    "plant_model": {"emla_spec"},
    "emla_controller_fmu": {"emla_spec"},
    "fmu_src": {"emla_spec", "plant_model", "emla_controller_fmu"},
    "fmu_build": {"emla_spec", "plant_model", "emla_controller_fmu", "fmu_src"},
    "cosim": set(PROJECT) - {"emla_cosim"},
    "emla_cosim": set(PROJECT),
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
        "def f():\n    from cosim.engine.direct_loop import run_direct\n    from . import x\n"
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


#: the wings of cosim, bottom first: a module may import its own wing and those below it;
#: the command line (``cli``, ``commands``, ``tuning_commands``) sits on top of them all
WINGS = (
    "base",
    "results",
    "system",
    "engine",
    "ssp",
    "design",
    "experiment",
    "tuning",
    "studies",
)
TOP = ("cli", "commands", "tuning_commands")
#: files that may be longer than MAX_LINES: the compiled step's typed source (one module
#: so that Cython inlines across its classes)
LONG_OK = {"plant_model/fast.py"}
MAX_LINES = 500
SKIP_DIRS = {".venv", "build", ".git", "node_modules", "__pycache__", "site"}


def _tree_files(pattern: str = "*.py") -> list[Path]:
    return sorted(
        p for p in REPO.rglob(pattern) if not SKIP_DIRS & set(p.relative_to(REPO).parts[:-1])
    )


def _dotted(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _module_graph(package: str) -> dict[str, set[str]]:
    """module -> the modules of *package* it imports (top level or inside functions), as
    dotted names (``cosim.engine.master``); a package's ``__init__`` is the package."""
    files = sorted((REPO / package).rglob("*.py"))
    mods = {_dotted(p) for p in files}
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for p in files:
        me = _dotted(p)
        here = me if p.name == "__init__.py" else me.rpartition(".")[0]
        for node in ast.walk(ast.parse(p.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here.rsplit(".", node.level - 1)[0] if node.level > 1 else here
                    mod = f"{base}.{node.module}" if node.module else base
                else:
                    mod = node.module or ""
                targets = [f"{mod}.{a.name}" for a in node.names] + [mod]
            for t in targets:
                # the longest project module the name is (a module, or a name in one)
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != me and t.partition(".")[0] == package:
                    graph[me].add(t)
    # a package's __init__ is imported with any of its modules: not an edge of its own
    for m in graph:
        graph[m] = {t for t in graph[m] if not (m.startswith(t + ".") and t in mods)}
    return graph


def _rank(module: str) -> int:
    """The floor of a cosim module: its wing's place, the command line on top."""
    parts = module.split(".")
    if len(parts) == 1:
        return -1  # the package's own __init__
    if parts[1] in TOP:
        return len(WINGS)
    return WINGS.index(parts[1])


def test_cosim_is_in_wings():
    """At most four modules directly in cosim/ (its __init__ and the command line); every
    other module in a wing of WINGS, each wing a package with a docstring saying what it
    owns."""
    flat = sorted(p.name for p in (REPO / "cosim").glob("*.py"))
    assert len(flat) <= 4, flat
    assert set(flat) <= {"__init__.py", *(f"{t}.py" for t in TOP)}
    wings = sorted(p.name for p in (REPO / "cosim").iterdir() if (p / "__init__.py").is_file())
    assert wings == sorted(WINGS)
    for w in WINGS:
        doc = ast.get_docstring(ast.parse((REPO / "cosim" / w / "__init__.py").read_text()))
        assert doc and len(doc) > 40, w


def test_no_wing_imports_a_wing_above_it():
    wrong = [
        f"{m} imports {t}"
        for m, ts in sorted(_module_graph("cosim").items())
        for t in sorted(ts)
        if _rank(t) > _rank(m)
    ]
    assert wrong == []
    assert _rank("cosim.base.errors") < _rank("cosim.engine.master") < _rank("cosim.cli")


def test_no_module_is_over_500_lines():
    """Every Python file of the tree (tests, tools and benchmarks too) is at most
    MAX_LINES lines, but the compiled step's typed source."""
    long = {
        str(p.relative_to(REPO)): n
        for p in _tree_files()
        if str(p.relative_to(REPO)) not in LONG_OK
        and (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert long == {}


def test_no_two_modules_share_a_file_name():
    """pythonfmu imports an FMU's modules by name, and a reader finds a module by its file
    name: no two modules of the tree are called the same (``__init__``, ``conftest`` and
    the test fixtures' FMU sources aside)."""
    seen: dict[str, list[str]] = {}
    for p in _tree_files():
        rel = p.relative_to(REPO)
        if p.name in ("__init__.py", "conftest.py") or rel.parts[:2] == ("tests", "fixtures"):
            continue
        seen.setdefault(p.name, []).append(str(rel))
    assert {n: ps for n, ps in seen.items() if len(ps) > 1} == {}


#: a ``"module:attribute"`` reference, or a dotted module name passed to an importer
MODULE_ATTR = re.compile(r"^([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*):[A-Za-z_]\w*$")
IMPORTERS = {"import_module", "resolve", "__import__", "spec_from_file_location"}


#: what a package may name in a string besides what it may import: the registry (the
#: bottom layer) names the cores it lists, which it never imports itself
NAMED = {**ALLOWED, "emla_spec": {"plant_model", "emla_controller_fmu"}}


def named_modules(path: Path) -> list[tuple[int, str]]:
    """(line, dotted module) of every ``"module:attr"`` string and every string passed to
    an importer (``importlib.import_module``, ``registry.resolve``, ...) in *path*."""
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            m = MODULE_ATTR.match(node.value)
            if m:
                found.append((node.lineno, m.group(1)))
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name in IMPORTERS and node.args:
                a = node.args[0]
                if isinstance(a, ast.Constant) and isinstance(a.value, str):
                    found.append((a.lineno, a.value.partition(":")[0]))
    return found


@pytest.mark.parametrize("package", PROJECT)
def test_no_upward_name_in_a_string(package):
    """An import hidden in a string (a registry's ``"module:attr"``, an ``import_module``
    target) obeys the same layers as an import statement; in cosim, the same wings."""
    wrong = []
    for p in sorted((REPO / package).rglob("*.py")):
        me = _dotted(p)
        for line, mod in named_modules(p):
            top = mod.partition(".")[0]
            if top in PROJECT and top != package and top not in NAMED[package]:
                wrong.append(f"{p.relative_to(REPO)}:{line} names {mod}")
            elif package == "cosim" and top == "cosim" and "." in mod:
                if _rank(mod) > _rank(me):
                    wrong.append(f"{p.relative_to(REPO)}:{line} names {mod}")
    assert wrong == []


def test_the_string_scanner_sees_registry_references(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        'LAW = "cosim.design.stability:drs_blf_law"\n'
        "import importlib\n"
        'importlib.import_module("cosim.engine.master")\n'
        'NOT = "a: b"\n'
    )
    assert named_modules(probe) == [(1, "cosim.design.stability"), (3, "cosim.engine.master")]


def test_no_cosim_name_in_the_layers_below():
    """emla_spec and fmu_build carry no ``"cosim.`` string at all (not even one that no
    importer reads): what they know of the master comes from its caller."""
    wrong = [
        f"{p.relative_to(REPO)}:{k}"
        for package in ("emla_spec", "fmu_build")
        for p in sorted((REPO / package).rglob("*.py"))
        for k, line in enumerate(p.read_text().splitlines(), 1)
        if '"cosim.' in line or "'cosim." in line
    ]
    assert wrong == []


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
    """No circle of imports inside a package, local imports included, and in cosim none
    between its wings either."""
    graph = _module_graph(package)
    assert _cycles(graph) == []
    if package == "cosim":
        wings: dict[str, set[str]] = {}
        for m, ts in graph.items():
            w = m.split(".")[1] if "." in m else m
            wings.setdefault(w, set()).update(
                t.split(".")[1] for t in ts if "." in t and t.split(".")[1] != w
            )
        for ts in list(wings.values()):
            for t in ts:
                wings.setdefault(t, set())
        assert _cycles(wings) == []
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c"]]


def test_the_module_graph_resolves_wing_imports():
    g = _module_graph("cosim")
    assert "cosim.engine.fmi" in g["cosim.engine.master"]
    assert "cosim.results.metrics" in g["cosim.experiment.runner"]
