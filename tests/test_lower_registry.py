"""The registry's tables are updated in place, and the build reads them at call time.

A controller registered with its FMU after every module is imported
(``emla_spec.registry.register``) is in the build's list of FMUs to build
(``fmu_build.product_specs``, ``fmu_build.FMUS``, ``fmu_build.all_specs`` and what
``python build_fmu.py`` selects), and is gone from it again after
``registry.unregister``.  Nothing is built: the build command's builder is replaced by a
recorder.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest

import fmu_build
import fmu_build.build_cli
from emla_spec import registry
from emla_spec.registry import FMUS, MODELS

KEY = "lower-probe"
MODEL = "LowerProbeController"
SCRIPT = "fmu_src/lower_probe_fmu.py"


def _entries() -> tuple[registry.Controller, registry.FmuEntry]:
    ctrl = registry.Controller(
        KEY,
        "Lower probe",
        MODEL,
        core="emla_controller_fmu:PidController",
        parameters="emla_controller_fmu:PidParameters",
        gains="emla_controller_fmu:PID_GAIN_NAMES",
        limited=("Kp_x",),
    )
    fmu = registry.FmuEntry(
        MODEL,
        SCRIPT,
        ("emla_controller_fmu",),
        "controller",
        "emla_controller_fmu:PidController",
        "emla_controller_fmu:PidParameters",
        compiled=(),
    )
    return ctrl, fmu


@pytest.fixture
def probe() -> Iterator[registry.FmuEntry]:
    ctrl, fmu = _entries()
    registry.register(ctrl, fmu)
    try:
        yield fmu
    finally:
        if KEY in registry.CONTROLLER_KEYS:
            registry.unregister(KEY)


def _built_names(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> list[str]:
    """The stems ``build_fmu.py`` (no names) would build, with a recorder as builder."""
    built: list[str] = []

    def record(spec: fmu_build.FmuSpec, dest: object, bridge: object) -> Path:
        built.append(spec.name)
        return tmp_path / f"{spec.name}.fmu"

    monkeypatch.setattr(fmu_build.build_cli, "build_spec", record)
    monkeypatch.setattr(
        fmu_build.build_cli,
        "bridge_binary",
        lambda kind: SimpleNamespace(kind="stock", path=tmp_path / "binary"),
    )
    assert fmu_build.build_cli.main(["--dest", str(tmp_path)]) == 0
    return built


def test_tables_are_lists_updated_in_place(probe: registry.FmuEntry) -> None:
    # the names imported before the registration are the registry's own lists
    assert isinstance(registry.FMUS, list) and isinstance(registry.MODELS, list)
    assert FMUS is registry.FMUS and MODELS is registry.MODELS
    assert FMUS[-1] == probe and MODELS[-1] == MODEL
    assert registry.fmu(MODEL) == probe
    registry.unregister(KEY)
    assert probe not in FMUS and MODEL not in MODELS
    assert FMUS is registry.FMUS and MODELS is registry.MODELS
    assert MODELS == [e.model for e in FMUS]


def test_a_later_registration_is_built(
    probe: registry.FmuEntry, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    stem = Path(SCRIPT).stem
    spec = fmu_build.FmuSpec(SCRIPT, packages=probe.packages, compiled=probe.compiled)
    assert fmu_build.product_specs()[-1] == spec
    assert spec in fmu_build.FMUS and fmu_build.FMUS[-1] == spec
    assert len(fmu_build.FMUS) == len(registry.FMUS)
    assert stem in [s.name for s in fmu_build.all_specs()]
    assert _built_names(monkeypatch, tmp_path) == [Path(e.script).stem for e in registry.FMUS]
    assert _built_names(monkeypatch, tmp_path)[-1] == stem

    registry.unregister(KEY)
    assert spec not in fmu_build.product_specs() and spec not in fmu_build.FMUS
    assert stem not in [s.name for s in fmu_build.all_specs()]
    assert stem not in _built_names(monkeypatch, tmp_path)


def test_unregister_keeps_the_product_fmus() -> None:
    before = list(registry.FMUS)
    ctrl, _ = _entries()
    # a controller sharing a product FMU: unregistering it leaves that FMU alone
    shared = registry.Controller(
        KEY, ctrl.label, "PidController", ctrl.core, ctrl.parameters, ctrl.gains, ctrl.limited
    )
    registry.register(shared)
    try:
        assert registry.FMUS == before
    finally:
        registry.unregister(KEY)
    assert registry.FMUS == before
    assert [s.name for s in fmu_build.FMUS] == [Path(e.script).stem for e in before]
