"""The plant's compiled step (``plant_model/fast.py`` compiled by ``fmu_build.compiled``)
against the same file interpreted, to the last bit: the step's random cases, the plant in
both interfaces and their switches, the noise streams, snapshots across the two forms."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from helpers_rigid_step import rigid_step_cases

import plant_model.step_choice as plant_module
from plant_model import EmlaParameters, EmlaPlant, fast
from plant_model.integrators import rk4_steps
from plant_model.model import EmlaModel

REPO = Path(__file__).resolve().parents[1]


H = 1e-3


def test_the_compiled_module_is_compiled(compiled):
    assert compiled.__file__.endswith(".abi3.so")
    assert hasattr(fast.RigidStep, "rates")
    assert not hasattr(compiled.RigidStep, "rates")  # a C function of the extension type
    with open(fast.__file__, "rb") as fh:
        assert compiled.SOURCE_SHA256 == hashlib.sha256(fh.read()).hexdigest()


@pytest.mark.parametrize("stiction", [False, True])
@pytest.mark.parametrize("harmonics", [False, True])
@pytest.mark.parametrize("supply", [False, True])
@pytest.mark.parametrize("k_env", [0.0, 2e5])
def test_compiled_step_equals_interpreted_step_to_the_bit(
    compiled, harmonics, supply, k_env, stiction
):
    """The random step starts of the bit-equality test of tests/test_plant_reference.py:
    the compiled step, the interpreted step and rk4_steps over EmlaModel.rhs agree to the
    last bit, and so do the compliant model's right-hand side and the flux."""
    P = EmlaParameters(
        flux_harmonics=harmonics, supply_disturbance=supply, k_env=k_env, stiction=stiction
    )
    model = EmlaModel(P)
    c_adv, py_adv = compiled.make_rigid_advance(model), fast.make_rigid_advance(model)
    for iq, lam, xm, vm, uq, ud, FL, t0, n in rigid_step_cases(model, 90):
        for n_max in (n, 32):
            got = c_adv(iq, lam, xm, vm, uq, ud, FL, t0, H, n, n_max)
            assert got == py_adv(iq, lam, xm, vm, uq, ud, FL, t0, H, n, n_max)
            want = rk4_steps(
                lambda t, z, uq=uq, ud=ud, FL=FL: model.rhs(t, z, uq, ud, FL),
                t0,
                (iq, lam, xm, vm),
                H / got[4],
                got[4],
            )
            assert list(got[:4]) == want
    two_mass = EmlaModel(P.with_(compliance=True))
    c_rhs, py_rhs = compiled.make_inline_rhs(two_mass), fast.make_inline_rhs(two_mass)
    c_flux, py_flux = compiled.make_flux(model), fast.make_flux(model)
    rng = np.random.default_rng(9)
    for _ in range(60):
        y = [
            rng.normal(0, 30),
            0.25 + rng.normal(0, 0.02),
            rng.uniform(0, 0.3),
            rng.normal(0, 0.05),
        ]
        y += [y[2] - rng.normal(0, 1e-4), y[3] + rng.normal(0, 1e-3)]
        args = (rng.uniform(0, 10), y, rng.normal(0, 400), rng.normal(0, 200), rng.normal(0, 2e4))
        assert c_rhs(*args) == py_rhs(*args) == two_mass.rhs(*args)
        assert c_flux(y[2]) == py_flux(y[2]) == model.flux(y[2])


def test_compiled_step_refuses_the_compliant_model(compiled):
    with pytest.raises(ValueError, match="rigid"):
        compiled.make_rigid_advance(EmlaModel(EmlaParameters(compliance=True)))


def _plant_run(P, steps=1500):
    """A plant with every non-ideality of ``P`` (noise, quantization) driven through the
    dead-time zone, a speed-up and a load; the sensor outputs and states of every step."""
    plant = EmlaPlant(P, x0=0.1)
    rng = np.random.default_rng(1)
    rows = []
    for k in range(steps):
        u_q = 2.0 * rng.normal() if k < 300 else 150.0 * np.sin(k * 4e-3)
        F_L = 0.0 if k < 700 else 2e4 * np.sin(k * 2e-3)
        tau_ref = 2.0 * np.sin(k * 3e-3) + 0.5 * rng.normal()  # the torque interface's input
        plant.step(float(u_q), float(rng.normal()), float(F_L), float(tau_ref))
        rows.append(
            [
                plant.x,
                plant.v,
                plant.i_q,
                plant.i_d,
                plant.x_true,
                plant.v_true,
                plant.tau_m,
                plant.omega_m,
                plant.last_substeps,
                plant.drive_u_q,
                plant.drive_u_d,
                plant.drive_i_q_ref,
                plant.drive_limited,
                *plant.y,
            ]
        )
    return plant.step_kind, np.array(rows)


