"""The direct loop's hot path: a recording of some channels is those channels of the full
recording to the last bit, and the plant's ``step_function`` (the physics' step where
nothing is linked) advances the plant exactly as ``step`` does, in every configuration."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.engine.direct_loop import CHANNELS, paper_loop, run_direct
from emla_spec.registry import INTERFACES
from plant_model import EmlaParameters, EmlaPlant

TUNING = ("t", "x_ref", "v_ref", "u_q", "u_d", "e_1", "e_2", "e_3", "e_4", "x", "v", "i_q")


@pytest.mark.parametrize("interface", ["voltage", "torque"])
@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_some_channels_are_those_of_the_full_recording(interface, algorithm):
    itf = INTERFACES[interface]
    full = run_direct(*paper_loop("drs-blf", interface=itf), 0.4, algorithm=algorithm)
    picked = (*TUNING, "drive_limited", "tau_ref")
    part = run_direct(
        *paper_loop("drs-blf", interface=itf), 0.4, algorithm=algorithm, channels=picked
    )
    assert list(part.data) == list(picked)
    for c in picked:
        assert np.array_equal(part[c], full[c]), c
    one = run_direct(*paper_loop("pid", interface=itf), 0.1, channels=["i_d"])
    assert list(one.data) == ["i_d"]
    assert np.array_equal(one["i_d"], run_direct(*paper_loop("pid", interface=itf), 0.1)["i_d"])


@pytest.mark.parametrize(
    "channels, why",
    [
        (["x", "velocity"], r"unknown: 'velocity'"),
        (["x", "x"], r"each at most once"),
        ([], r"at least one"),
    ],
)
def test_bad_channels_are_refused_before_a_step_naming_them(channels, why):
    traj, ctrl, plant, load = paper_loop("pid")
    with pytest.raises(ValueError, match=why):
        run_direct(traj, ctrl, plant, load, 0.1, channels=channels)
    assert plant.n == 0  # nothing ran


def test_every_channel_is_a_known_one():
    assert len(set(CHANNELS)) == len(CHANNELS) and set(TUNING) <= set(CHANNELS)


@pytest.mark.parametrize(
    "values",
    [
        {},
        {"torque_interface": True},
        {"extra_delay": 0.002},
        {"torque_interface": True, "extra_delay": 0.001, "x_latency": 0.001},
        {"v_source": 1, "x_latency": 0.001},  # the differenced linear sensor
    ],
)
def test_step_function_is_step(values):
    """Both plants from the same state, the same inputs (tau_ref also in the voltage
    interface, where both ignore it): the same state and outputs after every step."""
    a = EmlaPlant(EmlaParameters(seed=5, **values), x0=0.05)
    b = EmlaPlant(EmlaParameters(seed=5, **values), x0=0.05)
    fn = b.step_function()
    assert (fn == b.step) == b._linked
    for k in range(300):
        inputs = (40.0 * np.sin(3e-3 * k), 1.0, 2e4 if k > 100 else 0.0, 2.0 * np.sin(5e-3 * k))
        a.step(*inputs)
        fn(*inputs)
        assert a.get_snapshot() == b.get_snapshot(), k
