"""The build package (fmu_build) sits below the master (cosim): no module of it imports
cosim, at the top or inside a function, and importing every module of it loads none.  The
cross-check tree's closed-loop inputs come from cosim.engine.cross_check_loop, which the
command lines pass in (``python build_fmu.py --cross-check``,
``emla-cosim build --cross-check``)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import fmu_build

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "fmu_build"


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in *path*, also those inside functions; relative
    imports resolved against the package."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = "fmu_build" if node.level else ""
            found.append(
                (
                    node.lineno,
                    f"{base}.{node.module or ''}".strip(".") if node.level else node.module or "",
                )
            )
    return found


def test_no_module_of_the_build_imports_cosim():
    upward = [
        f"{p.relative_to(REPO)}:{line}: {mod}"
        for p in sorted(PACKAGE.rglob("*.py"))
        for line, mod in _imports(p)
        if mod == "cosim" or mod.startswith("cosim.")
    ]
    assert upward == []


def test_the_scanner_sees_a_local_import(tmp_path):
    """What the test above relies on: an import inside a function is found."""
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from cosim.engine.direct_loop import run_direct\n")
    assert _imports(probe) == [(2, "cosim.engine.direct_loop")]


def test_importing_the_whole_build_package_loads_no_cosim_module():
    modules = sorted(f"fmu_build.{p.stem}" for p in PACKAGE.glob("*.py") if p.stem != "__init__")
    code = (
        f"import sys, importlib\nfor m in {modules!r}: importlib.import_module(m)\n"
        "print(sorted(m for m in sys.modules if m == 'cosim' or m.startswith('cosim.')))"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_cross_check_without_the_master_s_loop_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        fmu_build.main(["--cross-check", "--dest", "unused"])
    assert exc.value.code == 2
    assert (
        "--cross-check needs the closed loop of the master: run it as 'python "
        "build_fmu.py --cross-check' or 'emla-cosim build --cross-check'"
    ) in capsys.readouterr().err
