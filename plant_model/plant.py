"""The EMLA plant as a fixed-step, sub-stepped discrete-time component.

``EmlaPlant.step(u_q, u_d, F_L)`` advances the continuous model of ``plant_model.model``
(its parts, ``EmlaModel``; the rigid model through its typed step in ``plant_model.fast``,
compiled where the build could compile it: ``plant_model.step_choice``; the two-mass
model through ``plant_model.two_mass``) by one communication step
(1 ms by default) with classical Runge-Kutta (RK4) sub-steps (a fixed ``substeps``, or
by default as many as the speed and the current's approach to the dead-time zone need:
docs/plant.md, "Integration"), the inputs held constant over the step (zero-order hold,
as an FMU master applies them), then samples the sensors.  Time is ``n * step_size``
from an integer step counter, never accumulated.

Randomness (inverter voltage noise, measurement noise) comes from one generator per
stream, each seeded from ``params.seed`` and the stream's name, so switching one
non-ideality off leaves the others' sequences unchanged (``plant_model.normal_streams``).

With ``torque_interface`` on, ``step(u_q, u_d, F_L, tau_ref)`` ignores u_q, u_d: the servo
drive's current loop (``fast.CurrentLoop``) runs at ``f_current``, step_size * f_current
periods per step, each computing its voltage from the samples at its start (measured
currents and speed, with noise from the drive's own stream) and the plant applying it
over the next period (one sample of computation delay); the inverter's dead time, ripple
and per-step noise act on the applied voltage as with the voltage interface.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from math import isfinite
from typing import Any

from . import fast, two_mass
from .links import V_ENCODER, CommandDelay, MeasurementChain, whole_steps
from .model import EmlaModel, Rhs, current_gains, equilibrium_state, make_terms
from .normal_streams import _NormalStream
from .parameters import EmlaParameters
from .step_choice import step_module

MIN_SUBSTEPS_RIGID = 2
MIN_SUBSTEPS_COMPLIANT = 24
MAX_SUBSTEPS = 32
# voltage commands are scaled down to this magnitude first (EmlaPlant.step) [V]
U_COMMAND_MAX = 1.0e150
# largest advance of the highest flux-harmonic phase per RK4 sub-step [rad]; at rated
# speed (3000-3500 rpm) this gives 5-6 sub-steps, which tests/test_plant_reference.py
# shows meets 1e-6 (position) and 1e-4 (currents) against Radau at rtol 1e-10
MAX_RIPPLE_PHASE = 2.0
# longest RK4 sub-step with stiction on, in units of t_stick: the stuck rod's
# dv/dt = -v / t_stick is stable for h < 2.78 t_stick and decays monotonically below 2
STICK_HT = 2.0
# (the dead-time rule's constants are in plant_model.fast, where the rule runs)


#: the outputs a snapshot holds, in its order
_SNAPSHOT_OUTPUTS = ("x", "v", "i_q", "i_d", "x_true", "v_true", "tau_m", "omega_m")


class EmlaPlant:
    """Discrete-time EMLA: ``step`` one communication interval, then read the sensors.

    Attributes after each step (and after ``reset``):
      x, v, i_q, i_d     sensor outputs (quantized / noisy as configured)
      drive_u_q, drive_u_d  torque interface: the drive's voltage command applied over
                         the step's last fast period [V] (0 with the voltage interface)
      drive_i_q_ref      torque interface: the drive's i_q* of the step [A]
      drive_limited      torque interface: how many of the step's fast samples met the
                         voltage limit (0: none)
      x_true, v_true     noise-free rod position and velocity
      tau_m, omega_m     motor air-gap torque [N m] and shaft speed [rad/s]
      t                  time [s] = n_steps * step_size
      last_substeps      RK4 sub-steps the last step took (0 after reset)
      step_kind          "compiled" or "interpreted (why)": the step it runs (step_module)

    The step module's objects (``_rigid``, ``_inverter``, ...) are typed as
    ``plant_model.fast``'s classes: the compiled module's are the same classes compiled.
    """

    # the sensor outputs and the noise-free rod position and speed (after each step)
    x: float
    v: float
    i_q: float
    i_d: float
    tau_m: float
    omega_m: float
    x_true: float
    v_true: float
    # the noise streams, made by reset() (the drive's only with the torque interface)
    _noise_u: _NormalStream
    _noise_m: _NormalStream
    _noise_d: _NormalStream | None

    def __init__(
        self,
        params: EmlaParameters | None = None,
        *,
        step_size: float = 1e-3,
        substeps: int | None = None,
        x0: float = 0.05,
        F_L0: float = 0.0,
    ) -> None:
        self.params = params if params is not None else EmlaParameters()
        if not (isinstance(step_size, (int, float)) and math.isfinite(step_size) and step_size > 0):
            raise ValueError(f"plant step_size={step_size!r} must be a positive finite number")
        self.step_size = float(step_size)
        P = self.params
        self._n_min = MIN_SUBSTEPS_COMPLIANT if P.compliance else MIN_SUBSTEPS_RIGID
        # the stick band's restoring rate 1/t_stick: RK4 sub-steps of at most
        # STICK_HT t_stick keep it stable (docs/plant.md, "Stiction")
        self._n_stick = (
            math.ceil(self.step_size / (STICK_HT * P.t_stick) - 1e-9) if P.stiction else 0
        )
        self._n_min = max(self._n_min, self._n_stick)
        # None: adaptive (at least the minimum, more when the flux ripple turns fast)
        self._substeps = self._checked_substeps(substeps)
        k_top = 12.0 if P.ripple_12 > 0.0 else 6.0
        self._phase_rate = (
            k_top * P.p * P.c_RL * self.step_size / MAX_RIPPLE_PHASE if P.flux_harmonics else 0.0
        )
        self._terms = make_terms(self.params)
        self.model = model = EmlaModel(self.params)
        self._step, self.step_kind = step_module()
        step = self._step
        self._rigid: fast.RigidStep | None = None if P.compliance else step.RigidStep(model)
        # EmlaModel.rhs in one function (two-mass steps)
        self._rhs: Rhs = step.make_inline_rhs(model)
        self._flux_x: float | None = None
        self._flux = (P.psi_pm, 0.0)
        self._flux_fn: Callable[[float], tuple[float, float]] = step.make_flux(model)
        self._Ld = P.L_d
        self._compliant = P.compliance
        # the inverter's command (limit, supply noise) and the sensors, in the step module
        u_sig = P.u_noise if (P.supply_disturbance and P.u_noise > 0.0) else 0.0
        self._inverter: fast.Inverter = step.Inverter(U_COMMAND_MAX, u_sig)
        self._sense: fast.Sensors = step.Sensors(
            model, bool(P.measurement_noise), P.x_noise, P.v_noise, P.i_noise, bool(P.quantize_x)
        )
        self._torque_if = bool(P.torque_interface)
        # the command's transport delay and the measurement chain (None: not there)
        n_delay = whole_steps("extra_delay", P.extra_delay, self.step_size)
        n_latency = whole_steps("x_latency", P.x_latency, self.step_size)
        self._delay = CommandDelay(n_delay) if n_delay else None
        self._chain = (
            MeasurementChain(self.step_size, n_latency, P.v_source, P.v_filter)
            if n_latency or P.v_source != V_ENCODER
            else None
        )
        self._linked = self._delay is not None or self._chain is not None
        # the physics' step of this interface, chosen once: step() runs it (through the
        # links where there are any), step_function() gives it to a loop's hot path
        self._physics = self._step_torque if self._torque_if else self._step_voltage
        # placeholders until reset() below makes the streams
        self._noise_u = self._noise_m = self._noise_d = None  # type: ignore[assignment]
        self._build_steps()
        self.reset(x0=x0, F_L0=F_L0)

    @property
    def substeps(self) -> int | None:
        """RK4 sub-steps per step: a fixed count, or None for the adaptive rule."""
        return self._substeps

    @substeps.setter
    def substeps(self, value: int | None) -> None:
        self._substeps = self._checked_substeps(value)
        self._build_steps()
        self._wire()

    def _checked_substeps(self, substeps: object) -> int | None:
        """``substeps`` as the plant takes it (None: adaptive), or a ValueError naming it."""
        if substeps is None:
            return None
        try:  # a number (a numpy integer too), not a string that reads as one
            # any value: float() of one it does not take raises the TypeError caught here
            f = math.nan if isinstance(substeps, (str, bytes)) else float(substeps)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            f = math.nan
        if not (math.isfinite(f) and f >= 1.0 and f == int(f)):
            raise ValueError(f"plant substeps={substeps!r} must be a positive integer")
        n = int(f)
        if n < self._n_stick:
            t_stick = self.params.t_stick
            raise ValueError(
                f"plant substeps={substeps!r}: with stiction on, sub-steps of "
                f"step_size / substeps = {self.step_size / n!r} s exceed "
                f"{STICK_HT} t_stick = {STICK_HT * t_stick!r} s; use substeps >= "
                f"{self._n_stick} or the adaptive rule"
            )
        return n

    def _build_steps(self) -> None:
        """The rigid model's step of the interface in one call of the step module
        (``VoltageStep`` or ``DriveStep``; the two-mass model steps in Python)."""
        self._vstep: fast.VoltageStep | None = None
        if self._torque_if:
            self._init_drive()
        elif not self._compliant:
            self._vstep = self._step.VoltageStep(
                self._rigid,
                self._inverter,
                self._sense,
                self.step_size,
                self._substeps or 0,
                self._n_min,
                self._phase_rate,
                MAX_SUBSTEPS,
            )

    def _wire(self) -> None:
        """The noise streams into the step module's objects that draw from them."""
        self._inverter.stream = self._noise_u.stream
        self._sense.stream = self._noise_m.stream
        if self._torque_if and self._drive is not None:
            assert self._noise_d is not None  # reset() makes it with the torque interface
            self._drive.stream = self._noise_d.stream

    def _init_drive(self) -> None:
        """The torque interface's drive: its periods per step and its current loop."""
        P = self.params
        ratio = self.step_size * P.f_current
        n_fast = round(ratio)
        if n_fast < 1 or abs(ratio - n_fast) > 1e-9 * n_fast:
            raise ValueError(
                f"plant f_current={P.f_current!r} Hz with step_size={self.step_size!r} s: the "
                f"drive's current loop needs a whole number of periods per step, and "
                f"step_size * f_current = {ratio!r}"
            )
        self._n_fast = n_fast
        self._H = self.step_size / n_fast
        self._loop: fast.CurrentLoop = self._step.CurrentLoop(P, current_gains(P))
        self._d_noise = P.measurement_noise
        self._n_max_fast = max(1, -(-MAX_SUBSTEPS // n_fast))
        # the rigid model's step in one call of the step module
        self._drive: fast.DriveStep | None = (
            None
            if P.compliance
            else self._step.DriveStep(
                self._rigid,
                self._loop,
                self._inverter,
                self._sense,
                n_fast,
                self._H,
                self._substeps or 0,
                self._n_min,
                self._phase_rate,
                MAX_SUBSTEPS,
                self._n_max_fast,
                bool(self._d_noise),
                P.i_noise,
                P.v_noise,
                self.step_size,
            )
        )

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
        normals = self._step.Normals if self.step_kind == "compiled" else None
        stream = self._step.NormalStream
        self._noise_u = _NormalStream(f"emla:{seed}:inverter", stream, normals)
        self._noise_m = _NormalStream(f"emla:{seed}:sensors", stream, normals)
        self.drive_u_q = 0.0
        self.drive_u_d = 0.0
        self.drive_i_q_ref = 0.0
        self.drive_limited = 0
        if self._torque_if:
            # the drive's state: the voltage computed at the last sample (applied over
            # the next period), the PI integrators, its current/speed-sensor noise
            self._u_next = (0.0, 0.0)
            self._I = (0.0, 0.0)
            self._noise_d = _NormalStream(f"emla:{seed}:drive", stream, normals)
        self._wire()
        self._sample()
        if self._delay is not None:
            self._delay.reset()
        if self._chain is not None:
            self._chain.reset()
            self.x, self.v = self._chain.read(self.x, self.v)

    @property
    def t(self) -> float:
        return self.n * self.step_size

    # --- stepping ---------------------------------------------------------
    def step(self, u_q: float, u_d: float, F_L: float, tau_ref: float = 0.0) -> None:
        """Advance one step with voltages ``u_q``, ``u_d`` [V] and load ``F_L`` [N] held.

        A voltage command beyond ``U_COMMAND_MAX`` is scaled down to that magnitude, its
        direction kept: the inverter limits it to U_dc/sqrt(3) anyway, and |u|^2 of
        such a command would overflow.  With ``torque_interface`` on, u_q and u_d are
        ignored and the drive closes the current loop on the torque reference
        ``tau_ref`` [N m] (held over the step, ``_step_torque``).  With an
        ``extra_delay`` the step applies the command received that many steps before,
        and with a measurement chain (``x_latency``, ``v_source``) the readings pass
        through it (``plant_model.links``).
        """
        if not self._linked:
            self._physics(u_q, u_d, F_L, tau_ref)
            return
        for name, val in (("u_q", u_q), ("u_d", u_d), ("F_L", F_L), ("tau_ref", tau_ref)):
            if not isfinite(val):  # refused when it arrives, not when its delay is over
                raise ValueError(f"plant input {name}={val!r} is not finite at t={self.t:.6f} s")
        if self._delay is not None:
            u_q, u_d, tau_ref = self._delay.through(u_q, u_d, tau_ref)
        self._physics(u_q, u_d, F_L, tau_ref)
        if self._chain is not None:
            self.x, self.v = self._chain.read(self.x, self.v)

    def step_function(self) -> Callable[[float, float, float, float], None]:
        """``step`` or, without links, the physics' step it calls (same arguments, a call
        fewer per step: ``cosim.engine.direct_loop``'s hot path)."""
        return self.step if self._linked else self._physics

    def _step_voltage(self, u_q: float, u_d: float, F_L: float, tau_ref: float) -> None:
        """``step`` of the voltage interface (tau_ref unused): the physics and the sensors
        with the command it applies."""
        if not isfinite(u_q + u_d + F_L):  # a NaN or inf among them (or a huge sum)
            for name, val in (("u_q", u_q), ("u_d", u_d), ("F_L", F_L)):
                if not isfinite(val):
                    raise ValueError(
                        f"plant input {name}={val!r} is not finite at t={self.t:.6f} s"
                    )
        if self._compliant:
            # = u + rng.gauss(0.0, sigma) for u_q then u_d, bit for bit (_NormalStream)
            two_mass.voltage_step(self, *self._inverter.apply(u_q, u_d), F_L)
            return
        y = self.y
        (
            iq,
            id_,
            x,
            v,
            self.last_substeps,
            self.x,
            self.v,
            self.i_q,
            self.i_d,
            self.tau_m,
            self.omega_m,
        ) = self._vstep.step(  # type: ignore[union-attr]  # set for the rigid model (_build_steps)
            y[0], y[1], y[2], y[3], u_q, u_d, F_L, self.n * self.step_size
        )
        self.y = [iq, id_, x, v]
        self.x_true = x
        self.v_true = v
        self.n += 1

    def _step_torque(self, u_q: float, u_d: float, F_L: float, tau_ref: float) -> None:
        """``step`` of the torque interface (u_q, u_d unused): the drive's fast periods.

        Each period j of H = 1 / f_current samples the currents and speed at its start
        t_j (the drive's noise stream), computes the PI (``CurrentLoop.step``) and
        integrates [t_j, t_j + H] with the voltage computed at t_j-1 (plus the step's
        inverter noise) by the model's RK4 advance, ceil(n / N) sub-steps of the 1 ms
        step's rule n per period (N periods per step): ``fast.DriveStep.step`` for the
        rigid model, ``two_mass.torque_periods`` for the two-mass one."""
        if not isfinite(F_L + tau_ref):
            for name, val in (("F_L", F_L), ("tau_ref", tau_ref)):
                if not isfinite(val):
                    raise ValueError(
                        f"plant input {name}={val!r} is not finite at t={self.t:.6f} s"
                    )
        y = self.y
        if self._compliant:
            # the inverter's per-step noise, the same draws as the voltage interface
            nq, nd = self._inverter.noise()
            xm = y[2]
            if self._flux_x != xm:
                self._flux_x = xm
                self._flux = self._flux_fn(xm)
            two_mass.torque_periods(self, self._loop.reference(tau_ref), nq, nd, F_L)
            return
        I_q, I_d = self._I
        uq_c, ud_c = self._u_next
        (
            iq,
            id_,
            xm,
            vm,
            self.drive_u_q,
            self.drive_u_d,
            uq_c,
            ud_c,
            I_q,
            I_d,
            self.drive_limited,
            self.last_substeps,
            self.drive_i_q_ref,
            self.x,
            self.v,
            self.i_q,
            self.i_d,
            self.tau_m,
            self.omega_m,
        ) = self._drive.step(  # type: ignore[union-attr]  # set for the rigid model (_init_drive)
            y[0], y[1], y[2], y[3], tau_ref, uq_c, ud_c, I_q, I_d, F_L, self.n * self.step_size
        )
        self._I = (I_q, I_d)
        self._u_next = (uq_c, ud_c)
        self.y = [iq, id_, xm, vm]
        self.x_true = xm
        self.v_true = vm
        self.n += 1

    def substeps_for(self, v: float) -> int:
        """Fewest sub-steps of a step starting at motor-side rod speed v (adaptive mode):
        the model's minimum, more when the flux ripple turns fast
        (``fast.flux_ripple_substeps``).  The rigid model's dead-time rule may add more
        (``last_substeps`` holds the count a step used)."""
        n: int = self._step.flux_ripple_substeps(v, self._phase_rate, self._n_min, MAX_SUBSTEPS)
        return n

    # --- sensors ----------------------------------------------------------
    def _sample(self) -> None:
        """The sensor outputs of the current state (``fast.Sensors``; after reset, restore
        and the two-mass model's steps: the rigid model's step in the step module reads
        them itself)."""
        y = self.y
        if self._flux_x != y[2]:
            self._flux_x = y[2]
            self._flux = self._flux_fn(y[2])
        # rod position and speed (the motor side's, rigid), the motor-side speed
        self.x_true, self.v_true = (y[4], y[5]) if self._compliant else (y[2], y[3])
        psi_t, psi_hp = self._flux
        (self.x, self.v, self.i_q, self.i_d, self.tau_m, self.omega_m) = self._sense.read(
            self.x_true, y[3], y[0], y[1], self._Ld * y[1] + psi_t, psi_hp
        )

    # --- state snapshot (FMU get/set state) --------------------------------
    def get_snapshot(self) -> tuple[Any, ...]:
        """Everything needed to continue identically: state, step counter, the noise
        streams (generator state and the values drawn ahead), the sensor outputs; with the
        torque interface also the drive's (delayed voltage, integrators, noise stream and
        its outputs)."""
        snap: tuple[Any, ...] = (
            tuple(self.y),
            self.n,
            self._noise_u.state(),
            self._noise_m.state(),
            tuple(getattr(self, name) for name in _SNAPSHOT_OUTPUTS),
        )
        if self._torque_if:
            assert self._noise_d is not None  # reset() makes it with the torque interface
            snap += (
                (
                    self._u_next,
                    self._I,
                    self._noise_d.state(),
                    (self.drive_u_q, self.drive_u_d, self.drive_i_q_ref, self.drive_limited),
                ),
            )
        if self._linked:  # the links' queues and filter, last
            snap += (
                (
                    self._delay.state() if self._delay is not None else (),
                    self._chain.state() if self._chain is not None else (),
                ),
            )
        return snap

    def set_snapshot(self, snap: tuple[Any, ...]) -> None:
        """Continue from a ``get_snapshot`` of this plant (the same parameters)."""
        y, n, su, sm, outs = snap[:5]
        if self._torque_if:
            u_next, integ, sd, douts = snap[5]
        self.y = list(y)
        self.n = int(n)
        self._noise_u.restore(su)
        self._noise_m.restore(sm)
        for name, value in zip(_SNAPSHOT_OUTPUTS, outs, strict=True):
            setattr(self, name, value)
        if self._torque_if:
            self._u_next = (float(u_next[0]), float(u_next[1]))
            self._I = (float(integ[0]), float(integ[1]))
            assert self._noise_d is not None  # reset() makes it with the torque interface
            self._noise_d.restore(sd)
            (self.drive_u_q, self.drive_u_d, self.drive_i_q_ref, limited) = douts
            self.drive_limited = int(limited)
        if self._linked:
            delay, chain = snap[-1]
            if self._delay is not None:
                self._delay.restore(delay)
            if self._chain is not None:
                self._chain.restore(chain)

    def aux(self, u_q: float = 0.0, u_d: float = 0.0, F_L: float = 0.0) -> dict[str, float]:
        """Physical signals of the reference model at the current state (for analysis)."""
        return self._terms(self.t, self.y, u_q, u_d, F_L)[1]
