"""The rigid plant's step: RK4 over one typed right-hand side, compiled where it can be.

DERIVED FROM ``plant_model/model.py``: ``RigidStep.rates`` is ``EmlaModel.rates`` of the
rigid model (flux-linkage form) in one function, the same floating-point operations in
the same order (its supply factor and flux formed by the caller, which RK4 stages sharing
a time or a position share), and ``RigidStep.advance`` is the classical RK4 loop of
``integrators.rk4_steps`` over it, so that ``make_rigid_advance(model)`` gives, for the
sub-step count it returns, exactly the result of ``rk4_steps`` over ``EmlaModel.rhs``
(``tests/test_plant_reference.py`` holds the two equal to the last bit).  A change of the
equations is made in ``model.py`` first, then here, and the test says whether the two
still agree.

Around the RK4 step, the rest of the rigid plant's step is here too, so that one call
makes the whole step (``EmlaPlant.step``): the inverter's command (``Inverter``), the
noise streams' blocks and their generator (``NormalStream``, ``Normals``), the sensors
(``Sensors``; ``quantize``, which ``EmlaModel.quantize`` calls), and the step of each
interface (``VoltageStep``; ``DriveStep`` over the drive's ``CurrentLoop``).

This file is plain Python and runs as it is.  It is also the source of the plant's
compiled step: ``fmu_build.compiled`` compiles it with Cython (pure-Python mode: the
types are in the augmenting ``fast.pxd`` beside it) into the module
``plant_model._fast_compiled``, which ``plant_model.step_choice.step_module`` loads when it is
there and falls back from to this file when it is not (docs/plant.md, "The compiled
step").  For the compiled form the file keeps to what Cython types without help:
``math.f(...)`` calls (C's libm in the compiled form, the same functions CPython's math
module calls), no functions bound to names, no closures over the constants in the step.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence
    from typing import Any, Protocol, TypeAlias

    from .parameters import EmlaParameters

    # Annotation names for the type checker that Cython does not resolve.  The compiled
    # form takes its C types from fast.pxd; Cython would read some annotations of this
    # file as C types too (``int`` as a Python int, which clashes with the .pxd's C ints,
    # ``float`` as a double, ``bool`` as an exact bool, ``tuple[...]`` as a C tuple, a
    # class of this module as that extension type), so where the .pxd declares another
    # type or none, the annotation is spelled with one of these: the same types to mypy.
    Int = int
    Bool = bool
    Float = float
    _RigidStep: TypeAlias = "RigidStep"
    _Inverter: TypeAlias = "Inverter"
    _Sensors: TypeAlias = "Sensors"
    _CurrentLoop: TypeAlias = "CurrentLoop"
    #: (Kp_q, Ki_q, Kp_d, Ki_d) of the drive's current PIs (``model.current_gains``)
    Gains = tuple[float, float, float, float]
    #: ``random.Random.getstate()``: (version, the generator's words and index, gauss_next)
    RandomState = tuple[Any, ...]
    #: f(t, y, u_q, u_d, F_L) -> dy/dt of ``make_inline_rhs``
    InlineRhs = Callable[[float, Sequence[float], float, float, float], tuple[float, ...]]
    #: what ``DriveStep.step`` returns (in the order its docstring names them)
    DriveOutputs = tuple[
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        int,
        int,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
    ]

    class ModelConstants(Protocol):
        """What this module reads of a ``model.EmlaModel``, the parameter products it
        forms once (``model`` imports this module: the class is not imported here)."""

        P: EmlaParameters
        harmonics: bool
        supply_on: bool
        stiction: bool
        compliant: bool
        psi: float
        pc6: float
        h0: float
        h1: float
        h2: float
        g1: float
        g2: float
        L_d: float
        L_q: float
        R: float
        pc: float
        k15p: float
        a_dc: float
        w_dc: float
        u_max: float
        U_dt: float
        i0sq: float
        inv_vs: float
        c: float
        c_a: float
        c_b: float
        Fc_c: float
        dF_c: float
        m_inv_vst2: float
        Bv: float
        v_stick: float
        Fs_c: float
        Jk: float
        k_env: float
        I_eq: float
        J1c: float
        M: float
        k_s: float
        d_s: float
        gap: float
        x_quantum: float
        x_kmax: int


# the adaptive sub-step rule's constants (docs/plant.md, "Integration")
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


def _count(f: float, cap: Int) -> int:
    """int(f) + 1 for a count f >= 0, at most ``cap`` (a NaN or a count beyond ``cap``
    gives ``cap``, without converting it to an integer)."""
    if f < cap:
        k = int(f) + 1
        return k if k < cap else cap
    return cap


class Flux:
    """``EmlaModel.flux`` with its constants read once: ``at(x_m)`` is (psi, psi_pm h')."""

    def __init__(self, model: ModelConstants) -> None:
        m = model
        self.harmonics = m.harmonics
        self.psi = m.psi
        self.pc6 = m.pc6
        self.h0 = m.h0
        self.h1 = m.h1
        self.h2 = m.h2
        self.g1 = m.g1
        self.g2 = m.g2

    def at(self, x_m: float) -> tuple[float, float]:
        """(psi(theta_e), psi_pm h'(theta_e)) at motor-implied rod position x_m."""
        if not self.harmonics:
            return self.psi, 0.0
        a6 = self.pc6 * x_m
        c6 = math.cos(a6)
        s6 = math.sin(a6)
        return self.h0 + c6 * (self.h1 + self.h2 * c6), s6 * (self.g1 + self.g2 * c6)


class RigidStep:
    """RK4 sub-steps of the rigid model (flux-linkage form, ``model.EmlaModel``) with the
    model's constants read once; ``advance`` is the plant's step."""

    def __init__(self, model: ModelConstants) -> None:
        m = model
        if m.compliant:
            raise ValueError("the RigidStep RK4 step is for the rigid model")
        self.flux = Flux(m)
        self.psi = m.psi
        self.L_d = m.L_d
        self.L_q = m.L_q
        self.R = m.R
        self.pc = m.pc
        self.k15p = m.k15p
        self.supply_on = m.supply_on
        self.a_dc = m.a_dc
        self.w_dc = m.w_dc
        self.u_max = m.u_max
        self.U_dt = m.U_dt
        self.i0sq = m.i0sq
        self.inv_vs = m.inv_vs
        self.c = m.c
        self.c_a = m.c_a
        self.c_b = m.c_b
        self.Fc_c = m.Fc_c
        self.dF_c = m.dF_c
        self.m_inv_vst2 = m.m_inv_vst2
        self.Bv = m.Bv
        self.stiction = m.stiction
        self.v_stick = m.v_stick
        self.Fs_c = m.Fs_c
        self.Jk = m.Jk
        self.k_env = m.k_env
        self.env_spring = m.k_env != 0.0
        self.I_eq = m.I_eq
        # the dead-time rule (with dead time on)
        self.rule = m.supply_on and m.U_dt > 0.0
        i0 = m.P.i_deadtime
        self.zone = DEADTIME_ZONE * i0
        self.inv_step = 1.0 / (DEADTIME_STEP * i0) if self.rule else 0.0
        self.inv_min = 1.0 / DEADTIME_MIN_SUBSTEP
        self.inv_hl = 1.0 / (min(m.L_d, m.L_q) * MAX_ELECTRICAL_HL)

    def supply(self, t: float) -> float:
        """The DC link's ripple factor at t, 1 + a_dc sin(w_dc t) (1 with the supply
        model off, where ``rates`` does not use it)."""
        if self.supply_on:
            return 1.0 + self.a_dc * math.sin(self.w_dc * t)
        return 1.0

    def rates(
        self,
        s: float,
        psi_t: float,
        psi_hp: float,
        iq: float,
        lam: float,
        x: float,
        v: float,
        u_q: float,
        u_d: float,
        F_L: float,
    ) -> tuple[float, float, float]:
        """(di_q/dt, dlam_d/dt, dv_m/dt) at (t, iq, lam, x, v): ``EmlaModel.rates`` of the
        rigid model, part by part (dx_m/dt is v), given the two parts that depend on t
        and x alone: the supply factor ``s = supply(t)`` and the flux ``(psi_t, psi_hp)
        = flux.at(x)``, which RK4 stages sharing a time or a position share
        (``_advance``)."""
        # currents
        i_d = (lam - psi_t) / self.L_d
        id0 = (lam - self.psi) / self.L_d
        # supply, inverter (deadtime)
        if self.supply_on:
            K = self.U_dt / math.sqrt(iq * iq + id0 * id0 + self.i0sq)
            uq = u_q * s - K * iq
            ud = u_d * s - K * id0
            ulim = self.u_max * s
        else:
            uq = u_q
            ud = u_d
            ulim = self.u_max
        mag2 = uq * uq + ud * ud
        if mag2 > ulim * ulim:
            k = ulim / math.sqrt(mag2)
            uq *= k
            ud *= k
        # electrical
        we = self.pc * v
        diq = (uq - self.R * iq - we * lam) / self.L_q
        dlam = ud - self.R * i_d + we * self.L_q * iq
        # torque
        tau = air_gap_torque(self.k15p, self.L_q, iq, lam, i_d, psi_hp)
        # screw_force (rigid)
        F_t = F_L + self.k_env * x if self.env_spring else F_L
        # net_torque: stuck in the stick band, else screw_loss and friction
        tau_t = F_t / self.c
        if self.stiction and -self.v_stick < v < self.v_stick:
            if tau_t >= 0.0:
                ta = tau_t
                cbs = self.c_b
            else:
                ta = -tau_t
                cbs = -self.c_b
            hi = ta * (self.c_a + cbs) + self.Fs_c
            lo = -(ta * (self.c_a - cbs) + self.Fs_c)
            drive = tau - tau_t
            need = drive + self.Jk * v
            if need > hi:
                tau_net = drive - hi
            elif need < lo:
                tau_net = drive - lo
            else:
                tau_net = -self.Jk * v
        else:
            if self.stiction:
                sv = 1.0 if v > 0.0 else -1.0
            else:
                sv = math.tanh(v * self.inv_vs)
            if tau_t >= 0.0:
                loss = tau_t * sv * (self.c_a + self.c_b * sv)
            else:
                loss = -tau_t * sv * (self.c_a - self.c_b * sv)
            friction = (
                self.Fc_c + self.dF_c * math.exp(self.m_inv_vst2 * v * v)
            ) * sv + self.Bv * v
            tau_net = tau - tau_t - loss - friction
        # mechanics (rigid)
        return diq, dlam, tau_net / self.I_eq

    def substeps(
        self, iq: float, lam: float, diq: float, dlam: float, H: float, n: Int, n_max: Int
    ) -> int:
        """The dead-time rule's sub-step count (n to n_max) for a step of length H from
        (iq, lam) with the first stage's rates diq, dlam: when the current change they
        predict over the step, dI = (|di_q/dt| + |dlam_d/dt| / L_d) H, could reach the
        dead-time zone (|(i_q, i_d0)| < DEADTIME_ZONE i_deadtime + dI), enough sub-steps
        that each moves the current by at most DEADTIME_STEP i_deadtime (sub-steps down
        to DEADTIME_MIN_SUBSTEP) and that h (R_s + U_dt / |i|_s) / min(L_d, L_q) <=
        MAX_ELECTRICAL_HL, with |i|_s the dead time's smoothed current magnitude."""
        dI = (abs(diq) + abs(dlam) / self.L_d) * H
        r = self.zone + dI
        id0 = (lam - self.psi) / self.L_d
        mag2 = iq * iq + id0 * id0
        if not mag2 < r * r:
            return n
        # the current change per sub-step, for sub-steps down to the floor
        kf = H * self.inv_min + 0.5
        k_max = int(kf) if kf < n_max else n_max
        k = _count(dI * self.inv_step, k_max)
        # h (R_s + the dead time's resistance K) / L per sub-step
        K = self.U_dt / math.sqrt(mag2 + self.i0sq)
        k2 = _count((self.R + K) * H * self.inv_hl, n_max)
        if k2 > k:
            k = k2
        return k if k > n else n

    def advance(
        self,
        iq: float,
        lam: float,
        x: float,
        v: float,
        u_q: float,
        u_d: float,
        F_L: float,
        t0: float,
        H: float,
        n: Int,
        n_max: Int,
    ) -> tuple[float, float, float, float, int]:
        """(iq, lam, x, v, n): ``n`` to ``n_max`` RK4 sub-steps over [t0, t0 + H] with the
        inputs held, ``n`` raised by the dead-time rule (``substeps``; with dead time
        on).  The first stage does not depend on the sub-step size: it is computed once,
        before the count is chosen."""
        psi_t, psi_hp = self.flux.at(x)
        return self._advance(iq, lam, x, v, u_q, u_d, F_L, t0, H, n, n_max, psi_t, psi_hp)

    def _advance(
        self,
        iq: float,
        lam: float,
        x: float,
        v: float,
        u_q: float,
        u_d: float,
        F_L: float,
        t0: float,
        H: float,
        n: Int,
        n_max: Int,
        psi_t: float,
        psi_hp: float,
    ) -> tuple[float, float, float, float, int]:
        """``advance``, for the callers in this file (a C call in the compiled form), with
        the flux at x, ``(psi_t, psi_hp) = flux.at(x)``, which the callers have already
        formed (the first stage's: one evaluation fewer per call).  The two midpoint
        stages share their time, hence one supply factor.  Each stage's rates are
        those ``EmlaModel.rhs`` gives there, to the last bit."""
        a1, b1, d1 = self.rates(self.supply(t0), psi_t, psi_hp, iq, lam, x, v, u_q, u_d, F_L)
        if self.rule:
            n = self.substeps(iq, lam, a1, b1, H, n, n_max)
        h = H / n
        h2 = 0.5 * h
        h6 = h / 6.0
        t = t0
        for j in range(n):
            if j:
                t = t0 + j * h
                psi_t, psi_hp = self.flux.at(x)
                a1, b1, d1 = self.rates(self.supply(t), psi_t, psi_hp, iq, lam, x, v, u_q, u_d, F_L)
            s_mid = self.supply(t + h2)
            v2 = v + h2 * d1
            x2 = x + h2 * v
            p2, q2 = self.flux.at(x2)
            a2, b2, d2 = self.rates(
                s_mid, p2, q2, iq + h2 * a1, lam + h2 * b1, x2, v2, u_q, u_d, F_L
            )
            v3 = v + h2 * d2
            x3 = x + h2 * v2
            p3, q3 = self.flux.at(x3)
            a3, b3, d3 = self.rates(
                s_mid, p3, q3, iq + h2 * a2, lam + h2 * b2, x3, v3, u_q, u_d, F_L
            )
            v4 = v + h * d3
            x4 = x + h * v3
            p4, q4 = self.flux.at(x4)
            a4, b4, d4 = self.rates(
                self.supply(t + h), p4, q4, iq + h * a3, lam + h * b3, x4, v4, u_q, u_d, F_L
            )
            iq += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            lam += h6 * (b1 + 2.0 * (b2 + b3) + b4)
            x += h6 * (v + 2.0 * (v2 + v3) + v4)
            v += h6 * (d1 + 2.0 * (d2 + d3) + d4)
        return iq, lam, x, v, n


def flux_ripple_substeps(v: float, phase_rate: float, n_min: Int, n_cap: Int) -> int:
    """The adaptive rule's sub-step count of a step starting at motor-side rod speed v:
    ``n_min``, more when the flux ripple turns fast (|v| phase_rate sub-steps), at most
    ``n_cap`` (``EmlaPlant.substeps_for``)."""
    need = abs(v) * phase_rate
    if need > n_min:
        k = _count(need, n_cap)
        return k if k > n_min else n_min
    return n_min


def air_gap_torque(
    k15p: float, L_q: float, iq: float, lam: float, i_d: float, psi_hp: float
) -> float:
    """The air-gap torque 1.5 p (lam_d i_q + (psi_pm h' - L_q i_q) i_d) [N m]
    (``EmlaModel.torque`` is this)."""
    return k15p * (lam * iq + (psi_hp - L_q * iq) * i_d)


def quantize(x: float, q: float, kmax: float) -> float:
    """The position sensor's reading of ``x``: floor(x / q + 1/2) quanta of ``q``, clamped
    to 0..kmax quanta; NaN for a NaN ``x`` (``EmlaModel.quantize`` is this)."""
    f = x / q + 0.5
    if f < 0.0:
        return 0.0
    if f < kmax:
        return math.floor(f) * q
    if f >= kmax:
        return kmax * q
    return f  # NaN


#: the values a NormalStream holds at once (a C array of doubles in the compiled form):
#: its block, which starts with what was left of the one before
NOISE_CAPACITY = 256
_NO_VALUES = (0.0,) * NOISE_CAPACITY  # an empty NormalStream's buffer


class NormalStream:
    """Standard normals drawn ahead in blocks of ``block`` and handed out in order: the
    values ``buf[pos:n]`` are unread.  The generator is ``gen`` (a ``Normals``, which
    writes into ``buf`` itself), or, with ``gen`` None, ``fill(n)``, the next n values as
    a list (``normal_streams._standard_normals`` over a ``random.Random``);
    ``normal_streams._NormalStream`` holds the generator and the state.

    SPEED: ``buf`` is a C array in the compiled form, so that neither a block nor a value
    read from it is a Python object (docs/benchmarks.md, "Python objects in the compiled
    plant step"); interpreted it is a list.  A reservation is at most ``block`` values.
    """

    def __init__(
        self, fill: Callable[[int], list[float]] | None, block: Int, gen: Normals | None = None
    ) -> None:
        if not 0 < block <= NOISE_CAPACITY:
            raise ValueError(f"NormalStream: block={block!r} must be 1 to {NOISE_CAPACITY}")
        if fill is None and gen is None:
            raise ValueError("NormalStream: a fill function or a Normals generator is needed")
        self.fill = fill
        self.gen = gen
        self.block = block
        self.buf = list(_NO_VALUES)
        self.n = 0
        self.pos = 0

    def reserve(self, k: Int) -> int:
        """i: the next ``k`` values (``k`` at most ``block``) are ``buf[i:i + k]``."""
        i = self.pos
        if i + k > self.n:  # a new block, starting with the unread values
            if not 0 <= k <= self.block:
                raise ValueError(f"NormalStream: {k} values reserved, at most {self.block}")
            m = self.n - i
            for j in range(m):
                self.buf[j] = self.buf[i + j]
            need = self.block - m
            if self.gen is not None:
                self.gen.fill_into(self, m, need)
            else:
                drawn = self.fill(need)  # type: ignore[misc]  # given where gen is None
                for j in range(need):
                    self.buf[m + j] = drawn[j]
            self.n = self.block
            i = 0
        self.pos = i + k
        return i

    def take(self, k: Int) -> tuple[float, ...]:
        """The next ``k`` values (for callers outside this file)."""
        i = self.reserve(k)
        return tuple([self.buf[i + j] for j in range(k)])

    def unread(self) -> tuple[float, ...]:
        """The values drawn ahead and not read yet."""
        return tuple([self.buf[j] for j in range(self.pos, self.n)])

    def load(self, values: Sequence[float]) -> None:
        """``values`` as the unread ones, the next block drawn after them."""
        if len(values) > NOISE_CAPACITY:
            raise ValueError(f"NormalStream: {len(values)} unread values, at most {NOISE_CAPACITY}")
        for j in range(len(values)):
            self.buf[j] = float(values[j])
        self.n = len(values)
        self.pos = 0


class Sensors:
    """The plant's sensor outputs of a state (``EmlaPlant``'s): the air-gap torque,
    the shaft speed and the measurements, with the sensor noise (one ``rng.gauss(0.0,
    sigma)`` per value: x if x_sigma > 0, v, i_q, i_d, in this order, from ``stream``)
    and the position sensor's quantization."""

    def __init__(
        self,
        model: ModelConstants,
        noisy: Bool,
        x_sig: float,
        v_sig: float,
        i_sig: float,
        quantized: Bool,
    ) -> None:
        self.c = model.c
        self.k15p = model.k15p
        self.L_q = model.L_q
        self.noisy = noisy
        self.x_sig = x_sig
        self.v_sig = v_sig
        self.i_sig = i_sig
        self.quantized = quantized
        self.q = model.x_quantum
        self.kmax = model.x_kmax
        # a NormalStream, when noisy (set by the plant before its first step)
        self.stream: NormalStream = None  # type: ignore[assignment]

    def read(
        self, x: float, vm: float, iq: float, id_: float, lam: float, psi_hp: float
    ) -> tuple[float, float, float, float, float, float]:
        """(x, v, i_q, i_d, tau_m, omega_m): the measurements, the air-gap torque and the
        shaft speed from rod position x, motor-side speed vm, the currents, the d-axis
        flux linkage and psi_pm h' at the motor-implied position."""
        return self._read(x, vm, iq, id_, lam, psi_hp)

    def _read(
        self, x: float, vm: float, iq: float, id_: float, lam: float, psi_hp: float
    ) -> tuple[float, float, float, float, float, float]:
        """``read``, for the callers in this file (a C call in the compiled form)."""
        omega = self.c * vm
        tau = air_gap_torque(self.k15p, self.L_q, iq, lam, id_, psi_hp)
        if self.noisy:
            s = self.stream
            if self.x_sig > 0.0:
                i = s.reserve(4)
                z_x = s.buf[i]
                x = x + (0.0 + z_x * self.x_sig)
                i += 1
            else:
                i = s.reserve(3)
            # each value taken into a float first (SPEED: a C double in the compiled form,
            # not Python float arithmetic; with Inverter._noise's, 1.6-2.5 k instructions
            # of a plant step, docs/benchmarks.md)
            z_v = s.buf[i]
            z_q = s.buf[i + 1]
            z_d = s.buf[i + 2]
            vm = vm + (0.0 + z_v * self.v_sig)
            iq = iq + (0.0 + z_q * self.i_sig)
            id_ = id_ + (0.0 + z_d * self.i_sig)
        if self.quantized:
            x = quantize(x, self.q, self.kmax)
        return x, vm, iq, id_, tau, omega


class Inverter:
    """The voltage command as the inverter takes it (``EmlaPlant.step``): beyond
    ``u_cmd_max`` scaled down to that magnitude, its direction kept, then the supply's
    noise added (one ``rng.gauss(0.0, sigma)`` per axis, u_q then u_d, from ``stream``,
    when sigma > 0)."""

    def __init__(self, u_cmd_max: float, sigma: float) -> None:
        self.u_cmd_max = u_cmd_max
        self.sigma = sigma
        # a NormalStream, when sigma > 0 (set by the plant before its first step)
        self.stream: NormalStream = None  # type: ignore[assignment]

    def noise(self) -> tuple[float, float]:
        """(n_q, n_d): the step's supply noise [V] (0, 0 with sigma 0)."""
        return self._noise()

    def _noise(self) -> tuple[float, float]:
        """``noise``, for the callers in this file (a C call in the compiled form)."""
        sig = self.sigma
        if sig:
            s = self.stream
            i = s.reserve(2)
            z_q = s.buf[i]  # (a C double in the compiled form, as in Sensors._read)
            z_d = s.buf[i + 1]
            return 0.0 + z_q * sig, 0.0 + z_d * sig
        return 0.0, 0.0

    def apply(self, u_q: float, u_d: float) -> tuple[float, float]:
        """(u_q, u_d): the command limited, plus the step's noise."""
        return self._apply(u_q, u_d)

    def _apply(self, u_q: float, u_d: float) -> tuple[float, float]:
        """``apply``, for the callers in this file (a C call in the compiled form)."""
        um = self.u_cmd_max
        if not (-um <= u_q <= um and -um <= u_d <= um):
            aq = abs(u_q)
            ad = abs(u_d)
            k = um / (ad if ad > aq else aq)
            u_q *= k
            u_d *= k
        if self.sigma:
            n_q, n_d = self._noise()
            return u_q + n_q, u_d + n_d
        return u_q, u_d


#: the outputs a ``HeldState`` holds, in the order of its ``read`` slots (the plant FMU's
#: Real outputs, the names ``EmlaPlant`` gives them)
HELD_OUTPUTS = (
    "x",
    "v",
    "i_q",
    "i_d",
    "x_true",
    "v_true",
    "tau_m",
    "omega_m",
    "drive_u_q",
    "drive_u_d",
    "drive_i_q_ref",
)
N_HELD = len(HELD_OUTPUTS)  # the size of HeldState.out in fast.pxd (a test holds them equal)
_NO_OUTPUTS = (0.0,) * N_HELD


class HeldState:
    """The rigid plant's state and outputs held by its step (``VoltageStep``,
    ``DriveStep``), for a caller that steps the plant with ``advance`` and reads it here:
    the plant FMU's fast path (``fmu_src.emla_plant_fmu``), which loads the state from
    its ``EmlaPlant`` and stores it back when the plant is wanted (``plant_model.held``).

    The state: the currents, rod position and speed (``s_iq``, ``s_id``, ``s_x``,
    ``s_v``, the plant's ``y``), the steps taken ``n`` of ``dt`` each; the outputs
    ``out`` in the order of ``HELD_OUTPUTS``, the sub-steps of the last step and the
    drive's ``limited`` count.  SPEED: in the compiled form these are C fields and
    ``out`` a C array, so that a step and a read make no Python object but the list
    read returns (docs/benchmarks.md, "The rigid plant's state in its typed step")."""

    def _init_held(self, dt: float) -> None:
        self.s_iq = 0.0
        self.s_id = 0.0
        self.s_x = 0.0
        self.s_v = 0.0
        self.n = 0
        self.dt = dt
        self.substeps = 0
        self.limited = 0
        self.out = list(_NO_OUTPUTS)

    def read(self, slots: Sequence[int]) -> list[float]:
        """The outputs of ``slots`` (indices into ``HELD_OUTPUTS``), as a list."""
        values = []
        for j in range(len(slots)):
            k = slots[j]
            if not 0 <= k < N_HELD:
                raise IndexError(f"held output {k!r}: 0 to {N_HELD - 1}")
            values.append(self.out[k])
        return values

    def output(self, k: Int) -> float:
        """Output ``HELD_OUTPUTS[k]``."""
        if not 0 <= k < N_HELD:
            raise IndexError(f"held output {k!r}: 0 to {N_HELD - 1}")
        return self.out[k]

    def outputs(self) -> tuple[float, ...]:
        """All outputs, in the order of ``HELD_OUTPUTS``."""
        return tuple([self.out[j] for j in range(N_HELD)])

    def load(
        self, y: Sequence[float], n: Int, outputs: Sequence[float], substeps: Int, limited: Int
    ) -> None:
        """The state ``y`` (iq, id, x, v) after ``n`` steps, its ``outputs`` (in the order
        of ``HELD_OUTPUTS``), the last step's sub-steps and the drive's limited count."""
        if len(y) != 4 or len(outputs) != N_HELD:
            raise ValueError(
                f"held state: {len(y)} state values and {len(outputs)} outputs, "
                f"4 and {N_HELD} wanted"
            )
        self.s_iq = y[0]
        self.s_id = y[1]
        self.s_x = y[2]
        self.s_v = y[3]
        self.n = n
        for j in range(N_HELD):
            self.out[j] = outputs[j]
        self.substeps = substeps
        self.limited = limited

    def state(self) -> tuple[Any, ...]:
        """(y, n, outputs, substeps, limited), as ``load`` takes them."""
        return (
            [self.s_iq, self.s_id, self.s_x, self.s_v],
            self.n,
            self.outputs(),
            self.substeps,
            self.limited,
        )

    def _finite(self) -> bool:
        """Whether the state is finite (one check of its sum, as the plant FMU's)."""
        return math.isfinite(self.s_iq + self.s_id + self.s_x + self.s_v)


def _refused(name: str, value: float, t: float) -> ValueError:
    """The error of a non-finite plant input, as ``EmlaPlant.step`` words it."""
    return ValueError(f"plant input {name}={value!r} is not finite at t={t:.6f} s")


class VoltageStep(HeldState):
    """The rigid plant's step in the voltage interface in one call (``EmlaPlant.step``):
    the inverter's command, the sub-step count, RK4 over [t0, t0 + H]
    (``RigidStep.advance``), the currents and the sensors.

    ``fixed`` sub-steps, or with ``fixed`` 0 the adaptive rule: ``flux_ripple_substeps``
    (n_min to n_cap) raised by the dead-time rule up to n_cap (or the ripple's count, if
    that is more)."""

    def __init__(
        self,
        rigid: _RigidStep,
        inverter: _Inverter,
        sensors: _Sensors,
        H: float,
        fixed: Int,
        n_min: Int,
        phase_rate: float,
        n_cap: Int,
    ) -> None:
        self.rigid = rigid
        self.inverter = inverter
        self.sensors = sensors
        self.flux = rigid.flux
        self.L_d = rigid.L_d
        self.H = H
        self.fixed = fixed
        self.n_min = n_min
        self.phase_rate = phase_rate
        self.n_cap = n_cap
        self._init_held(H)

    def step(
        self,
        iq: float,
        id_: float,
        x: float,
        v: float,
        u_q: float,
        u_d: float,
        F_L: float,
        t0: float,
    ) -> tuple[float, float, float, float, int, float, float, float, float, float, float]:
        """(iq, id_, x, v, n, x_s, v_s, iq_s, id_s, tau_m, omega_m): the state after the
        step (current form), the sub-steps it took and the sensor outputs (also held:
        ``HeldState``)."""
        self._run(iq, id_, x, v, u_q, u_d, F_L, t0)
        o = self.out
        return (
            self.s_iq,
            self.s_id,
            self.s_x,
            self.s_v,
            self.substeps,
            o[0],
            o[1],
            o[2],
            o[3],
            o[6],
            o[7],
        )

    def advance(self, u_q: float, u_d: float, F_L: float, tau_ref: float) -> bool:
        """The held state one step on with ``u_q``, ``u_d``, ``F_L`` held (``tau_ref``
        unused, as ``EmlaPlant.step`` takes it); whether the state after it is finite."""
        if not math.isfinite(u_q + u_d + F_L):  # a NaN or inf among them (or a huge sum)
            t = self.n * self.dt
            if not math.isfinite(u_q):
                raise _refused("u_q", u_q, t)
            if not math.isfinite(u_d):
                raise _refused("u_d", u_d, t)
            if not math.isfinite(F_L):
                raise _refused("F_L", F_L, t)
        self._run(self.s_iq, self.s_id, self.s_x, self.s_v, u_q, u_d, F_L, self.n * self.dt)
        self.n += 1
        return self._finite()

    def _run(
        self,
        iq: float,
        id_: float,
        x: float,
        v: float,
        u_q: float,
        u_d: float,
        F_L: float,
        t0: float,
    ) -> None:
        """One step from (iq, id_, x, v) at t0: the state, sub-steps and outputs held."""
        u_q, u_d = self.inverter._apply(u_q, u_d)
        if self.fixed:
            n = self.fixed
            n_max = n
        else:
            n = flux_ripple_substeps(v, self.phase_rate, self.n_min, self.n_cap)
            n_max = self.n_cap if n < self.n_cap else n
        # currents -> flux-linkage form, lam_d = L_d i_d + psi (EmlaModel.to_flux_form)
        psi_t, psi_hp = self.flux.at(x)
        iq, lam, x, v, n = self.rigid._advance(
            iq, self.L_d * id_ + psi_t, x, v, u_q, u_d, F_L, t0, self.H, n, n_max, psi_t, psi_hp
        )
        psi_t, psi_hp = self.flux.at(x)
        id_ = (lam - psi_t) / self.L_d  # EmlaModel.currents
        # (the torque from lam_d = L_d i_d + psi as the general sampling forms it)
        x_s, v_s, iq_s, id_s, tau, omega = self.sensors._read(
            x, v, iq, id_, self.L_d * id_ + psi_t, psi_hp
        )
        self.s_iq = iq
        self.s_id = id_
        self.s_x = x
        self.s_v = v
        self.substeps = n
        o = self.out
        o[0] = x_s
        o[1] = v_s
        o[2] = iq_s
        o[3] = id_s
        o[4] = x
        o[5] = v
        o[6] = tau
        o[7] = omega


class CurrentLoop:
    """The servo drive's current controller (torque interface), one sample at a time.

    At each sample t_j (period T = 1 / f_current) it reads the measured currents i_q, i_d
    and the measured motor-side rod speed v (so omega_e = p c_RL v) and forms

      i_q* = tau_ref / k_tau clamped to +-i_max_drive,  i_d* = 0,  e = i* - i
      u = u_ff + Kp e + I,   u_ff = (omega_e (L_d i_d + psi_pm), -omega_e L_q i_q)

    (nominal L_d, L_q, psi_pm; u_ff = 0 with ``current_ff`` off), limits |u| to
    U_dc / sqrt 3 by scaling both axes alike (direction kept; a command whose square would
    overflow is scaled by its larger axis first, so a huge gain limits, never gives 0 V),
    and integrates on each axis
    I += Ki T (e + (u_lim - u) / Kp): back-calculation with tracking gain 1 / Kp, the
    anti-windup (the integrator integrates the error the limited voltage answers, so it
    stays consistent with the voltage applied).  The plant applies the result over the
    next period (one sample of computation delay).  ``gains`` is (Kp_q, Ki_q, Kp_d,
    Ki_d), ``model.current_gains(P)``.
    """

    def __init__(self, P: EmlaParameters, gains: Gains) -> None:
        T = 1.0 / P.f_current
        self.T = T
        kp_q, ki_q, kp_d, ki_d = gains
        self.kp_q = kp_q
        self.kp_d = kp_d
        self.kiT_q = ki_q * T
        self.kiT_d = ki_d * T
        self.ff = bool(P.current_ff)
        self.pc = P.p * P.c_RL
        self.L_d = P.L_d
        self.L_q = P.L_q
        self.psi = P.psi_pm
        self.u_max = P.u_max
        self.inv_k_tau = 1.0 / P.k_tau
        self.i_max = P.i_max_drive

    def reference(self, tau_ref: float) -> float:
        """i_q* [A]: tau_ref / k_tau within +-i_max_drive."""
        i = tau_ref * self.inv_k_tau
        lim = self.i_max
        return lim if i > lim else -lim if i < -lim else i

    def step(
        self, iq_ref: float, iq: float, id_: float, v: float, I_q: float, I_d: float
    ) -> tuple[float, float, float, float, bool]:
        """One sample: (u_q, u_d, I_q, I_d, limited), the limited voltage command and the
        integrators for the next sample, from the reference and the measurements."""
        return self._step(iq_ref, iq, id_, v, I_q, I_d)

    def _step(
        self, iq_ref: float, iq: float, id_: float, v: float, I_q: float, I_d: float
    ) -> tuple[float, float, float, float, bool]:
        """``step``, for the callers in this file (a C call in the compiled form)."""
        e_q = iq_ref - iq
        e_d = -id_
        # feedforward: back-EMF omega_e (L_d i_d + psi_pm) and the dq decoupling
        # -omega_e L_q i_q, from the measured currents and speed
        if self.ff:
            we = self.pc * v
            ffq = we * (self.L_d * id_ + self.psi)
            ffd = -we * self.L_q * iq
        else:
            ffq = 0.0
            ffd = 0.0
        uq = ffq + self.kp_q * e_q + I_q
        ud = ffd + self.kp_d * e_d + I_d
        # the limit |u| <= U_dc / sqrt 3, both axes scaled by one factor
        mag2 = uq * uq + ud * ud
        um = self.u_max
        if mag2 > um * um:
            if mag2 <= 1e300:
                k = um / math.sqrt(mag2)
            else:  # |u| beyond 1e150 V: the squares overflow, so |u| from the larger axis
                a = abs(uq) if abs(uq) > abs(ud) else abs(ud)
                bq = uq / a
                bd = ud / a
                k = um / (a * math.sqrt(bq * bq + bd * bd))
            uq_l = uq * k
            ud_l = ud * k
            # back-calculation: integrate the error that the limited voltage answers
            e_q += (uq_l - uq) / self.kp_q
            e_d += (ud_l - ud) / self.kp_d
            return uq_l, ud_l, I_q + self.kiT_q * e_q, I_d + self.kiT_d * e_d, True
        return uq, ud, I_q + self.kiT_q * e_q, I_d + self.kiT_d * e_d, False


class DriveStep(HeldState):
    """The rigid plant's step in the torque interface in one call (``EmlaPlant.step``):
    the drive's ``n_fast`` periods of H = step / n_fast and the sensors.

    The drive takes i_q* = ``CurrentLoop.reference(tau_ref)`` for the step.  Each period
    j samples the currents and speed at its start t_j (with the drive's sensor noise,
    3 values per period from ``stream``, when ``noisy``), computes the PI
    (``CurrentLoop.step``) and integrates [t_j, t_j + H] with the voltage computed at
    t_j-1 plus the step's supply noise (``inverter.noise``) by ``RigidStep.advance``:
    ceil(n / N) sub-steps of the 1 ms step's count n (``fixed``, or the adaptive rule
    when ``fixed`` is 0) per period, up to ``n_max`` of them with the adaptive rule.
    """

    def __init__(
        self,
        rigid: _RigidStep,
        loop: _CurrentLoop,
        inverter: _Inverter,
        sensors: _Sensors,
        n_fast: Int,
        H: float,
        fixed: Int,
        n_min: Int,
        phase_rate: float,
        n_cap: Int,
        n_max: Int,
        noisy: Bool,
        i_sig: float,
        v_sig: float,
        dt: float,
    ) -> None:
        self.rigid = rigid
        self.loop = loop
        self.inverter = inverter
        self.sensors = sensors
        self.flux = rigid.flux
        self.L_d = rigid.L_d
        self.n_fast = n_fast
        self.H = H
        self.fixed = fixed
        self.n_min = n_min
        self.phase_rate = phase_rate
        self.n_cap = n_cap
        self.n_max = n_max
        self.noisy = noisy
        self.i_sig = i_sig
        self.v_sig = v_sig
        # the drive's NormalStream, when noisy (set by the plant before its first step)
        self.stream: NormalStream = None  # type: ignore[assignment]
        # held with the plant's state (``advance``): the voltage computed at the last
        # sample, applied over the next period, and the PI integrators
        self.uq_c = 0.0
        self.ud_c = 0.0
        self.I_q = 0.0
        self.I_d = 0.0
        self._init_held(dt)

    def step(
        self,
        iq: float,
        id_: float,
        xm: float,
        vm: float,
        tau_ref: float,
        uq_c: float,
        ud_c: float,
        I_q: float,
        I_d: float,
        F_L: float,
        t0: float,
    ) -> DriveOutputs:
        """(iq, id_, x_m, v_m, u_q, u_d, uq_next, ud_next, I_q, I_d, limited, n, iq_ref,
        x_s, v_s, iq_s, id_s, tau_m, omega_m): the state after the step (current form),
        the voltage applied over its last period, the one computed for the next, the
        integrators, how many samples met the voltage limit, the sub-steps taken in all,
        the step's i_q* and the sensor outputs (also held: ``HeldState``)."""
        self._run(iq, id_, xm, vm, tau_ref, uq_c, ud_c, I_q, I_d, F_L, t0)
        o = self.out
        return (
            self.s_iq,
            self.s_id,
            self.s_x,
            self.s_v,
            o[8],
            o[9],
            self.uq_c,
            self.ud_c,
            self.I_q,
            self.I_d,
            self.limited,
            self.substeps,
            o[10],
            o[0],
            o[1],
            o[2],
            o[3],
            o[6],
            o[7],
        )

    def advance(self, u_q: float, u_d: float, F_L: float, tau_ref: float) -> bool:
        """The held state one step on with ``tau_ref``, ``F_L`` held (``u_q``, ``u_d``
        unused, as ``EmlaPlant.step`` takes them); whether the state after it is finite."""
        if not math.isfinite(F_L + tau_ref):
            t = self.n * self.dt
            if not math.isfinite(F_L):
                raise _refused("F_L", F_L, t)
            if not math.isfinite(tau_ref):
                raise _refused("tau_ref", tau_ref, t)
        self._run(
            self.s_iq,
            self.s_id,
            self.s_x,
            self.s_v,
            tau_ref,
            self.uq_c,
            self.ud_c,
            self.I_q,
            self.I_d,
            F_L,
            self.n * self.dt,
        )
        self.n += 1
        return self._finite()

    def load_drive(self, uq_c: float, ud_c: float, I_q: float, I_d: float) -> None:
        """The drive's held state: the voltage computed for the next period, the PIs'
        integrators (``HeldState.load`` holds the rest)."""
        self.uq_c = uq_c
        self.ud_c = ud_c
        self.I_q = I_q
        self.I_d = I_d

    def _run(
        self,
        iq: float,
        id_: float,
        xm: float,
        vm: float,
        tau_ref: float,
        uq_c: float,
        ud_c: float,
        I_q: float,
        I_d: float,
        F_L: float,
        t0: float,
    ) -> None:
        """One step from the given state at t0: the state, drive and outputs held."""
        nq, nd = self.inverter._noise()
        iq_ref = self.loop.reference(tau_ref)
        N = self.n_fast
        H = self.H
        fixed = self.fixed
        psi_t, psi_hp = self.flux.at(xm)
        lam = self.L_d * id_ + psi_t
        # the drive's sensor noise: 3 values per period, in the order of the periods
        s = self.stream
        limited = 0
        total = 0
        uq_a = 0.0
        ud_a = 0.0
        for j in range(N):
            # the sample at t_j
            if self.noisy:
                k = s.reserve(3)
                z_q = s.buf[k]
                z_d = s.buf[k + 1]
                z_v = s.buf[k + 2]
                iq_m = iq + (0.0 + z_q * self.i_sig)
                id_m = id_ + (0.0 + z_d * self.i_sig)
                v_m = vm + (0.0 + z_v * self.v_sig)
            else:
                iq_m = iq
                id_m = id_
                v_m = vm
            uq_n, ud_n, I_q, I_d, lim = self.loop._step(iq_ref, iq_m, id_m, v_m, I_q, I_d)
            if lim:
                limited += 1
            # the period [t_j, t_j + H] with the command of t_j-1
            n1 = (
                fixed
                if fixed
                else flux_ripple_substeps(vm, self.phase_rate, self.n_min, self.n_cap)
            )
            n = (n1 + N - 1) // N
            iq, lam, xm, vm, n = self.rigid._advance(
                iq,
                lam,
                xm,
                vm,
                uq_c + nq,
                ud_c + nd,
                F_L,
                t0 + j * H,
                H,
                n,
                n if fixed else (n if n > self.n_max else self.n_max),
                psi_t,
                psi_hp,
            )
            total += n
            psi_t, psi_hp = self.flux.at(xm)
            id_ = (lam - psi_t) / self.L_d  # EmlaModel.currents
            uq_a = uq_c
            ud_a = ud_c
            uq_c = uq_n
            ud_c = ud_n
        x_s, v_s, iq_s, id_s, tau, omega = self.sensors._read(
            xm, vm, iq, id_, self.L_d * id_ + psi_t, psi_hp
        )
        self.s_iq = iq
        self.s_id = id_
        self.s_x = xm
        self.s_v = vm
        self.uq_c = uq_c
        self.ud_c = ud_c
        self.I_q = I_q
        self.I_d = I_d
        self.limited = limited
        self.substeps = total
        o = self.out
        o[0] = x_s
        o[1] = v_s
        o[2] = iq_s
        o[3] = id_s
        o[4] = xm
        o[5] = vm
        o[6] = tau
        o[7] = omega
        o[8] = uq_a
        o[9] = ud_a
        o[10] = iq_ref


# CPython's Mersenne Twister (Modules/_randommodule.c) and random.gauss (Lib/random.py)
MT_N = 624
MT_M = 397
MATRIX_A = 0x9908B0DF
UPPER_MASK = 0x80000000
LOWER_MASK = 0x7FFFFFFF
TEMPER_B = 0x9D2C5680
TEMPER_C = 0xEFC60000
TWOPI = 2.0 * math.pi  # random.TWOPI


class Normals:
    """The standard normals of ``random.Random.gauss`` (mu 0, sigma 1), continued from a
    ``random.Random`` state: the generator of the plant's noise streams in the compiled
    form (``normal_streams._NormalStream``).

    ``fill(n)`` gives the next n values z, those n calls of ``rng.gauss`` would give
    (``rng.gauss(0.0, s)`` is then ``0.0 + z * s``); ``state()`` is the generator's state
    in ``random.Random.getstate()``'s form, so a stream continues in either generator.
    The words are those of CPython's MT19937 (``genrand_uint32``) and ``random()`` its
    53-bit ``genrand_res53``; ``gauss`` is CPython's Box-Muller with the second value kept
    for the next call.  tests/test_compiled_step_bits.py holds it, compiled and interpreted,
    equal to ``random.Random`` to the last bit.
    """

    def __init__(self, state: RandomState) -> None:
        version, internal, gauss_next = state
        if version != 3 or len(internal) != MT_N + 1:
            raise ValueError(f"Normals: not a random.Random state (version {version!r})")
        self.mt = [int(w) for w in internal[:MT_N]]
        self.index = int(internal[MT_N])
        self.has_next = gauss_next is not None
        self.next_value = float(gauss_next) if gauss_next is not None else 0.0

    def state(self) -> RandomState:
        """The state as ``random.Random.getstate()`` gives it."""
        words = [self.mt[i] for i in range(MT_N)]
        return (3, tuple(words) + (self.index,), self.next_value if self.has_next else None)

    def _twist(self) -> None:
        """The next MT_N words of the state (genrand_uint32's refill)."""
        for kk in range(MT_N - MT_M):
            y = (self.mt[kk] & UPPER_MASK) | (self.mt[kk + 1] & LOWER_MASK)
            self.mt[kk] = self.mt[kk + MT_M] ^ (y >> 1) ^ (MATRIX_A if y & 1 else 0)
        for kk in range(MT_N - MT_M, MT_N - 1):
            y = (self.mt[kk] & UPPER_MASK) | (self.mt[kk + 1] & LOWER_MASK)
            self.mt[kk] = self.mt[kk + (MT_M - MT_N)] ^ (y >> 1) ^ (MATRIX_A if y & 1 else 0)
        y = (self.mt[MT_N - 1] & UPPER_MASK) | (self.mt[0] & LOWER_MASK)
        self.mt[MT_N - 1] = self.mt[MT_M - 1] ^ (y >> 1) ^ (MATRIX_A if y & 1 else 0)
        self.index = 0

    def _word(self) -> int:
        """genrand_uint32: the next 32-bit word, tempered."""
        if self.index >= MT_N:
            self._twist()
        y = self.mt[self.index]
        self.index += 1
        y ^= y >> 11
        y ^= (y << 7) & TEMPER_B
        y ^= (y << 15) & TEMPER_C
        y ^= y >> 18
        return y

    def _random(self) -> float:
        """random.random(): genrand_res53, in [0, 1)."""
        a = self._word() >> 5
        b = self._word() >> 6
        return (a * 67108864.0 + b) * (1.0 / 9007199254740992.0)

    def _next(self) -> float:
        """The next standard normal, as one call of ``rng.gauss(0.0, 1.0)``."""
        if self.has_next:
            self.has_next = False
            return self.next_value
        x2pi = self._random() * TWOPI
        g2rad = math.sqrt(-2.0 * math.log(1.0 - self._random()))
        self.next_value = math.sin(x2pi) * g2rad
        self.has_next = True
        return math.cos(x2pi) * g2rad

    def fill(self, n: Int) -> list[float]:
        """The next ``n`` standard normals, as ``n`` calls of ``rng.gauss(0.0, 1.0)``."""
        out: list[float] = []
        for _i in range(n):
            out.append(self._next())
        return out

    def fill_into(self, stream: NormalStream, start: Int, n: Int) -> None:
        """The next ``n`` standard normals into ``stream.buf[start:start + n]``."""
        for j in range(n):
            stream.buf[start + j] = self._next()


def make_rigid_advance(
    model: ModelConstants,
) -> Callable[
    [float, float, float, float, float, float, float, float, float, int, int],
    tuple[float, float, float, float, int],
]:
    """advance(iq, lam, x, v, u_q, u_d, F_L, t0, H, n, n_max) -> (iq, lam, x, v, n):
    RK4 sub-steps of the rigid model over [t0, t0 + H], at least ``n`` and at most
    ``n_max`` of them (``RigidStep.advance``)."""
    return RigidStep(model).advance


def make_flux(model: ModelConstants) -> Callable[[float], tuple[float, float]]:
    """x_m -> (psi, psi_pm h'): ``EmlaModel.flux`` with its constants read once
    (``Flux.at``; the plant evaluates it once per step)."""
    return Flux(model).at


def make_inline_rhs(model: ModelConstants) -> InlineRhs:
    """f(t, y, u_q, u_d, F_L) -> dy/dt: ``EmlaModel.rhs`` written out in one function
    (no calls to the parts; the same operations in the same order), for the two-mass
    model's ``rk4_steps``.  ``tests/test_plant_reference.py`` holds it equal to
    ``EmlaModel.rhs`` to the bit."""
    m = model
    harm = m.harmonics
    pc6, h0, h1, h2c, g1, g2 = m.pc6, m.h0, m.h1, m.h2, m.g1, m.g2
    psi, Ld, Lq, R, pc, k15p = m.psi, m.L_d, m.L_q, m.R, m.pc, m.k15p
    supply_on, a_dc, w_dc, u_max, U_dt, i0sq = (
        m.supply_on,
        m.a_dc,
        m.w_dc,
        m.u_max,
        m.U_dt,
        m.i0sq,
    )
    inv_vs, c, c_a, c_b = m.inv_vs, m.c, m.c_a, m.c_b
    Fc_c, dF_c, m_inv_vst2, Bv = m.Fc_c, m.dF_c, m.m_inv_vst2, m.Bv
    k_env, I_eq, J1c, M, k_s, d_s = m.k_env, m.I_eq, m.J1c, m.M, m.k_s, m.d_s
    gap = m.gap
    compliant = m.compliant
    stick, v_stick, Fs_c, Jk = m.stiction, m.v_stick, m.Fs_c, m.Jk
    smooth = not stick

    def f(t: Float, y: Sequence[float], u_q: Float, u_d: Float, F_L: Float) -> tuple[float, ...]:
        iq = y[0]
        lam = y[1]
        xm = y[2]
        vm = y[3]
        # flux
        if harm:
            a6 = pc6 * xm
            c6 = math.cos(a6)
            s6 = math.sin(a6)
            psi_t = h0 + c6 * (h1 + h2c * c6)
            psi_hp = s6 * (g1 + g2 * c6)
        else:
            psi_t = psi
            psi_hp = 0.0
        # currents
        id_ = (lam - psi_t) / Ld
        id0 = (lam - psi) / Ld
        # supply, inverter (deadtime)
        if supply_on:
            s = 1.0 + a_dc * math.sin(w_dc * t)
            K = U_dt / math.sqrt(iq * iq + id0 * id0 + i0sq)
            uq = u_q * s - K * iq
            ud = u_d * s - K * id0
            ulim = u_max * s
        else:
            uq = u_q
            ud = u_d
            ulim = u_max
        mag2 = uq * uq + ud * ud
        if mag2 > ulim * ulim:
            kq = ulim / math.sqrt(mag2)
            uq *= kq
            ud *= kq
        # electrical
        we = pc * vm
        diq = (uq - R * iq - we * lam) / Lq
        dlam = ud - R * id_ + we * Lq * iq
        # torque
        tau = k15p * (lam * iq + (psi_hp - Lq * iq) * id_)
        # screw_force
        if compliant:
            x = y[4]
            v = y[5]
            dx = xm - x
            if gap:  # backlash: a dead zone of the spring-damper
                if dx > gap:
                    F_t = k_s * (dx - gap) + d_s * (vm - v)
                elif dx < -gap:
                    F_t = k_s * (dx + gap) + d_s * (vm - v)
                else:
                    F_t = 0.0
            else:
                F_t = k_s * dx + d_s * (vm - v)
        else:
            x = xm
            F_t = F_L + k_env * xm if k_env else F_L
        # net_torque with screw_loss and friction (stuck in the stick band)
        tau_t = F_t / c
        if stick and -v_stick < vm < v_stick:
            if tau_t >= 0.0:
                hi = tau_t * (c_a + c_b) + Fs_c
                lo = -(tau_t * (c_a - c_b) + Fs_c)
            else:
                hi = -tau_t * (c_a - c_b) + Fs_c
                lo = -(-tau_t * (c_a + c_b) + Fs_c)
            drv = tau - tau_t
            need = drv + Jk * vm
            if need > hi:
                tau_net = drv - hi
            elif need < lo:
                tau_net = drv - lo
            else:
                tau_net = -Jk * vm
        else:
            sv = math.tanh(vm * inv_vs) if smooth else (1.0 if vm > 0.0 else -1.0)
            if tau_t >= 0.0:
                loss = tau_t * sv * (c_a + c_b * sv)
            else:
                loss = -tau_t * sv * (c_a - c_b * sv)
            tau_net = (
                tau - tau_t - loss - ((Fc_c + dF_c * math.exp(m_inv_vst2 * vm * vm)) * sv + Bv * vm)
            )
        # mechanics
        if compliant:
            return (diq, dlam, vm, tau_net / J1c, v, (F_t - F_L - k_env * x) / M)
        return (diq, dlam, vm, tau_net / I_eq)

    return f
