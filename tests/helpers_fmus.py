"""Shared code of the product FMUs' tests (test_fmus_*.py): the models, the plant's
switches and inputs, the controllers' outputs, the cross-check references."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Discard

import fmu_build
from cosim.engine.cross_check_loop import closed_loop_record

REPO = Path(__file__).resolve().parents[1]


H = 0.001


MODELS = ("EmlaPlant", "DrsBlfController", "PidController", "QuinticTrajectory", "LoadProfile")


XC = REPO / "cross-check"


# all non-idealities on, compliance too, position noise on, a seed
PLANT_ALL_ON = dict(
    compliance=True,
    flux_harmonics=True,
    supply_disturbance=True,
    quantize_x=True,
    measurement_noise=True,
    x_noise=2e-6,
    k_env=1e5,
    seed=7,
)


def _skip_or_fail(reason: str) -> None:
    """Skip on a developer machine without the host; in CI (.ci/run installs it) fail."""
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


def expect_discard(inst, t, h=H, status=fmi2Discard):
    with pytest.raises(FMICallException) as exc:
        inst.step(t, h)
    assert exc.value.status == status
    return inst.messages[-1][2]


def read_ref(path):
    header, rows = fmu_build.read_csv_columns(path)
    return header, np.array(rows)


def model_dir(root, model):
    return fmu_build.cross_check_model_dir(root, model)


def case(model):
    return next(c for c in fmu_build.CROSS_CHECK_CASES if c.model == model)


def synthetic_plant_inputs(n):
    """Voltages and load over n steps: a realistic excitation (speeds up to ~20 mm/s,
    currents of tens of amperes, a 6 kN load ramp), deterministic."""
    t = np.arange(n) * H
    u_q = 30.0 * np.sin(2 * np.pi * 1.3 * t) + 12.0 * np.sign(np.sin(2 * np.pi * 4.0 * t))
    u_d = 6.0 * np.cos(2 * np.pi * 2.1 * t)
    F_L = np.clip((t - 0.4) * 20000.0, 0.0, 6000.0)
    return [tuple(map(float, row)) for row in zip(u_q, u_d, F_L, strict=True)]


PLANT_OUT = ("x", "v", "i_q", "i_d", "x_true", "v_true", "tau_m", "omega_m")


def _controller_inputs(controller, n):
    rec = closed_loop_record(controller, n)
    keys = ("x_ref", "v_ref", "x", "v", "i_q", "i_d")
    return [tuple(rec[k][i] for k in keys) for i in range(n)]


BLF_OUT = (
    "u_q", "u_d", "tau_ref", "i_q_ref", "e_1", "e_2", "e_3", "e_4",
    "theta_hat_1", "theta_hat_2", "theta_hat_3", "theta_hat_4", "constraint_events",
)  # fmt: skip


PID_OUT = BLF_OUT[:8]


def _blf_outputs(c):
    return [c.u_q, c.u_d, c.tau_ref, c.i_q_ref, *c.e, *c.theta, c.constraint_events]


def _pid_outputs(c):
    return [c.u_q, c.u_d, c.tau_ref, c.i_q_ref, *c.e]
