"""Jerk-bounded quintic reference-trajectory planner (paper eqs 14-15).

Each segment ``[t_k, t_{k+1}]`` between two consecutive waypoints is a quintic

    x(t) = sum_{k=0..5} gamma_k * tau**k,   tau = t - t_k   (local time)

whose six coefficients are fixed by position, velocity and acceleration at
both ends of the segment (eq 15 written with the segment start shifted to
``tau = 0``, which keeps the system well conditioned at large absolute times).
Neighbouring segments share the knot's (x, v, a), so x, v and a are
continuous at every knot; the jerk is piecewise quadratic and bounded.

Pure Python + stdlib only: this module runs inside an FMU on arbitrary hosts.
Importing it has no side effects and does no work.  The lookup and evaluation of one
time t are written once, typed, in ``quintic_eval`` (compiled where the build could:
``evaluation_module``).
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import TYPE_CHECKING, NamedTuple

from emla_spec.compiled_forms import CHOICES, choose, file_sha256

from . import quintic_eval

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable

__all__ = [
    "Waypoint",
    "QuinticTrajectory",
    "paper_waypoints",
    "parse_waypoints",
    "format_waypoints",
]

_FIELDS = ("t", "x", "v", "a")
# Relative slack when comparing an analytic peak against a user limit, so that
# a limit equal to the exact peak (e.g. v_max=0.03125 for the paper profile) is
# not rejected because of last-bit rounding in the polynomial evaluation.
_LIMIT_RTOL = 1e-12


#: "interpreted" runs emla_controller_fmu/quintic_eval.py as Python even where its compiled
#: form is there; "compiled" makes a missing compiled form an error; unset or "auto":
#: compiled if there
EVALUATION_ENV = "EMLA_COSIM_PLANNER"
EVALUATION_CHOICES = CHOICES
#: the hash of the quintic_eval.py this module runs, taken when it is imported
_EVALUATION_SHA256 = file_sha256(quintic_eval.__file__)


def _import_compiled() -> ModuleType:
    # the guarded import: built by fmu_build.compiled, may be missing (no module to check)
    from . import _quintic_eval_compiled  # type: ignore[attr-defined]

    module: ModuleType = _quintic_eval_compiled
    return module


def evaluation_module() -> tuple[ModuleType, str]:
    """(module, kind): the module whose ``QuinticSegments`` the planner runs, "compiled"
    (``emla_controller_fmu._quintic_eval_compiled``, built by ``fmu_build.compiled`` from
    ``quintic_eval.py``; in the trajectory FMU's resources) or "interpreted (why)": the
    same numbers to the last bit either way.  ``$EMLA_COSIM_PLANNER`` forces either."""
    return choose(
        quintic_eval,
        _import_compiled,
        _EVALUATION_SHA256,
        EVALUATION_ENV,
        "planner evaluation",
        "emla_controller_fmu/quintic_eval.py",
    )


class Waypoint(NamedTuple):
    """A knot of the reference: time [s], position [m], velocity [m/s], acceleration [m/s^2]."""

    t: float
    x: float
    v: float = 0.0
    a: float = 0.0


# ---------------------------------------------------------------------------
# Segment solution
# ---------------------------------------------------------------------------


def _quintic_coefficients(
    T: float, x0: float, v0: float, a0: float, x1: float, v1: float, a1: float
) -> tuple[float, float, float, float, float, float]:
    """Local-time coefficients gamma_0..gamma_5 of the quintic on [0, T].

    Closed-form solution of the 6 boundary conditions
    x(0)=x0, x'(0)=v0, x''(0)=a0, x(T)=x1, x'(T)=v1, x''(T)=a1.
    """
    h = x1 - x0
    if v0 == 0.0 and a0 == 0.0 and v1 == 0.0 and a1 == 0.0:
        # Classic rest-to-rest blend x0 + h*(10 s^3 - 15 s^4 + 6 s^5), s = tau/T.
        T3 = T * T * T
        return (x0, 0.0, 0.0, 10.0 * h / T3, -15.0 * h / (T3 * T), 6.0 * h / (T3 * T * T))
    T2 = T * T
    T3 = T2 * T
    c3 = (20.0 * h - (8.0 * v1 + 12.0 * v0) * T - (3.0 * a0 - a1) * T2) / (2.0 * T3)
    c4 = (-30.0 * h + (14.0 * v1 + 16.0 * v0) * T + (3.0 * a0 - 2.0 * a1) * T2) / (2.0 * T3 * T)
    c5 = (12.0 * h - 6.0 * (v1 + v0) * T + (a1 - a0) * T2) / (2.0 * T3 * T2)
    return (x0, v0, 0.5 * a0, c3, c4, c5)


# ---------------------------------------------------------------------------
# Analytic extrema helpers (real roots of low-degree polynomials in an interval)
# ---------------------------------------------------------------------------


def _polyval(c: tuple[float, ...] | list[float], x: float) -> float:
    """Evaluate sum c[k] x**k (ascending coefficients) by Horner."""
    r = 0.0
    for ck in reversed(c):
        r = r * x + ck
    return r


def _polyder(c: tuple[float, ...] | list[float]) -> list[float]:
    return [k * c[k] for k in range(1, len(c))]


def _bisect_root(c: list[float], lo: float, hi: float, flo: float) -> float:
    """Root of c in [lo, hi] given a sign change (flo is c(lo)); bisect to machine precision."""
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        fm = _polyval(c, mid)
        if fm == 0.0:
            return mid
        if (fm < 0.0) == (flo < 0.0):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _roots_in(c: list[float], lo: float, hi: float) -> list[float]:
    """Real roots of the polynomial c (ascending coefficients) inside [lo, hi].

    Degree <= 2 is solved in closed form; higher degrees are split into
    monotonic pieces at the roots of the derivative (recursively) and each
    piece with a sign change is bisected. Roots of even multiplicity that do
    not touch zero exactly may be missed; callers only use these roots as
    extremum candidates of the antiderivative, where such roots are
    inflection points, not extrema, so nothing is lost.
    """
    c = list(c)
    while c and c[-1] == 0.0:
        c.pop()
    n = len(c) - 1
    if n <= 0:
        return []  # constant (or identically zero): no isolated roots
    if n == 1:
        r = -c[0] / c[1]
        return [r] if lo <= r <= hi else []
    if n == 2:
        C, B, A = c
        disc = B * B - 4.0 * A * C
        if disc < 0.0:
            return []
        sq = math.sqrt(disc)
        q = -0.5 * (B + math.copysign(sq, B))  # numerically stable form
        cands = [q / A]
        if q != 0.0:
            cands.append(C / q)
        return [r for r in cands if lo <= r <= hi]
    pts = [lo] + sorted(_roots_in(_polyder(c), lo, hi)) + [hi]
    roots = []
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        if b <= a:
            continue
        fa = _polyval(c, a)
        fb = _polyval(c, b)
        if fa == 0.0:
            roots.append(a)
        elif fb == 0.0:
            roots.append(b)
        elif (fa < 0.0) != (fb < 0.0):
            roots.append(_bisect_root(c, a, b, fa))
    return roots


def _peak_abs(p: list[float], T: float) -> float:
    """max |p(tau)| over [0, T], from the endpoints and the roots of p' in [0, T]."""
    cands = [0.0, T, *_roots_in(_polyder(p), 0.0, T)]
    return max(abs(_polyval(p, tau)) for tau in cands)


# ---------------------------------------------------------------------------
# Input validation
# ---------------------------------------------------------------------------


def _as_waypoint(i: int, w: Iterable[float]) -> Waypoint:
    try:
        vals = tuple(w)
    except TypeError:
        raise ValueError(f"waypoint {i}: expected (t, x[, v[, a]]), got {w!r}") from None
    if not 2 <= len(vals) <= 4:
        raise ValueError(
            f"waypoint {i}: expected 2 to 4 fields (t, x[, v[, a]]), got {len(vals)}: {w!r}"
        )
    out = []
    for name, val in zip(_FIELDS, vals, strict=False):
        try:
            f = float(val)
        except (TypeError, ValueError):
            raise ValueError(f"waypoint {i}: {name}={val!r} is not a number") from None
        if not math.isfinite(f):
            raise ValueError(f"waypoint {i}: {name}={f!r} is not finite")
        out.append(f)
    return Waypoint(*out)


def _check_limit(name: str, value: float | None) -> float | None:
    if value is None:
        return None
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} is not a number") from None
    if not (math.isfinite(f) and f > 0.0):
        raise ValueError(f"{name}={f!r} must be positive and finite")
    return f


