"""The FMI 3.0 variants of the six FMUs (docs/fmi3.md): built with pythonfmu3 from the FMI
2.0 FMUs' classes and tables, validated by fmpy, and the closed loop through them bit for
bit the FMI 2.0 run (and the master's) in both interfaces."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers_fmi3 import build_fmi3, run_loop

pytest.importorskip("pythonfmu3")

import fmu_build  # noqa: E402
from fmu_build import builder3 as F3  # noqa: E402
from fmu_build.specs import FmuBuildError  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHORT = REPO / "scenarios" / "short.toml"


@pytest.fixture(scope="module")
def fmu3_dir(tmp_path_factory):
    return build_fmi3(tmp_path_factory.mktemp("fmus3"))


def _md(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


def _variables(root: ET.Element) -> dict[str, ET.Element]:
    return {e.get("name"): e for e in root.find("ModelVariables")}  # type: ignore[misc, union-attr]


def test_six_fmi3_fmus_validate_and_carry_what_the_fmi2_ones_do(fmu_dir, fmu3_dir):
    from fmpy.validation import validate_fmu

    fmus = sorted(fmu3_dir.glob("*.fmu"))
    assert len(fmus) == len(fmu_build.FMUS) == 6
    for fmu3 in fmus:
        assert validate_fmu(str(fmu3)) == [], fmu3.name
        md2, md3 = _md(fmu_dir / fmu3.name), _md(fmu3)
        assert md3.get("fmiVersion") == "3.0"
        for key in ("modelName", "description", "author", "version"):
            assert md3.get(key) == md2.get(key), key
        assert md3.find("DefaultExperiment").attrib == md2.find("DefaultExperiment").attrib
        units2 = {u.get("name"): u.find("BaseUnit").attrib for u in md2.iter("Unit")}
        units3 = {u.get("name"): u.find("BaseUnit").attrib for u in md3.iter("Unit")}
        assert units3 == {**units2, "s": {"s": "1"}}
        v2, v3 = _variables(md2), _variables(md3)
        time = v3.pop("time")
        assert time.get("causality") == "independent" and time.get("start") is None
        assert int(time.get("valueReference")) == len(v2)  # after the FMI 2.0 variables
        assert set(v3) == set(v2)
        for name, sv in v2.items():
            e, typ = v3[name], sv[0]
            assert e.get("valueReference") == sv.get("valueReference"), name
            assert e.get("description") == sv.get("description"), name
            assert e.tag == {"Real": "Float64", "Integer": "Int32"}.get(typ.tag, typ.tag)
            for key in ("unit", "min", "max"):
                assert e.get(key) == typ.get(key), (name, key)
            start = e.find("Start").get("value") if e.tag == "String" else e.get("start")
            assert start == typ.get("start"), name
        cs = md3.find("CoSimulation")
        assert cs.get("canHandleVariableCommunicationStepSize") == "false"
        assert cs.get("canGetAndSetFMUState") == "true"
        with zipfile.ZipFile(fmu3) as zf:
            names = set(zf.namelist())
            page = zf.read("documentation/index.html").decode()
        assert f"binaries/{F3.PLATFORM3}/{fmu3.stem}.so" in names
        assert not any(n.startswith("sources/") for n in names)
        assert "FMI 3.0 co-simulation" in page and md3.get("instantiationToken") in page


def test_fmi2_fmus_do_not_carry_the_fmi3_front(fmu_dir):
    for fmu in fmu_dir.glob("*.fmu"):
        with zipfile.ZipFile(fmu) as zf:
            assert "resources/fmu_src/fmi3.py" not in zf.namelist()


def test_an_fmi2_and_an_fmi3_fmu_in_one_process(fmu_dir, fmu3_dir, tmp_path):
    """A fresh process imports ``fmu_src`` from the FMI 2.0 FMU's resources (which have no
    fmi3.py); the FMI 3.0 FMU then finds its front in its own (use_bundled_packages)."""
    script = (
        "import sys\n"
        "from fmpy import simulate_fmu\n"
        "r2 = simulate_fmu(sys.argv[1], stop_time=0.05)\n"
        "r3 = simulate_fmu(sys.argv[2], stop_time=0.05)\n"
        "assert (r2['x_true'] == r3['x_true']).all() and len(r3) == 51\n"
        "print(sys.modules['fmu_src'].__file__, sys.modules['fmu_src.fmi3'].__file__)\n"
    )
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            script,
            str(fmu_dir / "EmlaPlant.fmu"),
            str(fmu3_dir / "EmlaPlant.fmu"),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    first, front = r.stdout.split()[-2:]
    assert "resources" in first and front.endswith("resources/fmu_src/fmi3.py")


def test_fmi3_build_is_reproducible(fmu3_dir, tmp_path):
    spec = next(s for s in fmu_build.FMUS if "plant" in s.script)
    again = F3.build_fmu3(spec, tmp_path, F3.fmi3_binary().read())
    assert again.read_bytes() == (fmu3_dir / again.name).read_bytes()


def _system(fmu_dir, controller, interface):
    from cosim.experiment.scenario import load_scenario

    return load_scenario(SHORT, interface=interface).system(fmu_dir, controller)


@pytest.mark.parametrize("interface", ["voltage", "torque"])
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_closed_loop_through_fmi3_equals_fmi2_and_the_master(
    fmu_dir, fmu3_dir, controller, interface
):
    """2 s of the short scenario: every output of every FMU equal bit for bit."""
    from cosim.engine.master import Master

    system = _system(fmu_dir, controller, interface)
    messages: list = []
    r2 = run_loop(system, fmu_dir, 2.0)
    r3 = run_loop(system, fmu3_dir, 2.0, messages)
    assert r2.keys() == r3.keys()
    for key in r2:
        np.testing.assert_array_equal(r3[key], r2[key], err_msg=key)
    assert not [m for m in messages if m[1] > 1], messages  # no Discard, Error or Fatal
    with Master(system, record=["plant.x_true", "controller.u_q", "controller.e_1"]) as m:
        rec = m.run(2.0)
    for key in ("plant.x_true", "controller.u_q", "controller.e_1"):
        np.testing.assert_array_equal(np.asarray(rec[key]), r2[key][:-1], err_msg=key)


@pytest.mark.slow
@pytest.mark.parametrize("interface", ["voltage", "torque"])
def test_whole_short_scenario_through_fmi3_equals_fmi2(fmu_dir, fmu3_dir, interface):
    """The whole 20 s of scenarios/short.toml (the load steps in at 10 s)."""
    system = _system(fmu_dir, "drs-blf", interface)
    r2 = run_loop(system, fmu_dir, 20.0)
    r3 = run_loop(system, fmu3_dir, 20.0)
    for key in r2:
        np.testing.assert_array_equal(r3[key], r2[key], err_msg=key)
    assert abs(r3["plant.x_true"][-1] - 0.25) < 0.01  # it got there


# --- bad input ---------------------------------------------------------------------------
def test_unknown_fmi_version_is_an_error_naming_it(capsys):
    with pytest.raises(SystemExit) as exc:
        fmu_build.main(["--fmi", "4"])
    assert exc.value.code == 2
    assert "unknown FMI version '4'" in capsys.readouterr().err
    from cosim.cli import main as cli_main

    assert cli_main(["build", "--fmi", "2,x"]) != 0
    assert "unknown FMI version 'x'" in capsys.readouterr().err


def test_a_failed_fmi3_build_leaves_no_fmu(tmp_path, monkeypatch):
    monkeypatch.setattr(F3, "validate", lambda fmu: ["forced problem"])
    spec = next(iter(fmu_build.FMUS))
    with pytest.raises(FmuBuildError, match="forced problem"):
        F3.build_fmu3(spec, tmp_path, None)
    assert list(tmp_path.iterdir()) == []
    rc = fmu_build.main(["--fmi", "3", "--dest3", str(tmp_path)])
    assert rc == 2 and list(tmp_path.iterdir()) == []
