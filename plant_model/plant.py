"""The EMLA plant as a fixed-step, sub-stepped discrete-time component.

``EmlaPlant.step(u_q, u_d, F_L)`` advances the continuous model of ``plant_model.model``
by one communication step (1 ms by default) with classical Runge-Kutta (RK4) sub-steps
(a fixed ``substeps``, or by default as many as the speed and the current's approach to
the dead-time zone need: docs/plant.md, "Integration"), the inputs held constant over
the step (zero-order hold, as an FMU master applies them), then samples the sensors.
Time is ``n * step_size`` from an integer step counter, never accumulated.

Randomness (inverter voltage noise, measurement noise) comes from one generator per
stream, each seeded from ``params.seed`` and the stream's name, so switching one
non-ideality off leaves the others' sequences unchanged.
"""

from __future__ import annotations

import math
import random
from math import floor, isfinite

from .integrators import rk4_steps
from .model import TWO_PI, equilibrium_state, loss_coefficients, make_terms
from .parameters import EmlaParameters

MIN_SUBSTEPS_RIGID = 2
MIN_SUBSTEPS_COMPLIANT = 24
MAX_SUBSTEPS = 32
_TWOPI = 2.0 * math.pi  # random.TWOPI, as random.gauss uses it
# voltage commands are scaled down to this magnitude first (EmlaPlant.step) [V]
U_COMMAND_MAX = 1.0e150
NOISE_BLOCK = 128  # standard normals drawn ahead per noise stream (_NormalStream)
# largest advance of the highest flux-harmonic phase per RK4 sub-step [rad]; at rated
# speed (3000-3500 rpm) this gives 5-6 sub-steps, which tests/test_plant_reference.py
# shows meets 1e-6 (position) and 1e-4 (currents) against Radau at rtol 1e-10
MAX_RIPPLE_PHASE = 2.0
# the inverter dead time's U_dt i / sqrt(|i|^2 + i_deadtime^2) bends within a few
# i_deadtime of zero current; a step that may reach that zone (radius DEADTIME_ZONE
# i_deadtime) takes sub-steps that move the current by at most DEADTIME_STEP i_deadtime
DEADTIME_ZONE = 3.0
DEADTIME_STEP = 2.0
# ... but not shorter than this [s]: a zone crossed faster than that is a kink whose
# error is set by the sub-step length, not by resolving the crossing
DEADTIME_MIN_SUBSTEP = 1.0e-3 / 3.0
# ... and keeps h (R_s + U_dt / sqrt(|i|^2 + i_deadtime^2)) / min(L_d, L_q) at most this
# (near zero current the dead time acts like a resistance of up to U_dt / i_deadtime)
MAX_ELECTRICAL_HL = 0.3