@pytest.mark.parametrize(
    "stiction, torque", [(False, False), (True, False), (False, True), (True, True)]
)
def test_the_plant_forced_to_its_fallback_gives_the_same_numbers(
    with_compiled, monkeypatch, stiction, torque
):
    """Also in the torque interface, where the drive calls the step eight times per ms."""
    P = EmlaParameters(stiction=stiction, k_env=2e5 if stiction else 0.0, torque_interface=torque)
    kind_c, compiled_rows = _plant_run(P)
    monkeypatch.setenv(plant_module.STEP_ENV, "interpreted")
    kind_i, interpreted_rows = _plant_run(P)
    assert kind_c == "compiled"
    assert kind_i == "interpreted (EMLA_COSIM_STEP=interpreted)"
    if not torque:
        assert len(set(compiled_rows[:, 8])) > 1  # the dead-time rule varied the sub-steps
    assert np.ptp(compiled_rows[:, 4]) > 1e-4  # the rod moved
    np.testing.assert_array_equal(compiled_rows, interpreted_rows)


@pytest.mark.parametrize("harmonics", [False, True])
@pytest.mark.parametrize("noise", [False, True])
@pytest.mark.parametrize("feedforward", [False, True])
@pytest.mark.parametrize("substeps", [None, 4])
def test_the_drives_periods_compiled_equal_interpreted(
    with_compiled, monkeypatch, harmonics, noise, feedforward, substeps
):
    """The torque interface's step (``fast.DriveStep.step``: the current loop's eight
    samples per ms and their RK4 periods in one call) over the drive's switches, through
    the voltage limit (a 60 N m reference at speed) and back: compiled and interpreted
    agree to the last bit, the drive's outputs included."""
    P = EmlaParameters(
        torque_interface=True,
        flux_harmonics=harmonics,
        measurement_noise=noise,
        current_ff=feedforward,
    )
    if not noise:
        P = P.with_(u_noise=0.0)

    def run():
        plant = EmlaPlant(P, substeps=substeps, x0=0.1)
        rows = []
        for k in range(1200):
            tau_ref = 60.0 if 200 <= k < 260 else 3.0 * np.sin(k * 7e-3)
            plant.step(0.0, 0.0, 1.5e4 if k > 600 else 0.0, float(tau_ref))
            rows.append(
                [
                    plant.x,
                    plant.v,
                    plant.i_q,
                    plant.i_d,
                    plant.tau_m,
                    plant.last_substeps,
                    plant.drive_u_q,
                    plant.drive_u_d,
                    plant.drive_i_q_ref,
                    plant.drive_limited,
                    *plant.y,
                ]
            )
        return plant.step_kind, np.array(rows)

    kind_c, compiled_rows = run()
    monkeypatch.setenv(plant_module.STEP_ENV, "interpreted")
    kind_i, interpreted_rows = run()
    assert (kind_c, kind_i[:11]) == ("compiled", "interpreted")
    assert compiled_rows[:, 9].max() > 0  # the voltage limit was met
    np.testing.assert_array_equal(compiled_rows, interpreted_rows)


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"x_noise": 2e-6},
        {"quantize_x": False, "flux_harmonics": False},
        {"measurement_noise": False},
        {"supply_disturbance": False},
        {"stiction": True, "k_env": 2e5},
    ],
)
@pytest.mark.parametrize("substeps", [None, 3])
def test_the_voltage_step_compiled_equals_interpreted(
    with_compiled, monkeypatch, changes, substeps
):
    """The voltage interface's step (``fast.VoltageStep.step``: the inverter's command, the
    sub-step rule, the RK4 step, the currents and the sensors in one call) over its
    switches: x noise, the quantizer, the measurement and supply noise, stiction, a fixed
    count and a count set on the running plant; through a command beyond
    ``U_COMMAND_MAX`` and a snapshot; compiled and interpreted agree to the last bit."""
    P = EmlaParameters(**changes)

    def run():
        plant = EmlaPlant(P, substeps=substeps, x0=0.1)
        rows = []
        for k in range(900):
            if k == 300:
                snap = plant.get_snapshot()
            if k == 450:
                plant.set_snapshot(snap)
            if k == 600:
                plant.substeps = 5 if substeps is None else None
            u_q = 1e200 if k == 20 else 120.0 * np.sin(k * 9e-3)
            plant.step(float(u_q), 4.0 * np.cos(k * 0.02), 1.5e4 if k > 500 else 0.0)
            rows.append(
                [
                    plant.x,
                    plant.v,
                    plant.i_q,
                    plant.i_d,
                    plant.x_true,
                    plant.v_true,
                    plant.tau_m,
                    plant.omega_m,
                    plant.last_substeps,
                    *plant.y,
                ]
            )
        return plant.step_kind, np.array(rows)

    kind_c, compiled_rows = run()
    monkeypatch.setenv(plant_module.STEP_ENV, "interpreted")
    kind_i, interpreted_rows = run()
    assert (kind_c, kind_i[:11]) == ("compiled", "interpreted")
    assert np.ptp(compiled_rows[:, 4]) > 1e-3  # the rod moved
    counts = compiled_rows[:, 8]
    if substeps is None:  # adaptive, then 5 set on the running plant
        assert (counts[600:] == 5).all() and (counts[:600] != 5).any()
    else:  # 3, then the adaptive rule
        assert (counts[:600] == 3).all() and (counts[600:] != 3).any()
    np.testing.assert_array_equal(compiled_rows, interpreted_rows)


