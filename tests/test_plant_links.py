"""The plant's links (plant_model.links): the command's extra transport delay and the rig's
measurement chain, against hand-computed cases, and what each bad value gets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_model import EmlaParameters, EmlaPlant

H = 1e-3


def _ideal(**kw) -> EmlaParameters:
    # no time-dependent disturbance and no stiction: the plant at rest with 0 V stays at
    # rest exactly, so a delayed run is the nominal one shifted by the delay
    return EmlaParameters(**kw).ideal().with_(supply_disturbance=False)


def _run(params: EmlaParameters, n: int = 400) -> np.ndarray:
    p = EmlaPlant(params, step_size=H)
    rows = []
    for k in range(n):
        u = 0.0 if k < 50 else 30.0 * math.sin(0.02 * k)
        p.step(u, 0.3 * u, 0.0, tau_ref=0.1 * u)
        rows.append((p.x, p.v, p.x_true, p.v_true, p.i_q))
    return np.array(rows)


@pytest.mark.parametrize("torque", [False, True])
@pytest.mark.parametrize("n", [1, 3])
def test_an_extra_delay_of_n_steps_shifts_the_response_by_n_steps(n, torque):
    nominal = _run(_ideal(torque_interface=torque))
    delayed = _run(_ideal(torque_interface=torque, extra_delay=n * H))
    np.testing.assert_array_equal(delayed[n:], nominal[:-n])
    np.testing.assert_array_equal(delayed[:n], nominal[:1].repeat(n, axis=0))


def test_the_differenced_linear_sensor_is_the_position_difference_over_one_step():
    base = dict(measurement_noise=False, quantize_x=False)
    enc = _run(EmlaParameters(**base))
    lin = _run(EmlaParameters(**base, v_source=1))
    np.testing.assert_array_equal(lin[:, 0], enc[:, 0])  # position untouched
    np.testing.assert_array_equal(lin[1:, 1], np.diff(lin[:, 0]) / H)
    # the reset's reading has no previous position: the differenced velocity starts at 0
    p = EmlaPlant(EmlaParameters(**base, v_source=1))
    assert p.v == 0.0


def test_the_filter_is_the_exact_first_order_lag_of_the_differenced_velocity():
    tau = 0.004
    raw = _run(EmlaParameters(v_source=1))[:, 1]
    filt = _run(EmlaParameters(v_source=1, v_filter=tau))[:, 1]
    a = 1.0 - math.exp(-H / tau)
    y = 0.0
    expect = []
    for r in raw:
        y += a * (r - y)
        expect.append(y)
    np.testing.assert_allclose(filt, expect, rtol=0, atol=1e-15)


def test_the_position_latency_delays_the_reading_not_the_rod():
    nominal = _run(EmlaParameters())
    late = _run(EmlaParameters(x_latency=2 * H))
    np.testing.assert_array_equal(late[2:, 0], nominal[:-2, 0])
    np.testing.assert_array_equal(late[:, 2], nominal[:, 2])  # x_true is the rod's


def test_the_default_plant_has_no_links_and_the_linked_one_resumes_from_a_snapshot():
    assert not EmlaPlant(EmlaParameters())._linked
    p = EmlaPlant(EmlaParameters(extra_delay=3 * H, x_latency=H, v_source=1, v_filter=0.002))
    for k in range(120):
        p.step(10.0 * math.sin(k / 9), 0.0, 0.0)
    snap = p.get_snapshot()
    first = []
    for k in range(60):
        p.step(-5.0 + k * 0.2, 0.0, 0.0)
        first.append((p.x, p.v, p.x_true))
    p.set_snapshot(snap)
    again = []
    for k in range(60):
        p.step(-5.0 + k * 0.2, 0.0, 0.0)
        again.append((p.x, p.v, p.x_true))
    assert first == again


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"extra_delay": -0.001}, "extra_delay=-0.001 must be >= 0"),
        ({"extra_delay": math.nan}, "extra_delay=nan must be a finite number"),
        ({"x_latency": math.inf}, "x_latency=inf must be a finite number"),
        ({"v_source": 2}, "v_source=2 must be 0 or 1"),
        ({"v_filter": -1.0}, "v_filter=-1.0 must be >= 0"),
        ({"x_bits": 0}, "x_bits=0 must be an integer in 1..32"),
    ],
)
def test_bad_link_values_are_refused_naming_the_value(kw, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(".", r"\.")):
        EmlaParameters(**kw)


def test_a_delay_that_is_not_whole_steps_is_refused_by_the_plant():
    with pytest.raises(ValueError, match=r"extra_delay=0\.0015 s is not a whole number"):
        EmlaPlant(EmlaParameters(extra_delay=0.0015), step_size=H)
    with pytest.raises(ValueError, match=r"x_latency=0\.0005 s is not a whole number"):
        EmlaPlant(EmlaParameters(x_latency=0.0005), step_size=H)


def test_a_non_finite_command_is_refused_when_it_arrives_not_after_the_delay():
    p = EmlaPlant(EmlaParameters(extra_delay=5 * H))
    p.step(1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"plant input u_q=nan is not finite at t=0\.001000 s"):
        p.step(math.nan, 0.0, 0.0)