# The RHS in flux-linkage form, as source text (docs/plant.md, "Integration").  Names in
# braces are substituted: the stage's inputs {t} {iq} {lam} {xm} {vm} (and {x} {v} of the
# compliant model), its outputs {diq} {dlam} {dvm} (and {dv}), and the parameter values,
# written as exact float literals (repr round-trips).  One text serves both the RHS
# function (``_make_fast_rhs``: compliant stepping and the tests against
# ``model.make_terms``) and the rigid RK4 step with the four stages inlined
# (``_make_rigid_advance``), so the two cannot drift apart.
_RHS_HARMONICS = """\
a6 = {pc6} * {xm}
c6 = cos(a6)
s6 = sin(a6)
psi_t = {h0} + c6 * ({h1} + {h2} * c6)
psi_hp = s6 * ({g1} + {g2} * c6)
"""
_RHS_NO_HARMONICS = """\
psi_t = {psi}
psi_hp = 0.0
"""
# DC-link ripple: depends on the stage time only (stages 2 and 3 of an RK4 sub-step share
# it, so the inlined step computes it once for both)
_RHS_SUPPLY_TIME = """\
s = 1.0 + {a_dc} * sin({w_dc} * {t})
uqs = u_q * s
uds = u_d * s
ulim = {umax} * s
ulim2 = ulim * ulim
"""
_RHS_ID = """\
id_ = ({lam} - psi_t) * {inv_Ld}
"""
# dead-time error follows the fundamental current (model.make_terms)
_RHS_SUPPLY = """\
id0 = ({lam} - {psi}) * {inv_Ld}
kdt = {U_dt} / sqrt({iq} * {iq} + id0 * id0 + {i0sq})
uq = uqs - kdt * {iq}
ud = uds - kdt * id0
"""
_RHS_NO_SUPPLY = """\
uq = u_q
ud = u_d
ulim = {umax}
ulim2 = {umax2}
"""
_RHS_CORE = """\
mag2 = uq * uq + ud * ud
if mag2 > ulim2:
    kq = ulim / sqrt(mag2)
    uq *= kq
    ud *= kq
we = {pc} * {vm}
{diq} = (uq - {R} * {iq} - we * {lam}) * {inv_Lq}
{dlam} = ud - {R} * id_ + we * {Lq} * {iq}
tau = {k15p} * ({lam} * {iq} + (psi_hp - {Lq} * {iq}) * id_)
sv = tanh({vm} * {inv_vs})
{loss}tau_net = (tau - tau_t - loss - ({Fc_c} + {dF_c} * exp({m_inv_vst2} * {vm} * {vm})) * sv
           - {Bv} * {vm})
"""
# the screw's load-dependent efficiency loss (model.make_terms), sign split on tau_t
_RHS_LOSS = """\
tau_t = {F_t} * {inv_c}
if tau_t >= 0.0:
    loss = tau_t * sv * ({c_a} + {c_b} * sv)
else:
    loss = -tau_t * sv * ({c_a} - {c_b} * sv)
"""
# ... with tau_t constant over the step (rigid model, no environment spring): the sign
# split done once before the stages (_LOSS_SPLIT); (-tau_t) sv (c_a - c_b sv) is then
# tau_abs sv (c_a + c_bs sv) with tau_abs = -tau_t, c_bs = -c_b: the same floats
_RHS_LOSS_SPLIT = """\
loss = tau_abs * sv * ({c_a} + c_bs * sv)
"""
_LOSS_SPLIT = """\
tau_t = F_L * {inv_c}
if tau_t >= 0.0:
    tau_abs = tau_t
    c_bs = {c_b}
else:
    tau_abs = -tau_t
    c_bs = {m_c_b}
"""
_RHS_RIGID_OUT = """\
{dvm} = tau_net * {inv_I}
"""
_RHS_COMPLIANT_OUT = """\
{dvm} = tau_net * {inv_J1c}
{dv} = (F_t - F_L - {k_env} * {x}) * {inv_M}
"""
_RHS_COMPLIANT_OUT_FREE = """\
{dvm} = tau_net * {inv_J1c}
{dv} = (F_t - F_L) * {inv_M}
"""
_MATH = "sin=math.sin, cos=math.cos, sqrt=math.sqrt, tanh=math.tanh, exp=math.exp"