# ---------------------------------------------------------------------------
# Trajectory
# ---------------------------------------------------------------------------


class QuinticTrajectory:
    """Piecewise-quintic reference through a list of waypoints.

    ``evaluate(t)`` returns ``(x_ref, v_ref, a_ref)``. Segments are half-open
    ``[t_k, t_{k+1})``; at ``t == t_end`` the last waypoint's (x, v, a) is
    returned. Outside ``[t_start, t_end]`` the reference holds still: before
    ``t_start`` it is ``(x_first, 0, 0)``, after ``t_end`` ``(x_last, 0, 0)``
    (jerk 0). If the first/last waypoint has nonzero v or a, the held
    reference is therefore discontinuous at the ends - by design.
    """

    __slots__ = (
        *("_wps", "_coef", "_segs", "_n", "_eval", "_peaks", "_seg_peaks"),
        *("evaluate", "evaluation_kind"),
    )
    #: ``evaluate(t)``: the reference (x, v, a) at time t; raises ValueError for NaN/inf
    #: t.  The segment lookup and the Horner evaluation of ``quintic_eval``, bound
    #: (typed; its compiled form where the build could, ``evaluation_module``, which
    #: ``evaluation_kind`` names), so a call runs no Python of this class.
    evaluate: Callable[[float], tuple[float, float, float]]
    evaluation_kind: str

    def __init__(
        self,
        waypoints: Iterable[Iterable[float]],
        *,
        v_max: float | None = None,
        a_max: float | None = None,
        j_max: float | None = None,
    ) -> None:
        if isinstance(waypoints, (str, bytes)):
            raise ValueError(
                "waypoints must be a sequence of (t, x[, v[, a]]); "
                "use parse_waypoints() for strings"
            )
        wps = tuple(_as_waypoint(i, w) for i, w in enumerate(waypoints))
        if len(wps) < 2:
            raise ValueError(f"need at least 2 waypoints, got {len(wps)}")
        for i in range(1, len(wps)):
            if not wps[i].t > wps[i - 1].t:
                raise ValueError(
                    f"waypoint {i}: t={wps[i].t!r} is not greater than previous t={wps[i - 1].t!r}"
                )
        limits = {
            "v": _check_limit("v_max", v_max),
            "a": _check_limit("a_max", a_max),
            "j": _check_limit("j_max", j_max),
        }

        self._wps = wps
        coef = []
        segs = []
        for w0, w1 in zip(wps[:-1], wps[1:], strict=True):
            c = _quintic_coefficients(w1.t - w0.t, w0.x, w0.v, w0.a, w1.x, w1.v, w1.a)
            coef.append(c)
            c0, c1, c2, c3, c4, c5 = c
            # Flat record for the hot path: bounds, x-, v- and a-coefficients.
            segs.append(
                (
                    w0.t,
                    w1.t,
                    c0,
                    c1,
                    c2,
                    c3,
                    c4,
                    c5,
                    2.0 * c2,
                    3.0 * c3,
                    4.0 * c4,
                    5.0 * c5,
                    6.0 * c3,
                    12.0 * c4,
                    20.0 * c5,
                )
            )
        self._coef = tuple(coef)
        self._segs = tuple(segs)
        self._n = len(segs)
        module, self.evaluation_kind = evaluation_module()
        first, last = wps[0], wps[-1]
        self._eval: quintic_eval.QuinticSegments = module.QuinticSegments(
            [w.t for w in wps], self._segs, first.x, last.x, last.v, last.a
        )
        self.evaluate = self._eval.evaluate
        self._peaks: dict[str, float] | None = None
        self._seg_peaks: tuple[dict[str, float], ...] | None = None

        if any(lim is not None for lim in limits.values()):
            names = {"v": ("|v|", "v_max"), "a": ("|a|", "a_max"), "j": ("|jerk|", "j_max")}
            for i, sp in enumerate(self._segment_peaks()):
                for q, lim in limits.items():
                    if lim is not None and sp[q] > lim * (1.0 + _LIMIT_RTOL):
                        label, lname = names[q]
                        raise ValueError(
                            f"segment {i} (t={wps[i].t!r}..{wps[i + 1].t!r}): "
                            f"peak {label}={sp[q]!r} exceeds {lname}={lim!r}"
                        )

    # -- properties -------------------------------------------------------
    @property
    def t_start(self) -> float:
        return self._wps[0].t

    @property
    def t_end(self) -> float:
        return self._wps[-1].t

    @property
    def waypoints(self) -> tuple[Waypoint, ...]:
        return self._wps

    @property
    def segments(self) -> quintic_eval.QuinticSegments:
        """The typed evaluation ``evaluate`` is bound to; its ``advance(t)`` and
        ``read(slots)`` hold and read the reference (the trajectory FMU's step)."""
        return self._eval

    @property
    def n_segments(self) -> int:
        return self._n

    def segment_coefficients(self, i: int) -> tuple[float, float, float, float, float, float]:
        """Local-time coefficients (gamma_0..gamma_5) of segment i, tau = t - t_i."""
        return self._coef[i]

    # -- evaluation -------------------------------------------------------
    def jerk(self, t: float) -> float:
        """Reference jerk at t: right limit at interior knots, last segment's end value at
        t_end, 0 outside [t_start, t_end]. Raises ValueError for NaN/inf t."""
        i = self._eval.locate(t)
        if i < 0:
            return 0.0
        if i >= self._n:
            if t != self.t_end:
                return 0.0
            s = self._segs[-1]  # t == t_end: end of the last segment, as in evaluate()
        else:
            s = self._segs[i]
        _, _, _, _, _, c3, c4, c5 = s[:8]
        tau = t - s[0]
        return 6.0 * c3 + tau * (24.0 * c4 + tau * 60.0 * c5)

    # -- analytic peaks ---------------------------------------------------
    def _segment_peaks(self) -> tuple[dict[str, float], ...]:
        if self._seg_peaks is None:
            out = []
            for (t0, t1, *_), c in zip(self._segs, self._coef, strict=True):
                T = t1 - t0
                vp = _polyder(c)
                ap = _polyder(vp)
                jp = _polyder(ap)
                out.append({"v": _peak_abs(vp, T), "a": _peak_abs(ap, T), "j": _peak_abs(jp, T)})
            self._seg_peaks = tuple(out)
        return self._seg_peaks

    def peaks(self) -> dict[str, float]:
        """Max |v|, |a|, |jerk| over all segments: {'v', 'a', 'j'} (analytic, not sampled)."""
        if self._peaks is None:
            sp = self._segment_peaks()
            self._peaks = {q: max(p[q] for p in sp) for q in ("v", "a", "j")}
        return dict(self._peaks)

    def __repr__(self) -> str:
        return f"QuinticTrajectory({len(self._wps)} waypoints, t={self.t_start!r}..{self.t_end!r})"


