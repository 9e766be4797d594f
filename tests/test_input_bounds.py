"""Inputs of any size and shape: no recursion on user-sized structures (a chain of
thousands of feedthrough components, TOML or JSON nested thousands deep: a stated depth
limit, checked before parsing) and every input file bounded by reading, not by ``stat``
(``/dev/zero``, ``/dev/urandom``, a FIFO with an endless writer)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import pytest

from cosim.base.archive import ArchiveError, open_archive
from cosim.base.errors import CosimError
from cosim.base.values import MAX_NESTING, nesting
from cosim.experiment.gains import MAX_GAINS_BYTES, GainsFileError, read_gain_file
from cosim.experiment.scenario import load_scenario
from cosim.experiment.toml_values import ScenarioError
from cosim.ssp.parameter_sets import read_parameter_set
from cosim.system.description import Connection
from cosim.system.loops import find_cycle

REPO = Path(__file__).resolve().parents[1]


def _feedthrough():
    """A component with input u and output y = f(u) (ModelStructure: y depends on all)."""
    vars_ = {"u": SimpleNamespace(causality="input"), "y": SimpleNamespace(causality="output")}
    md = SimpleNamespace(
        outputs=[SimpleNamespace(variable=SimpleNamespace(name="y"), dependencies=None)]
    )
    return SimpleNamespace(vars=vars_, md=md)


@pytest.mark.parametrize("n", [600, 5000])
def test_a_long_chain_of_feedthrough_components_is_searched_without_recursion(n):
    comps = {f"c{i}": _feedthrough() for i in range(n)}
    chain = [Connection(f"c{i}", "y", f"c{i + 1}", "u") for i in range(n - 1)]
    assert find_cycle(comps, chain) is None
    ring = [*chain, Connection(f"c{n - 1}", "y", "c0", "u")]
    cycle = find_cycle(comps, ring)
    assert cycle[0] == cycle[-1] == "c0.y" and len(cycle) == 2 * n + 1
    assert cycle[:5] == ["c0.y", "c1.u", "c1.y", "c2.u", "c2.y"]


def test_the_cycle_found_is_the_one_the_recursive_search_found():
    """Depth-first in the order of the connections: a.y -> b.u -> b.y -> a.u -> a.y."""
    comps = {"a": _feedthrough(), "b": _feedthrough()}
    cons = [Connection("a", "y", "b", "u"), Connection("b", "y", "a", "u")]
    assert find_cycle(comps, cons) == ["a.y", "b.u", "b.y", "a.u", "a.y"]


def test_nesting_skips_strings_and_comments():
    toml = "a = [[1], [2]]\n[t.u]\nb = \"[[[[\" # [[[[[[\nc = '''{{{'''\nd = {e = [1]}\n"
    assert nesting(toml) == 2
    assert nesting('{"a": ["]\\"[[[", {"b": [1]}]}', "json") == 4


def test_toml_nested_thousands_deep_is_refused_with_the_limit(tmp_path):
    deep = tmp_path / "deep.toml"
    deep.write_text("duration = 1.0\nx = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(
        ScenarioError,
        match=rf"scenario file {deep}: arrays or tables nested 5000 deep; the limit is "
        rf"{MAX_NESTING}",
    ):
        load_scenario(deep)


def test_gains_json_nested_deep_is_refused_with_the_limit(tmp_path):
    deep = tmp_path / "g.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(
        GainsFileError, match=rf"--gains {deep}: arrays or tables nested 100000 deep"
    ):
        read_gain_file(deep)


def test_check_reports_a_deep_file_as_a_failed_case_and_goes_on(tmp_path):
    """Exit 2 (an error), both files reported, the JUnit report has both cases."""
    from junitparser import JUnitXml

    deep = tmp_path / "deep.toml"
    deep.write_text("duration = 1.0\nx = " + "[" * 5000 + "]" * 5000 + "\n")
    later = tmp_path / "later.toml"
    later.write_text("duration = 'x'\n")
    report = tmp_path / "r.xml"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "check",
            str(deep),
            str(later),
            "--junit-xml",
            str(report),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert (
        f"ERROR {deep}: cannot be loaded: scenario file {deep}: arrays or tables nested" in r.stdout
    )
    assert f"ERROR {later}: cannot be loaded" in r.stdout
    xml = JUnitXml.fromfile(str(report))
    assert (xml.tests, xml.errors) == (2, 2)


# --- bounded by reading ------------------------------------------------------------------
def _link(tmp_path, name, target):
    p = tmp_path / name
    p.symlink_to(target)
    return p


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="no /dev/zero")
def test_a_device_as_scenario_gains_or_parameter_set_is_read_up_to_its_limit(tmp_path):
    with pytest.raises(
        ScenarioError, match=r"scenario file .*z\.toml: more than the limit of 64 MiB"
    ):
        load_scenario(_link(tmp_path, "z.toml", "/dev/zero"))
    with pytest.raises(GainsFileError, match=r"--gains .*z\.json: more than a gains file's limit"):
        read_gain_file(_link(tmp_path, "z.json", "/dev/zero"))
    with pytest.raises(CosimError, match=r"parameter set .*u\.ssv: XML of more than the limit"):
        read_parameter_set(_link(tmp_path, "u.ssv", "/dev/urandom"))
    with pytest.raises(ArchiveError, match=r"z\.ssp: is not a regular file"):
        open_archive(_link(tmp_path, "z.ssp", "/dev/zero"))


def test_a_fifo_with_an_endless_writer_is_read_up_to_the_limit(tmp_path):
    fifo = tmp_path / "g.json"
    os.mkfifo(fifo)

    def writer():
        try:
            with open(fifo, "wb") as fh:
                while True:
                    fh.write(b" " * 65536)
        except (BrokenPipeError, OSError):
            pass

    t = threading.Thread(target=writer, daemon=True)
    t.start()
    with pytest.raises(
        GainsFileError, match=rf"more than a gains file's limit of {MAX_GAINS_BYTES}"
    ):
        read_gain_file(fifo)
    t.join(10)
    assert not t.is_alive()
