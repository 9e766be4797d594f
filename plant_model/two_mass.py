"""The two-mass (compliant) plant's steps, in Python.

The rigid plant's step of either interface runs in one call of the step module
(``plant_model.fast``'s ``VoltageStep`` and ``DriveStep``, compiled where the build
compiled it); the two-mass model (``params.compliance``: motor side and rod coupled by the
screw's stiffness) keeps its step here, as Python loops of classical RK4 sub-steps
(``integrators.rk4_steps``) over ``EmlaModel.rhs`` written out in one function
(``fast.make_inline_rhs``).  :func:`voltage_step` is ``EmlaPlant.step`` of the voltage
interface after the inverter's command and noise, :func:`torque_periods` the fast periods
of the servo drive's current loop of the torque interface (``EmlaPlant._step_torque``).
Both read and advance the state of the :class:`~plant_model.plant.EmlaPlant` they are
given (:class:`TwoMassPlant`), exactly as its own methods would.  Standard library only:
it runs inside the FMUs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from . import fast
from .integrators import rk4_steps
from .model import Rhs
from .normal_streams import _NormalStream
from .parameters import EmlaParameters


class TwoMassPlant(Protocol):
    """What the two-mass steps read and advance of the plant: an ``EmlaPlant``'s state,
    the parts it built and the methods they call (``plant_model.plant`` imports this
    module, so the class itself is not named here)."""

    params: EmlaParameters
    step_size: float
    n: int
    y: list[float]
    last_substeps: int
    drive_u_q: float
    drive_u_d: float
    drive_i_q_ref: float
    drive_limited: int
    _flux_x: float | None
    _flux: tuple[float, float]
    _flux_fn: Callable[[float], tuple[float, float]]
    _Ld: float
    _rhs: Rhs
    # the torque interface's drive (EmlaPlant._init_drive, reset)
    _loop: fast.CurrentLoop
    _n_fast: int
    _H: float
    _d_noise: bool
    _I: tuple[float, float]
    _u_next: tuple[float, float]
    _noise_d: _NormalStream | None

    @property
    def substeps(self) -> int | None: ...

    def substeps_for(self, v: float) -> int: ...

    def _sample(self) -> None: ...


def voltage_step(plant: TwoMassPlant, u_q: float, u_d: float, F_L: float) -> None:
    """``EmlaPlant.step`` of the two-mass model (voltage interface), after the inverter's
    command limit and noise: ``u_q``, ``u_d`` are the applied voltages."""
    t0 = plant.n * plant.step_size
    y = plant.y
    n = plant.substeps
    if n is None:
        n = plant.substeps_for(y[3])
    iq = y[0]
    if plant._flux_x != y[2]:
        plant._flux_x = y[2]
        plant._flux = plant._flux_fn(y[2])
    lam = plant._Ld * y[1] + plant._flux[0]
    rhs = plant._rhs
    z = rk4_steps(
        lambda t, z: rhs(t, z, u_q, u_d, F_L),
        t0,
        (iq, lam, y[2], y[3], y[4], y[5]),
        plant.step_size / n,
        n,
    )
    iq, lam, x = z[0], z[1], z[2]
    y = [iq, 0.0, x, z[3], z[4], z[5]]
    plant.last_substeps = n
    plant._flux_x = x
    plant._flux = plant._flux_fn(x)
    y[1] = (lam - plant._flux[0]) / plant._Ld
    plant.y = y
    plant.n += 1
    plant._sample()


def torque_periods(plant: TwoMassPlant, iq_ref: float, nq: float, nd: float, F_L: float) -> None:
    """The torque interface's fast periods of the two-mass model
    (``EmlaPlant._step_torque``; RK4 over ``EmlaModel.rhs`` written out,
    ``fast.make_inline_rhs``): ``iq_ref`` the drive's current reference, ``nq``, ``nd``
    the step's inverter noise."""
    pi = plant._loop.step
    N = plant._n_fast
    H = plant._H
    t0 = plant.n * plant.step_size
    noisy = plant._d_noise
    i_sig = plant.params.i_noise
    v_sig = plant.params.v_noise
    I_q, I_d = plant._I
    uq_c, ud_c = plant._u_next
    Ld = plant._Ld
    flux_fn = plant._flux_fn
    y = plant.y
    iq, id_, xm, vm, xr, vr = y
    lam = Ld * id_ + plant._flux[0]
    fixed = plant.substeps
    rhs = plant._rhs
    limited_any = 0
    total = 0
    for j in range(N):
        # the sample at t_j
        if noisy:
            zd = plant._noise_d.take(3)  # type: ignore[union-attr]  # torque: reset() made it
            iq_m = iq + (0.0 + zd[0] * i_sig)
            id_m = id_ + (0.0 + zd[1] * i_sig)
            v_m = vm + (0.0 + zd[2] * v_sig)
        else:
            iq_m, id_m, v_m = iq, id_, vm
        uq_n, ud_n, I_q, I_d, lim = pi(iq_ref, iq_m, id_m, v_m, I_q, I_d)
        if lim:
            limited_any += 1
        # the period [t_j, t_j + H] with the command of t_j-1
        n1 = fixed if fixed is not None else plant.substeps_for(vm)
        n = -(-n1 // N)
        uq_a = uq_c + nq
        ud_a = ud_c + nd
        # (mypy infers no type for a lambda with defaults, which bind the period's voltages)
        z4 = rk4_steps(
            lambda t, z, a=uq_a, b=ud_a: rhs(t, z, a, b, F_L),  # type: ignore[misc]
            t0 + j * H,
            (iq, lam, xm, vm, xr, vr),
            H / n,
            n,
        )
        iq, lam, xm, vm, xr, vr = z4
        total += n
        flux = flux_fn(xm)
        id_ = (lam - flux[0]) / Ld  # EmlaModel.currents
        applied = (uq_c, ud_c)
        uq_c, ud_c = uq_n, ud_n
    plant.drive_u_q, plant.drive_u_d = applied  # the last period's
    plant._I = (I_q, I_d)
    plant._u_next = (uq_c, ud_c)
    plant.drive_i_q_ref = iq_ref
    plant.drive_limited = limited_any
    plant.last_substeps = total
    plant.y = [iq, id_, xm, vm, xr, vr]
    plant.n += 1
    plant._flux_x = xm
    plant._flux = flux  # the last period's, at the step's end
    plant._sample()
