"""The lag test FMU run by hosts: fmpy's simulate_fmu and command line against the analytic
solution, and the native hosts (ecos CLI, libcosim) against fmpy, in subprocesses."""

from __future__ import annotations

import csv
import os
import subprocess
import sys

import numpy as np
import pytest
from fmpy import simulate_fmu
from helpers_lag import REPO, H, _skip_or_fail, lag_analytic

# --- simulation with fmpy ----------------------------------------------------------


def test_simulate_fmu_matches_analytic(lag_fmu):
    T, K = 0.02, 2.5
    inp = np.array([(0.0, 1.0), (1.0, 1.0)], dtype=[("time", float), ("u", float)])
    res = simulate_fmu(
        str(lag_fmu),
        stop_time=0.3,
        output_interval=0.001,
        input=inp,
        start_values={"T": T, "K": K},
        output=["y"],
    )
    assert len(res) == 301
    np.testing.assert_allclose(res["time"], np.arange(301) * H, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["y"], lag_analytic(res["time"], T, K), rtol=0, atol=1e-12)


def test_simulate_fmu_with_wrong_interval_stops_early(lag_fmu):
    """fmpy treats pythonfmu's Discard as 'terminated' (pythonfmu reports
    fmi2Terminated=true) and returns a truncated result without raising."""
    res = simulate_fmu(str(lag_fmu), stop_time=0.1, output_interval=0.002)
    assert res["time"][-1] == 0.0


def test_fmpy_command_line_simulate(lag_fmu, tmp_path):
    inp = tmp_path / "in.csv"
    with open(inp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "u"])
        w.writerows([(0.0, 1.0), (0.05, 1.0)])
    out = tmp_path / "out.csv"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "fmpy",
            "simulate",
            str(lag_fmu),
            "--input-file",
            str(inp),
            "--output-file",
            str(out),
            "--stop-time",
            "0.05",
            "--output-interval",
            "0.001",
            "--start-values",
            "T",
            "0.01",
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert len(data) == 51
    np.testing.assert_allclose(data["y"], lag_analytic(data["time"], T=0.01), atol=1e-9)


# --- native host (ecos CLI, C++), libcosim ------------------------------------------


@pytest.mark.slow
def test_native_host_matches_fmpy(lag_fmu, tmp_path, native_tool):
    run_native = native_tool("run_native")
    try:
        run_native.install()
    except (run_native.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        _skip_or_fail(
            f"native FMI host (ecos from PyPI ecospy + Debian libtbb12) unavailable: {exc}"
        )
    # piecewise-constant input on the 1 ms grid
    t = np.arange(201) * H
    u = np.where(t < 0.05, 1.0, np.where(t < 0.12, -0.5, 0.25))
    inp = tmp_path / "in.csv"
    with open(inp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "u"])
        w.writerows((repr(float(a)), repr(float(b))) for a, b in zip(t, u, strict=True))
    out = tmp_path / "native.csv"
    run_native.run(lag_fmu, inp, out, stop_time=0.2, params={"T": 0.03, "K": 1.5})
    nat = np.genfromtxt(out, delimiter=",", names=True)

    ref = simulate_fmu(
        str(lag_fmu),
        stop_time=0.2,
        output_interval=H,
        input=np.genfromtxt(inp, delimiter=",", names=True),
        start_values={"T": 0.03, "K": 1.5},
        output=["y", "u"],
    )
    assert len(nat) == len(ref) == 201
    np.testing.assert_allclose(nat["time"], ref["time"], atol=1e-12)
    # ecos 0.7.2 prints values with 6 decimals
    np.testing.assert_allclose(nat["y"], ref["y"], rtol=0, atol=5.1e-7)
    np.testing.assert_allclose(nat["T"], 0.03, atol=5.1e-7)
    assert abs(ref["y"]).max() > 0.5  # the comparison is not trivial


@pytest.mark.slow
def test_libcosim_host_matches_fmpy_exactly(lag_fmu, tmp_path):
    """Second independent host: libcosim (C++, FMI Library) from PyPI libcosimpy,
    run in a subprocess; full double precision, so the match must be exact."""
    script = REPO / "tools" / "native_host" / "run_libcosim.py"
    inst = subprocess.run(
        [sys.executable, "-c", f"import runpy; runpy.run_path({str(script)!r})['install']()"],
        capture_output=True,
        text=True,
    )
    if inst.returncode != 0:
        _skip_or_fail(f"libcosimpy (PyPI) cannot be installed: {inst.stderr.strip()[-500:]}")
    t = np.arange(151) * H
    u = np.where(t < 0.04, 0.5, -1.0) + np.where(t >= 0.1, 3.0, 0.0)
    inp = tmp_path / "in.csv"
    with open(inp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "u"])
        w.writerows((repr(float(a)), repr(float(b))) for a, b in zip(t, u, strict=True))
    out = tmp_path / "libcosim.csv"
    r = subprocess.run(
        [
            sys.executable,
            str(script),
            str(lag_fmu),
            "-i",
            str(inp),
            "-o",
            str(out),
            "--stop-time",
            "0.15",
            "--param",
            "T=0.015",
            "--param",
            "K=-0.8",
        ],  # fmt: skip
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    lc = np.genfromtxt(out, delimiter=",", names=True)
    ref = simulate_fmu(
        str(lag_fmu),
        stop_time=0.15,
        output_interval=H,
        input=np.genfromtxt(inp, delimiter=",", names=True),
        start_values={"T": 0.015, "K": -0.8},
        output=["y"],
    )
    assert len(lc) == 150
    np.testing.assert_allclose(lc["time"], ref["time"][1:], atol=1e-12)
    np.testing.assert_array_equal(lc["y"], ref["y"][1:])


@pytest.mark.slow
def test_native_host_fails_on_discarded_step(lag_fmu, tmp_path, native_tool):
    run_native = native_tool("run_native")
    try:
        run_native.install()
    except (run_native.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"native FMI host unavailable: {exc}")
    inp = tmp_path / "in.csv"
    inp.write_text("time,u\n0.0,1.0\n0.01,1.0\n")
    with pytest.raises(run_native.NativeHostError) as exc:
        run_native.run(lag_fmu, inp, tmp_path / "out.csv", stop_time=0.01, step=0.002)
    assert "communicationStepSize=0.002" in str(exc.value)


@pytest.mark.slow
def test_native_host_needs_libpython_preload(lag_fmu, native_tool):
    run_native = native_tool("run_native")
    assert run_native.libpython().name.startswith("libpython3")
    env = run_native.host_env()
    assert str(run_native.libpython()) in env["LD_PRELOAD"]
    assert os.path.isfile(run_native.libpython())
