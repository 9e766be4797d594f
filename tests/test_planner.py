"""Tests for the quintic reference-trajectory planner (paper eqs 14-15)."""

import math
import sys

import numpy as np
import pytest

from emla_controller_fmu.planner import (
    QuinticTrajectory,
    Waypoint,
    format_waypoints,
    paper_waypoints,
    parse_waypoints,
)

GENERAL_WPS = [
    Waypoint(1.0, 0.10, 0.02, -0.01),
    Waypoint(3.0, 0.20, -0.05, 0.03),
    Waypoint(4.5, 0.15, 0.0, 0.0),
    Waypoint(7.0, 0.30, 0.04, 0.0),
    Waypoint(8.0, 0.30, 0.0, -0.02),
]


def _eval_arrays(traj, ts):
    out = np.array([traj.evaluate(t) for t in ts])
    return out[:, 0], out[:, 1], out[:, 2]


@pytest.fixture(params=["paper", "general"])
def traj(request):
    wps = paper_waypoints() if request.param == "paper" else GENERAL_WPS
    return QuinticTrajectory(wps)


# --------------------------------------------------------------------------- knots / continuity


def test_knots_hit_exactly(traj):
    for w in traj.waypoints:
        x, v, a = traj.evaluate(w.t)
        assert x == pytest.approx(w.x, abs=1e-12)
        assert v == pytest.approx(w.v, abs=1e-12)
        assert a == pytest.approx(w.a, abs=1e-12)
    # also when approached in reverse time order (cache fallback path)
    for w in reversed(traj.waypoints):
        x, v, a = traj.evaluate(w.t)
        assert (x, v, a) == pytest.approx((w.x, w.v, w.a), abs=1e-12)


def test_continuity_at_interior_knots(traj):
    eps = 1e-9
    pk = traj.peaks()
    # over 2*eps, x, v, a can change by at most 2*eps*peak(v, a, jerk) if continuous;
    # a jump of any physical size would exceed this
    atol = 2 * eps * np.array([pk["v"], pk["a"], pk["j"]]) + 1e-14
    for w in traj.waypoints[1:-1]:
        left = np.array(traj.evaluate(w.t - eps))
        right = np.array(traj.evaluate(w.t + eps))
        assert np.all(np.abs(left - right) <= atol), (w, left, right)
        assert np.all(np.abs(left - [w.x, w.v, w.a]) <= atol / 2 + 1e-14), (w, left)


def test_segment_boundaries_match_waypoints_via_coefficients(traj):
    wps = traj.waypoints
    for i in range(traj.n_segments):
        c = np.array(traj.segment_coefficients(i))
        T = wps[i + 1].t - wps[i].t
        p = np.polynomial.Polynomial(c)
        for tau, w in ((0.0, wps[i]), (T, wps[i + 1])):
            assert p(tau) == pytest.approx(w.x, abs=1e-12)
            assert p.deriv(1)(tau) == pytest.approx(w.v, abs=1e-12)
            assert p.deriv(2)(tau) == pytest.approx(w.a, abs=1e-12)


# --------------------------------------------------------------------------- rest-to-rest


@pytest.mark.parametrize("x0,D,t0,T", [(0.05, 0.2, 5.0, 12.0), (1.0, -0.7, 300.0, 2.5)])
def test_rest_to_rest_hand_computed(x0, D, t0, T):
    traj = QuinticTrajectory([(t0, x0), (t0 + T, x0 + D)])
    c = traj.segment_coefficients(0)
    assert c[:3] == (x0, 0.0, 0.0)
    assert c[3] == pytest.approx(10 * D / T**3, rel=1e-14)
    assert c[4] == pytest.approx(-15 * D / T**4, rel=1e-14)
    assert c[5] == pytest.approx(6 * D / T**5, rel=1e-14)

    x, v, a = traj.evaluate(t0 + T / 2)
    assert x == pytest.approx(x0 + D / 2, rel=1e-13)
    assert v == pytest.approx(1.875 * D / T, rel=1e-13)
    assert a == pytest.approx(0.0, abs=1e-13 * abs(D) / T**2)

    a_peak = 10 / math.sqrt(3) * abs(D) / T**2
    for s, sign in ((0.5 - math.sqrt(3) / 6, 1.0), (0.5 + math.sqrt(3) / 6, -1.0)):
        assert traj.evaluate(t0 + s * T)[2] == pytest.approx(
            sign * math.copysign(a_peak, D), rel=1e-12
        )
    j_peak = 60 * abs(D) / T**3
    assert traj.jerk(t0) == pytest.approx(math.copysign(j_peak, D), rel=1e-13)
    assert traj.jerk(t0 + T / 2) == pytest.approx(-0.5 * math.copysign(j_peak, D), rel=1e-12)

    pk = traj.peaks()
    assert pk["v"] == pytest.approx(1.875 * abs(D) / T, rel=1e-12)
    assert pk["a"] == pytest.approx(a_peak, rel=1e-12)
    assert pk["j"] == pytest.approx(j_peak, rel=1e-12)


