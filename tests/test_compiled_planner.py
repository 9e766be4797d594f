"""The planner's compiled evaluation (``emla_controller_fmu/quintic_eval.py`` compiled by
``fmu_build.compiled``) against the same file interpreted: the same (x, v, a) and jerk to
the last bit at the knots and next to them, before the first and after the last waypoint
and at random times in and out of order; the same errors; the guarded import's fallback;
the trajectory FMU carries the compiled evaluation, logs which form it runs and records
the same numbers with either."""

from __future__ import annotations

import hashlib
import math
import random
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import load_compiled_form

import emla_controller_fmu.planner as planner
from emla_controller_fmu import quintic_eval
from emla_controller_fmu.planner import QuinticTrajectory, Waypoint, paper_waypoints
from fmu_build import compiled as build

MODULE = "emla_controller_fmu._quintic_eval_compiled"
GENERAL = [
    Waypoint(1.0, 0.10, 0.02, -0.01),
    Waypoint(3.0, 0.20, -0.05, 0.03),
    Waypoint(4.5, 0.15, 0.0, 0.0),
    Waypoint(7.0, 0.30, 0.04, 0.0),
    Waypoint(8.0, 0.30, 0.0, -0.02),
]


@pytest.fixture(scope="module")
def compiled():
    """The compiled evaluation, loaded from the build's binary (not through
    evaluation_module)."""
    return load_compiled_form(MODULE, "the compiled evaluation")


@pytest.fixture
def with_compiled(compiled, monkeypatch):
    monkeypatch.setitem(sys.modules, MODULE, compiled)
    monkeypatch.delenv(planner.EVALUATION_ENV, raising=False)
    return compiled


def _both(waypoints, monkeypatch):
    """The trajectory through *waypoints*, compiled and interpreted."""
    monkeypatch.setenv(planner.EVALUATION_ENV, "compiled")
    fast = QuinticTrajectory(waypoints)
    monkeypatch.setenv(planner.EVALUATION_ENV, "interpreted")
    slow = QuinticTrajectory(waypoints)
    assert fast.evaluation_kind == "compiled"
    assert slow.evaluation_kind.startswith("interpreted")
    return fast, slow


def _times(waypoints, n=4000):
    """Every knot and the floats next to it, before the first and after the last
    waypoint, 1 ms steps from before the start to past the end, and random times."""
    rng = random.Random(7)
    t0, t1 = waypoints[0].t, waypoints[-1].t
    ts = [-1.0, t0 - 1e-3, t1 + 1e-3, t1 + 10.0, 0.0, -0.0]
    for w in waypoints:
        ts += [w.t, math.nextafter(w.t, -math.inf), math.nextafter(w.t, math.inf)]
    ts += [t0 - 0.5 + k * 1e-3 for k in range(int((t1 - t0 + 1.0) / 1e-3))]
    ts += [rng.uniform(t0 - 1.0, t1 + 1.0) for _ in range(n)]
    return ts


def test_the_compiled_module_is_compiled_from_this_source(compiled):
    assert compiled.__file__.endswith("_quintic_eval_compiled.abi3.so")
    assert hasattr(quintic_eval.QuinticSegments, "_load")
    assert not hasattr(compiled.QuinticSegments, "_load")  # a C function of the type
    with open(quintic_eval.__file__, "rb") as fh:
        assert compiled.SOURCE_SHA256 == hashlib.sha256(fh.read()).hexdigest()


