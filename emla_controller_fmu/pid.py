"""PID baseline as an industrial servo drive runs it, at the same 1 kHz and limits.

  position loop:  tau* = Sat(Kp_x e_x + Ki_x I_x + Kd_x e_v),  e_x = x_ref - x,
                  e_v = v_ref - v (derivative on the measured velocity, no noisy
                  differentiation of the quantized position)
  i_q* = tau* / k_tau,  i_d* = 0
  current loops:  u_q = Sat(Kp_i e_q + Ki_i I_q),  u_d = Sat(Kp_i e_d + Ki_i I_d)
                  e_q = i_q* - i_q, e_d = -i_d
                  (``current_loop`` False, the torque interface: a drive's current loop
                  takes tau* as its reference; u_q = u_d = 0 and I_q, I_d are held)

Anti-windup by conditional integration (clamping): an integrator is frozen during a
step in which its loop's output is saturated and its error would drive it further
into saturation.  Integrators use forward Euler with the command computed from the
integrator value at the start of the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from emla_spec.paramspec import param

from .gain_set import GainSet, check_inputs, shared

PID_GAIN_NAMES = ("Kp_x", "Ki_x", "Kd_x", "Kp_i", "Ki_i")


_CASCADE = (
    "cascade design for the drive's timing (cosim.design.stability.pid_design, Jacobi, "
    "1 ms; docs/controller.md)"
)


@dataclass(frozen=True)
class PidParameters(GainSet):
    """Gains [N m/m, N m/(m s), N m s/m, V/A, V/(A s)] and the DRS-BLF's limits.

    Every gain is >= 0, the proportional ones > 0.  Each field's unit, bounds, description
    and source are its declaration (``emla_spec.paramspec.param``); the PidController FMU's
    parameters and the table of docs/parameters.md are generated from them.
    """

    _OWNER = "PID"
    _GAINS = PID_GAIN_NAMES

    # cascade design for the drive's timing (cosim.design.stability.pid_design, Jacobi, 1 ms:
    # technical optimum current PI, symmetric optimum velocity PI, position P)
    Kp_x: float = param(
        4.0e5,
        unit="N",
        bounds=">= 0, > 0",
        description="Position loop proportional gain, torque per metre (> 0)",
        source=_CASCADE,
    )
    Ki_x: float = param(
        5.6e6,
        unit="N/s",
        bounds=">= 0",
        description="Position loop integral gain (>= 0)",
        source=_CASCADE,
    )
    Kd_x: float = param(
        4.0e3,
        unit="N.s",
        bounds=">= 0",
        description="Position loop derivative gain on the velocity error (>= 0)",
        source=_CASCADE,
    )
    Kp_i: float = param(
        2.0,
        unit="Ohm",
        bounds=">= 0, > 0",
        description="Current loops proportional gain (> 0)",
        source=_CASCADE,
    )
    Ki_i: float = param(
        83.0,
        unit="Ohm/s",
        bounds=">= 0",
        description="Current loops integral gain (>= 0)",
        source=_CASCADE,
    )
    tau_min: float = shared("tau_min")
    tau_max: float = shared("tau_max")
    u_q_min: float = shared("u_q_min")
    u_q_max: float = shared("u_q_max")
    u_d_min: float = shared("u_d_min")
    u_d_max: float = shared("u_d_max")
    k_tau: float = shared("k_tau")
    current_loop: bool = shared("current_loop")
    step_size: float = shared("step_size")


def _pi_step(
    Kp: float, Ki: float, err: float, integ: float, lo: float, hi: float, extra: float = 0.0
) -> tuple[float, bool, bool]:
    """One PI(D) output -> (output, saturated, integrating would wind up further)."""
    u = Kp * err + Ki * integ + extra
    if u > hi:
        out, sat = hi, True
        wind = err > 0.0
    elif u < lo:
        out, sat = lo, True
        wind = err < 0.0
    else:
        out, sat, wind = u, False, False
    return out, sat, wind


class PidController:
    """Cascade position PID -> torque -> current PI, with the DRS-BLF's outputs."""

    def __init__(self, params: PidParameters | None = None):
        self.params = params if params is not None else PidParameters()
        self.reset()

    def reset(self) -> None:
        self.I_x = 0.0
        self.I_q = 0.0
        self.I_d = 0.0
        self.integrators_next = (0.0, 0.0, 0.0)
        self.e = [0.0, 0.0, 0.0, 0.0]
        self.saturated = [False, False, False]
        self.tau_ref = 0.0
        self.i_q_ref = 0.0
        self.u_q = 0.0
        self.u_d = 0.0

    def step(
        self, x_ref: float, v_ref: float, x: float, v: float, i_q: float, i_d: float
    ) -> tuple[float, float]:
        """``command`` then ``commit``: one sample of the controller."""
        out = self.command(x_ref, v_ref, x, v, i_q, i_d)
        self.commit()
        return out

    def commit(self) -> None:
        """Make the integrators the last ``command`` leads to the controller's state."""
        self.I_x, self.I_q, self.I_d = self.integrators_next

    def command(
        self, x_ref: float, v_ref: float, x: float, v: float, i_q: float, i_d: float
    ) -> tuple[float, float]:
        """(u_q, u_d) for these inputs and the committed integrators; the integrators of
        the next step go to ``integrators_next``, nothing is committed."""
        if not (
            math.isfinite(x_ref)
            and math.isfinite(v_ref)
            and math.isfinite(x)
            and math.isfinite(v)
            and math.isfinite(i_q)
            and math.isfinite(i_d)
        ):
            check_inputs("PID", x_ref, v_ref, x, v, i_q, i_d)
        P = self.params
        h = P.step_size
        ex = x_ref - x
        ev = v_ref - v
        tau, sat_t, wind_t = _pi_step(
            P.Kp_x, P.Ki_x, ex, self.I_x, P.tau_min, P.tau_max, P.Kd_x * ev
        )
        iq_ref = tau / P.k_tau
        eq = iq_ref - i_q
        ed = -i_d
        if P.current_loop:
            uq, sat_q, wind_q = _pi_step(P.Kp_i, P.Ki_i, eq, self.I_q, P.u_q_min, P.u_q_max)
            ud, sat_d, wind_d = _pi_step(P.Kp_i, P.Ki_i, ed, self.I_d, P.u_d_min, P.u_d_max)
        else:  # torque interface: the drive's current loop takes tau_ref; integrators held
            uq = ud = 0.0
            sat_q = sat_d = False
            wind_q = wind_d = True
        if not math.isfinite(tau + uq + ud):  # finite inputs the arithmetic overflowed on
            raise ValueError(
                f"PID inputs x_ref={x_ref!r}, v_ref={v_ref!r}, x={x!r}, v={v!r}, "
                f"i_q={i_q!r}, i_d={i_d!r} give a non-finite command: errors beyond what "
                "the law's arithmetic holds (nothing was changed)"
            )
        self.integrators_next = (
            self.I_x if wind_t else self.I_x + h * ex,
            self.I_q if wind_q else self.I_q + h * eq,
            self.I_d if wind_d else self.I_d + h * ed,
        )
        # errors in the DRS-BLF's sign convention (measured minus reference)
        self.e = [-ex, -ev, -eq, i_d]
        self.saturated = [sat_t, sat_q, sat_d]
        self.tau_ref = tau
        self.i_q_ref = iq_ref
        self.u_q = uq
        self.u_d = ud
        return uq, ud

    def get_snapshot(self) -> tuple[Any, ...]:
        return (
            (self.I_x, self.I_q, self.I_d),
            tuple(self.e),
            tuple(self.saturated),
            (self.tau_ref, self.i_q_ref, self.u_q, self.u_d),
        )

    def set_snapshot(self, snap: tuple[Any, ...]) -> None:
        (self.I_x, self.I_q, self.I_d), e, sat, outs = snap
        self.e = list(e)
        self.saturated = list(sat)
        self.tau_ref, self.i_q_ref, self.u_q, self.u_d = outs
        self.integrators_next = (self.I_x, self.I_q, self.I_d)