# ------------------------------------------------------------------ general segment vs eq 15


def _eq15_matrix(t0, t1):
    rows = []
    for t in (t0, t1):
        rows.append([t**k for k in range(6)])
        rows.append([k * t ** (k - 1) if k >= 1 else 0.0 for k in range(6)])
        rows.append([k * (k - 1) * t ** (k - 2) if k >= 2 else 0.0 for k in range(6)])
    return np.array(rows, dtype=float)


def _local_to_absolute(c, t0):
    # sum c_k (t - t0)^k  ->  sum g_m t^m
    g = np.zeros(6)
    for k, ck in enumerate(c):
        for m in range(k + 1):
            g[m] += ck * math.comb(k, m) * (-t0) ** (k - m)
    return g


def test_general_segment_matches_absolute_time_eq15():
    w0, w1 = GENERAL_WPS[0], GENERAL_WPS[1]  # t0 = 1.0, t1 = 3.0, nonzero v and a at both ends
    traj = QuinticTrajectory([w0, w1])
    M = _eq15_matrix(w0.t, w1.t)
    rhs = np.array([w0.x, w0.v, w0.a, w1.x, w1.v, w1.a])
    gamma_abs = np.linalg.solve(M, rhs)
    g_from_local = _local_to_absolute(traj.segment_coefficients(0), w0.t)
    np.testing.assert_allclose(g_from_local, gamma_abs, rtol=1e-10, atol=1e-12)

    p = np.polynomial.Polynomial(gamma_abs)
    for t in np.linspace(w0.t, w1.t, 13):
        x, v, a = traj.evaluate(float(t))
        assert x == pytest.approx(p(t), abs=1e-12)
        assert v == pytest.approx(p.deriv(1)(t), abs=1e-12)
        assert a == pytest.approx(p.deriv(2)(t), abs=1e-11)
        assert traj.jerk(float(t)) == pytest.approx(p.deriv(3)(t), abs=1e-10)


def test_all_general_segments_match_eq15():
    traj = QuinticTrajectory(GENERAL_WPS)
    for i, (w0, w1) in enumerate(zip(GENERAL_WPS[:-1], GENERAL_WPS[1:], strict=True)):
        # solve eq 15 in the segment's local frame (t0 -> 0) to stay well conditioned
        M = _eq15_matrix(0.0, w1.t - w0.t)
        rhs = np.array([w0.x, w0.v, w0.a, w1.x, w1.v, w1.a])
        np.testing.assert_allclose(
            traj.segment_coefficients(i), np.linalg.solve(M, rhs), rtol=1e-10, atol=1e-13
        )


def test_late_segment_is_well_conditioned():
    # a segment at t ~ 330 s still hits its end conditions (local-time formulation)
    w0, w1 = Waypoint(325.0, 0.25, 0.01, 0.002), Waypoint(330.0, 0.05, -0.003, 0.001)
    traj = QuinticTrajectory([w0, w1])
    assert traj.evaluate(330.0 - 1e-12) == pytest.approx((w1.x, w1.v, w1.a), abs=1e-10)
    assert traj.evaluate(325.0) == (w0.x, w0.v, w0.a)


