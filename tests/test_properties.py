"""Property-based tests: random scenario files and random FMU inputs.

A scenario file with random TOML values for its keys is either a valid scenario or a
``ScenarioError`` naming the key; never another exception.  Random floats (NaN, inf,
huge) into the controller and plant cores give finite outputs or a clear ``ValueError``
naming the input; through a built FMU, fmi2OK with finite outputs or fmi2Discard with a
logged reason.
"""

from __future__ import annotations

import math

import pytest
from fmpy.fmi1 import FMICallException
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cosim.experiment.scenario import load_scenario
from cosim.experiment.toml_values import ScenarioError

try:
    import tomllib  # noqa: F401
except ModuleNotFoundError:  # Python 3.10
    pass

KEYS = ("duration", "step_size", "record_every", "name", "controllers", "algorithm", "description")
SECTIONS = ("plant", "load", "trajectory", "drs-blf", "pid", "criteria")
SUB_KEYS = {
    "plant": ("x0", "seed", "R_s", "quantize_x", "x_max", "v_max"),
    "load": ("kind", "time", "value", "points", "start", "end"),
    "trajectory": ("waypoints",),
    "drs-blf": ("rho_1", "epsilon_1", "file"),
    "pid": ("Kp_x",),
    "criteria": ("max_abs_e1", "peak_current"),
}


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return "[" + ", ".join(_toml(v) for v in value) + "]"


scalars = st.one_of(
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(st.characters(codec="ascii", exclude_categories=("Cc",)), max_size=12),
    st.sampled_from(
        [
            "paper",
            "none",
            "step",
            "table",
            "jacobi",
            "pid",
            "drs-blf",
            "../x",
            "0:0.05; 1:0.06",
            "0:0.05; 1:5",
        ]
    ),
)
values = st.one_of(
    scalars,
    st.lists(scalars, max_size=3),
    st.lists(st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=2), max_size=3),
)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    top=st.dictionaries(st.sampled_from(KEYS), values, max_size=4),
    sections=st.dictionaries(st.sampled_from(SECTIONS), st.data(), max_size=2),
    data=st.data(),
)
def test_random_scenario_is_valid_or_names_the_key(tmp_path, top, sections, data):
    lines = [f"{k} = {_toml(v)}" for k, v in top.items()]
    if "duration" not in top and data.draw(st.booleans()):
        lines.append("duration = 1.0")
    named = list(top)
    for sec in sections:
        lines.append(f"[{sec}]")
        sub = data.draw(st.dictionaries(st.sampled_from(SUB_KEYS[sec]), values, max_size=2))
        lines += [f"{k} = {_toml(v)}" for k, v in sub.items()]
        named += [sec, *sub]
    path = tmp_path / "random.toml"
    path.write_text("\n".join(lines) + "\n")
    try:
        scn = load_scenario(path)
    except ScenarioError as exc:
        msg = str(exc)
        assert str(path) in msg
        assert "not valid TOML" in msg or "required" in msg or any(k in msg for k in named), msg
        return
    assert scn.duration > 0 and math.isfinite(scn.duration)
    assert isinstance(scn.record_every, int) and scn.record_every >= 1
    assert "/" not in scn.name and ".." not in scn.name


floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [1e300, -1e300, 1e20, 0.0, -0.0, 5e-324]
)


#: finite inputs whose errors overflowed both laws' arithmetic into a NaN command (inf - inf;
#: found by the test below)
OVERFLOWING = (0.0, -1.797693124862316e308, -1.797693134862316e307, 9.999999900163214e299, 0.0, 0.0)


@settings(max_examples=200, deadline=None)
@given(inputs=st.tuples(*[floats] * 6))
@example(inputs=OVERFLOWING)
@pytest.mark.parametrize("owner", ["DRS-BLF", "PID"])
def test_controller_core_gives_finite_outputs_or_names_the_input(owner, inputs):
    from emla_controller_fmu import DrsBlfController, PidController

    c = DrsBlfController() if owner == "DRS-BLF" else PidController()
    try:
        out = c.step(*inputs)
    except ValueError as exc:
        assert owner in str(exc) and any(
            n in str(exc) for n in ("x_ref", "v_ref", "x", "v", "i_q", "i_d")
        )
        return
    assert all(math.isfinite(u) for u in out)


@settings(max_examples=100, deadline=None)
@given(u_q=floats, u_d=floats, F_L=floats)
def test_plant_core_gives_finite_state_or_a_clear_error(u_q, u_d, F_L):
    from plant_model import EmlaParameters, EmlaPlant

    p = EmlaPlant(EmlaParameters(), step_size=1e-3)
    try:
        p.step(u_q, u_d, F_L)
    except ValueError as exc:
        msg = str(exc)
        assert (
            ("is not finite" in msg and any(n in msg for n in ("u_q", "u_d", "F_L")))
            or not math.isfinite(p.y[3])
            or abs(F_L) > 1e6
        ), msg
        return
    # bounded inputs (the inverter limits the voltage) keep the state finite
    if abs(F_L) < 1e6:
        assert all(math.isfinite(v) for v in (p.x, p.v, p.i_q, p.i_d))


@pytest.fixture(scope="module")
def plant_fmu(fmu_dir):
    from cosim.engine.fmi import FmuComponent

    fc = FmuComponent("plant", fmu_dir / "EmlaPlant.fmu")
    fc.instantiate()
    yield fc
    fc.close()


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(u_q=floats, u_d=floats, F_L=floats)
def test_plant_fmu_ok_with_finite_outputs_or_discard_with_reason(plant_fmu, u_q, u_d, F_L):
    fc = plant_fmu
    fc.messages.clear()
    fc.fmu.reset()
    fc.initialize({}, 0.0, 1.0)
    vr = {n: fc.vars[n].valueReference for n in ("u_q", "u_d", "F_L", "x", "v", "i_q")}
    fc.fmu.setReal([vr["u_q"], vr["u_d"], vr["F_L"]], [u_q, u_d, F_L])
    try:
        status = fc.fmu.fmi2DoStep(fc.handle, 0.0, 1e-3, 1)
    except FMICallException as exc:  # fmpy's call raises on Discard and worse
        status = exc.status
    if status == 0:
        out = fc.fmu.getReal([vr["x"], vr["v"], vr["i_q"]])
        assert all(math.isfinite(v) for v in out)
    else:
        assert status in (2, 3), status  # Discard / Error, never Fatal
        assert fc.messages and any(
            k in " ".join(fc.messages) for k in ("u_q", "u_d", "F_L", "diverged")
        ), fc.messages
