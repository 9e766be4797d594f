"""The DRS-BLF law's compiled form (``emla_controller_fmu/drs_blf_law.py`` compiled by
``fmu_build.compiled``) against the same file interpreted: the same outputs and state to
the last bit for DRS-BLF and DRS-BLF-I in both interfaces, through the barrier's held band,
the saturations and the anti-windup; the guarded import's fallback; the controller FMUs
carry the compiled law and log which form they run."""

from __future__ import annotations

import random
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import load_compiled_form

import emla_controller_fmu.drs_blf as drs_blf_module
from emla_controller_fmu import drs_blf_law
from emla_controller_fmu.drs_blf import DrsBlfController, DrsBlfParameters
from emla_controller_fmu.drs_blf_i import DrsBlfIController, DrsBlfIParameters
from fmu_build import compiled as build

MODULE = "emla_controller_fmu._drs_blf_law_compiled"


@pytest.fixture(scope="module")
def compiled():
    """The compiled law, loaded from the build's binary (not through law_module)."""
    return load_compiled_form(MODULE, "the compiled law")


@pytest.fixture
def with_compiled(compiled, monkeypatch):
    monkeypatch.setitem(sys.modules, MODULE, compiled)
    monkeypatch.delenv(drs_blf_module.LAW_ENV, raising=False)
    return compiled


def _samples(ctl, n=3000):
    """The controller on random inputs with bursts that reach the barrier's held band,
    the torque limit and the anti-windup, committing two samples of three: every output
    and the state each sample leads to."""
    rng = random.Random(5)
    rows = []
    for k in range(n):
        big = 5.0 if k % 500 < 20 else 1.0
        uq, ud = ctl.command(
            0.05 + 0.01 * rng.random(),
            0.02 * rng.gauss(0, 1),
            0.05 + big * 0.006 * rng.gauss(0, 1),
            big * 0.03 * rng.gauss(0, 1),
            20 * rng.gauss(0, 1),
            5 * rng.gauss(0, 1),
        )
        rows.append(
            (
                uq,
                ud,
                tuple(ctl.e),
                tuple(ctl.phi),
                tuple(ctl.saturated),
                ctl.u1,
                ctl.tau_ref,
                ctl.i_q_ref,
                tuple(ctl.theta_next),
                tuple(ctl.violated_next),
                tuple(ctl.events_next),
                ctl.constraint_events_next,
                getattr(ctl, "tau_i_next", None),
                getattr(ctl, "integral_held", None),
            )
        )
        if k % 3 != 2:
            ctl.commit()
        # the committed state, and the row the direct loop records from the law
        rows.append(
            (
                tuple(ctl.theta),
                tuple(ctl.violated),
                tuple(ctl.events),
                ctl.constraint_events,
                getattr(ctl, "tau_i", None),
                ctl.law.held_outputs(),
            )
        )
    return rows


@pytest.mark.parametrize("tau_max", [98.0, 5.0])
@pytest.mark.parametrize("current_loop", [True, False])
@pytest.mark.parametrize("integral", [False, True])
def test_compiled_law_equals_interpreted_law_to_the_bit(
    with_compiled, monkeypatch, integral, current_loop, tau_max
):
    if integral:

        def make():
            return DrsBlfIController(
                DrsBlfIParameters(
                    current_loop=current_loop,
                    tau_max=tau_max,
                    tau_min=-tau_max,
                    ki_2=5e4,
                    rho_2=0.03,
                )
            )
    else:

        def make():
            return DrsBlfController(
                DrsBlfParameters(
                    current_loop=current_loop,
                    tau_max=tau_max,
                    tau_min=-tau_max,
                    zeta_1=1e-3,
                    rho_1=0.008,
                )
            )

    fast = make()
    assert fast.law_kind == "compiled"
    got = _samples(fast)
    monkeypatch.setenv(drs_blf_module.LAW_ENV, "interpreted")
    slow = make()
    assert slow.law_kind == "interpreted (EMLA_COSIM_LAW=interpreted)"
    want = _samples(slow)
    assert got == want
    samples = got[0::2]
    assert any(r[11] for r in samples)  # constraint events happened
    assert any(r[4][0] for r in samples)  # the torque limit was met
    if integral:
        assert any(r[13] for r in samples) and not all(r[13] for r in samples)  # held, not


@pytest.mark.parametrize("integral", [False, True])
def test_a_snapshot_restores_the_laws_state_in_both_forms(with_compiled, monkeypatch, integral):
    """The state lives in the typed law: a snapshot of one form restored into a fresh
    controller of either form continues with the same outputs, to the last bit."""
    make = DrsBlfIController if integral else DrsBlfController

    def controller(form):
        if form == "interpreted":
            monkeypatch.setenv(drs_blf_module.LAW_ENV, "interpreted")
        else:
            monkeypatch.delenv(drs_blf_module.LAW_ENV, raising=False)
        return make()

    first = controller("compiled")
    _samples(first, n=700)  # events, held band, an uncommitted command at the end
    snap = first.get_snapshot()
    after = _samples(first, n=300)
    for form in ("compiled", "interpreted"):
        again = controller(form)
        assert again.law_kind.startswith(form)
        again.set_snapshot(snap)
        assert again.get_snapshot() == snap
        assert _samples(again, n=300) == after


