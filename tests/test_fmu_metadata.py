"""FMU metadata (docs/fmi-build.md): units of the gains and their definitions, bounds that
say what the validation checks, discrete variability of sampled outputs, the
DefaultExperiment, reproducible builds with a GUID from the content, and the
documentation inside each FMU."""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import fields

import pytest

import fmu_build
from emla_controller_fmu import DrsBlfParameters, PidParameters
from emla_controller_fmu.drs_blf import _GAIN_UNIT, _RHO_UNIT
from emla_spec.registry import MODELS
from fmu_build.model_description import ZIP_DATE, content_guid
from fmu_src.vartable import UNITS
from plant_model import EmlaParameters


def _md(fmu) -> ET.Element:
    with zipfile.ZipFile(fmu) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


def _dims(*factors) -> dict:
    """SI exponents of a product of (unit, power) factors."""
    out: dict[str, int] = {}
    for unit, power in factors:
        for base, e in UNITS[unit].items():
            out[base] = out.get(base, 0) + power * e
    return {k: e for k, e in out.items() if e}


#: command of DRS-BLF subsystem j (u_1 is a velocity correction, u_2 a torque)
_COMMAND_UNIT = {1: "m/s", 2: "N.m", 3: "V", 4: "V"}


@pytest.mark.parametrize("j", (1, 2, 3, 4))
def test_drs_blf_gain_units_follow_from_the_law(j):
    """u_j = -(eps_j e_j + zeta_j theta_j phi_j)/2, phi_j = e_j/(rho_j^2 - e_j^2),
    d theta_j/dt = -beta_j kappa_j theta_j + zeta_j beta_j phi_j^2/2, theta_j
    dimensionless: every term has the unit of its left-hand side."""
    e, u = _RHO_UNIT[j], _COMMAND_UNIT[j]
    g = {k: _GAIN_UNIT[k][j] for k in _GAIN_UNIT}
    assert _dims((g["epsilon"], 1), (e, 1)) == _dims((u, 1))
    assert _dims((g["zeta"], 1), (e, -1)) == _dims((u, 1))  # phi_j in 1/e_j
    assert _dims((g["beta"], 1), (g["kappa"], 1)) == _dims(("1/s", 1))
    assert _dims((g["zeta"], 1), (g["beta"], 1), (e, -2)) == _dims(("1/s", 1))
    for kind in ("epsilon", "zeta", "beta", "kappa"):
        assert DrsBlfParameters.__dataclass_fields__[f"{kind}_{j}"].metadata["unit"] == g[kind]


def test_every_unit_is_defined_in_the_model_description(fmu_dir):
    for model in MODELS:
        root = _md(fmu_dir / f"{model}.fmu")
        defined = {
            u.get("name"): u.find("BaseUnit").attrib
            for u in root.find("UnitDefinitions").findall("Unit")
        }
        used = {sv[0].get("unit") for sv in root.iter("ScalarVariable")} - {None}
        assert used == set(defined), model
        for unit, base in defined.items():
            assert {k: int(v) for k, v in base.items()} == UNITS[unit], (model, unit)
    drs = _md(fmu_dir / "DrsBlfController.fmu")
    units = {sv.get("name"): sv[0].get("unit") for sv in drs.iter("ScalarVariable")}
    assert (units["epsilon_1"], units["epsilon_2"], units["epsilon_3"]) == ("1/s", "N.s", "Ohm")
    assert (units["zeta_2"], units["beta_2"], units["kappa_2"]) == ("N.m2/s", "1/(kg.m)", "N.s")


