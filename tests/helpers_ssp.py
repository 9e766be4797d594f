"""Shared code of the SSP export tests (test_ssp_*.py, test_byo_scenarios.py): namespaces
and tolerances, our default run, the third-party masters (ecos CLI, libcosim in a
subprocess, fmpy's simulate_ssp) and the figures of chatter."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
from cosim.ssp import export as ssp
from cosim.ssp.parameter_sets import SSV_NS

REPO = Path(__file__).resolve().parents[1]


H = 1e-3


DURATION = 4.0


NS = {
    "ssd": ssp.SSD_NS,
    "ssc": ssp.SSC_NS,
    "ssv": SSV_NS,
    "osp": ssp.OSP_NS,
    "emla": ssp.EMLA_NS,
}


MODELS = {"drs-blf": "DrsBlfController", "pid": "PidController"}


# ecos 0.7.2 prints values with std::to_string: 6 decimals, so |error| <= 5e-7
PRINT_TOL = 5.1e-7


def _skip_or_fail(reason: str) -> None:
    """Skip on a developer machine without the host; in CI (.ci/run installs it) fail."""
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


def _ssd(path) -> ET.Element:
    with zipfile.ZipFile(path) as zf:
        return ET.fromstring(zf.read("SystemStructure.ssd"))


def _ecos(native_tool):
    run_ssp_ecos = native_tool("run_ssp_ecos")
    try:
        run_ssp_ecos.run_native.install()
    except (run_ssp_ecos.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        _skip_or_fail(
            f"native FMI host (ecos from PyPI ecospy + Debian libtbb12) unavailable: {exc}"
        )
    return run_ssp_ecos


PLANT = ["plant.x", "plant.x_true", "plant.v_true", "plant.i_q"]


ECOS_VARS = [*PLANT, "plant.u_q", "plant.F_L", "controller.u_q", "trajectory.x_ref", "load.F_L"]


def _ours(scn, controller, fmu_dir, record=()):
    """Our default run of the scenario (``emla-cosim run``: Jacobi, load injected)."""
    with Master(scn.system(fmu_dir, controller), record=list(record)) as m:
        return m.run(scn.duration)


def _compare_ecos(e, ours, n):
    """ecos's CSV (rows t_0..t_N, values after its transfer) against our run's rows
    t_0..t_N-1, to ecos's 6 decimals: the plant, the voltage the plant received (our
    recorded controller.u_q), the reference; ecos's controller.u_q is re-read after the
    transfer, i.e. the command computed at t_k that our row k+1 shows as held."""
    for v in (*PLANT, "trajectory.x_ref"):
        np.testing.assert_allclose(e[v][:n], ours[v], rtol=0, atol=PRINT_TOL, err_msg=v)
    np.testing.assert_allclose(
        e["plant.u_q"][:n], ours["controller.u_q"], rtol=0, atol=PRINT_TOL, err_msg="plant.u_q"
    )
    np.testing.assert_allclose(
        e["controller.u_q"][: n - 1],
        ours["controller.u_q"][1:],
        rtol=0,
        atol=PRINT_TOL,
        err_msg="controller.u_q",
    )
    np.testing.assert_allclose(e["plant.F_L"][:n], ours["plant.F_L"], rtol=0, atol=PRINT_TOL)


def _chatter(u_q, i_q) -> dict:
    from cosim.results import metrics as M

    return {
        "rms_step_change_u_q": M.rms_step_change(u_q),
        "share_u_q_at_limit": M.share_at_limit(u_q, -300.0, 300.0),
        "peak_i_q": float(np.max(np.abs(i_q))),
    }


def _short():
    return load_scenario(REPO / "scenarios" / "short.toml")


_LIBCOSIM = textwrap.dedent("""
    import json, sys
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    ssp, n, names = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
    ex = CosimExecution.from_ssp_file(ssp, step_size=int(sys.argv[4]))  # step in ns
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    refs = []
    for name in names:
        comp, var = name.split(".")
        (vr,) = [v.reference for v in ex.slave_variables(idx[comp]) if v.name.decode() == var]
        refs.append((idx[comp], vr))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    rows = []
    for k in range(n):
        assert ex.step(), f"libcosim step {k} failed"
        rows.append([obs.last_real_values(i, [vr])[0] for i, vr in refs])
    json.dump(rows, sys.stdout)
""")


def _libcosim(path, n, names, step_ns=1_000_000):
    script = REPO / "tools" / "native_host" / "run_libcosim.py"
    inst = subprocess.run(
        [sys.executable, "-c", f"import runpy; runpy.run_path({str(script)!r})['install']()"],
        capture_output=True,
        text=True,
    )
    if inst.returncode != 0:
        _skip_or_fail(f"libcosimpy (PyPI) cannot be installed: {inst.stderr.strip()[-500:]}")
    r = subprocess.run(
        [sys.executable, "-c", _LIBCOSIM, str(path), str(n), json.dumps(names), str(step_ns)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return np.array(json.loads(r.stdout))  # rows t_1 .. t_N (libcosim initialises in step 1)


def _fmpy_ssp(path, duration):
    from fmpy.ssp.simulation import simulate_ssp

    return simulate_ssp(str(path), stop_time=duration, step_size=H)