# --------------------------------------------------------------------------- derivatives


def test_numerical_derivatives(traj):
    h = 1e-5
    rng = np.random.default_rng(0)
    ts = rng.uniform(traj.t_start, traj.t_end, 200)
    knots = np.array([w.t for w in traj.waypoints])
    for t in ts:
        if np.min(np.abs(knots - t)) < 10 * h:
            continue  # jerk is discontinuous at knots
        xm, vm, am = traj.evaluate(t - h)
        xp, vp, ap = traj.evaluate(t + h)
        _, v, a = traj.evaluate(t)
        j = traj.jerk(t)
        assert (xp - xm) / (2 * h) == pytest.approx(v, abs=1e-9)
        assert (vp - vm) / (2 * h) == pytest.approx(a, abs=1e-9)
        assert (ap - am) / (2 * h) == pytest.approx(j, abs=1e-8)


# --------------------------------------------------------------------------- peaks / limits


def test_peaks_bound_dense_sampling(traj):
    ts = np.linspace(traj.t_start, traj.t_end, 200_001)
    _, v, a = _eval_arrays(traj, ts)
    j = np.array([traj.jerk(t) for t in ts])
    pk = traj.peaks()
    for q, arr in (("v", v), ("a", a), ("j", j)):
        sampled = np.max(np.abs(arr))
        assert sampled <= pk[q] * (1 + 1e-9), q  # never exceeds the analytic peak
        assert sampled == pytest.approx(pk[q], rel=1e-4), q  # and the peak is attained


def test_peaks_general_segment_interior_extremum():
    # velocity peak strictly inside the segment, not at a knot
    traj = QuinticTrajectory(GENERAL_WPS[:2])
    ts = np.linspace(1.0, 3.0, 400_001)
    v = _eval_arrays(traj, ts)[1]
    k = int(np.argmax(np.abs(v)))
    assert 0 < k < len(ts) - 1
    assert traj.peaks()["v"] == pytest.approx(abs(v[k]), rel=1e-9)
    assert traj.peaks()["v"] >= abs(v[k])


def test_limits_enforced():
    wps = paper_waypoints()
    pk = QuinticTrajectory(wps).peaks()
    # limits at (or just above) the exact peaks are accepted
    QuinticTrajectory(wps, v_max=0.03125, a_max=pk["a"], j_max=pk["j"])
    with pytest.raises(ValueError, match=r"segment 1 .*\|jerk\|.*j_max=0\.005"):
        QuinticTrajectory(wps, j_max=0.005)
    with pytest.raises(ValueError, match=r"segment 1 .*\|v\|=0\.0312.*v_max=0\.03"):
        QuinticTrajectory(wps, v_max=0.03)
    with pytest.raises(ValueError, match=r"\|a\|.*a_max"):
        QuinticTrajectory(wps, a_max=0.99 * pk["a"])


@pytest.mark.parametrize("name", ["v_max", "a_max", "j_max"])
@pytest.mark.parametrize("bad", [-1.0, 0.0, float("nan"), float("inf"), "abc"])
def test_bad_limits(name, bad):
    with pytest.raises(ValueError, match=name):
        QuinticTrajectory(paper_waypoints(), **{name: bad})


# --------------------------------------------------------------------------- paper profile


def test_paper_waypoints():
    wps = paper_waypoints()
    assert all(isinstance(w, Waypoint) for w in wps)
    assert wps[0] == Waypoint(0.0, 0.05, 0.0, 0.0)
    assert wps[-1] == Waypoint(330.0, 0.05, 0.0, 0.0)
    assert all(w.v == 0.0 and w.a == 0.0 for w in wps)
    traj = QuinticTrajectory(wps)
    assert traj.t_start == 0.0 and traj.t_end == 330.0
    assert traj.peaks()["v"] == pytest.approx(1.875 * 0.2 / 12, rel=1e-12)
    assert traj.peaks()["v"] == pytest.approx(0.03125, rel=1e-12)
    for k in range(6):
        b = 55.0 * k
        # holds: constant position, zero velocity
        for lo, hi, xh in ((b, b + 5, 0.05), (b + 17, b + 30, 0.25), (b + 42, b + 55, 0.05)):
            for t in np.linspace(lo, hi, 7):
                assert traj.evaluate(float(t)) == pytest.approx((xh, 0.0, 0.0), abs=1e-15)
        # mid-move points
        assert traj.evaluate(b + 11.0) == pytest.approx((0.15, 0.03125, 0.0), abs=1e-12)
        assert traj.evaluate(b + 36.0) == pytest.approx((0.15, -0.03125, 0.0), abs=1e-12)


