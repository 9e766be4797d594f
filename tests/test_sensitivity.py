"""``emla-cosim sensitivity``: factors, ranges and what a bad one gets; a small study run."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.studies import sensitivity as S

REPO = Path(__file__).resolve().parents[1]


def cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args], cwd=REPO, capture_output=True, text=True
    )


def test_each_factor_sets_the_plant_values_it_names():
    nominal = S._defaults()
    fr = S.factor("friction").values(3.0, nominal)
    assert fr == {
        "F_coulomb": 3 * nominal["F_coulomb"],
        "F_static": 3 * nominal["F_static"],
        "b_visc": 3 * nominal["b_visc"],
    }
    k = S.factor("k_screw").values(1.0e8, nominal)
    assert k["compliance"] is True and k["k_screw"] == 1.0e8
    # the damping keeps its ratio: d ~ sqrt(k)
    assert k["d_screw"] == pytest.approx(nominal["d_screw"] * math.sqrt(1 / 3))
    assert S.factor("extra_delay").values(0.001, nominal) == {"extra_delay": 0.001}


@pytest.mark.parametrize(
    "text,match",
    [
        ("friction=2:0.5", r"friction=2.0:0.5: inverted or empty"),
        ("eta_back=0.5:1.5", r"eta_back=0.5:1.5: 1.5 is outside the parameter's declared bounds"),
        ("lead=-0.01:0.01", r"lead=-0.01:0.01: -0.01 is outside"),
        ("friction=nan:2", r"friction: low = nan is not a finite number"),
        ("friction", r"expected NAME=LOW:HIGH"),
        ("gravity=1:2", r"unknown factor 'gravity'"),
    ],
)
def test_a_bad_range_is_refused_naming_the_value(text, match):
    with pytest.raises(S.SensitivityError, match=match):
        name, lo, hi = S.parse_range(text)
        S.with_range(S.factor(name), lo, hi)


def test_bad_input_stops_the_command_before_any_run(tmp_path):
    r = cli(
        "sensitivity", "scenarios/short.toml", "--range", "friction=3:1", "--out", str(tmp_path)
    )
    assert r.returncode == 2 and "inverted or empty" in r.stderr and "Traceback" not in r.stderr
    r = cli("sensitivity", "scenarios/short.toml", "--delays", "0,0.0005", "--out", str(tmp_path))
    assert r.returncode == 2 and re.search(r"--delays = 0.0005 .*whole number", r.stderr), r.stderr
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_a_small_study_gives_the_changes_the_table_and_a_chart(tmp_path):
    r = cli(
        "sensitivity",
        "scenarios/short.toml",
        "--controller",
        "pid",
        "--factors",
        "friction",
        "--range",
        "friction=0.5:2",
        "--delays",
        "0,0.001",
        "--workers",
        "1",
        "--out",
        str(tmp_path),
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "sensitivity 4/4" in r.stdout  # the progress line: nominal, two ends, one delay
    doc = json.loads((tmp_path / "sensitivity.json").read_text())
    res = doc["results"]["pid"]
    nom = res[""]["nominal"]["position_error_loaded"]
    lo = res["friction"]["low"]["position_error_loaded"]
    hi = res["friction"]["high"]["position_error_loaded"]
    # more friction, more loaded position error (the PID's integral works against it)
    assert lo < nom < hi
    ch = S.changes(doc, "position_error_loaded")["pid"]["friction"]
    assert ch == (pytest.approx((lo - nom) / nom), pytest.approx((hi - nom) / nom))
    assert (tmp_path / "tornado_position_error_loaded.png").stat().st_size > 5000
    table = (tmp_path / "delays.md").read_text()
    assert "+1 ms" in table and "constraint events" in table


def test_backlash_is_a_factor_with_the_two_mass_model_on():
    nominal = S._defaults()
    f = S.factor("backlash")
    assert f.values(5.0e-5, nominal) == {"backlash": 5.0e-5, "compliance": True}
    # the plant refuses play without compliance; both ends of the range are valid plants
    assert S.with_range(f, 1.0e-6, 1.0e-4).high == 1.0e-4
    with pytest.raises(S.SensitivityError, match=r"backlash=-1e-06:1e-05: -1e-06 is outside"):
        S.with_range(f, -1.0e-6, 1.0e-5)


def _pid_study(reuse=None, factors=("friction",), lines=None):
    fs = [S.with_range(S.factor("friction"), 0.5, 2.0) if n == "friction" else S.factor(n)
          for n in factors]  # fmt: skip
    return S.run_sensitivity(
        REPO / "scenarios/short.toml",
        interface="voltage",
        controllers=["pid"],
        factors=fs,
        delays=(0.0, 0.001),
        progress=None if lines is None else lines.append,
        reuse=reuse,
    )


def test_reuse_takes_an_earlier_point_only_where_the_nominal_run_is_unchanged(tmp_path):
    first = _pid_study()
    S.write_outputs(first, tmp_path)
    earlier = S.load_study(tmp_path / "sensitivity.json", REPO / "scenarios/short.toml", "voltage")
    lines: list[str] = []
    again = _pid_study(reuse=earlier, factors=("friction", "eta_drive"), lines=lines)
    res = again["results"]["pid"]
    # friction and the delay point come from the file, eta_drive (new) is run
    assert res["friction"]["low"]["reused"] and res["delay"]["0.001"]["reused"]
    assert "reused" not in res["eta_drive"]["high"] and "reused" not in res[""]["nominal"]
    assert sum("(reused)" in line for line in lines) == 3 and len(lines) == 6
    for end in ("low", "high"):
        kept = {k: v for k, v in res["friction"][end].items() if k not in ("reused", "wall_s")}
        assert kept == {k: v for k, v in earlier["results"]["pid"]["friction"][end].items()
                        if k != "wall_s"}  # fmt: skip
    # a changed range, or a nominal figure that the loop no longer gives: run again
    moved = json.loads(json.dumps(earlier))
    moved["factors"][0]["high"] = 3.0
    assert not _pid_study(reuse=moved)["results"]["pid"]["friction"]["high"].get("reused")
    stale = json.loads(json.dumps(earlier))
    stale["results"]["pid"][""]["nominal"]["position_error_loaded"] *= 1.000001
    res = _pid_study(reuse=stale)["results"]["pid"]
    assert not any(m.get("reused") for by in res.values() for m in by.values())


def test_a_bad_reuse_file_is_refused_before_any_run(tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text("{not json")
    r = cli(
        "sensitivity", "scenarios/short.toml", "--reuse", str(bad), "--out", str(tmp_path / "o")
    )
    assert r.returncode == 2 and "--reuse" in r.stderr and "not a sensitivity study" in r.stderr
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"scenario": "scenarios/paper.toml", "interface": "torque",
                                 "factors": [], "results": {}}))  # fmt: skip
    r = cli(
        "sensitivity", "scenarios/short.toml", "--reuse", str(other), "--out", str(tmp_path / "o")
    )
    assert r.returncode == 2 and "not of scenarios/short.toml" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())