@pytest.mark.parametrize("cls", (EmlaParameters, DrsBlfParameters, PidParameters))
def test_declared_min_and_max_are_exactly_what_the_validation_accepts(cls):
    """FMI min/max are inclusive: the declared bound is accepted, the next double beyond
    it is refused (a "> 0" parameter declares min=5e-324, not 0)."""
    checked = 0
    for f in fields(cls):
        meta = f.metadata
        if isinstance(f.default, bool) or f.name == "step_size":
            continue
        for key, outward in (("min", -math.inf), ("max", math.inf)):
            bound = meta.get(key)
            if bound is None:
                continue
            if isinstance(f.default, int):
                inside, outside = bound, bound + (1 if key == "max" else -1)
            else:
                inside, outside = float(bound), math.nextafter(float(bound), outward)
            try:
                cls(**{f.name: inside})
            except ValueError as exc:  # only a relation to another field may refuse it
                assert re.search(r"must be [<>]=? \w+=|needs \w+ = true", str(exc)), exc
            with pytest.raises(ValueError, match=rf"parameter {f.name}="):
                cls(**{f.name: outside})
            checked += 1
        if meta["bounds"] in ("> 0", ">= 0, > 0", "(0, 1]", "(0, 1)"):
            assert meta["min"] == 5e-324, f.name
    assert checked > 5


def test_sampled_outputs_are_discrete_and_physical_ones_continuous(fmu_dir):
    for model in ("DrsBlfController", "PidController"):
        root = _md(fmu_dir / f"{model}.fmu")
        outs = [sv for sv in root.iter("ScalarVariable") if sv.get("causality") == "output"]
        assert outs and all(sv.get("variability") == "discrete" for sv in outs), model
    plant = {
        sv.get("name"): sv.get("variability")
        for sv in _md(fmu_dir / "EmlaPlant.fmu").iter("ScalarVariable")
    }
    assert [plant[n] for n in ("x", "v", "i_q", "i_d")] == ["discrete"] * 4
    assert [plant[n] for n in ("x_true", "v_true", "tau_m", "omega_m")] == ["continuous"] * 4


def test_default_experiment_has_start_stop_and_step(fmu_dir):
    for model in MODELS:
        de = _md(fmu_dir / f"{model}.fmu").find("DefaultExperiment")
        assert {k: float(v) for k, v in de.attrib.items()} == {
            "startTime": 0.0,
            "stopTime": 1.0,
            "stepSize": 0.001,
        }, model


def test_builds_are_byte_identical_and_the_guid_comes_from_the_content(fmu_dir, tmp_path):
    again = tmp_path / "again"
    for spec in fmu_build.FMUS:
        fmu_build.build_spec(spec, again)
    guids = set()
    for model in MODELS:
        a, b = fmu_dir / f"{model}.fmu", again / f"{model}.fmu"
        assert a.read_bytes() == b.read_bytes(), model
        with zipfile.ZipFile(a) as zf:
            infos = zf.infolist()
            assert infos[0].filename == "modelDescription.xml"
            assert [i.filename for i in infos[1:]] == sorted(i.filename for i in infos[1:])
            assert all(i.date_time == ZIP_DATE for i in infos)
            assert all((i.external_attr >> 16) & 0o777 == 0o644 for i in infos)
            md = zf.read("modelDescription.xml")
            members = {i.filename: zf.read(i) for i in infos[1:]}
        root = ET.fromstring(md)
        assert root.get("generationDateAndTime") is None
        assert root.get("guid") == content_guid(md, members)
        guids.add(root.get("guid"))
        # any change of a source changes the GUID
        name = next(n for n in members if n.endswith("_fmu.py"))
        changed = dict(members, **{name: members[name] + b"\n"})
        assert content_guid(md, changed) != root.get("guid")
    assert len(guids) == len(MODELS)


def test_each_fmu_carries_its_documentation(fmu_dir):
    for model in MODELS:
        with zipfile.ZipFile(fmu_dir / f"{model}.fmu") as zf:
            page = zf.read("documentation/index.html").decode("utf-8")
            root = ET.fromstring(zf.read("modelDescription.xml"))
        assert f"<h1>{model}</h1>" in page
        assert root.get("guid") in page
        for sv in root.iter("ScalarVariable"):
            assert f"<td><code>{sv.get('name')}</code></td>" in page, (model, sv.get("name"))
        assert "libpython" in page and "GLIBCXX_3.4.30" in page
