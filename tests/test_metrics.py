"""The table's metrics on hand-made signals with known answers (docs/metrics.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.experiment.scenario import load_scenario
from cosim.experiment.toml_values import ScenarioError
from cosim.results import metrics as M
from cosim.results.table import format_table

H = 1e-3


def _t(duration):
    return np.arange(round(duration / H)) * H


def test_settling_time_is_the_last_exit_from_the_band_not_the_first_entry():
    t = _t(10.0)
    e = 5e-3 * np.exp(-t / 0.2)  # inside 0.1 mm after 0.2 ln 50 = 0.78 s
    e[(t >= 4.0) & (t < 4.3)] = 3e-4  # ... but it leaves the band late, 4.0-4.3 s
    ts = M.settling_time(t, e, 1e-4, (0.0, 6.0))
    assert ts == pytest.approx(4.3, abs=1.5 * H)
    # the old criterion (in the band for 1 s) would have said about 0.8 s
    assert M.settling_time(t, e, 1e-4, (0.0, 3.0)) == pytest.approx(0.2 * math.log(50), abs=1.5 * H)


def test_settling_time_edge_cases():
    t = _t(2.0)
    assert M.settling_time(t, np.zeros_like(t), 1e-4) == 0.0  # never leaves
    assert M.settling_time(t, np.full_like(t, 1e-3), 1e-4) == math.inf  # never settles
    e = np.where(t < 1.5, 1e-3, 0.0)
    # measured from the window's start, not from t = 0
    assert M.settling_time(t, e, 1e-4, (1.0, 2.0)) == pytest.approx(0.5, abs=1.5 * H)
    assert math.isnan(M.settling_time(t, e, 1e-4, (5.0, 6.0)))  # no sample
    for bad in (0.0, -1e-4, math.nan):
        with pytest.raises(ValueError, match="settling band"):
            M.settling_time(t, e, bad)


def test_a_window_excludes_the_start_transient():
    t = _t(20.0)
    e = 0.01 * np.sin(2 * math.pi * t)  # tracking error, RMS 0.01 / sqrt 2
    e[t < 2.0] += 5e-3 * np.exp(-t[t < 2.0])  # start transient
    assert M.windowed_rms(t, e, (5.0, 15.0)) == pytest.approx(0.01 / math.sqrt(2), rel=1e-9)
    assert M.rms(e) > M.windowed_rms(t, e, (5.0, 15.0))
    assert M.windowed_rms(t, e, (2.0, 2.0005)) == pytest.approx(abs(e[2000]))
    assert math.isnan(M.windowed_rms(t, e, (30.0, 40.0)))


def test_the_tracking_term_leaves_the_start_segment_out():
    """The tuning objective's tracking term (and ``objective_normalised`` of ``compute``)
    is taken over the union of the tracking windows: a 5 mm start transient in [0, 2) s
    does not count, a tracking error after it does; without tracking windows, all of it."""
    t = _t(10.0)
    e1 = np.full(t.shape, 1e-3)  # 10 % of rho_1 while tracking
    e1[t < 2.0] = 5e-3  # the start offset
    e2 = np.zeros(t.shape)
    w = M.Windows(convergence=(0.0, 2.0), unloaded=(2.0, 6.0), loaded=(6.0, 10.0))
    mask = M.tracking_mask(t, w)
    assert mask.sum() == 8000 and not mask[t < 2.0].any()
    assert M.objective_normalised(e1[mask], e2[mask], 0.010, 0.05) == pytest.approx(0.1)
    assert M.tracking_mask(t, None).all() and M.tracking_mask(t, M.Windows()).all()
    # the windows may leave gaps: only samples inside one of them count
    gap = M.tracking_mask(t, M.Windows(unloaded=(2.0, 4.0), loaded=(6.0, 8.0)))
    assert gap.sum() == 4000 and not gap[(t >= 4.0) & (t < 6.0)].any()


def test_normalised_objective_weighs_each_error_by_its_bound():
    e1 = np.full(100, 1e-3)  # 10 % of rho_1 = 10 mm
    e2 = np.full(100, 5e-3)  # 10 % of rho_2 = 50 mm/s
    f = M.objective_normalised(e1, e2, 0.010, 0.05)
    assert f == pytest.approx(math.sqrt(0.1**2 + 0.1**2))
    assert M.objective_normalised(np.tile(e1, 5), np.tile(e2, 5), 0.010, 0.05) == pytest.approx(
        f
    )  # does not grow with the run's length
    with pytest.raises(ValueError, match="rho2 = -0.05"):
        M.objective_normalised(e1, e2, 0.010, -0.05)


def test_barrier_share_and_theta_alignment():
    e = np.array([0.0, 0.5, 0.5, 2.0])
    th = np.array([2.0, 2.0, 4.0, 4.0])  # estimate each command used
    a, b = M.barrier_terms(e, th, rho=1.0, epsilon=2.0, zeta=1.0, margin=0.01)
    assert a == pytest.approx([0.0, 0.5, 0.5, 2.0])
    phi_edge = 0.99 / (1 - 0.99**2)  # held beyond (1 - margin) rho
    assert b == pytest.approx([0.0, 0.5 * 2 * 0.5 / 0.75, 0.5 * 4 * 0.5 / 0.75, 0.5 * 4 * phi_edge])
    share = M.barrier_share(a, b)
    assert share == pytest.approx(b.sum() / (a.sum() + b.sum()))
    assert M.barrier_share(a, b, np.array([True, False, False, False])) != M.barrier_share(a, b)
    assert math.isnan(M.barrier_share(np.zeros(3), np.zeros(3)))
    rec = {"theta_hat_1": np.array([1.5, 1.7, 1.9])}
    assert M.theta_used(rec, 1, 1.0) == pytest.approx([1.0, 1.5, 1.7])


def _rec(t, e1, tau_m, tau_ref):
    z = np.zeros_like(t)
    return {
        "time": t,
        "x": 0.1 + e1,
        "x_ref": 0.1 + z,
        "v": z,
        "v_ref": z,
        "i_q": z,
        "i_d": z,
        "u_q": z,
        "u_d": z,
        "tau_ref": tau_ref,
        "tau_m": tau_m,
        "e_1": e1,
        "e_2": z,
        "e_3": z,
        "e_4": z,
    }


def test_compute_gives_the_windowed_rows_and_air_gap_torque_first():
    t = _t(10.0)
    e1 = np.where(t < 1.0, 5e-3, 1e-4 * np.sign(np.sin(7 * t)))
    tau_m = np.where(t < 6.0, 1.0, 3.0)
    tau_ref = 2 * tau_m
    w = M.Windows(
        convergence=(0.0, 2.0), settling_band=2e-4, unloaded=(2.0, 6.0), loaded=(6.0, 10.0)
    )
    m = M.compute(_rec(t, e1, tau_m, tau_ref), windows=w)
    assert m["convergence_time"] == pytest.approx(1.0, abs=1.5 * H)
    assert m["position_error_unloaded"] == pytest.approx(1e-4, rel=1e-3)
    assert m["torque_effort_unloaded"] == pytest.approx(1.0)
    assert m["torque_effort_loaded"] == pytest.approx(3.0)
    assert m["torque_command_loaded"] == pytest.approx(6.0)
    assert m["torque_effort"] == pytest.approx(math.sqrt(0.6 * 1 + 0.4 * 9))
    table = format_table({"DRS-BLF": m, "PID": m}, windows=w)
    assert "Position error, unloaded (m)" in table and "Air-gap torque, loaded" in table
    assert "unloaded [2, 6) s" in table and "band |e1| <= 0.2 mm" in table


@pytest.mark.parametrize(
    "table, message",
    [
        ("unloaded = [5.0, 2.0]", "unloaded = \\[5.0, 2.0\\]: expected 0 <= t0 < t1"),
        ("loaded = [1.0]", "loaded = \\[1.0\\]: expected \\[t0, t1\\]"),
        ("settling_band = -0.001", "settling_band = -0.001: expected a finite number > 0"),
        ("settling_band = nan", "settling_band = nan"),
        ("unload = [1.0, 2.0]", "unknown \\[metrics\\] keys \\['unload'\\]"),
    ],
)
def test_bad_metric_windows_are_refused_naming_the_key(tmp_path, table, message):
    p = tmp_path / "s.toml"
    p.write_text(f"duration = 20.0\n[metrics]\n{table}\n")
    with pytest.raises(ScenarioError, match=message):
        load_scenario(p)


def test_a_window_outside_the_run_gives_nan_rows():
    t = _t(2.0)
    m = M.compute(
        _rec(t, np.zeros_like(t), np.ones_like(t), np.ones_like(t)),
        windows=M.Windows(unloaded=(0.0, 1.0), loaded=(5.0, 9.0)),
    )
    assert m["torque_effort_unloaded"] == 1.0
    assert math.isnan(m["position_error_loaded"]) and math.isnan(m["torque_effort_loaded"])


def test_committed_scenarios_state_their_windows():
    scn = load_scenario("scenarios/paper.toml")
    assert scn.windows.convergence == (0.0, 5.0) and scn.windows.loaded == (165.0, 330.0)


def test_constraint_events_count_the_laws_own_e2_and_tracking_events_v_minus_v_ref():
    # v - v_ref stays at 0.5 rho_2 while the law's own e_2 (v - v_ref - u1) leaves rho_2
    # twice: the table's constraint events see both excursions, the tracking count none
    t = _t(1.0)
    rec = _rec(t, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t))
    rec["v"] = np.full_like(t, 0.025)
    rec["e_2"] = np.where((t > 0.2) & (t < 0.3) | (t > 0.6) & (t < 0.7), 0.06, 0.01)
    m = M.compute(rec)
    assert m["tracking_events"] == 0 and m["tracking_excursions_2"] == 0
    assert m["constraint_events"] == 2 and m["excursions_2"] == 2
    assert m["peak_law_e2_over_rho2"] == pytest.approx(1.2)
    assert m["peak_e2_over_rho2"] == pytest.approx(0.5)
    # and the other way round: v - v_ref out, the law's e_2 in
    rec["v"] = np.where(t > 0.5, 0.07, 0.0)
    rec["e_2"] = np.zeros_like(t)
    m = M.compute(rec)
    assert m["tracking_events"] == 1 and m["constraint_events"] == 0
    table = format_table({"DRS-BLF": m})
    assert "Constraint events (the law's own e_j)" in table
    assert "Tracking-bound events" in table