def _rhs_values(P: EmlaParameters) -> dict:
    """The parameter products the RHS text uses, as floats."""
    c_a, c_b = loss_coefficients(P)
    psi, r6, r12, c = P.psi_pm, P.ripple_6, P.ripple_12, P.c_RL
    values = {
        "pc": P.p * c, "pc6": 6.0 * (P.p * c), "psi": psi, "R": P.R_s, "Lq": P.L_q,
        # psi_pm (1 + r6 cos 6th + r12 cos 12th) and its theta_e-derivative, with
        # cos 12th = 2 c6^2 - 1 and sin 12th = 2 s6 c6 (docs/plant.md, "Integration")
        "h0": psi * (1.0 - r12), "h1": psi * r6, "h2": 2.0 * psi * r12,
        "g1": -6.0 * psi * r6, "g2": -24.0 * psi * r12,
        "inv_Ld": 1.0 / P.L_d, "inv_Lq": 1.0 / P.L_q, "k15p": 1.5 * P.p, "umax": P.u_max,
        "umax2": P.u_max * P.u_max, "a_dc": P.dc_ripple,
        "w_dc": TWO_PI * P.dc_ripple_freq, "U_dt": P.u_deadtime, "i0sq": P.i_deadtime ** 2,
        "c_a": c_a, "c_b": c_b, "inv_vs": 1.0 / P.v_smooth,
        # friction and viscous terms as motor-side torques: F_f / c_RL + B_m c_RL v
        "Fc_c": P.F_coulomb / c, "dF_c": (P.F_static - P.F_coulomb) / c,
        "m_inv_vst2": -1.0 / (P.v_stribeck * P.v_stribeck), "Bv": P.b_visc / c + P.B_m * c,
        "k_env": P.k_env, "inv_c": 1.0 / c,
        "inv_I": 1.0 / P.I_eq, "inv_J1c": 1.0 / (P.J_1 * c), "inv_M": 1.0 / P.M_rod,
        "ks": P.k_screw, "ds": P.d_screw,
    }
    return {k: float(v) for k, v in values.items()}


def _load_constant(P: EmlaParameters) -> bool:
    """The screw force is the load F_L alone, constant over a step (rigid, k_env = 0)."""
    return not P.compliance and not P.k_env


def _rhs_constants(P: EmlaParameters) -> dict:
    """``_rhs_values`` as parenthesized exact literals: "-0.5" stays one operand in any
    expression, and repr round-trips every float."""
    return {k: f"({v!r})" for k, v in _rhs_values(P).items()}


def _rhs_source(P: EmlaParameters, indent: str, same_time: bool = False,
                loss_split: bool = False, **names: str) -> str:
    """The RHS body for one stage, ``names`` mapping the braces of the stage variables.

    ``same_time``: the previous stage ran at the same time, so the time-only terms (DC
    ripple) are still in place and are not computed again.  ``loss_split``: the
    screw-loss sign split of ``_LOSS_SPLIT`` is in place (``_load_constant(P)``).
    """
    compliant = P.compliance
    if P.supply_disturbance:
        supply = ("" if same_time else _RHS_SUPPLY_TIME) + _RHS_SUPPLY
    else:
        supply = _RHS_NO_SUPPLY
    # the screw force: the spring-damper of the two-mass model, or (rigid) the load plus
    # the environment spring, the zero spring written out of the expression
    if compliant:
        core = "F_t = {ks} * ({xm} - {x}) + {ds} * ({vm} - {v})\n" + _RHS_CORE
        F_t = "F_t"
        out = _RHS_COMPLIANT_OUT if P.k_env else _RHS_COMPLIANT_OUT_FREE
    else:
        core = _RHS_CORE
        F_t = "(F_L + {k_env} * {xm})" if P.k_env else "F_L"
        out = _RHS_RIGID_OUT
    core = core.replace("{loss}", _RHS_LOSS_SPLIT if loss_split else _RHS_LOSS)
    text = ((_RHS_HARMONICS if P.flux_harmonics else _RHS_NO_HARMONICS) + _RHS_ID + supply
            + core + out)
    const = _rhs_constants(P)
    fill = {**const, **names}
    text = text.replace("{F_t}", F_t).format(**fill)
    return "".join(indent + line + "\n" for line in text.splitlines())


def _compile(source: str, name: str):
    namespace = {"math": math}
    exec(compile(source, f"<plant_model.plant {name}>", "exec"), namespace)  # noqa: S102
    return namespace[name]


