"""The Python API (emla_cosim, docs/api.md): the same numbers as the command line's
machinery, what each bad argument gets, and every code block of docs/api.md run as it is
written (so the page cannot rot)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import emla_cosim
from cosim.experiment.gains import GainsFileError
from cosim.experiment.runner import run_scenario
from cosim.experiment.scenario import load_scenario
from cosim.experiment.toml_values import ScenarioError
from emla_spec.registry import TORQUE

REPO = Path(__file__).resolve().parents[1]


def test_run_is_the_command_line_s_run_to_the_last_bit(fmu_dir):
    got = emla_cosim.run("short", controller="drs-blf", fmu_dir=fmu_dir)
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    rec, figs, failed = run_scenario(scn, fmu_dir, controllers=["drs-blf"], progress=False)[
        "drs-blf"
    ]
    assert got.controller == "drs-blf" and got.label == "DRS-BLF"
    assert got.channels == tuple(rec.names)
    for name in rec.names:
        np.testing.assert_array_equal(got.recording[name], rec[name], err_msg=name)
    assert got.metrics["position_error_unloaded"] == figs["position_error_unloaded"]
    assert got.failed == tuple(failed) and got.passed is (not failed)


def test_gains_and_interface_reach_the_run(fmu_dir, tmp_path):
    scn = emla_cosim.load_scenario("short", interface="torque")
    scn.duration = 2.0
    before = dict(scn.controller_parameters["pid"])
    base = emla_cosim.run(scn, controller="pid", fmu_dir=fmu_dir)
    stiff = emla_cosim.run(scn, controller="pid", gains={"Kp_x": 30000.0}, fmu_dir=fmu_dir)
    assert stiff.scenario.controller_parameters["pid"]["Kp_x"] == 30000.0
    assert scn.controller_parameters["pid"] == before  # the object passed is not changed
    assert stiff.recording.interface == TORQUE
    assert not np.array_equal(stiff.recording["plant.x"], base.recording["plant.x"])
    # a gains file goes through the one reader (a tuning's JSON, committed)
    gains = REPO / "cosim" / "params" / "torque" / "pid_gains.json"
    via_file = emla_cosim.run(scn, controller="pid", gains=gains, fmu_dir=fmu_dir)
    assert via_file.scenario.controller_parameters["pid"]["Kp_x"] > 0
    # out_dir: the recording and the metrics are saved
    out = tmp_path / "out"
    emla_cosim.run(scn, controller="pid", fmu_dir=fmu_dir, out_dir=out)
    assert (out / "short_pid.npz").is_file() and (out / "short_metrics.json").is_file()


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"controller": "lqr"}, ValueError, r"controller='lqr': expected one of"),
        ({"interface": "current"}, ValueError, r"interface='current': expected one of"),
        ({"algorithm": "rk4"}, ValueError, r"algorithm='rk4': expected one of"),
        ({"gains": {"Kp_x": float("nan")}, "controller": "pid"}, ValueError, r"Kp_x = nan"),
        ({"gains": {"Kq": 1.0}, "controller": "pid"}, ValueError, r"Kq is not a parameter"),
        ({"gains": {"Kp_x": "1"}, "controller": "pid"}, ValueError, r"Kp_x = '1'"),
        ({"controllers": []}, ValueError, r"no controller to run"),
    ],
)
def test_bad_arguments_are_refused_before_anything_runs(tmp_path, kwargs, error, match):
    """Each bad argument gets an error naming it and its value; no FMU is built."""
    fmus = tmp_path / "fmus"
    fn = emla_cosim.run_all if "controllers" in kwargs else emla_cosim.run
    with pytest.raises(error, match=match):
        fn("short", fmu_dir=fmus, **kwargs)
    assert not fmus.exists()


def test_bad_scenarios_and_gain_files_name_what_is_wrong(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        emla_cosim.load_scenario(tmp_path / "nope.toml")
    with pytest.raises(TypeError, match="scenario=42"):
        emla_cosim.load_scenario(42)  # type: ignore[arg-type]
    bad = tmp_path / "g.json"
    bad.write_text('{"controller": "pid", "parameters": {"Kp_x": -1e400}}')
    with pytest.raises(GainsFileError, match="Kp_x"):
        emla_cosim.run("short", controller="pid", gains=bad, fmu_dir=tmp_path / "fmus")
    scn = emla_cosim.load_scenario("short")
    with pytest.raises(ValueError, match="give the interface when the scenario is loaded"):
        emla_cosim.load_scenario(scn, interface="torque")


def test_to_dataframe_says_what_it_needs(fmu_dir):
    scn = emla_cosim.load_scenario("short")
    scn.duration = 0.05
    r = emla_cosim.run(scn, fmu_dir=fmu_dir)
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pip install pandas"):
            r.to_dataframe()
    else:
        frame = r.to_dataframe()
        assert list(frame.columns) == [n for n in r.channels if n != "time"]
        np.testing.assert_array_equal(frame.index.to_numpy(), r.recording["time"])


def _code_blocks(page: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)


def test_the_api_page_has_examples():
    blocks = _code_blocks(REPO / "docs" / "api.md")
    assert len(blocks) >= 5 and all("import emla_cosim" in b for b in blocks)


#: the pages whose Python examples run as they are written (docs/tools.md's:
#: tests/test_tools_page.py)
EXAMPLE_PAGES = ("docs/api.md", "docs/cosim.md")
EXAMPLES = [(page, k) for page in EXAMPLE_PAGES for k in range(len(_code_blocks(REPO / page)))]


@pytest.mark.slow
@pytest.mark.parametrize(("page", "k"), EXAMPLES)
def test_every_example_of_the_api_page_runs(page, k, fmu_dir, tmp_path, monkeypatch, capsys):
    """Run in a fresh folder holding the session's FMUs as build/fmus (copied with their
    times, so nothing is rebuilt), as a user would from their project folder."""
    shutil.copytree(fmu_dir, tmp_path / "build" / "fmus")
    monkeypatch.chdir(tmp_path)
    code = _code_blocks(REPO / page)[k]
    exec(compile(code, f"{page} block {k + 1}", "exec"), {})
    assert capsys.readouterr().out.strip()  # every example prints what it shows


def test_a_gains_file_of_the_other_interface_is_refused_by_the_api_too(fmu_dir, tmp_path):
    """The API applies gains files through the same reader and Scenario.apply_gains as
    --gains: the interface check, and the file named among the gains' sources."""
    voltage_pid = REPO / "cosim" / "params" / "pid_gains.json"
    with pytest.raises(GainsFileError, match="tuned for the voltage interface"):
        emla_cosim.run(
            "short",
            controller="pid",
            interface="torque",
            gains=voltage_pid,
            fmu_dir=tmp_path / "fmus",
        )
    assert not (tmp_path / "fmus").exists()
    scn = emla_cosim.load_scenario("short", interface="torque")
    scn.duration = 0.05
    r = emla_cosim.run(
        scn, controller="pid", gains=voltage_pid, any_interface=True, fmu_dir=fmu_dir
    )
    assert r.scenario.gain_sources["pid"][-1].source == voltage_pid


def test_a_packaged_scenario_is_found_by_its_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no scenarios/ here
    assert load_scenario("short").name == "short"
    assert load_scenario("short.toml").path == load_scenario("short").path
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario("no_such_scenario")
