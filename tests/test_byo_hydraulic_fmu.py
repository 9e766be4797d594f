"""The HydraulicLoad example (docs/hydraulic-load.md) on its own: a plain-C FMU compiled here
with gcc, fmpy-valid, its pressure dynamics against an independent solution, its refusal
of bad parameters; and the unit conversions the master applies to a user's FMU."""

from __future__ import annotations

import math
import zipfile

import numpy as np
import pytest
from helpers_byo import (
    A_P,
    BUILD,
    P_SET,
)

from cosim.base.errors import CosimError
from cosim.engine.master import Master
from cosim.system.description import Component, SystemDescription


def test_c_fmu_builds_validates_and_reaches_the_valve_force(hydraulic):
    """Compiled from C (no Python inside), fmpy-valid, run on its own by fmpy: rod at rest,
    the setpoint ramps from 1 s to 1.5 s and the force settles at p_set * A_p, the
    closed-form equilibrium (no flow: p = p_s; piston at rest: F_L = A_p p)."""
    from fmpy import read_model_description, simulate_fmu
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(hydraulic)) == []
    with zipfile.ZipFile(hydraulic) as zf:
        names = set(zf.namelist())
    assert {
        "modelDescription.xml",
        "binaries/linux64/HydraulicLoad.so",
        "sources/hydraulic_load.c",
    } <= names
    assert not any("resources/" in n for n in names)  # not a pythonfmu FMU
    md = read_model_description(str(hydraulic))
    assert md.generationTool.startswith("emla-cosim examples/hydraulic_load")
    r = simulate_fmu(
        str(hydraulic),
        stop_time=3.0,
        step_size=1e-3,
        output_interval=1e-3,
        start_values={"t_on": 1.0, "t_ramp": 0.5},
        output=["F_L", "p", "p_s"],
    )
    assert r["F_L"][900] == 0.0  # before t_on: no pressure
    assert r["F_L"][-1] == pytest.approx(P_SET * A_P, rel=1e-9)
    assert r["p"][-1] == pytest.approx(P_SET, rel=1e-9)
    assert 0.3 * P_SET < r["p"][1250] < 0.7 * P_SET  # on its way during the ramp


def test_c_fmu_pressure_dynamics_match_an_independent_solution(hydraulic):
    """The FMU (RK4 sub-steps, rod moving at a constant 0.05 m/s) against scipy's Radau of
    the equations of docs/hydraulic-load.md, written again here: force and pressure."""
    from fmpy import simulate_fmu
    from scipy.integrate import solve_ivp

    P = {n: s for n, c, _, s, _ in BUILD.VARIABLES if c == "parameter"}
    P.update(t_on=0.2, t_ramp=0.3)
    v = 0.05

    def ps(t):
        return P["p_tank"] + (P["p_set"] - P["p_tank"]) * min(
            max((t - P["t_on"]) / P["t_ramp"], 0), 1
        )

    def rhs(t, z):
        s, w, y, p = z
        f = max(0.0, P["k_s"] * s + P["c_s"] * (v - w))
        dp = ps(t) - p
        q = (
            P["C_d"]
            * P["A_o"]
            * math.sqrt(2 / P["rho"])
            * dp
            / (dp * dp + P["dp_lam"] ** 2) ** 0.25
        )
        return [
            v - w,
            (f - P["A_p"] * p - P["b_p"] * w) / P["m_p"],
            w,
            P["beta"] / (P["V_0"] - P["A_p"] * y) * (q + P["A_p"] * w),
        ]

    ref = solve_ivp(
        rhs,
        (0, 1.0),
        [0, 0, 0, 0],
        method="Radau",
        rtol=1e-11,
        atol=1e-13,
        dense_output=True,
        max_step=5e-4,
    )
    inputs = np.array([(0.0, v)], dtype=[("time", float), ("v", float)])
    r = simulate_fmu(
        str(hydraulic),
        stop_time=1.0,
        step_size=1e-3,
        output_interval=1e-3,
        start_values={"t_on": 0.2, "t_ramp": 0.3},
        input=inputs,
        output=["F_L", "p"],
    )
    s, w, y, p = ref.sol(r["time"])
    f = P["k_s"] * s + P["c_s"] * (v - w)
    k = r["time"] > 0.05  # after the piston has picked up the rod's speed
    # relative to the value, floors 0.1 MPa and 100 N (docs/hydraulic-load.md: 1.1e-7)
    assert np.max(np.abs(r["p"][k] - p[k]) / np.maximum(np.abs(p[k]), 1e5)) < 1e-6
    assert np.max(np.abs(r["F_L"][k] - f[k]) / np.maximum(np.abs(f[k]), 100.0)) < 1e-6
    assert r["F_L"][-1] > 20000.0 and r["p"][-1] > 0.9 * P["p_set"]


@pytest.mark.parametrize(
    "name, value, why",
    [
        ("k_s", -1.0, "parameter k_s = -1 must be > 0"),
        ("b_p", -5.0, "parameter b_p = -5 must be >= 0"),
        ("beta", math.nan, "parameter beta = nan is not finite"),
    ],
)
def test_c_fmu_refuses_bad_parameters_naming_them(hydraulic, name, value, why):
    sysd = SystemDescription([Component("load", hydraulic, {name: value})], [])
    with Master(sysd) as m, pytest.raises(CosimError) as exc:
        m.run(0.01)
    assert "fmi2ExitInitializationMode" in str(exc.value) and why in str(exc.value)


def test_unit_conversion_factors_offsets_and_refusals():
    """cosim.base.units.conversion against hand values: kN -> N, degC -> K (an offset), mm/s
    -> m/s, and the refusals (dimensions, a unit on one side, no definition)."""
    from fmpy.model_description import BaseUnit, Unit

    from cosim.base.units import UnitMismatch, conversion

    def unit(name, **kw):
        u = Unit(name=name)
        u.baseUnit = BaseUnit(**kw)
        return u

    defs = {
        u.name: u
        for u in (
            unit("N", kg=1, m=1, s=-2),
            unit("kN", kg=1, m=1, s=-2, factor=1000.0),
            unit("K", K=1),
            unit("degC", K=1, offset=273.15),
            unit("m/s", m=1, s=-1),
            unit("mm/s", m=1, s=-1, factor=1e-3),
            unit("Pa", kg=1, m=-1, s=-2),
        )
    }
    assert conversion("kN", defs, "N", defs) == (1000.0, 0.0)
    assert conversion("degC", defs, "K", defs) == (1.0, 273.15)
    a, b = conversion("K", defs, "degC", defs)
    assert a * 300.0 + b == pytest.approx(26.85, abs=1e-12)
    assert conversion("mm/s", defs, "m/s", defs) == (1e-3, 0.0)
    assert conversion("N", defs, "N", {}) == (1.0, 0.0)  # same name: same unit
    for src, dst, why in (
        ("Pa", "N", "different dimensions"),
        ("N", None, "only one side declares a unit"),
        ("lbf", "N", "'lbf' has no UnitDefinition"),
    ):
        with pytest.raises(UnitMismatch, match=why):
            conversion(src, defs, dst, defs)
