"""FMU build infrastructure on the lag test FMU (tests/fixtures/lag_fmu.py): the variable
table's rules (fmu_src.vartable), the build (build_fmu.py) and its post-processed
modelDescription.xml."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile

import pytest
from helpers_lag import LAG_SCRIPT, REPO, T0

import fmu_build
from fmu_src.registration import check_communication_point
from fmu_src.vartable import UNITS, TableError, Var, validate_table

# --- vartable --------------------------------------------------------------------------


def test_var_validation_rules():
    with pytest.raises(TableError, match="description"):
        Var("a", "input", "continuous", start=0.0, description="")
    with pytest.raises(TableError, match="outside"):
        Var("a", "parameter", "fixed", start=5.0, min=0.0, max=1.0, description="x")
    with pytest.raises(TableError, match="unit"):
        Var("a", "parameter", "fixed", start=1.0, unit="furlong", description="x")
    with pytest.raises(TableError, match="start value is required"):
        Var("a", "parameter", "fixed", description="x")
    with pytest.raises(TableError, match="calculated"):
        Var("a", "output", "continuous", start=1.0, initial="calculated", description="x")
    with pytest.raises(TableError, match="continuous"):
        Var("n", "input", "continuous", type="Integer", start=0, description="x")
    ok = Var("a", "input", "continuous", start=0.0, unit="N.m", description="x")
    dup = validate_table([ok, ok])
    assert any("duplicate" in p for p in dup)
    bad_dep = Var("y", "output", "continuous", description="y", depends_on=("nope",))
    assert any("unknown variable" in p for p in validate_table([ok, bad_dep]))


def test_unit_table_complete():
    required = (
        "m m/s m/s2 m/s3 A V N N.m rad rad/s Ohm H Wb kg kg.m2 N.m.s/rad N.s/m N/m s 1 Hz W J"
    )
    for unit in required.split():
        assert unit in UNITS, unit
    assert UNITS["V"] == {"kg": 1, "m": 2, "s": -3, "A": -1}
    assert UNITS["N.m.s/rad"] == {"kg": 1, "m": 2, "s": -1, "rad": -1}
    assert UNITS["1"] == {}


def test_check_communication_point():
    assert check_communication_point(0.0, 0.001, 0.0) is None
    assert check_communication_point(1000.0, 1000.001 - 1000.0, 1000.0) is None
    assert "communicationStepSize=0.002" in check_communication_point(0.0, 0.002, 0.0)
    assert "gap" in check_communication_point(0.003, 0.001, 0.002)
    assert check_communication_point(0.0, float("nan"), None) is not None


def test_vartable_import_is_cheap():
    code = "import sys, fmu_src.vartable; print('pythonfmu' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"


# --- build + modelDescription.xml ---------------------------------------------------


def test_fmpy_validate_reports_no_problems(lag_fmu):
    assert fmu_build.validate(lag_fmu) == []
    r = subprocess.run(
        [sys.executable, "-m", "fmpy", "validate", str(lag_fmu)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "No problems found" in r.stdout


def test_model_description_post_processing(lag_fmu):
    with zipfile.ZipFile(lag_fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
        names = z.namelist()
    assert "resources/fmu_src/vartable.py" in names
    assert "binaries/linux64/LagFmu.so" in names

    cs = root.find("CoSimulation").attrib
    assert cs["canHandleVariableCommunicationStepSize"] == "false"
    assert cs["canGetAndSetFMUstate"] == "true"
    assert cs["canSerializeFMUstate"] == "true"
    assert cs["needsExecutionTool"] == "true"

    units = {u.get("name"): u.find("BaseUnit").attrib for u in root.iter("Unit")}
    assert units == {"1": {}, "s": {"s": "1"}}

    svs = {sv.get("name"): sv for sv in root.find("ModelVariables")}
    assert list(svs) == ["u", "y", "T", "K"]
    for sv in svs.values():
        assert sv.get("description")
        assert sv.find("Real").get("unit") in units
    t = svs["T"].find("Real").attrib
    assert (t["unit"], float(t["min"]), float(t["max"]), float(t["start"])) == ("s", 1e-6, 1e3, T0)

    de = root.find("DefaultExperiment").attrib
    assert float(de["startTime"]) == 0.0 and float(de["stepSize"]) == 0.001

    ms = root.find("ModelStructure")
    outs = [u.attrib for u in ms.find("Outputs")]
    inits = [u.attrib for u in ms.find("InitialUnknowns")]
    assert outs == [{"index": "2", "dependencies": ""}]
    assert inits == [{"index": "2", "dependencies": ""}]
    # schema order of the top-level elements
    tags = [c.tag for c in root]
    assert tags == [
        "CoSimulation",
        "UnitDefinitions",
        "LogCategories",
        "DefaultExperiment",
        "ModelVariables",
        "ModelStructure",
    ]


def test_postprocess_rejects_table_mismatch(lag_fmu):
    with zipfile.ZipFile(lag_fmu) as z:
        xml = z.read("modelDescription.xml")
    extra = Var("z", "local", "continuous", start=0.0, description="not in the FMU")
    table = fmu_build.load_table(LAG_SCRIPT)
    with pytest.raises(fmu_build.FmuBuildError, match="not registered"):
        fmu_build.postprocess_model_description(xml, table + (extra,))
    # post-processing is idempotent on its own output
    again = fmu_build.postprocess_model_description(xml, table)
    assert again == fmu_build.postprocess_model_description(again, table)


def test_fmu_list_builds_into_dest(tmp_path):
    names = [s.name for s in fmu_build.all_specs()]
    assert "lag_fmu" in names and len(set(names)) == len(names)
    assert "lag_fmu" not in [s.name for s in fmu_build.FMUS]  # a test FMU, built by name
    r = subprocess.run(
        [sys.executable, str(REPO / "build_fmu.py"), "--dest", str(tmp_path), "lag_fmu"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "LagFmu.fmu").is_file()