def _make_fast_rhs(P: EmlaParameters):
    """Inlined RHS in flux-linkage form: f(t, iq, lam, xm, vm, uq, ud, FL[, x, v]).

    The electrical states are i_q and the d-axis flux linkage
    lam_d = L_d i_d + psi_pm (1 + h(theta_e)).  This is an exact change of variables of
    ``model.make_terms``: in it the flux-harmonic EMFs (6th and 12th electrical harmonic,
    up to about 2 kHz at rated speed) become algebraic, so RK4 with few sub-steps stays
    accurate (docs/plant.md, "Integration").  Returns a 4-tuple (rigid) or 6-tuple.
    """
    names = dict(t="t", iq="iq", lam="lam", xm="xm", vm="vm", x="x", v="v",
                 diq="diq", dlam="dlam", dvm="dvm", dv="dv")
    ret = "diq, dlam, vm, dvm, v, dv" if P.compliance else "diq, dlam, vm, dvm"
    source = (f"def f(t, iq, lam, xm, vm, u_q, u_d, F_L, x=0.0, v=0.0, {_MATH}):\n"
              + _rhs_source(P, "    ", **names) + f"    return {ret}\n")
    return _compile(source, "f")


def _make_rigid_advance(P: EmlaParameters):
    """advance(iq, lam, x, v, u_q, u_d, F_L, t0, H, n, n_max) -> (iq, lam, x, v, n):
    RK4 sub-steps of the rigid model (flux-linkage form) over [t0, t0 + H], the four
    stages inlined, at least ``n`` and at most ``n_max`` of them.

    The dead-time rule (with dead time on): after the first stage, when the current
    change it predicts over the step, dI = (|di_q/dt| + |dlam_d/dt| / L_d) H, could reach
    the dead-time zone (|(i_q, i_d0)| < DEADTIME_ZONE i_deadtime + dI), the step takes
    enough sub-steps that each moves the current by at most DEADTIME_STEP i_deadtime and
    that h (R_s + U_dt / |i|_s) / min(L_d, L_q) <= MAX_ELECTRICAL_HL, with |i|_s the
    dead time's smoothed current magnitude (docs/plant.md, "Integration").  The first
    stage does not depend on the sub-step size, so it is computed once either way.

    For the count it returns, the same arithmetic, operation for operation, as
    ``integrators.rk4_steps`` over ``_make_fast_rhs(P)`` with h = H / n, without the
    4 n calls; ``tests/test_plant_reference.py`` holds the two equal to the last bit.
    """
    if P.compliance:
        raise ValueError("the inlined RK4 step is for the rigid model")

    split = _load_constant(P)

    def stage(k, t, iq, lam, xm, vm, indent="        "):
        return _rhs_source(P, indent, same_time=(k == 3), loss_split=split, t=t, iq=iq,
                           lam=lam, xm=xm, vm=vm, diq=f"a{k}", dlam=f"b{k}", dvm=f"d{k}")

    prologue = ""
    if split:
        const = _rhs_constants(P)
        const["m_c_b"] = f"({-_rhs_values(P)['c_b']!r})"
        prologue = "".join("    " + line + "\n"
                           for line in _LOSS_SPLIT.format(**const).splitlines())

    rule = ""
    if P.supply_disturbance and P.u_deadtime > 0.0:
        i0 = P.i_deadtime
        L = min(P.L_d, P.L_q)
        rule = (
            f"    dI = (abs(a1) + abs(b1) * {_rhs_constants(P)['inv_Ld']}) * H\n"
            f"    r = {DEADTIME_ZONE * i0!r} + dI\n"
            "    if iq * iq + id0 * id0 < r * r:\n"
            # the current change per sub-step, for sub-steps down to DEADTIME_MIN_SUBSTEP
            f"        m = int(dI * {1.0 / (DEADTIME_STEP * i0)!r}) + 1\n"
            f"        m_max = int(H * {1.0 / DEADTIME_MIN_SUBSTEP!r} + 0.5)\n"
            "        if m > m_max:\n"
            "            m = m_max\n"
            # h (R_s + the dead time's resistance kdt = U_dt / |i|_s) / L per sub-step
            f"        m2 = int(({P.R_s!r} + kdt) * H * {1.0 / (L * MAX_ELECTRICAL_HL)!r}) + 1\n"
            "        if m2 > m:\n"
            "            m = m2\n"
            "        if m > n:\n"
            "            n = m if m < n_max else n_max\n")
    source = (
        f"def advance(iq, lam, x, v, u_q, u_d, F_L, t0, H, n, n_max, {_MATH}):\n"
        "    t = t0\n"
        + prologue
        + stage(1, "t", "iq", "lam", "x", "v", indent="    ")
        + rule
        + "    h = H / n\n"
        "    h2 = 0.5 * h\n"
        "    h6 = h / 6.0\n"
        "    k = 0\n"
        "    while True:\n"
        "        th = t + h2\n"
        "        iq2 = iq + h2 * a1\n"
        "        lam2 = lam + h2 * b1\n"
        "        x2 = x + h2 * v\n"
        "        v2 = v + h2 * d1\n"
        + stage(2, "th", "iq2", "lam2", "x2", "v2")
        + "        iq3 = iq + h2 * a2\n"
        "        lam3 = lam + h2 * b2\n"
        "        x3 = x + h2 * v2\n"
        "        v3 = v + h2 * d2\n"
        + stage(3, "th", "iq3", "lam3", "x3", "v3")
        + "        iq4 = iq + h * a3\n"
        "        lam4 = lam + h * b3\n"
        "        x4 = x + h * v3\n"
        "        v4 = v + h * d3\n"
        + stage(4, "(t + h)", "iq4", "lam4", "x4", "v4")
        + "        iq += h6 * (a1 + 2.0 * (a2 + a3) + a4)\n"
        "        lam += h6 * (b1 + 2.0 * (b2 + b3) + b4)\n"
        "        x += h6 * (v + 2.0 * (v2 + v3) + v4)\n"
        "        v += h6 * (d1 + 2.0 * (d2 + d3) + d4)\n"
        "        k += 1\n"
        "        if k == n:\n"
        "            return iq, lam, x, v, n\n"
        "        t = t0 + k * h\n"
        + stage(1, "t", "iq", "lam", "x", "v")
    )
    return _compile(source, "advance")