# --------------------------------------------------------------------------- outside range / bad t


def test_hold_outside_range():
    traj = QuinticTrajectory(GENERAL_WPS)
    assert traj.evaluate(-5.0) == (GENERAL_WPS[0].x, 0.0, 0.0)
    assert traj.evaluate(0.999) == (GENERAL_WPS[0].x, 0.0, 0.0)
    assert traj.evaluate(8.0) == tuple(GENERAL_WPS[-1][1:])
    assert traj.evaluate(8.0 + 1e-9) == (GENERAL_WPS[-1].x, 0.0, 0.0)
    assert traj.evaluate(1e6) == (GENERAL_WPS[-1].x, 0.0, 0.0)
    assert traj.jerk(-1.0) == 0.0 and traj.jerk(9.0) == 0.0
    # returning inside after leaving still works
    assert traj.evaluate(3.0) == pytest.approx(tuple(GENERAL_WPS[1][1:]), abs=1e-12)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_evaluate_rejects_nonfinite_t(bad):
    traj = QuinticTrajectory(paper_waypoints())
    traj.evaluate(10.0)
    with pytest.raises(ValueError, match=r"t=(nan|inf|-inf)"):
        traj.evaluate(bad)
    with pytest.raises(ValueError, match=r"t=(nan|inf|-inf)"):
        traj.jerk(bad)


def test_random_access_equals_monotonic_access():
    traj_m = QuinticTrajectory(paper_waypoints())
    traj_r = QuinticTrajectory(paper_waypoints())
    ts = np.linspace(-1.0, 331.0, 5001)
    mono = [traj_m.evaluate(float(t)) for t in ts]
    perm = np.random.default_rng(1).permutation(len(ts))
    for k in perm:
        assert traj_r.evaluate(float(ts[k])) == mono[k]


# --------------------------------------------------------------------------- waypoint validation


def test_accepts_tuples_of_2_3_4():
    traj = QuinticTrajectory([(0, 0), (1, 1, 0.5), (2, 1, 0, 0.1)])
    assert traj.waypoints == (
        Waypoint(0.0, 0.0),
        Waypoint(1.0, 1.0, 0.5),
        Waypoint(2.0, 1.0, 0.0, 0.1),
    )
    assert all(isinstance(f, float) for w in traj.waypoints for f in w)


def test_non_increasing_times():
    with pytest.raises(ValueError, match=r"waypoint 3: t=5\.0 is not greater than previous t=5\.0"):
        QuinticTrajectory([(0, 0), (2, 0), (5, 1), (5, 1)])
    with pytest.raises(ValueError, match=r"waypoint 1: t=-1\.0"):
        QuinticTrajectory([(0, 0), (-1, 0)])


@pytest.mark.parametrize("field", range(4))
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nonfinite_fields(field, bad):
    wps = [[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0], [2.0, 1.0, 0.0, 0.0]]
    wps[2][field] = bad
    name = "txva"[field]
    with pytest.raises(ValueError, match=rf"waypoint 2: {name}={bad!r} is not finite"):
        QuinticTrajectory(wps)


@pytest.mark.parametrize("wps", [[], [(0.0, 1.0)], iter([(0.0, 1.0)])])
def test_too_few_waypoints(wps):
    with pytest.raises(ValueError, match="at least 2 waypoints"):
        QuinticTrajectory(wps)


