"""The master's compiled hot loop (``cosim/engine/_hot_loop.py`` compiled by ``fmu_build.compiled``)
against the Python loop (``Master._steps``, the reference): the same recordings, array by
array, in the paper scenario through the FMUs (both algorithms), with Integer and Boolean
connections and recorded Integer outputs, with a decimating recorder, and when a run stops
(an FMU error, a Python error, Ctrl-C); the fallback and its reasons."""

from __future__ import annotations

import hashlib
import os
import signal
import threading
from pathlib import Path

import numpy as np
import pytest
from helpers_byo import _PAIR, _counters_ssp

from cosim.base.errors import RunInterrupted, SimulationAborted
from cosim.engine import compiled_loop
from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
from fmu_build import compiled as build

REPO = Path(__file__).resolve().parents[1]
LOOPS = ("compiled", "interpreted")


@pytest.fixture(scope="module")
def compiled_module():
    """The compiled loop, built (or found in the build cache) and loaded."""
    tools, missing = build.compiler()
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"CI must build the compiled loop: {missing}")
        pytest.skip(f"the compiled loop cannot be built here: {missing}")
    module, why = compiled_loop._load()
    assert module is not None, why
    return module


def _same(a, b) -> None:
    assert a.names == b.names and a.data.shape == b.data.shape
    for name in a.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def _both(monkeypatch, run):
    """``run()`` with the compiled loop, then with the Python loop: {loop: result}."""
    out = {}
    for loop in LOOPS:
        monkeypatch.setenv(compiled_loop.LOOP_ENV, loop)
        out[loop] = run()
    return out


def test_the_compiled_loop_is_compiled_from_this_source(compiled_module):
    assert compiled_module.__file__.endswith("_hot_loop_compiled.abi3.so")
    source = (REPO / "cosim" / "engine" / "_hot_loop.py").read_bytes()
    assert compiled_module.SOURCE_SHA256 == hashlib.sha256(source).hexdigest()
    # the loop is C: its per-step parts are not Python methods
    assert hasattr(compiled_module.CompiledLoop, "run")
    assert not hasattr(compiled_module.CompiledLoop, "_set")


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_paper_scenario_compiled_loop_equals_python_loop(
    compiled_module, fmu_dir, monkeypatch, algorithm
):
    """The paper scenario (330 s, load injected by the master, every non-ideality on)
    through the FMUs: the recording of the compiled loop equals the Python loop's."""
    scn = load_scenario(REPO / "scenarios" / "paper.toml")
    scn.algorithm = algorithm
    record = [
        "plant.x_true",
        "plant.v_true",
        "plant.tau_m",
        "plant.omega_m",
        "controller.i_q_ref",
        *(f"controller.e_{j}" for j in (1, 2, 3, 4)),
        *(f"controller.theta_hat_{j}" for j in (1, 2, 3, 4)),
    ]
    with Master(scn.system(fmu_dir, "drs-blf"), record=record) as m:
        recs = _both(monkeypatch, lambda: m.run(scn.duration))
    a, b = recs["compiled"], recs["interpreted"]
    assert a.meta["loop"] == "compiled"
    assert b.meta["loop"] == "interpreted (EMLA_COSIM_LOOP=interpreted)"
    assert len(a) == round(scn.duration / 1e-3) and "plant.F_L" in a.names
    _same(a, b)
    assert np.ptp(a["x_true"]) > 0.1 and a["plant.F_L"].max() == 25000.0


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_integer_and_boolean_connections_compiled_equal_python(
    compiled_module,
    counter,
    tmp_path,
    monkeypatch,
    algorithm,
):
    """Two C FMUs (tests/fixtures/counter, called with the GIL released) exchanging an
    Integer and a Boolean through mappings, every output recorded: the same rows both
    ways, and the rows tests/test_byo_discrete.py expects."""
    ssp = _counters_ssp(counter, tmp_path / "c.ssp", _PAIR, algorithm)
    with Master(ssp.system, record=ssp.record) as m:
        recs = _both(monkeypatch, lambda: m.run(0.2))
    _same(recs["compiled"], recs["interpreted"])
    rec = recs["compiled"]
    assert rec.meta["loop"] == "compiled" and len(rec) == 200
    k = np.arange(len(rec))
    np.testing.assert_array_equal(rec["a.count"], k)
    np.testing.assert_array_equal(rec["a.odd"], k % 2)
    expected = np.concatenate(
        [[0], np.cumsum([(100 if j == 2 else j) if j % 2 == 0 else 0 for j in range(len(rec) - 1)])]
    )
    np.testing.assert_array_equal(rec["b.count"], expected)


