"""The rigid plant's state held in its typed step (``plant_model.held``, the plant FMU's
fast path): a plant stepped through its held step gives what ``EmlaPlant.step`` gives, to
the last bit, in both interfaces and both forms of the step; the state stored back into
the plant continues identically; bad input gets a clear error and changes nothing; the
plant FMU reads what its core gives."""

from __future__ import annotations

import math

import numpy as np
import pytest

import plant_model.step_choice as plant_module
from plant_model import EmlaParameters, EmlaPlant
from plant_model.held import HELD_OUTPUTS, held_step, store


def _inputs(k: int) -> tuple[float, float, float, float]:
    """u_q, u_d, F_L, tau_ref of step k: a moving command and a load step."""
    return (
        float(120.0 * np.sin(k * 9e-3)),
        float(4.0 * np.cos(k * 0.02)),
        1.5e4 if k > 500 else 0.0,
        float(3.0 * np.sin(k * 7e-3)),
    )


def _row(plant: EmlaPlant) -> list:
    return [
        *(getattr(plant, n) for n in HELD_OUTPUTS),
        plant.drive_limited,
        plant.last_substeps,
        plant.n,
        *plant.y,
    ]


def _held_row(step) -> list:
    y, n, outputs, substeps, limited = step.state()
    return [*outputs, limited, substeps, n, *y]


def _plant(torque: bool, **changes) -> EmlaPlant:
    return EmlaPlant(EmlaParameters(torque_interface=torque, **changes), x0=0.1)


def _both_paths(torque: bool, n: int = 900, **changes):
    """Rows of a plant stepped by EmlaPlant.step and of its twin stepped by its held step."""
    a, b = _plant(torque, **changes), _plant(torque, **changes)
    held = held_step(b)
    assert held is not None
    rows_a, rows_b = [], []
    for k in range(n):
        a.step(*_inputs(k))
        assert held.advance(*_inputs(k)) is True
        rows_a.append(_row(a))
        rows_b.append(_held_row(held))
    return a, b, held, np.array(rows_a), np.array(rows_b)


@pytest.mark.parametrize("form", ["compiled", "interpreted"])
@pytest.mark.parametrize("torque", [False, True], ids=["voltage", "torque"])
def test_the_held_step_gives_what_the_plant_gives_to_the_bit(
    with_compiled, monkeypatch, form, torque
):
    if form == "interpreted":
        monkeypatch.setenv(plant_module.STEP_ENV, "interpreted")
    a, b, held, rows_a, rows_b = _both_paths(torque)
    assert a.step_kind.startswith(form)
    assert np.ptp(rows_a[:, HELD_OUTPUTS.index("x_true")]) > 1e-3  # the rod moved
    if torque:
        assert np.ptp(rows_a[:, HELD_OUTPUTS.index("drive_u_q")]) > 1.0  # the drive acted
    np.testing.assert_array_equal(rows_a, rows_b)
    # every read of the held step is what the plant's attributes hold
    slots = tuple(range(len(HELD_OUTPUTS)))
    assert held.read(slots) == [getattr(a, n) for n in HELD_OUTPUTS]
    assert held.read((4, 0)) == [a.x_true, a.x]
    assert [held.output(k) for k in slots] == held.read(slots)


@pytest.mark.parametrize("torque", [False, True], ids=["voltage", "torque"])
def test_the_stored_state_continues_as_the_plant_does(with_compiled, torque):
    """After ``store`` the plant holds what the held steps left, snapshots included, and
    stepping it on gives what the other plant gives."""
    a, b, held, _, _ = _both_paths(torque, n=400)
    store(b, held)
    assert _row(b) == _row(a)
    assert repr(b.get_snapshot()) == repr(a.get_snapshot())
    for k in range(400, 700):
        a.step(*_inputs(k))
        b.step(*_inputs(k))
    assert _row(b) == _row(a)
    # and a held step loaded again from the plant continues the same way too
    again = held_step(b)
    for k in range(700, 800):
        a.step(*_inputs(k))
        again.advance(*_inputs(k))
    assert _held_row(again) == _row(a)


