"""The barrier at work: `emla-cosim check scenarios/safety.toml` holds the DRS-BLF to its
safety criterion under a tight rho_1 and a load step; the PID's figures are reported."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SAFETY = REPO / "cosim" / "scenarios" / "safety.toml"


def check(*args):
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", "check", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
    )


@pytest.mark.slow
def test_check_safety_holds_the_drs_blf_to_its_bounds_with_the_barrier_active(fmu_dir, tmp_path):
    # --full-precision: the control law is recomputed from the recording below (1e-12);
    # --deflate: check's recordings deflated as run's are
    r = check(
        str(SAFETY), "--fmu-dir", str(fmu_dir), "--out", str(tmp_path), "--full-precision",
        "--deflate",
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    import zipfile

    with zipfile.ZipFile(tmp_path / "safety_drs-blf.npz") as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_DEFLATED}
    assert "PASS" in r.stdout and "[DRS-BLF] (8 criteria)" in r.stdout
    m = json.loads((tmp_path / "safety_metrics.json").read_text())
    drs = m["drs-blf"]["metrics"]
    assert drs["constraint_events"] == 0 and drs["constraint_events_reported"] == 0
    assert all(drs[f"peak_e{j}_over_rho{j}"] < 1.0 for j in (1, 2, 3, 4))
    # the barrier is what keeps the position: most of the position command is its term
    assert drs["barrier_share_1"] > 0.5
    # the split the share is made of is the controller's own u1: in the drive's timing the
    # command of row k is computed from the samples of row k-1, e_2 = (v - v_ref) - u1
    from cosim.experiment.runner import paper_parameters
    from cosim.experiment.scenario import load_scenario
    from cosim.results import metrics as M
    from cosim.results.recording import Recording

    rec = Recording.load(tmp_path / "safety_drs-blf.npz")
    p = paper_parameters(load_scenario(SAFETY))
    eps, bar = M.barrier_terms(
        rec["e_1"],
        M.theta_used(rec, 1, p["theta0_1"]),
        rho=p["rho_1"],
        epsilon=p["epsilon_1"],
        zeta=p["zeta_1"],
        margin=p["barrier_margin"],
    )
    u1 = (rec["v"] - rec["v_ref"])[:-1] - rec["e_2"][1:]
    # from the third row on (the first two commands come from the initialization)
    np.testing.assert_allclose(u1[1:], -(eps + bar)[2:], rtol=0, atol=1e-12)
    pid = m["pid"]["metrics"]
    print(
        f"\nsafety.toml, PID (reported, not asserted): constraint events "
        f"{pid['constraint_events']}, peak |e1|/rho1 {pid['peak_e1_over_rho1']:.3g}"
    )
    assert m["pid"]["failed_criteria"] == []  # no criterion is set for the PID
    # DRS-BLF-I (ours: the DRS-BLF plus an integral) with the DRS-BLF's parameters, held to
    # the same criterion: no constraint event, every peak inside its bound
    assert "PASS" in r.stdout and "[DRS-BLF-I] (8 criteria)" in r.stdout
    blfi = m["drs-blf-i"]["metrics"]
    assert m["drs-blf-i"]["failed_criteria"] == []
    assert blfi["constraint_events"] == 0 and blfi["constraint_events_reported"] == 0
    assert all(blfi[f"peak_e{j}_over_rho{j}"] < 1.0 for j in (1, 2, 3, 4))


@pytest.mark.slow
def test_check_safety_fails_when_the_barrier_gain_ignores_the_tight_bound(fmu_dir, tmp_path):
    """zeta_1 as tuned for rho_1 = 10 mm (2.5e-4): a barrier gain zeta_1 / rho_1^2 of
    1560 /s at rho_1 = 0.4 mm; the loop leaves its bounds and the check fails."""
    text = SAFETY.read_text().replace("zeta_1 = 3.2e-6", "zeta_1 = 2.5e-4")
    assert "zeta_1 = 2.5e-4" in text
    scn = tmp_path / "safety_bad.toml"
    scn.write_text(text.replace('file = "../params/', f'file = "{SAFETY.parent}/../params/'))
    r = check(str(scn), "--fmu-dir", str(fmu_dir))
    assert r.returncode == 1
    assert "FAIL" in r.stdout and "constraint_events" in r.stdout
