"""Values checked before a run, each refusal naming the file, key or option and the value:
scenario names, types, waypoints, gains files (JSON and SSV), command-line options,
stop times of too many steps."""

from __future__ import annotations

import json
import re

import pytest
from helpers_cli import TINY, cli, scenario

from cosim.base.errors import CosimError
from cosim.experiment.scenario import load_scenario
from cosim.experiment.toml_values import ScenarioError


@pytest.mark.parametrize("name", ["../../x", "/abs/x", "a/b", "..", "a\\\\b", ""])
def test_scenario_name_cannot_leave_out(tmp_path, name):
    p = tmp_path / "n.toml"
    p.write_text(f'name = "{name}"\nduration = 1.0\n')
    with pytest.raises(ScenarioError, match=r"n.toml: name = .*no path separators, no '\.\.'"):
        load_scenario(p)


@pytest.mark.parametrize(
    "text,match",
    [
        ("duration = [1]\n", r"duration = \[1\] \(a list\): expected a number > 0"),
        ('duration = "abc"\n', r"duration = 'abc' \(a string\): expected a number > 0"),
        ("duration = true\n", r"duration = True \(a boolean\): expected a number > 0"),
        # more steps than a run can have (the count overflowed round() before)
        ("duration = 1.8e305\n", r"duration = 1\.8e\+305 is inf steps of step_size = 0\.001"),
        ("duration = 1e13\n", r"duration = 10000000000000\.0 is 1e\+16 steps .*at most 2\*\*53"),
        (
            "duration = 1.0\nrecord_every = 2.5\n",
            r"record_every = 2.5 \(a float\): expected an "
            r"integer >= 1",
        ),
        (
            "duration = 1.0\nplant = 5\n",
            r"plant = 5 \(an integer\): expected a table \(\[plant\]\)",
        ),
        (
            "duration = 1.0\ncontrollers = []\n",
            r"controllers = \[\] \(a list\): expected a "
            r"non-empty list",
        ),
        (
            "duration = 1.0\n[plant]\nseed = 1.7\n",
            r"\[plant\] seed = 1.7 \(a float\): expected an "
            r"integer",
        ),
        (
            "duration = 1.0\ntrajectory = [1, 2]\n",
            r"trajectory = \[1, 2\] \(a list\): expected a "
            r"table",
        ),
        ("duration = 1.0\n[load]\nkind = [1]\n", r"kind = \[1\]: expected one of none"),
        (
            "duration = 1.0\n[load]\nkind = 'step'\ntime = 'x'\nvalue = 1\n",
            r"\[load\]: time = 'x' \(a string\): expected a number",
        ),
        (
            "duration = 1.0\n[drs-blf]\nrho_1 = true\n",
            r"\[drs-blf\] rho_1 = True \(a boolean\): "
            r"expected a number",
        ),
    ],
)
def test_scenario_type_errors_name_file_key_value(tmp_path, text, match):
    p = tmp_path / "typed.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError, match=str(p).replace(".", r"\.") + ".*" + match):
        load_scenario(p)


@pytest.mark.parametrize(
    "wps,match",
    [
        (
            "0:0.05; 1:-1",
            r"waypoint 1 \(t=1.0 s\) at x = -1.0 m is outside the plant's stroke "
            r"\[0.0, 1.5\] m",
        ),
        ("0:0.05; 1:5", r"waypoint 1 \(t=1.0 s\) at x = 5.0 m is outside the plant's stroke"),
        ("0:0.05; 0.1:1.45", r"peak speed of 26.25 m/s, over the plant's speed limit v_max = 0.1"),
    ],
)
def test_waypoints_checked_against_stroke_and_speed(tmp_path, wps, match):
    p = tmp_path / "w.toml"
    p.write_text(f'duration = 1.0\n[trajectory]\nwaypoints = "{wps}"\n')
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)
    p.write_text(
        f'duration = 1.0\n[trajectory]\nwaypoints = "{wps}"\n[plant]\nx_min = -2.0\n'
        "x_max = 6.0\nv_max = 100.0\n"
    )
    load_scenario(p)  # a plant with that stroke and speed may


# --- gains files ----------------------------------------------------------------------