def test_the_controllers_values_are_the_laws(with_compiled):
    """The controller's attributes read its law; the outputs are not writable there."""
    c = DrsBlfIController()
    c.step(0.05, 0.01, 0.0502, 0.0, 1.0, 0.2)
    law = c.law
    assert c.e == [law.e1, law.e2, law.e3, law.e4] and c.e[0] == pytest.approx(0.0002)
    assert c.theta == [law.th1, law.th2, law.th3, law.th4] == c.theta_next
    assert (c.tau_ref, c.u_q, c.tau_i, c.integral_held) == (
        law.tau_ref,
        law.u_q,
        law.tau_i,
        law.held,
    )
    assert c.command == law.command and c.commit == law.commit  # one call per sample
    with pytest.raises(AttributeError):
        c.e = [0.0] * 4
    with pytest.raises(AttributeError):
        law.u_q = 1.0  # an output of the law's command: read-only
    c.tau_i = 0.5  # the integral's committed state may be set (a state to start from)
    assert law.tau_i == 0.5 and c.tau_i_next != 0.5
    with pytest.raises(ValueError, match=r"x=nan"):
        c.command(0.05, 0.0, float("nan"), 0.0, 0.0, 0.0)
    # finite inputs the arithmetic overflows on: named, nothing changed
    from test_drs_blf import OVERFLOW_MESSAGE, OVERFLOWING_INPUTS

    before = c.get_snapshot()
    with pytest.raises(ValueError, match=OVERFLOW_MESSAGE):
        c.command(*OVERFLOWING_INPUTS)
    assert c.get_snapshot() == before and c.law_kind == "compiled"


def test_the_law_module_falls_back_on_any_import_error(monkeypatch, unimportable):
    unimportable(
        "emla_controller_fmu", "_drs_blf_law_compiled", "libm.so.6: version `GLIBC_9.99' not found"
    )
    monkeypatch.delenv(drs_blf_module.LAW_ENV, raising=False)
    module, kind = drs_blf_module.law_module()
    assert module is drs_blf_law
    assert kind == "interpreted (no compiled law: libm.so.6: version `GLIBC_9.99' not found)"
    assert DrsBlfController().law_kind == kind
    monkeypatch.setenv(drs_blf_module.LAW_ENV, "compiled")
    with pytest.raises(ImportError, match="EMLA_COSIM_LAW=compiled: no compiled law"):
        DrsBlfController()


def test_a_compiled_law_of_another_source_is_not_used(with_compiled, monkeypatch):
    monkeypatch.setattr(drs_blf_module, "_LAW_SHA256", "0" * 64)
    module, kind = drs_blf_module.law_module()
    assert module is drs_blf_law
    assert kind.startswith("interpreted (the compiled law ")
    assert kind.endswith("is of another emla_controller_fmu/drs_blf_law.py)")


def test_a_bad_law_choice_is_refused(monkeypatch):
    monkeypatch.setenv(drs_blf_module.LAW_ENV, "fastest")
    with pytest.raises(
        ValueError, match="EMLA_COSIM_LAW='fastest' is not one of auto, compiled, interpreted"
    ):
        DrsBlfController()


def test_no_compiler_is_said_in_one_line(monkeypatch, capsys):
    monkeypatch.setattr(build, "compiler", lambda: ({}, "no C compiler found (cc, gcc)"))
    monkeypatch.setattr(build, "_said_fallback", set())
    assert build.compiled_module("emla_controller_fmu") is None
    assert capsys.readouterr().err == (
        "build_fmu: no C compiler found (cc, gcc): the DRS-BLF controllers run their "
        'interpreted law instead of the compiled one (docs/controller.md, "The compiled '
        'law")\n'
    )


@pytest.mark.parametrize("model", ["DrsBlfController", "DrsBlfIController"])
def test_the_controller_fmus_carry_the_compiled_law_and_log_which_they_run(
    compiled, fmu_dir, fmu_instance, monkeypatch, model
):
    with zipfile.ZipFile(fmu_dir / f"{model}.fmu") as zf:
        assert (
            zf.read("resources/emla_controller_fmu/_drs_blf_law_compiled.abi3.so")
            == Path(compiled.__file__).read_bytes()
        )
    for choice, want in (
        ("auto", "controller law: compiled"),
        ("interpreted", "controller law: interpreted (EMLA_COSIM_LAW="),
    ):
        monkeypatch.setenv(drs_blf_module.LAW_ENV, choice)
        inst = fmu_instance(model, name=f"ctl_{choice}")
        try:
            inst.fmu.setupExperiment(startTime=0.0)
            inst.fmu.enterInitializationMode()
            inst.fmu.exitInitializationMode()
            inst.step(0.0)
            said = [m for _, _, m in inst.messages if "controller law" in m]
        finally:
            inst.close()
        assert len(said) == 1 and said[0].startswith(f"ctl_{choice}: {want}"), said
