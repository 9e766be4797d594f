"""DRS-BLF-I (ours): the DRS-BLF law plus an anti-windup integral in subsystem 2.

The static offset e1 = -tau_L / (K1 K2) of the paper's law under a constant load, and its
removal by the integral, in the direct closed loop; anti-windup; bad parameters; its
linearised loop; the FMU against the core and in the FMU closed loop."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from cosim.design.boxes import default_bounds, margin_ok
from cosim.design.drs_blf_i_design import design as drs_blf_i_design
from cosim.design.stability import is_stable, margins
from cosim.engine.direct_loop import run_direct
from emla_controller_fmu import (
    DRS_BLF_I_GAIN_NAMES,
    GAIN_NAMES,
    DrsBlfController,
    DrsBlfIController,
    DrsBlfIParameters,
    DrsBlfParameters,
)
from plant_model import EmlaParameters, EmlaPlant
from plant_model.load import LoadProfile

H = 1e-3
X_HOLD = 0.05
LOAD = 25e3  # N, the paper's load


class Hold:
    """The reference holds the rod at X_HOLD."""

    def evaluate(self, t):
        return (X_HOLD, 0.0, 0.0)


def _held_under_load(ctrl, F, *, plant=None, duration=12.0):
    """The rod held at X_HOLD, the load F ramped in over 0.5-1 s, then constant."""
    plant = EmlaPlant(plant or EmlaParameters().ideal(), x0=X_HOLD)
    load = LoadProfile([(0.0, 0.0), (0.5, 0.0), (1.0, F)])
    return run_direct(Hold(), ctrl, plant, load, duration)


@pytest.mark.parametrize("F", [LOAD, -LOAD])
def test_the_integral_removes_the_static_offset_of_the_paper_law(F):
    """DRS-BLF: e1 settles at -tau/(K1 K2) (tau its steady torque command, K_j = eps_j / 2:
    the barrier terms add < 1 % at these errors), between the load's hold torques;
    DRS-BLF-I: the offset goes to under 1 % of it, with no constraint event."""
    P = EmlaParameters().ideal()
    blf = _held_under_load(DrsBlfController(), F)
    p = DrsBlfParameters()
    K1K2 = p.epsilon_1 / 2 * p.epsilon_2 / 2
    tau = float(np.mean(blf["tau_ref"][-2000:]))
    e1 = float(np.mean(blf["e_1"][-2000:]))
    assert e1 == pytest.approx(-tau / K1K2, rel=0.02)
    lo, hi = P.hold_torque_backdriving(abs(F)), P.hold_torque_driving(abs(F))
    assert lo / K1K2 * 0.98 <= abs(e1) <= hi / K1K2 * 1.02  # 0.74..1.02 mm
    assert abs(e1) > 5e-4 and math.copysign(1.0, e1) == -math.copysign(1.0, F)

    blfi = _held_under_load(DrsBlfIController(), F)
    e1_i = blfi["e_1"][-2000:]
    assert np.max(np.abs(e1_i)) < 0.01 * abs(e1)
    assert blfi["constraint_events"][-1] == 0 and blf["constraint_events"][-1] == 0
    # the integral carries the load: its torque is the steady command
    assert blfi["tau_ref"][-1] == pytest.approx(F / abs(F) * hi, rel=0.05)


def test_the_offset_is_removed_on_the_full_plant_too():
    """Stiction, encoder quantisation, noise: the rod sticks within a few quanta."""
    blf = _held_under_load(DrsBlfController(), LOAD, plant=EmlaParameters())
    blfi = _held_under_load(DrsBlfIController(), LOAD, plant=EmlaParameters())
    off = abs(float(np.mean(blf["e_1"][-2000:])))
    assert off > 7e-4
    assert np.max(np.abs(blfi["e_1"][-2000:])) < 0.02 * off


def test_the_offset_is_removed_in_the_torque_interface():
    """The drive closes the current loop from tau_ref (the plant's torque_interface): the
    integral is in tau_ref, so it removes the offset there as well."""
    P = EmlaParameters().ideal().with_(torque_interface=True)
    blf = _held_under_load(DrsBlfController(DrsBlfParameters(current_loop=False)), LOAD, plant=P)
    blfi = _held_under_load(DrsBlfIController(DrsBlfIParameters(current_loop=False)), LOAD, plant=P)
    p = DrsBlfParameters()
    tau = float(np.mean(blf["tau_ref"][-2000:]))
    off = float(np.mean(blf["e_1"][-2000:]))
    assert off == pytest.approx(-tau / (p.epsilon_1 * p.epsilon_2 / 4), rel=0.02)
    assert np.max(np.abs(blfi["e_1"][-2000:])) < 0.01 * abs(off)
    assert blfi["constraint_events"][-1] == 0


def _ctrl(**kw):
    return DrsBlfIController(DrsBlfIParameters(**kw))


def test_integral_integrates_the_velocity_error_with_its_sign():
    c = _ctrl(ki_2=1000.0)
    # rod behind a reference moving out: e2 = (v - v_ref) - u1 < 0 -> tau_i grows
    c.step(X_HOLD, 0.01, X_HOLD, 0.0, 0.0, 0.0)
    assert c.tau_i == pytest.approx(-H * 1000.0 * c.e[1]) and c.tau_i > 0
    assert not c.integral_held
    before = c.tau_i
    c.command(X_HOLD, 0.01, X_HOLD, 0.0, 0.0, 0.0)  # command commits nothing
    assert c.tau_i == before and c.tau_i_next != before
    # the next command adds it to the torque: same inputs, larger torque
    t_paper = DrsBlfController(DrsBlfParameters())
    t_paper.step(X_HOLD, 0.01, X_HOLD, 0.0, 0.0, 0.0)
    t_paper.command(X_HOLD, 0.01, X_HOLD, 0.0, 0.0, 0.0)
    assert c.tau_ref == pytest.approx(t_paper.tau_ref + before, rel=1e-12)


def test_anti_windup_holds_the_integral_while_the_torque_saturates_in_its_direction():
    c = _ctrl(ki_2=1000.0, tau_max=1.0, tau_min=-1.0)
    for _ in range(50):  # e2 < 0 and the torque at tau_max: integrating would push further
        c.step(X_HOLD, 0.02, X_HOLD, 0.0, 0.0, 0.0)
        assert c.saturated[0] and c.integral_held
    assert c.tau_i == 0.0
    # saturated at the other limit with an error driving further down: held as well
    c.tau_i = 0.9
    c.step(X_HOLD, 0.0, X_HOLD, 0.02, 0.0, 0.0)
    assert c.saturated[0] and c.tau_ref == -1.0 and c.integral_held and c.tau_i == 0.9
    # the error reversed, the command back inside the limits: it integrates at once
    c.step(X_HOLD, 0.0, X_HOLD, 1e-4, 0.0, 0.0)
    assert not c.saturated[0] and not c.integral_held and c.tau_i < 0.9


def test_anti_windup_holds_the_integral_in_the_barrier_band():
    p = DrsBlfIParameters(ki_2=1000.0)
    band = 1.0 - p.barrier_margin
    for e1, v in ((band * p.rho_1, 0.0), (0.0, band * p.rho_2 * 1.001)):
        c = DrsBlfIController(p)
        c.step(X_HOLD, 0.0, X_HOLD + e1, v, 0.0, 0.0)
        assert c.integral_held and c.tau_i == 0.0
    c = DrsBlfIController(p)
    c.step(X_HOLD, 0.0, X_HOLD + 0.5 * p.rho_1, 0.0, 0.0, 0.0)  # e1, e2 inside their bands
    assert not c.integral_held and c.tau_i != 0.0


def test_integral_is_kept_within_the_torque_limits():
    c = _ctrl(ki_2=1e6, tau_max=5.0, tau_min=-5.0, epsilon_2=1.0, zeta_2=1e-9)
    for _ in range(200):  # a weak proportional part: the command is not saturated, the
        c.step(X_HOLD, 0.001, X_HOLD, 0.0, 0.0, 0.0)  # integral alone reaches the limit
    assert c.tau_i == 5.0


def test_reset_and_snapshot_carry_the_integral():
    c = _ctrl()
    for k in range(30):
        c.step(X_HOLD, 0.005, X_HOLD - 1e-4 * k, 0.0, 1.0, 0.0)
    snap = c.get_snapshot()
    tau_i = c.tau_i
    assert tau_i != 0.0
    c.step(X_HOLD, 0.0, X_HOLD, 0.0, 0.0, 0.0)
    c.set_snapshot(snap)
    assert c.tau_i == tau_i and c.tau_i_next == tau_i
    c.reset()
    assert c.tau_i == 0.0 and c.theta == [1.0, 1.0, 1.0, 1.0]


@pytest.mark.parametrize(
    "value, needle",
    [
        (-1.0, r"DRS-BLF-I parameter ki_2=-1.0 must be > 0"),
        (0.0, r"DRS-BLF-I parameter ki_2=0.0 must be > 0"),
        (math.nan, r"DRS-BLF-I parameter ki_2=nan must be a finite number"),
        (math.inf, r"DRS-BLF-I parameter ki_2=inf must be a finite number"),
    ],
)
def test_bad_integral_gain_is_refused_naming_it(value, needle):
    with pytest.raises(ValueError, match=needle):
        DrsBlfIParameters(ki_2=value)


def test_bad_inherited_parameters_and_wrong_class_are_refused():
    with pytest.raises(ValueError, match=r"DRS-BLF-I parameter rho_1=-0.01 must be > 0"):
        DrsBlfIParameters(rho_1=-0.01)
    with pytest.raises(ValueError, match=r"DRS-BLF-I limits inverted.*tau_max=-1"):
        DrsBlfIParameters(tau_max=-1.0, tau_min=1.0)
    with pytest.raises(TypeError, match="DRS-BLF-I needs DrsBlfIParameters"):
        DrsBlfIController(DrsBlfParameters())
    c = DrsBlfIController()
    with pytest.raises(ValueError, match="DRS-BLF input v=nan is not finite"):
        c.step(X_HOLD, 0.0, X_HOLD, math.nan, 0.0, 0.0)
    assert c.tau_i == 0.0


def test_gains_and_the_paper_law_unchanged():
    assert DRS_BLF_I_GAIN_NAMES == (*GAIN_NAMES, "ki_2")
    assert DrsBlfIParameters().gains()["ki_2"] == DrsBlfIParameters().ki_2
    assert not DrsBlfController.INTEGRAL and DrsBlfIController.INTEGRAL
    assert not hasattr(DrsBlfController(), "tau_i")


def test_linearised_loop_design_and_box():
    """The default ki_2 is the design (within 2 %), keeps the gain margin of 2, and its
    box reaches from 1/1000 of its top to the top (limit / 2)."""
    d = drs_blf_i_design()
    p = DrsBlfIParameters()
    assert p.ki_2 == pytest.approx(d["ki_2"], rel=0.02)
    assert is_stable("drs-blf-i", p) and margin_ok("drs-blf-i", p.as_dict(), "jacobi")
    m = {x.name: x for x in margins("drs-blf-i", p)}
    assert 0 < m["ki_2"].ratio < 0.5 and math.isfinite(m["ki_2"].limit)
    # a ki_2 beyond its limit is unstable: the integral really is in the model
    assert not is_stable("drs-blf-i", p.with_(ki_2=m["ki_2"].limit * 1.1))
    box = default_bounds("drs-blf-i")
    assert set(box) == set(DRS_BLF_I_GAIN_NAMES)
    assert box["ki_2"].hi == pytest.approx(m["ki_2"].limit / 2, rel=0.05)
    assert box["ki_2"].lo < p.ki_2 < box["ki_2"].hi
    assert box["epsilon_2"] == default_bounds("drs-blf")["epsilon_2"]


# --------------------------------------------------------------------------
# the FMU
# --------------------------------------------------------------------------


def test_fmu_validates(fmu_dir):
    r = subprocess.run(
        [sys.executable, "-m", "fmpy", "validate", str(fmu_dir / "DrsBlfIController.fmu")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_fmu_equals_core(fmu_instance):
    """Non-default parameters through the FMU; inputs of a loaded hold, so the integral
    works; the FMU's outputs equal the core's at every step."""
    params = dict(ki_2=5e4, rho_2=0.03, epsilon_1=12.0)
    core = DrsBlfIController(DrsBlfIParameters(**params))
    ref = _held_under_load(DrsBlfIController(DrsBlfIParameters(**params)), LOAD, duration=2.0)
    inst = fmu_instance("DrsBlfIController").init(**params)
    names = (
        "u_q",
        "u_d",
        "tau_ref",
        "i_q_ref",
        "e_1",
        "e_2",
        "e_3",
        "e_4",
        "theta_hat_1",
        "theta_hat_2",
        "theta_hat_3",
        "theta_hat_4",
        "constraint_events",
        "tau_i",
    )
    for k in range(2000):
        u = (X_HOLD, 0.0, ref["x"][k], ref["v"][k], ref["i_q"][k], ref["i_d"][k])
        inst.set(**dict(zip(("x_ref", "v_ref", "x", "v", "i_q", "i_d"), u, strict=True)))
        got = inst.get(*names)
        core.step(*u)
        want = [
            core.u_q,
            core.u_d,
            core.tau_ref,
            core.i_q_ref,
            *core.e,
            *core.theta,
            core.constraint_events,
            core.tau_i,
        ]
        assert got == want, k
        inst.step(k * H)
    assert abs(core.tau_i) > 1.0  # the integral was exercised
    inst.close()


@pytest.mark.slow
def test_fmu_runs_the_short_scenario_through_the_cli(fmu_dir, tmp_path):
    """`emla-cosim run --controller drs-blf-i` through the FMUs: the 25 kN step of the short
    scenario; no constraint event, and the loaded position error below the DRS-BLF's
    static offset for that load by far."""
    import json
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "run",
            "scenarios/short.toml",
            "--controller",
            "drs-blf-i",
            "--fmu-dir",
            str(fmu_dir),
            "--out",
            str(tmp_path),
            "--no-plots",
            "-q",
        ],
        cwd=repo,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "DRS-BLF-I" in r.stdout and "criteria passed" in r.stdout
    m = json.loads((tmp_path / "short_metrics.json").read_text())["drs-blf-i"]["metrics"]
    assert m["constraint_events"] == 0
    p = DrsBlfIParameters()
    offset = EmlaParameters().hold_torque_backdriving(LOAD) / (p.epsilon_1 * p.epsilon_2 / 4)
    assert m["position_error_loaded"] < 0.25 * offset