def test_gains_for_another_controller_and_bad_values(fmu_dir, tmp_path):
    scn = scenario(tmp_path, TINY.replace('["pid"]', '["drs-blf"]'), "g")
    pid = tmp_path / "pid_gains.json"
    pid.write_text(json.dumps({"controller": "pid", "parameters": {"Kp_x": 1.0}}))
    r = cli(
        "run",
        str(scn),
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(tmp_path / "o"),
        "--gains",
        str(pid),
        "--no-plots",
        "-q",
    )
    assert r.returncode == 2
    assert (
        f"--gains {pid} holds gains for controller 'pid', but this command runs "
        "'drs-blf'" in r.stderr
    )
    nan = tmp_path / "nan_gains.json"
    nan.write_text('{"controller": "drs-blf", "parameters": {"epsilon_1": NaN}}')
    r = cli("run", str(scn), "--fmu-dir", str(fmu_dir), "--gains", str(nan), "-q")
    assert r.returncode == 2 and "epsilon_1 = nan is not a finite number" in r.stderr
    neg = tmp_path / "neg_gains.json"
    neg.write_text('{"controller": "drs-blf", "parameters": {"epsilon_1": -1.0}}')
    r = cli(
        "run",
        str(scn),
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(tmp_path / "o"),
        "--gains",
        str(neg),
        "--no-plots",
        "-q",
    )
    assert r.returncode == 2
    assert "component 'controller'" in r.stderr and "epsilon_1=-1.0 must be > 0" in r.stderr


@pytest.mark.parametrize(
    "content,match",
    [
        ("[1, 2]", r"expected a JSON object .*, not list"),
        ('"abc"', r"expected a JSON object .*, not str"),
        ('{"parameters": null}', r'"parameters" must be a JSON object .*, not NoneType'),
        ('{"parameters": 5}', r'"parameters" must be a JSON object .*, not int'),
        ('{"controller": ["pid"]}', r"controller \['pid'\] is not one of"),
        ("{}", r"its parameters \(none\) are not those of any controller"),
        ('{"parameters": {"Kp": 1}}', r"its parameters \(Kp\) are not those of any controller"),
        (
            '{"parameters": {"epsilon_1": true}}',
            r"drs-blf parameter epsilon_1 = True: expected a number",
        ),
        (
            '{"parameters": {"epsilon_1": "0.01"}}',
            r"drs-blf parameter epsilon_1 = '0.01': expected a number",
        ),
    ],
)
def test_every_gains_json_shape_gets_a_message(fmu_dir, tmp_path, content, match):
    scn = scenario(tmp_path, TINY.replace('["pid"]', '["drs-blf"]'), "g")
    g = tmp_path / "gains.json"
    g.write_text(content)
    r = cli(
        "run",
        str(scn),
        "--fmu-dir",
        str(fmu_dir),
        "--gains",
        str(g),
        "-q",
        "--out",
        str(tmp_path / "o"),
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert re.search(rf"--gains {re.escape(str(g))}: " + match, r.stderr), r.stderr


@pytest.mark.parametrize(
    "root",
    [
        '<ssv:ParameterSet xmlns:ssv="http://example.com/other" version="1.0" name="x"/>',
        '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"'
        ' version="2.0" name="x"/>',
        "<Something/>",
    ],
)
def test_ssv_gains_of_another_kind_are_refused(fmu_dir, tmp_path, root):
    scn = scenario(tmp_path, TINY.replace('["pid"]', '["drs-blf"]'), "g")
    g = tmp_path / "gains.ssv"
    g.write_text(root)
    r = cli("run", str(scn), "--fmu-dir", str(fmu_dir), "--gains", str(g), "-q")
    assert r.returncode == 2 and "is not an SSP 1.0 ssv:ParameterSet" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_gains_file_too_large_is_refused_before_it_is_read(fmu_dir, tmp_path):
    scn = scenario(tmp_path, TINY.replace('["pid"]', '["drs-blf"]'), "g")
    g = tmp_path / "huge.json"
    with open(g, "wb") as fh:
        fh.truncate(1024**3)  # sparse: 1 GiB that would be read whole
    r = cli("run", str(scn), "--fmu-dir", str(fmu_dir), "--gains", str(g), "-q")
    assert r.returncode == 2 and "more than a gains file's limit" in r.stderr


# --- options ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args,match",
    [
        (
            ["run", "x.ssp", "--stop-time", "inf"],
            r"argument --stop-time: 'inf': expected a positive finite number",
        ),
        (
            ["run", "x.ssp", "--stop-time", "nan"],
            r"argument --stop-time: 'nan': expected a positive finite number",
        ),
        (
            ["run", "x.ssp", "--step-size", "-1"],
            r"argument --step-size: '-1': expected a positive finite number",
        ),
        (
            ["tune", "--generations", "-1"],
            r"argument --generations: '-1': expected an integer >= 0",
        ),
        (["tune", "--workers", "0"], r"argument --workers: '0': expected a positive integer"),
        (["robustness", "--workers", "-5"], r"argument --workers: '-5': expected a positive"),
        (
            ["check", "x.toml", "--timeout", "0"],
            r"argument --timeout: '0': expected a positive number of seconds",
        ),
    ],
)
def test_bad_option_values_name_the_option(args, match):
    r = cli(*args)
    assert r.returncode == 2 and re.search(match, r.stderr), r.stderr
    assert "Traceback" not in r.stderr