@pytest.mark.parametrize("seed", ["emla:1:drive", "emla:7:sensors", 12345])
@pytest.mark.parametrize("drawn", [0, 3])
def test_normals_are_those_of_random_gauss_compiled_and_interpreted(compiled, seed, drawn):
    """``fast.Normals`` (CPython's MT19937 and ``gauss``), compiled and interpreted, from a
    ``random.Random``'s state (an odd number of draws leaves a value pending): the same
    values as ``rng.gauss(0.0, 1.0)`` over more than one refill of the 624 words, and the
    same state after."""
    import random

    for module in (compiled, fast):
        rng = random.Random(seed)
        for _ in range(drawn):
            rng.gauss(0.0, 1.0)
        gen = module.Normals(rng.getstate())
        got = gen.fill(700) + gen.fill(1) + gen.fill(0) + gen.fill(999)
        assert got == [rng.gauss(0.0, 1.0) for _ in range(1700)]
        assert gen.state() == rng.getstate()


def test_normals_refuse_what_is_not_a_random_state(compiled):
    import random

    for module in (compiled, fast):
        with pytest.raises(ValueError, match="not a random.Random state"):
            module.Normals((2, random.Random(1).getstate()[1], None))
        with pytest.raises(ValueError, match="not a random.Random state"):
            module.Normals((3, (1, 2, 3), None))


@pytest.mark.parametrize("with_gen", [False, True])
def test_a_noise_stream_hands_out_the_generators_values_across_blocks(compiled, with_gen):
    """``fast.NormalStream``, compiled (its block a C array) and interpreted, filled by a
    ``Normals`` or by a list function: reservations of 1-4 values over many blocks give
    ``rng.gauss``'s sequence; ``unread``/``load`` carry the values drawn ahead; a block
    of 0 or beyond the capacity, a reservation beyond the block and too many unread
    values are refused, naming them."""
    import random

    for module in (compiled, fast):
        rng = random.Random("emla:3:drive")
        want = [rng.gauss(0.0, 1.0) for _ in range(2000)]
        src = random.Random("emla:3:drive")
        if with_gen:
            s = module.NormalStream(None, 128, module.Normals(src.getstate()))
        else:
            s = module.NormalStream(module.Normals(src.getstate()).fill, 128)
        got = []
        k = 0
        while len(got) < 1500:
            k = k % 4 + 1
            got.extend(s.take(k))
        assert got[:1500] == want[:1500]
        rest = s.unread()
        assert 0 < len(rest) <= 128 and list(rest) == want[len(got) : len(got) + len(rest)]
        s.load((1.5, -2.5))
        assert s.take(2) == (1.5, -2.5)
        with pytest.raises(ValueError, match="129 values reserved, at most 128"):
            s.reserve(129)
        with pytest.raises(ValueError, match="257 unread values, at most 256"):
            s.load([0.0] * 257)
        for block in (0, 257):
            with pytest.raises(ValueError, match=f"block={block} must be 1 to 256"):
                module.NormalStream(s.fill, block)
        with pytest.raises(ValueError, match="a fill function or a Normals generator"):
            module.NormalStream(None, 128)


def test_a_snapshot_moves_between_the_compiled_and_the_interpreted_plant(
    with_compiled, monkeypatch
):
    """The noise streams' state has one form (``random.Random.getstate()``'s): a snapshot
    of a compiled plant continues bit for bit in an interpreted one, and back."""
    P = EmlaParameters(torque_interface=True)

    def steps(plant, n):
        out = []
        for k in range(n):
            plant.step(0.0, 0.0, 1e3, 0.5 + 0.1 * k)
            out.append((plant.x, plant.v, plant.i_q, plant.i_d, *plant.y))
        return out

    a = EmlaPlant(P)
    steps(a, 57)
    snap = a.get_snapshot()
    want = steps(a, 200)
    monkeypatch.setenv(plant_module.STEP_ENV, "interpreted")
    b = EmlaPlant(P)
    assert b.step_kind.startswith("interpreted")
    b.set_snapshot(snap)
    assert steps(b, 200) == want
    snap_b = b.get_snapshot()
    monkeypatch.delenv(plant_module.STEP_ENV)
    c = EmlaPlant(P)
    assert c.step_kind == "compiled"
    c.set_snapshot(snap_b)
    assert steps(c, 50) == steps(b, 50)