@pytest.mark.parametrize("name", ["paper", "general"])
@pytest.mark.parametrize("order", ["forward", "random"])
def test_compiled_evaluation_equals_interpreted_to_the_bit(with_compiled, monkeypatch, name, order):
    waypoints = paper_waypoints() if name == "paper" else GENERAL
    fast, slow = _both(waypoints, monkeypatch)
    ts = _times(waypoints)
    if order == "random":
        random.Random(3).shuffle(ts)
    else:
        ts.sort()
    got = [(fast.evaluate(t), fast.jerk(t)) for t in ts]
    want = [(slow.evaluate(t), slow.jerk(t)) for t in ts]
    assert got == want  # floats compared exactly (-0.0 == 0.0 is checked below)
    assert [math.copysign(1.0, v) for r, _ in got for v in r] == [
        math.copysign(1.0, v) for r, _ in want for v in r
    ]
    w0, w1 = waypoints[0], waypoints[-1]
    assert fast.evaluate(w0.t - 1.0) == (w0.x, 0.0, 0.0)
    assert fast.evaluate(w1.t) == (w1.x, w1.v, w1.a)
    assert fast.evaluate(w1.t + 1.0) == (w1.x, 0.0, 0.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_the_same_errors_either_way(with_compiled, monkeypatch, bad):
    for traj in _both(GENERAL, monkeypatch):
        with pytest.raises(ValueError, match=r"^t=.* is not finite$"):
            traj.evaluate(bad)
        with pytest.raises(ValueError, match=r"^t=.* is not finite$"):
            traj.jerk(bad)


def test_the_evaluation_falls_back_on_any_import_error(monkeypatch, unimportable):
    want = [QuinticTrajectory(GENERAL).evaluate(t) for t in _times(GENERAL, 500)]
    unimportable(
        "emla_controller_fmu", "_quintic_eval_compiled", "libm.so.6: version `GLIBC_9.99' not found"
    )
    monkeypatch.delenv(planner.EVALUATION_ENV, raising=False)
    module, kind = planner.evaluation_module()
    assert module is quintic_eval
    why = "no compiled planner evaluation: libm.so.6: version `GLIBC_9.99' not found"
    assert kind == f"interpreted ({why})"
    traj = QuinticTrajectory(GENERAL)
    assert traj.evaluation_kind == kind
    assert [traj.evaluate(t) for t in _times(GENERAL, 500)] == want
    monkeypatch.setenv(planner.EVALUATION_ENV, "compiled")
    with pytest.raises(ImportError, match="EMLA_COSIM_PLANNER=compiled: no compiled planner"):
        QuinticTrajectory(GENERAL)


def test_a_compiled_evaluation_of_another_source_is_not_used(with_compiled, monkeypatch):
    monkeypatch.setattr(planner, "_EVALUATION_SHA256", "0" * 64)
    module, kind = planner.evaluation_module()
    assert module is quintic_eval
    assert kind.startswith("interpreted (the compiled planner evaluation ")
    assert kind.endswith("is of another emla_controller_fmu/quintic_eval.py)")


def test_no_compiler_is_said_in_one_line(monkeypatch, capsys):
    monkeypatch.setattr(build, "compiler", lambda: ({}, "no C compiler found (cc, gcc)"))
    monkeypatch.setattr(build, "_said_fallback", set())
    assert build.compiled_module(MODULE) is None
    assert capsys.readouterr().err == (
        "build_fmu: no C compiler found (cc, gcc): the planner runs its interpreted "
        'evaluation instead of the compiled one (docs/fmi-build.md, "The compiled step")\n'
    )


def test_the_trajectory_fmu_carries_the_compiled_evaluation_and_records_the_same(
    compiled, fmu_dir, fmu_instance, monkeypatch
):
    """The trajectory FMU's recording with the compiled evaluation and with the file
    interpreted: the same outputs to the last bit, and the planner's own numbers; the FMU
    logs which form it runs (``compiled`` makes a missing compiled form an error)."""
    with zipfile.ZipFile(fmu_dir / "QuinticTrajectory.fmu") as zf:
        assert zf.read(f"resources/emla_controller_fmu/{Path(compiled.__file__).name}") == (
            Path(compiled.__file__).read_bytes()
        )
    monkeypatch.setenv(planner.EVALUATION_ENV, "interpreted")
    core = QuinticTrajectory(paper_waypoints())
    want = [core.evaluate(k * 1e-3) for k in range(1, 20001)]
    rows = {}
    for choice, said_want in (
        ("compiled", "trajectory evaluation: compiled"),
        ("interpreted", "trajectory evaluation: interpreted (EMLA_COSIM_PLANNER="),
    ):
        monkeypatch.setenv(planner.EVALUATION_ENV, choice)
        inst = fmu_instance("QuinticTrajectory", name=f"traj_{choice}")
        try:
            inst.init()
            out = []
            for k in range(20000):  # 0 .. 20 s: the first cycle's forward move and hold
                inst.step(k * 1e-3)
                out.append(tuple(inst.get("x_ref", "v_ref", "a_ref")))
            said = [m for _, _, m in inst.messages if "trajectory evaluation" in m]
        finally:
            inst.close()
        assert len(said) == 1 and said[0].startswith(f"traj_{choice}: {said_want}"), said
        rows[choice] = out
    assert rows["compiled"] == rows["interpreted"] == want


def test_the_held_reference_is_the_evaluation_in_both_forms(with_compiled, monkeypatch):
    """``QuinticSegments.advance(t)`` holds what ``evaluate(t)`` gives and ``read(slots)``
    returns it, in any order of the slots, compiled and interpreted; a bad slot or a
    non-finite time is refused by name and the held reference stays."""
    fast, slow = _both(GENERAL, monkeypatch)
    for traj in (fast, slow):
        seg = traj.segments
        assert seg.read((0, 1, 2)) == [GENERAL[0].x, 0.0, 0.0]  # before the first advance
        for t in _times(GENERAL, 600):
            seg.advance(t)
            want = list(traj.evaluate(t))
            assert seg.read((0, 1, 2)) == want
            assert seg.read((2, 0)) == [want[2], want[0]]
        with pytest.raises(IndexError, match=r"held reference 3: 0 \(x\), 1 \(v\) or 2 \(a\)"):
            seg.read((0, 3))
        with pytest.raises(ValueError, match="t=nan is not finite"):
            seg.advance(math.nan)
        assert seg.read((0, 1, 2)) == want
        assert seg.read(()) == []


def test_the_trajectory_fmu_reads_its_held_reference(tmp_path):
    """The trajectory FMU's outputs through the fast path, the generic path and its
    attributes are the core's evaluation at the FMU's time, also after an FMU state is
    restored (the reference of the restored time)."""
    from fmu_src.quintic_trajectory_fmu import QuinticTrajectory as TrajectoryFmu

    fmu = TrajectoryFmu(instance_name="q", resources=str(tmp_path))
    fmu.setup_experiment(0.0)
    fmu.enter_initialization_mode()
    core = QuinticTrajectory(paper_waypoints())
    vr = {v.name: k for k, v in fmu.vars.items()}
    outs = [vr[n] for n in ("x_ref", "v_ref", "a_ref")]
    assert fmu.get_real(outs) == list(core.evaluate(0.0))  # the initial values
    fmu.exit_initialization_mode()
    h, state = 1e-3, None
    for k in range(3000):
        if k == 1000:
            state, at = fmu._get_fmu_state(), list(core.evaluate(k * h))
        assert fmu.do_step(k * h, h)
        want = list(core.evaluate((k + 1) * h))
        assert fmu.get_real(outs) == want
        assert fmu.get_real(outs[::-1]) == want[::-1]
    assert [fmu.x_ref, fmu.v_ref, fmu.a_ref] == want
    assert fmu.get_real([outs[1], vr["n_waypoints"]]) == [want[1], 0.0]  # the generic path
    fmu._apply_fmu_state(state)
    assert fmu.get_real(outs) == at
