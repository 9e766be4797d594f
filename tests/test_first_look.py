"""What a new user meets first: a colour and line style per controller from the registry,
the voltage that reaches the motor in both interfaces, no paper figure for a controller the
paper does not have, gains files refused for the other interface, ``run`` failing its
criteria with a non-zero exit, and ``--version``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.experiment.gains import GainsFileError, read_gain_file
from cosim.experiment.scenario import load_scenario
from cosim.experiment.toml_values import ScenarioError
from cosim.results.page import table_html
from cosim.results.recording import Recording
from cosim.results.styles import CAPTIONS, PALETTE, motor_voltage, styles
from emla_spec import registry
from emla_spec.registry import TORQUE, VOLTAGE

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "cosim" / "params"


def _cli(*args, cwd=REPO):
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=900,
    )


def test_every_controller_has_its_own_colour_and_a_new_one_gets_a_free_one():
    st = styles(registry.LABELS.values())
    colours = [s["color"] for s in st.values()]
    assert len(set(colours)) == len(colours) == len(registry.CONTROLLERS)
    assert st["DRS-BLF"] != st["DRS-BLF-I"]  # they were the same blue
    assert {s["ls"] for s in st.values()} == {"-", "--", "-."}
    # keys work as labels do; a user's FMU and a fourth controller get unused colours
    assert styles(["pid"])["pid"] == st["PID"]
    more = styles([*registry.LABELS.values(), "MyController", "Other"])
    assert more["MyController"]["color"] in PALETTE
    assert len({s["color"] for s in more.values()}) == len(more)


def _rec(interface, u=(3.0, 4.0), drive=(30.0, 40.0)) -> Recording:
    names = ["time", "controller.u_q", "controller.u_d", "plant.drive_u_q", "plant.drive_u_d"]
    data = np.array([[0.0, *u, *drive], [1e-3, *u, *drive]])
    return Recording(names, data, {"interface": interface.key})


def test_the_voltage_panel_shows_what_reaches_the_motor_in_both_interfaces():
    np.testing.assert_array_equal(motor_voltage(_rec(VOLTAGE)), [5.0, 5.0])
    # the torque interface: the controller's u_q, u_d are not used (0 V); the drive's are
    np.testing.assert_array_equal(motor_voltage(_rec(TORQUE, u=(0.0, 0.0))), [50.0, 50.0])
    bare = Recording(["time", "plant.x"], np.zeros((2, 2)), {"interface": "voltage"})
    assert motor_voltage(bare) is None


def test_no_paper_column_for_a_controller_the_paper_does_not_have():
    figs = {"position_error_loaded": 1e-3, "position_error_unloaded": 2e-3}
    page = table_html({"DRS-BLF": figs, "PID": figs, "DRS-BLF-I": figs})
    assert "paper DRS-BLF</th>" in page and "paper PID</th>" in page
    assert "paper DRS-BLF-I" not in page and "not in the paper" in page
    rows = [  # Table II's rows (the true rod's rows further down have no paper figure)
        r
        for r in page.split("<tr>")
        if r.startswith("<td>Position error") and "true" not in r.partition("</td>")[0]
    ]
    assert rows and all(r.count("&mdash;") == 1 for r in rows)  # one empty paper cell each


def test_every_figure_has_a_caption():
    assert set(CAPTIONS) == {"tracking", "errors", "torque", "electrical", "barrier", "load"}
    assert all(len(c) > 60 for c in CAPTIONS.values())


def test_a_gains_file_of_the_other_interface_is_refused_naming_both(tmp_path):
    voltage_gains = PARAMS / "pid_gains.json"
    with pytest.raises(
        GainsFileError,
        match=r"tuned for the voltage interface, but this run uses "
        r"the torque interface \(--any-interface",
    ):
        read_gain_file(voltage_gains, ["pid"], interface=TORQUE)
    got = read_gain_file(voltage_gains, ["pid"], interface=TORQUE, any_interface=True)
    assert got.interface == VOLTAGE and got.seed == json.loads(voltage_gains.read_text())["seed"]
    assert read_gain_file(voltage_gains, ["pid"], interface=VOLTAGE).values == got.values
    # a file that names no interface (a bare {name: value}) fits any run
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps({"Kp_x": 1.0}))
    assert read_gain_file(bare, ["pid"], interface=TORQUE).interface is None
    # ... and one naming an interface we do not have is an error, not a silent pass
    odd = tmp_path / "odd.json"
    odd.write_text(json.dumps({"controller": "pid", "parameters": {"Kp_x": 1.0}, "interface": "x"}))
    with pytest.raises(GainsFileError, match="interface 'x' is not one of"):
        read_gain_file(odd, ["pid"], interface=TORQUE)


def test_a_scenario_s_gains_file_of_the_other_interface_is_refused(tmp_path):
    scn = tmp_path / "s.toml"
    text = (REPO / "scenarios" / "safety_tuned.toml").read_text()
    scn.write_text(text.replace("../params/", f"{PARAMS.as_posix()}/"))
    assert load_scenario(scn).interface == VOLTAGE
    with pytest.raises(ScenarioError, match="tuned for the voltage interface"):
        load_scenario(scn, interface="torque")
    loaded = load_scenario(scn, interface="torque", any_interface=True)
    assert loaded.gain_sources["pid"][0].interface == VOLTAGE
    # short.toml carries the torque interface's gains for a torque run
    short = load_scenario(REPO / "scenarios" / "short.toml", interface="torque")
    assert [g.interface for g in short.gain_sources["drs-blf"]] == [TORQUE]


@pytest.mark.slow
def test_run_exits_non_zero_when_a_criterion_fails(fmu_dir, tmp_path):
    scn = tmp_path / "strict.toml"
    text = (REPO / "scenarios" / "short.toml").read_text()
    text = text.replace("../params/", f"{PARAMS.as_posix()}/").replace(
        "duration = 20.0", "duration = 2.0"
    )
    scn.write_text(text.replace("max_abs_e1 = 0.010", "max_abs_e1 = 1e-9"))
    r = _cli(
        "run",
        str(scn),
        "--controller",
        "pid",
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(tmp_path / "out"),
        "-q",
        "--no-plots",
    )
    assert r.returncode == 1, r.stdout + r.stderr
    assert "criteria failed: PID (exit 1)" in r.stderr
    assert (tmp_path / "out" / "short_pid.npz").is_file()  # the results are all saved
    # a gains file of the other interface: refused before anything runs, naming both
    r = _cli(
        "run",
        str(scn),
        "--controller",
        "pid",
        "--interface",
        "torque",
        "--gains",
        str(PARAMS / "pid_gains.json"),
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(tmp_path / "o2"),
        "-q",
        "--no-plots",
    )
    assert r.returncode != 0 and "tuned for the voltage interface" in r.stderr, r.stderr


def test_version():
    r = _cli("--version")
    assert r.returncode == 0 and r.stdout.startswith("emla-cosim ")
    from cosim.cli import version

    assert r.stdout.strip() == f"emla-cosim {version()}"