@pytest.mark.parametrize("every", [1, 7])
def test_recorded_integer_outputs_and_decimation_compiled_equal_python(
    compiled_module, fmu_dir, monkeypatch, every
):
    """Integer outputs recorded in the value row, with and without decimation (rows t_0,
    t_every, ...); more rows than the compiled loop keeps before appending them."""
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    scn.controller_parameters.setdefault("drs-blf", {})["rho_2"] = 0.002
    record = ["controller.constraint_events", "plant.x_true"]
    with Master(scn.system(fmu_dir, "drs-blf"), record=record, record_every=every) as m:
        recs = _both(monkeypatch, lambda: m.run(2.5))
    _same(recs["compiled"], recs["interpreted"])
    rec = recs["compiled"]
    assert len(rec) == -(-2500 // every) and rec["controller.constraint_events"][-1] >= 1


def _aborted(run):
    with pytest.raises(SimulationAborted) as ei:
        run()
    return ei.value


def test_fmu_error_mid_run_same_message_and_rows_both_ways(compiled_module, fmu_dir, monkeypatch):
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    sysd = scn.system(fmu_dir, "pid")
    sysd.injections[0] = type(sysd.injections[0])(
        "plant", "F_L", lambda t: float("nan") if t >= 1.5 else 0.0
    )
    with Master(sysd) as m:
        errs = _both(monkeypatch, lambda: _aborted(lambda: m.run(2.0)))
    a, b = errs["compiled"], errs["interpreted"]
    assert str(a) == str(b)
    assert "component 'plant'" in str(a) and "fmi2DoStep(t=1.500000, h=0.001)" in str(a)
    assert "F_L=nan" in str(a)  # the FMU's own log line
    assert len(a.result) == 1501
    _same(a.result, b.result)


def test_python_error_and_ctrl_c_mid_run_same_rows_both_ways(compiled_module, fmu_dir, monkeypatch):
    scn = load_scenario(REPO / "scenarios" / "short.toml")

    def broken(k, n):
        if k >= 1300:
            raise RuntimeError("display gone")

    def interrupt(k, n):
        if k >= 1200:
            raise KeyboardInterrupt

    with Master(scn.system(fmu_dir, "pid")) as m:
        errs = _both(
            monkeypatch, lambda: _aborted(lambda: m.run(2.0, progress=broken, progress_every=100))
        )
        stops = _both(
            monkeypatch,
            lambda: _aborted(lambda: m.run(2.0, progress=interrupt, progress_every=100)),
        )
    for got in (errs, stops):
        a, b = got["compiled"], got["interpreted"]
        assert str(a) == str(b) and type(a) is type(b)
        _same(a.result, b.result)
    assert "RuntimeError: display gone" in str(errs["compiled"])
    assert len(errs["compiled"].result) == 1300 and len(stops["compiled"].result) == 1200
    assert isinstance(stops["compiled"], RunInterrupted)


def test_sigint_stops_the_compiled_loop_between_steps(
    compiled_module,
    counter,
    tmp_path,
    monkeypatch,
):
    """SIGINT while the compiled loop runs C FMUs only (no Python code runs in the
    step): the loop runs Python's signal handler after each step and stops there, the
    rows kept."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        pytest.skip("SIGINT has no default Python handler here")
    monkeypatch.setenv(compiled_loop.LOOP_ENV, "compiled")
    ssp = _counters_ssp(counter, tmp_path / "c.ssp", _PAIR)
    n = 20_000_000
    with Master(ssp.system, record_every=10_000) as m:
        timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
        timer.start()  # the run's initialization takes milliseconds
        try:
            with pytest.raises(RunInterrupted, match="interrupted at t=") as ei:
                m.run(n * 1e-3)
        except KeyboardInterrupt:
            pytest.fail("SIGINT came before the run")
        finally:
            timer.cancel()
    done = ei.value.result.meta["steps_done"]
    assert 0 < done < n - 1
    assert len(ei.value.result) == done // 10_000 + 1


def test_without_the_compiled_loop_the_python_loop_runs(fmu_dir, monkeypatch):
    """No compiled loop (here: as if it could not be built): the Python loop runs, says
    why in the recording, and a run that asks for the compiled loop is refused before
    any step."""
    monkeypatch.setattr(
        compiled_loop,
        "_LOADED",
        {"module": None, "why": "no compiled loop (it cannot be built here)"},
    )
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    monkeypatch.delenv(compiled_loop.LOOP_ENV, raising=False)
    with Master(scn.system(fmu_dir, "pid")) as m:
        rec = m.run(0.5)
        assert rec.meta["loop"] == "interpreted (no compiled loop (it cannot be built here))"
        monkeypatch.setenv(compiled_loop.LOOP_ENV, "compiled")
        with pytest.raises(ImportError, match=r"EMLA_COSIM_LOOP=compiled: no compiled loop"):
            m.run(0.5)


def test_a_component_not_called_through_its_c_functions_takes_the_python_loop(
    compiled_module, fmu_dir, monkeypatch
):
    """A component whose hot-loop functions are not the library's own C functions (here
    one wrapped in Python) runs the Python loop, with the same numbers."""
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    monkeypatch.delenv(compiled_loop.LOOP_ENV, raising=False)
    with Master(scn.system(fmu_dir, "pid")) as m:
        fast = m.run(0.5)
        plant = next(fc for fc in m.components if fc.name == "plant")
        do_step = plant.bare["fmi2DoStep"]
        plant.bare = {**plant.bare, "fmi2DoStep": lambda *a: do_step(*a)}
        slow = m.run(0.5)
    assert fast.meta["loop"] == "compiled"
    assert slow.meta["loop"] == (
        "interpreted (component 'plant' is not called through its C functions)"
    )
    _same(fast, slow)


def test_a_bad_loop_choice_is_refused(fmu_dir, monkeypatch):
    monkeypatch.setenv(compiled_loop.LOOP_ENV, "fastest")
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    with (
        Master(scn.system(fmu_dir, "pid")) as m,
        pytest.raises(
            ValueError, match="EMLA_COSIM_LOOP='fastest' is not one of auto, compiled, interpreted"
        ),
    ):
        m.run(0.1)


def test_no_compiler_is_said_in_one_line(monkeypatch, capsys):
    monkeypatch.setattr(build, "compiler", lambda: ({}, "no C compiler found (cc, gcc)"))
    monkeypatch.setattr(build, "_said_fallback", set())
    assert build.compiled_module(compiled_loop.HOT_LOOP) is None
    assert build.compiled_module(compiled_loop.HOT_LOOP) is None
    assert capsys.readouterr().err == (
        "emla-cosim: no C compiler found (cc, gcc): the master runs its Python loop instead "
        'of the compiled one (docs/cosim.md, "The compiled loop")\n'
    )


def test_a_master_whose_steps_are_replaced_runs_them(compiled_module, fmu_dir, monkeypatch):
    """A master whose ``_steps`` is replaced (as cosim.engine.isolation's supervised child
    replaces it, to stream the rows) runs that replacement, not the compiled loop."""
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    monkeypatch.delenv(compiled_loop.LOOP_ENV, raising=False)
    calls = []
    with Master(scn.system(fmu_dir, "pid")) as m:
        fast = m.run(0.3)
        steps = m._steps

        def hooked(*args):
            calls.append(len(args))
            return steps(*args)

        m._steps = hooked
        rec = m.run(0.3)
    assert calls == [6] and fast.meta["loop"] == "compiled"
    assert rec.meta["loop"] == "interpreted (Master._steps is replaced for this master)"
    _same(fast, rec)


def test_emla_cosim_build_builds_the_compiled_loop_and_says_which_loop_runs(
    compiled_module, monkeypatch, tmp_path, capsys
):
    """``emla-cosim build`` ends with one line naming the master loop it built, so no run
    waits for the loop's build; without it, the line says why the Python loop runs."""
    from cosim.cli import main

    assert main(["build", "--fmu-dir", str(tmp_path / "fmus")]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == f"master loop: compiled ({compiled_module.__file__})"
    monkeypatch.setattr(
        compiled_loop,
        "_LOADED",
        {"module": None, "why": "no compiled loop (it cannot be built here)"},
    )
    assert compiled_loop.prepare() == (
        "master loop: Python (no compiled loop (it cannot be built here))"
    )
