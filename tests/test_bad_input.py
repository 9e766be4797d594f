"""Bad input gets a ValueError naming the parameter and its value; nothing is half-done."""

from __future__ import annotations

import re

import pytest

from emla_controller_fmu import DrsBlfParameters, PidParameters, QuinticTrajectory
from plant_model import EmlaParameters, EmlaPlant


@pytest.mark.parametrize(
    "name,value,match",
    [
        ("R_s", 0.0, r"R_s=0\.0 must be > 0"),
        ("R_s", -0.1, r"R_s=-0\.1 must be > 0"),
        ("L_d", 0.0, r"L_d=0\.0 must be > 0"),
        ("L_q", -1e-3, r"L_q=-0\.001 must be > 0"),
        ("J_m", 0.0, r"J_m=0\.0 must be > 0"),
        ("M_rod", -5.0, r"M_rod=-5\.0 must be > 0"),
        ("psi_pm", float("nan"), r"psi_pm=nan must be a finite number"),
        ("eta_back", 1.2, r"eta_back=1\.2 must be in \(0, 1\]"),
        ("F_static", 100.0, r"F_static=100\.0 must be >= F_coulomb"),
        ("p", 0, r"p=0 must be > 0"),
        ("b_visc", -1.0, r"b_visc=-1\.0 must be >= 0"),
        ("U_dc", float("inf"), r"U_dc=inf must be a finite number"),
    ],
)
def test_plant_parameters(name, value, match):
    with pytest.raises(ValueError, match=match):
        EmlaParameters(**{name: value})


def test_unknown_plant_parameter():
    with pytest.raises(ValueError, match="unknown EMLA parameter 'Rs'"):
        EmlaParameters().with_(Rs=1.0)


@pytest.mark.parametrize("name", ["u_q", "u_d", "F_L"])
@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_plant_step_rejects_nonfinite_input_and_keeps_state(name, value):
    plant = EmlaPlant()
    plant.step(10.0, 0.0, 0.0)
    snap = plant.get_snapshot()
    args = {"u_q": 1.0, "u_d": 0.0, "F_L": 0.0, name: value}
    with pytest.raises(
        ValueError,
        match=rf"plant input {name}={value!r} is not finite at "
        r"t=0\.001000 s",
    ):
        plant.step(**args)
    assert plant.get_snapshot() == snap


def test_plant_step_size_and_substeps():
    with pytest.raises(ValueError, match=r"step_size=0 must be a positive"):
        EmlaPlant(step_size=0)
    with pytest.raises(ValueError, match=r"step_size=nan"):
        EmlaPlant(step_size=float("nan"))
    with pytest.raises(ValueError, match=r"substeps=0 must be a positive integer"):
        EmlaPlant(substeps=0)


@pytest.mark.parametrize("value", [0, -3, 1.5, float("nan"), float("inf"), "3", [2]])
def test_plant_substeps_bad_values(value):
    """Bad input: a sub-step count that is not a positive integer gets a ValueError
    naming it, at construction and when set on a running plant; the plant set keeps its
    count and its state and steps on as before."""
    with pytest.raises(
        ValueError,
        match=rf"plant substeps={re.escape(repr(value))} must "
        r"be a positive integer",
    ):
        EmlaPlant(substeps=value)
    plant = EmlaPlant(substeps=3)
    plant.step(10.0, 0.0, 0.0)
    snap = plant.get_snapshot()
    with pytest.raises(ValueError, match=r"plant substeps="):
        plant.substeps = value
    assert plant.substeps == 3 and plant.get_snapshot() == snap
    plant.step(10.0, 0.0, 0.0)
    assert plant.last_substeps == 3


def test_plant_substeps_set_later_takes_effect_in_both_interfaces():
    """A sub-step count set on a plant is the one its next step takes (voltage and
    torque interface), and None brings the adaptive rule back."""
    for torque in (False, True):
        plant = EmlaPlant(EmlaParameters().with_(torque_interface=torque), x0=0.1)
        plant.step(60.0, 0.0, 0.0, 2.0)
        plant.substeps = 16
        plant.step(60.0, 0.0, 0.0, 2.0)
        assert plant.last_substeps == 16  # the drive: 2 per period over 8 periods
        plant.substeps = None
        plant.step(60.0, 0.0, 0.0, 2.0)
        assert plant.last_substeps != 16


@pytest.mark.parametrize(
    "name,value,match",
    [
        ("Kp_x", -1.0, r"Kp_x=-1\.0 must be >= 0"),
        ("Kp_i", 0.0, r"Kp_i=0\.0 must be > 0"),
        ("Ki_i", float("nan"), r"Ki_i=nan must be a finite number"),
        ("tau_min", 98.0, r"tau_max=98\.0 must be greater than tau_min=98\.0"),
        ("u_d_max", -80.0, r"u_d_max=-80\.0 must be greater than u_d_min"),
    ],
)
def test_pid_parameters(name, value, match):
    with pytest.raises(ValueError, match=match):
        PidParameters(**{name: value})


def test_waypoint_times_not_increasing():
    with pytest.raises(
        ValueError,
        match=r"waypoint 2: t=1\.0 is not greater than previous "
        r"t=1\.0",
    ):
        QuinticTrajectory([(0.0, 0.0), (1.0, 0.1), (1.0, 0.2)])


# --- parameter declarations (emla_spec.paramspec) ---------------------------------------


@pytest.mark.parametrize(
    "cls,owner", [(EmlaParameters, "EMLA"), (DrsBlfParameters, "DRS-BLF"), (PidParameters, "PID")]
)
def test_every_parameter_is_declared_once_and_checked_by_its_bounds(cls, owner):
    """Each field carries unit, bounds, description and source; a value just outside its
    bounds is refused with the field and value in the message."""
    from dataclasses import fields

    from emla_spec.paramspec import BOUNDS

    for f in fields(cls):
        assert set(f.metadata) == {"unit", "bounds", "min", "max", "description", "source"}
        assert f.metadata["description"] and f.metadata["source"], f.name
        rule = f.metadata["bounds"]
        if rule in (None, "integer in 1..32"):
            continue
        bad = -1.0 if rule.startswith(">= 0") or rule.startswith("[0") else 0.0
        if rule == "0 or 1":  # a choice of two (v_source): 2 is neither
            bad = 2.0
        with pytest.raises(ValueError, match=rf"^{owner} parameter {f.name}=\S+ must be"):
            cls(**{f.name: type(f.default)(bad)})
        assert BOUNDS[rule][1][0] is not None


def test_interval_bounds_keep_their_messages():
    with pytest.raises(ValueError, match=r"dc_ripple=1\.0 must be < 1"):
        EmlaParameters(dc_ripple=1.0)
    with pytest.raises(ValueError, match=r"x_bits=33 must be an integer in 1\.\.32"):
        EmlaParameters(x_bits=33)
    with pytest.raises(ValueError, match=r"p=2\.5 must be a positive integer"):
        EmlaParameters(p=2.5)
    with pytest.raises(ValueError, match=r"barrier_margin=1\.0 must be in \(0, 1\)"):
        DrsBlfParameters(barrier_margin=1.0)
    with pytest.raises(ValueError, match=r"PID parameter Kp_x=0\.0 must be > 0"):
        PidParameters(Kp_x=0.0)
