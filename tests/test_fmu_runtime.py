"""What runs inside our pythonfmu FMUs (fmu_src): bundled packages imported from the FMU's
resources, exceptions and calls after a fatal error, the value-reference fast paths,
communication-point checks, the generated accessors."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
from fmpy.fmi2 import (
    fmi2Fatal,
)
from helpers_lag import REPO, _fmpy_script


def test_bundled_packages_import_in_fresh_process(probe_fmu, tmp_path):
    """`python -I` from an empty dir: fmu_src and probe_pkg can only come from
    the FMU's resources/ folder."""
    code = textwrap.dedent(
        f"""
        import sys
        from fmpy import simulate_fmu
        res = simulate_fmu({str(probe_fmu)!r}, stop_time=0.01, output_interval=0.001,
                           output=['magic'])
        print(res['magic'][-1])
        print(sys.modules['probe_pkg'].__file__)
        print(sys.modules['fmu_src'].__file__)
        """
    )
    r = subprocess.run(
        [sys.executable, "-I", "-c", code], cwd=tmp_path, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stdout + r.stderr
    magic, origin, fmu_src_file = r.stdout.split()[-3:]
    assert float(magic) == 42.0
    assert origin.endswith("resources/probe_pkg/__init__.py")
    assert fmu_src_file.endswith("resources/fmu_src/__init__.py")
    assert str(REPO) not in fmu_src_file


def test_exception_in_do_step_is_fatal(probe_fmu, tmp_path):
    """A Python exception in a pythonfmu callback -> fmi2Fatal (documented)."""
    code = _fmpy_script(
        probe_fmu,
        "p",
        """
        f.doStep(0.0, 0.001)
        f.setReal([0], [1.0])
        try:
            f.doStep(0.001, 0.001)
            print('STATUS 0')
        except FMICallException as e:
            print('STATUS', e.status)
        """,
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert f"STATUS {fmi2Fatal}" in r.stdout, r.stdout + r.stderr
    assert "probe raised at t=0.001" in r.stdout


def test_calls_after_a_fatal_error_get_fatal_not_a_crash(probe_fmu, tmp_path, fmu_bridge):
    """With the patched binary (fmu_build/pythonfmu_export, patch 0005), every call on an
    instance after its fmi2Fatal gets fmi2Fatal with a message, 100 times, and the process
    exits 0.  pythonfmu's stock binary released the instance's objects without clearing
    its pointers: such calls were a use-after-free (the host segfaulted)."""
    if fmu_bridge != "patched":
        pytest.skip("the FMUs carry pythonfmu's stock binary (no C++ compiler here)")
    code = _fmpy_script(
        probe_fmu,
        "p",
        """
        f.doStep(0.0, 0.001)
        f.setReal([0], [1.0])
        statuses = set()
        for call in [lambda: f.doStep(0.001, 0.001)] + 100 * [
                lambda: f.getReal([0]), lambda: f.setReal([0], [2.0]),
                lambda: f.doStep(0.001, 0.001), lambda: f.terminate()]:
            try:
                call()
                statuses.add(0)
            except FMICallException as e:
                statuses.add(e.status)
        f.fmi2FreeInstance(f.component)
        print('STATUSES', sorted(statuses))
        """,
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"STATUSES [{fmi2Fatal}]" in r.stdout, r.stdout + r.stderr
    assert "the instance was lost in an earlier fatal error" in r.stdout + r.stderr


def test_value_reference_list_plans_stay_bounded_and_exact(tmp_path):
    """The adapters cache a fast-path plan per value-reference list a host uses; a host
    sending ever new lists (here: 400 random subsets, inputs, outputs and parameters
    mixed) gets the same values as one-by-one reads, and the caches stay bounded."""
    import random

    from fmu_src import access
    from fmu_src.drs_blf_fmu import DrsBlfController

    s = DrsBlfController(instance_name="c", resources=str(tmp_path))
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    vr = {v.name: k for k, v in s.vars.items()}
    reals = [k for k, v in s.vars.items() if type(v).__name__ == "Real"]
    inputs = [vr[n] for n in ("x_ref", "v_ref", "x", "v", "i_q", "i_d")]
    rng = random.Random(2)
    for k in range(400):
        values = [
            0.05,
            0.0,
            0.05 + rng.gauss(0, 0.002),
            rng.gauss(0, 0.01),
            rng.gauss(0, 5),
            rng.gauss(0, 2),
        ]
        order = rng.sample(range(6), rng.randint(1, 6))
        s.set_real([inputs[i] for i in order], [values[i] for i in order])
        subset = rng.sample(reals, rng.randint(1, len(reals)))
        got = s.get_real(subset)
        assert got == [s.get_real([r])[0] for r in subset]
        assert s.do_step(k * 1e-3, 1e-3)
    assert len(s._get_plans) <= access._MAX_PLANS
    assert len(s._set_plans) <= access._MAX_PLANS


@pytest.mark.parametrize("start", [0.0, 12.345])
def test_communication_points_counted_or_accumulated_are_accepted(tmp_path, start):
    """doStep's fast path accepts t_k = t0 + k h exactly and the end of the previous step
    exactly; a host accumulating t += h (drifting from k h) goes through the tolerant
    check and is accepted too; a gap is refused (Discard) and the right point still works."""
    from fmu_src.quintic_trajectory_fmu import QuinticTrajectory

    def fresh():
        s = QuinticTrajectory(instance_name="q", resources=str(tmp_path))
        s.setup_experiment(start)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        return s

    h = 1e-3
    counted, accumulated = fresh(), fresh()
    t = start
    for k in range(5000):
        assert counted.do_step(start + k * h, h)
        assert accumulated.do_step(t, h)
        t += h
    assert counted.x_ref == accumulated.x_ref
    assert not counted.do_step(start + 5001 * h, h)  # a gap of one step
    assert counted.do_step(start + 5000 * h, h)


def test_generated_accessors_equal_their_readable_forms():
    """fmu_src.accessors: the generated reader and writer give what attrgetter and setattr
    give, for plain, dotted and indexed specs; names and indices are checked first."""
    from types import SimpleNamespace

    from fmu_src import accessors as A

    def obj():
        return SimpleNamespace(a=1.5, b=[0.25, -2.0, 7.0], c=SimpleNamespace(d=3.0), e=-0.0)

    specs = [("a", None), ("b", 2), ("c.d", None), ("b", 0), ("e", None)]
    o = obj()
    assert A.reader(specs)(o) == A.plain_reader(specs)(o) == [1.5, 7.0, 3.0, 0.25, -0.0]
    for names, values in ((("a", "e"), (4.0, float("nan"))), (("a",), (1e308,))):
        p, q = obj(), obj()
        A.writer(names)(p, values)
        A.plain_writer(names)(q, values)
        assert repr(vars(p)) == repr(vars(q))
    for bad in ((("a b", None),), (("a", "1"),), (("a", True),), (("__import__('os')", None),)):
        with pytest.raises(ValueError, match="not an"):
            A.reader(list(bad))
    with pytest.raises(ValueError, match="not an attribute path"):
        A.writer(("a;b",))
    with pytest.raises(ValueError):  # a wrong number of values: both refuse
        A.writer(("a", "e"))(obj(), (1.0,))
    with pytest.raises(ValueError):
        A.plain_writer(("a", "e"))(obj(), (1.0,))