@pytest.mark.parametrize(
    "wps,match",
    [
        ([(0, 0), (1,)], r"waypoint 1: expected 2 to 4"),
        ([(0, 0), (1, 2, 3, 4, 5)], r"waypoint 1: expected 2 to 4"),
        ([(0, 0), (1, "abc")], r"waypoint 1: x='abc' is not a number"),
        ([(0, 0), 5.0], r"waypoint 1: expected"),
        ("0:0;1:1", r"parse_waypoints"),
    ],
)
def test_malformed_waypoints(wps, match):
    with pytest.raises(ValueError, match=match):
        QuinticTrajectory(wps)


# --------------------------------------------------------------------------- string format


def test_parse_example():
    assert parse_waypoints("0:0.05; 5:0.05; 17:0.25") == [
        Waypoint(0.0, 0.05),
        Waypoint(5.0, 0.05),
        Waypoint(17.0, 0.25),
    ]
    assert parse_waypoints("  0 : 0.05 ;\n 1:0.1:0.2:-0.3 ; 2:0:1e-3; ") == [
        Waypoint(0.0, 0.05),
        Waypoint(1.0, 0.1, 0.2, -0.3),
        Waypoint(2.0, 0.0, 1e-3),
    ]


@pytest.mark.parametrize(
    "wps",
    [
        paper_waypoints(),
        GENERAL_WPS,
        [Waypoint(0.1, 1 / 3, 2 / 7, -1e-300), Waypoint(0.30000000000000004, -0.0, 1e300, 0.0)],
    ],
)
def test_format_parse_round_trip(wps):
    s = format_waypoints(wps)
    back = parse_waypoints(s)
    assert back == list(wps)
    assert all(
        a.hex() == float(b).hex()
        for wa, wb in zip(back, wps, strict=True)
        for a, b in zip(wa, wb, strict=True)
        if b != 0.0
    )
    assert format_waypoints(back) == s
    QuinticTrajectory(parse_waypoints(s))


def test_format_short_form():
    assert (
        format_waypoints([(0, 0.05), (5, 0.05, 0.1), (6, 1, 0, 2)])
        == "0.0:0.05; 5.0:0.05:0.1; 6.0:1.0:0.0:2.0"
    )


@pytest.mark.parametrize(
    "text,match",
    [
        ("", "empty"),
        ("   \n", "empty"),
        ("0:0.05; 5:abc", r"entry 1 \('5:abc'\): x='abc' is not a number"),
        ("0:0.05; 5", r"entry 1 \('5'\): expected 't:x"),
        ("0:0.05; 5:1:2:3:4", r"entry 1 \('5:1:2:3:4'\)"),
        ("0:0.05;; 5:1", r"entry 1: empty entry"),
        ("x0:0.05; 5:1", r"entry 0 \('x0:0.05'\): t='x0'"),
        ("0:0.05; 5:nan", r"entry 1 \('5:nan'\): x=nan is not finite"),
        ("0:0.05; 5:1:inf", r"entry 1 .*v=inf is not finite"),
        ("0,0.05; 5,1", r"entry 0 \('0,0.05'\)"),
    ],
)
def test_parse_bad_strings(text, match):
    with pytest.raises(ValueError, match=match):
        parse_waypoints(text)


def test_parse_non_str():
    with pytest.raises(ValueError, match="str"):
        parse_waypoints(None)


# --------------------------------------------------------------------------- purity / speed


def test_module_is_stdlib_only():
    """The planner and its typed evaluation import the standard library only, besides the
    planner's import of its evaluation (``from . import``) and of the choice of its form
    (``emla_spec.compiled_forms``, standard library only too)."""
    import emla_controller_fmu.planner as planner
    import emla_controller_fmu.quintic_eval as quintic_eval
    import emla_spec.compiled_forms as compiled_forms

    for module, own in (
        (planner, {"", "emla_spec"}),
        (quintic_eval, set()),
        (compiled_forms, set()),
    ):
        src = open(module.__file__, encoding="utf-8").read()
        imports = {
            line.split()[1].split(".")[0]
            for line in src.splitlines()
            if line.startswith(("import ", "from "))
        }
        assert imports - own <= {
            "__future__",
            "math",
            "bisect",
            "typing",
            "types",
            "hashlib",
            "os",
            "collections",
        }, imports
        assert all(m in sys.stdlib_module_names for m in imports - own)