def test_stop_time_of_too_many_steps_is_refused(tmp_path):
    from cosim.experiment.byo import run_ssp
    from cosim.ssp.reader import SspSystem
    from cosim.system.description import SystemDescription

    ssp = SspSystem(
        "x", tmp_path / "x.ssp", SystemDescription([], [], step_size=1e-300), duration=1e300
    )
    with pytest.raises(
        CosimError,
        match=r"a stop time of 1e\+300 s with a step of 1e-300 s "
        r"is inf steps",
    ):
        run_ssp(ssp, None, progress=False)


@pytest.mark.parametrize(
    "text,match",
    [
        (
            "extra_delay = -0.001",
            r"extra_delay = -0.001 \(a float\): expected a number of seconds >= 0",
        ),
        ("extra_delay = nan", r"extra_delay = nan \(a float\): expected a finite number"),
        (
            "extra_delay = 0.0015",
            r"extra_delay = 0.0015 \(a float\): expected a whole number of step_size = 0.001 s",
        ),
        ("extra_delay = 'x'", r"extra_delay = 'x' \(a string\): expected a number"),
        (
            "extra_delay = 0.001\n[plant]\nextra_delay = 0.002",
            r"extra_delay is given twice",
        ),
        (
            "[plant]\nv_source = 'tachometer'",
            r"\[plant\] v_source = 'tachometer' \(a string\): expected one of 'encoder', "
            r"'linear-sensor'",
        ),
        ("[plant]\nv_source = 3", r"\[plant\] v_source = 3 \(an integer\): expected one of"),
        (
            "[plant]\nx_latency = 0.0002",
            r"\[plant\] x_latency = 0.0002 \(a float\): expected a whole number",
        ),
    ],
)
def test_delay_and_sensor_values_are_refused_before_anything_runs(tmp_path, text, match):
    p = tmp_path / "d.toml"
    p.write_text("duration = 1.0\n" + text + "\n")
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)


def test_extra_delay_and_velocity_source_by_name_reach_the_plant(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text("duration = 1.0\nextra_delay = 0.002\n[plant]\nv_source = 'linear-sensor'\n")
    scn = load_scenario(p)
    assert scn.extra_delay == 0.002 and scn.plant["v_source"] == 1
    scn.set_extra_delay(0.005)
    assert scn.plant["extra_delay"] == 0.005
    with pytest.raises(ScenarioError, match=r"--extra-delay = -1.0 \(a float\)"):
        scn.set_extra_delay(-1.0)


@pytest.mark.parametrize(
    "value,match",
    [
        ("-0.001", r"--extra-delay = -0.001 \(a float\): expected a number of seconds >= 0"),
        ("nan", r"--extra-delay = nan \(a float\): expected a finite number"),
        ("0.0005", r"--extra-delay = 0.0005 \(a float\): expected a whole number of step_size"),
    ],
)
@pytest.mark.parametrize("command", ["run", "check"])
def test_bad_extra_delay_option_is_refused_before_the_run(tmp_path, command, value, match):
    r = cli(command, "scenarios/short.toml", f"--extra-delay={value}", "--out", str(tmp_path))
    assert r.returncode != 0 and re.search(match, r.stdout + r.stderr), r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    assert not list(tmp_path.glob("*.npz"))