@pytest.mark.parametrize(
    "changes",
    [{"compliance": True}, {"extra_delay": 0.002}, {"x_latency": 0.001}],
    ids=["two-mass", "command delay", "measurement chain"],
)
def test_no_held_step_where_the_plant_steps_in_python(changes):
    assert held_step(_plant(False, **changes)) is None


@pytest.mark.parametrize("torque", [False, True], ids=["voltage", "torque"])
@pytest.mark.parametrize("name", ["u_q", "u_d", "F_L", "tau_ref"])
def test_a_non_finite_input_is_refused_by_name_and_changes_nothing(with_compiled, torque, name):
    plant = _plant(torque)
    held = held_step(plant)
    for k in range(5):
        held.advance(*_inputs(k))
    before = _held_row(held)
    inputs = dict(zip(("u_q", "u_d", "F_L", "tau_ref"), _inputs(5), strict=True))
    inputs[name] = math.nan
    read_here = {"u_q", "u_d", "F_L"} if not torque else {"F_L", "tau_ref"}
    if name in read_here:
        with pytest.raises(ValueError, match=rf"plant input {name}=nan is not finite at t=0\.005"):
            held.advance(**inputs)
        assert _held_row(held) == before
    else:  # the input this interface does not read
        assert held.advance(**inputs) is True


def test_bad_slots_and_bad_loads_are_refused(with_compiled):
    held = held_step(_plant(False))
    with pytest.raises(IndexError, match="held output 11: 0 to 10"):
        held.read((0, 11))
    with pytest.raises(IndexError, match="held output -1"):
        held.output(-1)
    with pytest.raises(ValueError, match="3 state values and 11 outputs, 4 and 11 wanted"):
        held.load([0.0, 0.0, 0.0], 0, [0.0] * 11, 0, 0)
    assert held.read(()) == []


def test_the_compiled_output_array_holds_every_held_output():
    """``HeldState.out`` is a C array of a fixed size in fast.pxd: it must be the number
    of ``HELD_OUTPUTS`` (a longer tuple would be written past its end)."""
    import re
    from pathlib import Path

    from plant_model import fast

    pxd = (Path(fast.__file__).with_suffix(".pxd")).read_text()
    (size,) = re.findall(r"cdef double out\[(\d+)\]", pxd)
    assert int(size) == len(HELD_OUTPUTS) == fast.N_HELD


@pytest.mark.parametrize("torque", [False, True], ids=["voltage", "torque"])
def test_the_plant_fmu_reads_and_snapshots_what_its_core_gives(torque):
    """The plant FMU on its held step: outputs read through the fast path, the generic
    path and an FMU state taken and restored are those of a core stepped alone."""
    from fmu_src.emla_plant_fmu import EmlaPlant as PlantFmu

    fmu = PlantFmu(instance_name="p", resources="")
    vr = {v.name: k for k, v in fmu.vars.items()}
    fmu.set_boolean([vr["torque_interface"]], [torque])
    fmu.setup_experiment(0.0)
    fmu.enter_initialization_mode()
    fmu.exit_initialization_mode()
    assert fmu._held is not None
    core = EmlaPlant(EmlaParameters(torque_interface=torque), step_size=1e-3, x0=0.05)
    ins = [vr["u_q"], vr["u_d"], vr["F_L"], vr["tau_ref"]]
    outs = [vr[n] for n in HELD_OUTPUTS]
    state = None
    for k in range(300):
        if k == 150:
            state = fmu._get_fmu_state()
            saved = [getattr(core, n) for n in HELD_OUTPUTS]
        fmu.set_real(ins, list(_inputs(k)))
        assert fmu.do_step(k * 1e-3, 1e-3)
        core.step(*_inputs(k))
        assert fmu.get_real(outs) == [getattr(core, n) for n in HELD_OUTPUTS]
        assert fmu.get_real(outs[::-1]) == [getattr(core, n) for n in HELD_OUTPUTS][::-1]
        assert fmu.get_integer([vr["drive_limited"]]) == [core.drive_limited]
    # one value through the generic path (a list mixing an output and an input)
    assert fmu.get_real([outs[0], ins[2]]) == [core.x, _inputs(299)[2]]
    fmu._apply_fmu_state(state)
    assert fmu.get_real(outs) == saved