def _standard_normals(rng: random.Random, n: int) -> list:
    """The next ``n`` values z of ``rng.gauss`` (mu 0, sigma 1), drawn as ``n`` calls of
    ``rng.gauss`` would draw them, ``rng.gauss_next`` included: ``rng.gauss(0.0, s)`` is
    then ``0.0 + z * s``, bit for bit (tests/test_plant_physics.py), in one call.

    CPython's ``random.gauss`` (unchanged since Python 2) draws Box-Muller pairs and
    keeps the second value for the next call.
    """
    out = []
    z = rng.gauss_next
    rng.gauss_next = None
    if z is not None and n > 0:
        out.append(z)
        n -= 1
    elif z is not None:
        rng.gauss_next = z
    draw = rng.random
    append = out.append
    cos, sin, sqrt, log = math.cos, math.sin, math.sqrt, math.log
    for _ in range(n // 2):
        x2pi = draw() * _TWOPI
        g2rad = sqrt(-2.0 * log(1.0 - draw()))
        append(cos(x2pi) * g2rad)
        append(sin(x2pi) * g2rad)
    if n % 2:
        x2pi = draw() * _TWOPI
        g2rad = sqrt(-2.0 * log(1.0 - draw()))
        append(cos(x2pi) * g2rad)
        rng.gauss_next = sin(x2pi) * g2rad
    return out


class _NormalStream:
    """Standard normals of one seeded ``random.Random``, drawn ahead in blocks of
    ``NOISE_BLOCK`` (``_standard_normals``) and handed out in order: the values are those
    of one ``rng.gauss`` call each, in the same sequence, at a fraction of the cost.

    ``reserve(k)``: where the next ``k`` values are; ``state()``/``restore()``: the
    generator's state and the unread values.
    """

    __slots__ = ("rng", "values", "pos")

    def __init__(self, seed: str):
        self.rng = random.Random(seed)
        self.values: list = []
        self.pos = 0

    def reserve(self, k: int) -> tuple[list, int]:
        """(values, i): the next ``k`` values are values[i:i + k] (read, not copied)."""
        i = self.pos
        if i + k > len(self.values):  # a new block, starting with the unread values
            values = self.values[i:]
            values += _standard_normals(self.rng, max(k, NOISE_BLOCK) - len(values))
            self.values = values
            i = 0
        self.pos = i + k
        return self.values, i

    def state(self) -> tuple:
        return self.rng.getstate(), tuple(self.values[self.pos:])

    def restore(self, state) -> None:
        rng_state, unread = state
        self.rng.setstate(rng_state)
        self.values = [float(z) for z in unread]
        self.pos = 0


def _pm_flux(P: EmlaParameters, xm: float) -> float:
    """psi_pm (1 + h(theta_e)) at motor-implied rod position xm [Wb]."""
    return _make_flux_terms(P)(xm)[0]


def _make_flux_terms(P: EmlaParameters):
    """xm -> (psi_pm (1 + h), psi_pm h') at motor-implied rod position xm, with the
    parameter products formed once: the same operations as the RHS text's harmonics."""
    if not P.flux_harmonics:
        const = (P.psi_pm, 0.0)
        return lambda xm: const
    k = _rhs_values(P)
    pc6, h0, h1, h2, g1, g2 = (k[n] for n in ("pc6", "h0", "h1", "h2", "g1", "g2"))
    cos = math.cos
    sin = math.sin

    def flux(xm: float) -> tuple[float, float]:
        a6 = pc6 * xm
        c6 = cos(a6)
        s6 = sin(a6)
        return h0 + c6 * (h1 + h2 * c6), s6 * (g1 + g2 * c6)

    return flux


class EmlaPlant:
    """Discrete-time EMLA: ``step`` one communication interval, then read the sensors.

    Attributes after each step (and after ``reset``):
      x, v, i_q, i_d     sensor outputs (quantized / noisy as configured)
      x_true, v_true     noise-free rod position and velocity
      tau_m, omega_m     motor air-gap torque [N m] and shaft speed [rad/s]
      t                  time [s] = n_steps * step_size
      last_substeps      RK4 sub-steps the last step took (0 after reset)
    """

    def __init__(self, params: EmlaParameters | None = None, *, step_size: float = 1e-3,
                 substeps: int | None = None, x0: float = 0.05, F_L0: float = 0.0):
        self.params = params if params is not None else EmlaParameters()
        if not (isinstance(step_size, (int, float)) and math.isfinite(step_size)
                and step_size > 0):
            raise ValueError(f"plant step_size={step_size!r} must be a positive finite number")
        if substeps is not None and (int(substeps) != substeps or substeps < 1):
            raise ValueError(f"plant substeps={substeps!r} must be a positive integer")
        self.step_size = float(step_size)
        # None: adaptive (at least the minimum, more when the flux ripple turns fast)
        self.substeps = None if substeps is None else int(substeps)
        P = self.params
        self._n_min = MIN_SUBSTEPS_COMPLIANT if P.compliance else MIN_SUBSTEPS_RIGID
        k_top = 12.0 if P.ripple_12 > 0.0 else 6.0
        self._phase_rate = (k_top * P.p * P.c_RL * self.step_size / MAX_RIPPLE_PHASE
                            if P.flux_harmonics else 0.0)
        self._terms = make_terms(self.params)
        self._f = _make_fast_rhs(self.params)
        self._advance = None if P.compliance else _make_rigid_advance(self.params)
        self._c_RL = P.c_RL
        self._k15p = 1.5 * P.p
        self._dL = P.L_d - P.L_q
        self._xq = P.x_quantum
        self._kmax = (1 << int(P.x_bits)) - 1
        self._flux_x = None
        self._flux = (P.psi_pm, 0.0)
        self._flux_fn = _make_flux_terms(P)
        # switches and sigmas of the frozen parameter set, read once per step
        self._Ld = P.L_d
        self._compliant = P.compliance
        self._u_sig = P.u_noise if (P.supply_disturbance and P.u_noise > 0.0) else 0.0
        self._m_noise = P.measurement_noise
        self._x_sig = P.x_noise
        self._v_sig = P.v_noise
        self._i_sig = P.i_noise
        self._quantize = P.quantize_x
        self.reset(x0=x0, F_L0=F_L0)

    # --- lifecycle --------------------------------------------------------
    def reset(self, x0: float = 0.05, v0: float = 0.0, F_L0: float = 0.0) -> None:
        """Back to rest at rod position ``x0`` (screw pre-loaded by ``F_L0``), t = 0."""
        for name, val in (("x0", x0), ("v0", v0), ("F_L0", F_L0)):
            if not math.isfinite(val):
                raise ValueError(f"plant {name}={val!r} is not finite")
        P = self.params
        y = list(equilibrium_state(P, x0, F_L0))
        y[3] = float(v0)
        if P.compliance:
            y[5] = float(v0)
        self.y = y
        self.n = 0
        self.last_substeps = 0
        seed = P.seed
        self._noise_u = _NormalStream(f"emla:{seed}:inverter")
        self._noise_m = _NormalStream(f"emla:{seed}:sensors")
        self._sample()

    @property
    def t(self) -> float:
        return self.n * self.step_size

    # --- stepping ---------------------------------------------------------
    def step(self, u_q: float, u_d: float, F_L: float) -> None:
        """Advance one step with voltages ``u_q``, ``u_d`` [V] and load ``F_L`` [N] held.

        A voltage command beyond ``U_COMMAND_MAX`` is scaled down to that magnitude, its
        direction kept: the inverter limits it to U_dc/sqrt(3) anyway, and |u|^2 of
        such a command would overflow.
        """
        if not isfinite(u_q + u_d + F_L):  # a NaN or inf among them (or a huge sum)
            for name, val in (("u_q", u_q), ("u_d", u_d), ("F_L", F_L)):
                if not isfinite(val):
                    raise ValueError(f"plant input {name}={val!r} is not finite at "
                                     f"t={self.t:.6f} s")
        if not (-U_COMMAND_MAX <= u_q <= U_COMMAND_MAX
                and -U_COMMAND_MAX <= u_d <= U_COMMAND_MAX):
            k = U_COMMAND_MAX / max(abs(u_q), abs(u_d))
            u_q *= k
            u_d *= k
        sig = self._u_sig
        if sig:
            # = u + rng.gauss(0.0, sig) for u_q then u_d, bit for bit (_NormalStream)
            z, i = self._noise_u.reserve(2)
            u_q = u_q + (0.0 + z[i] * sig)
            u_d = u_d + (0.0 + z[i + 1] * sig)
        if self._compliant:
            self._step_compliant(u_q, u_d, F_L)
            return
        iq, id_, x, v = self.y
        n = n_max = self.substeps
        if n is None:  # adaptive: the flux-ripple rule here, the dead-time rule in advance
            n = self.substeps_for(v)
            n_max = MAX_SUBSTEPS
        # currents -> flux-linkage form (exact change of variables)
        if self._flux_x != x:
            self._flux_x = x
            self._flux = self._flux_fn(x)
        iq, lam, x, v, n = self._advance(iq, self._Ld * id_ + self._flux[0], x, v, u_q,
                                         u_d, F_L, self.n * self.step_size,
                                         self.step_size, n, n_max)
        self.last_substeps = n
        self._flux_x = x
        self._flux = flux = self._flux_fn(x)
        id_ = (lam - flux[0]) / self._Ld
        self.y = [iq, id_, x, v]
        self.n += 1
        self._sensors(x, v, v, iq, id_, flux)

    def _step_compliant(self, u_q: float, u_d: float, F_L: float) -> None:
        """``step`` of the compliant model, after the input noise."""
        t0 = self.n * self.step_size
        y = self.y
        n = self.substeps
        if n is None:
            n = self.substeps_for(y[3])
        iq = y[0]
        if self._flux_x != y[2]:
            self._flux_x = y[2]
            self._flux = self._flux_fn(y[2])
        lam = self._Ld * y[1] + self._flux[0]
        f = self._f
        z = rk4_steps(lambda t, z: f(t, z[0], z[1], z[2], z[3], u_q, u_d, F_L, z[4], z[5]),
                      t0, (iq, lam, y[2], y[3], y[4], y[5]), self.step_size / n, n)
        iq, lam, x = z[0], z[1], z[2]
        y = [iq, 0.0, x, z[3], z[4], z[5]]
        self.last_substeps = n
        self._flux_x = x
        self._flux = self._flux_fn(x)
        y[1] = (lam - self._flux[0]) / self._Ld
        self.y = y
        self.n += 1
        self._sample()

    def substeps_for(self, v: float) -> int:
        """Fewest sub-steps of a step starting at motor-side rod speed v (adaptive mode):
        the model's minimum, more when the flux ripple turns fast.  The rigid model's
        dead-time rule may add more (``last_substeps`` holds the count a step used)."""
        need = abs(v) * self._phase_rate
        n = self._n_min
        if need > n:
            n = min(MAX_SUBSTEPS, int(need) + 1)
        return n

    # --- sensors ----------------------------------------------------------
    def _sample(self) -> None:
        """The sensor outputs of the current state (after reset, restore and compliant
        steps; the rigid step calls ``_sensors`` with the values it has at hand)."""
        y = self.y
        if self._flux_x != y[2]:
            self._flux_x = y[2]
            self._flux = self._flux_fn(y[2])
        x, v = (y[4], y[5]) if self._compliant else (y[2], y[3])
        self._sensors(x, v, y[3], y[0], y[1], self._flux)

    def _sensors(self, x: float, v: float, vm: float, iq: float, id_: float,
                 flux: tuple) -> None:
        """Sensor outputs from rod position and speed x, v, motor-side speed vm, the
        currents and the flux terms (psi_t, psi_hp) at the motor-implied position."""
        psi_t, psi_hp = flux
        self.x_true = x
        self.v_true = v
        self.omega_m = self._c_RL * vm
        self.tau_m = self._k15p * (psi_t * iq + self._dL * id_ * iq + psi_hp * id_)
        xm = x
        if self._m_noise:
            # = rng.gauss(0.0, sigma) for x (if on), v, i_q, i_d, in this order
            if self._x_sig > 0.0:
                z, i = self._noise_m.reserve(4)
                xm = x + (0.0 + z[i] * self._x_sig)
                i += 1
            else:
                z, i = self._noise_m.reserve(3)
            vm = vm + (0.0 + z[i] * self._v_sig)
            iq = iq + (0.0 + z[i + 1] * self._i_sig)
            id_ = id_ + (0.0 + z[i + 2] * self._i_sig)
        if self._quantize:
            q = self._xq
            k = floor(xm / q + 0.5)
            xm = (0 if k < 0 else self._kmax if k > self._kmax else k) * q
        self.x = xm
        self.v = vm
        self.i_q = iq
        self.i_d = id_

    # --- state snapshot (FMU get/set state) --------------------------------
    def get_snapshot(self) -> tuple:
        """Everything needed to continue identically: state, step counter, the noise
        streams (generator state and the values drawn ahead), the sensor outputs."""
        return (tuple(self.y), self.n, self._noise_u.state(), self._noise_m.state(),
                (self.x, self.v, self.i_q, self.i_d, self.x_true, self.v_true,
                 self.tau_m, self.omega_m))

    def set_snapshot(self, snap: tuple) -> None:
        y, n, su, sm, outs = snap
        self.y = list(y)
        self.n = int(n)
        self._noise_u.restore(su)
        self._noise_m.restore(sm)
        (self.x, self.v, self.i_q, self.i_d, self.x_true, self.v_true,
         self.tau_m, self.omega_m) = outs

    def aux(self, u_q: float = 0.0, u_d: float = 0.0, F_L: float = 0.0) -> dict:
        """Physical signals of the reference model at the current state (for analysis)."""
        return self._terms(self.t, self.y, u_q, u_d, F_L)[1]