# ---------------------------------------------------------------------------
# Default profile and string format
# ---------------------------------------------------------------------------


def paper_waypoints() -> list[Waypoint]:
    """The paper's forward / hold / back profile, 6 cycles of 55 s (0..330 s).

    One cycle: hold 0.05 m until 5 s; forward to 0.25 m arriving 17 s; hold
    until 30 s; back to 0.05 m arriving 42 s; hold until 55 s. All knot
    velocities and accelerations are zero; peak speed 1.875*0.2/12 = 0.03125 m/s.
    """
    lo, hi, period = 0.05, 0.25, 55.0
    cycle = ((5.0, lo), (17.0, hi), (30.0, hi), (42.0, lo), (55.0, lo))
    wps = [Waypoint(0.0, lo)]
    for k in range(6):
        base = k * period
        wps.extend(Waypoint(base + t, x) for t, x in cycle)
    return wps


def parse_waypoints(text: str) -> list[Waypoint]:
    """Parse ``"t:x[:v[:a]]; t:x[:v[:a]]; ..."`` into a list of Waypoints.

    Entries are separated by ``;`` and fields by ``:``; surrounding whitespace
    is ignored and one trailing ``;`` is tolerated. Entries are numbered from
    0 (same as waypoint indices) in error messages. Values must be finite.
    Ordering of times is checked by QuinticTrajectory, not here.
    """
    if not isinstance(text, str):
        raise ValueError(f"waypoint string must be str, got {type(text).__name__}")
    stripped = text.strip()
    if not stripped:
        raise ValueError("waypoint string is empty")
    entries = stripped.split(";")
    if len(entries) > 1 and not entries[-1].strip():
        entries.pop()  # trailing separator
    wps = []
    for i, entry in enumerate(entries):
        e = entry.strip()
        if not e:
            raise ValueError(f"entry {i}: empty entry in waypoint string {text!r}")
        fields = e.split(":")
        if not 2 <= len(fields) <= 4:
            raise ValueError(
                f"entry {i} ({e!r}): expected 't:x[:v[:a]]', got {len(fields)} field(s)"
            )
        vals = []
        for name, fs in zip(_FIELDS, fields, strict=False):
            try:
                f = float(fs)
            except ValueError:
                raise ValueError(
                    f"entry {i} ({e!r}): {name}={fs.strip()!r} is not a number"
                ) from None
            if not math.isfinite(f):
                raise ValueError(f"entry {i} ({e!r}): {name}={f!r} is not finite")
            vals.append(f)
        wps.append(Waypoint(*vals))
    return wps


def format_waypoints(wps: Iterable[Iterable[float]]) -> str:
    """Inverse of parse_waypoints (exact round trip via repr(float)).

    Trailing zero v / a fields are omitted: ``0.0:0.05; 5.0:0.05; 17.0:0.25``.
    """
    parts = []
    for i, w in enumerate(wps):
        t, x, v, a = _as_waypoint(i, w)
        fields = [t, x]
        if a != 0.0:
            fields += [v, a]
        elif v != 0.0:
            fields.append(v)
        parts.append(":".join(repr(f) for f in fields))
    return "; ".join(parts)
