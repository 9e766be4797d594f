"""Shared code of the master's tests (test_master_*.py): the short scenario's system."""

from __future__ import annotations

from pathlib import Path

from cosim.experiment.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


def _system(fmu_dir, **kw):
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    return scn.system(fmu_dir, kw.pop("controller", "pid"))
