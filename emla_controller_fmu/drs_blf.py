"""Dual robust subsystem-based barrier-Lyapunov-function (DRS-BLF) controller.

Paper eqs 16-21 and Algorithm 2, with the paper's errata corrected (docs/controller.md).  For
subsystem j = 1..4 (x1 position, x2 velocity, x3 i_q, x4 i_d):

  e1 = x1 - x1d                         u1 = -(eps1 e1 + zeta1 th1 phi1) / 2   [m/s]
  e2 = (x2 - x2d) - u1                  u2 = Sat(-(eps2 e2 + zeta2 th2 phi2) / 2) [N m]
  x3d = i_q* = u2 / (1.5 p psi_pm)      (eq 4, nominal motor constant; i_d* = 0)
  e3 = i_q - x3d                        u3 = u_q = Sat(-(eps3 e3 + zeta3 th3 phi3) / 2) [V]
  e4 = i_d                              u4 = u_d = Sat(-(eps4 e4 + zeta4 th4 phi4) / 2) [V]
  phi_j = e_j / (rho_j^2 - e_j^2)
  d th_j / dt = -beta_j kappa_j th_j + zeta_j beta_j phi_j^2 / 2,   th_j(0) > 0

Discrete time (1 kHz).  The commands of step k use th_j(t_k); th_j is then advanced to
t_{k+1} with the exact solution of its linear ODE for phi_j held over the step:
  th_j+ = a_j th_j + (1 - a_j) zeta_j phi_j^2 / (2 kappa_j),   a_j = exp(-beta_j kappa_j h)
which keeps th_j > 0 for any step size (explicit Euler would flip its sign once
beta_j kappa_j h > 1, e.g. with the paper's beta_1 kappa_1 = 1098 /s at 1 kHz).

The barrier.  The law assumes |e_j| < rho_j.  Sampled at 1 kHz an error can jump to or
past rho_j, where phi_j has a pole and then changes sign (the law would push the wrong
way).  Here phi_j is evaluated at e_j clipped to (1 - margin) rho_j: inside that band the
law is exact; at and beyond it phi_j keeps the sign of e_j at its largest value, so the
command pushes back with maximal barrier action and stays finite.  Every excursion to
|e_j| >= rho_j is a *constraint event*: counted per subsystem (rising edges) and flagged.
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import attrgetter
from types import ModuleType
from typing import Any

from emla_spec.compiled_forms import CHOICES, choose, file_sha256
from emla_spec.paramspec import param

from . import drs_blf_law
from .gain_set import GainSet, shared

GAIN_NAMES = tuple(f"{g}_{j}" for g in ("beta", "kappa", "zeta", "epsilon") for j in (1, 2, 3, 4))


_SUB = {1: "position", 2: "velocity", 3: "q current", 4: "d current"}
_RHO_UNIT = {1: "m", 2: "m/s", 3: "A", 4: "A"}
#: units of the gains, from the law (docs/fmus/DrsBlfController.md, "Units of the gains"): e_j in
#: [E_j] and the command u_j in [U_j] (m/s, N.m, V, V) and theta_j dimensionless,
#: phi_j = e_j / (rho_j^2 - e_j^2) is in 1/E_j, so u_j = -(eps_j e_j + zeta_j theta_j
#: phi_j) / 2 gives eps_j in U_j/E_j and zeta_j in U_j E_j; d theta_j/dt = -beta_j kappa_j
#: theta_j + zeta_j beta_j phi_j^2 / 2 in 1/s gives beta_j in E_j/(U_j s) and kappa_j in
#: U_j/E_j (the same as eps_j)
_GAIN_UNIT = {
    "epsilon": {1: "1/s", 2: "N.s", 3: "Ohm", 4: "Ohm"},
    "zeta": {1: "m2/s", 2: "N.m2/s", 3: "W", 4: "W"},
    "beta": {1: "1", 2: "1/(kg.m)", 3: "A/(V.s)", 4: "A/(V.s)"},
    "kappa": {1: "1/s", 2: "N.s", 3: "Ohm", 4: "Ohm"},
}
#: the per-subsystem parameters: unit (None: per subsystem), description, source
_INDEXED = {
    "beta": (None, "Adaptation rate beta_{j} ({s}) (> 0)", "chosen start for the tuning"),
    "kappa": (None, "Adaptation leakage kappa_{j} ({s}) (> 0)", "chosen start for the tuning"),
    "zeta": (None, "Barrier gain zeta_{j} ({s}) (> 0)", "chosen start for the tuning"),
    "epsilon": (
        None,
        "Proportional gain epsilon_{j} ({s}) (> 0)",
        "cascade design for the drive's timing, the outer two capped by the "
        "barrier's feasibility (cosim.design.stability.drs_blf_design, Jacobi, 1 ms)",
    ),
    "rho": (
        None,
        "Safety bound on |e_{j}| ({s} error) (> 0)",
        "user safety bound (docs/controller.md)",
    ),
    "theta0": ("1", "Initial adaptive estimate theta_hat_{j}(0) (> 0)", "chosen"),
}


def _sub(kind: str, j: int, default: float) -> float:
    """The field of parameter ``<kind>_<j>`` (all > 0)."""
    unit, description, source = _INDEXED[kind]
    unit = unit or _GAIN_UNIT.get(kind, _RHO_UNIT)[j]
    return param(
        default,
        unit=unit,
        bounds="> 0",
        description=description.format(j=j, s=_SUB[j]),
        source=source,
    )


@dataclass(frozen=True)
class DrsBlfParameters(GainSet):
    """DRS-BLF gains, safety bounds and command limits (SI units).

    beta_j, kappa_j, zeta_j, epsilon_j   the 16 tuned gains (all > 0)
    rho_j       user safety bounds on e_j: [m], [m/s], [A], [A]
    theta0_j    initial adaptive estimates (> 0)
    tau_min/max torque command limits [N m] (motor's safe maximum 98 N m)
    u_q_*, u_d_* voltage command limits [V]; sqrt(300^2 + 75^2) = 309 V < U_dc/sqrt 3
    k_tau       nominal motor constant 1.5 p psi_pm [N m/A] (eq 4)
    current_loop  True: subsystems 3-4 close the current loop (voltage interface); False:
                the drive's current loop does (torque interface: u_q = u_d = 0, theta_3,
                theta_4 held, no events on e_3, e_4)
    barrier_margin  relative band inside rho_j where phi_j is held (see module docstring)
    step_size   controller sample time [s]

    Each field's unit, bounds, description and source are its declaration
    (``emla_spec.paramspec.param``); the DrsBlfController FMU's parameters and the table of
    docs/parameters.md are generated from them.
    """

    _OWNER = "DRS-BLF"
    _GAINS = GAIN_NAMES

    beta_1: float = _sub("beta", 1, 2.0)
    beta_2: float = _sub("beta", 2, 2.0)
    beta_3: float = _sub("beta", 3, 1.0)
    beta_4: float = _sub("beta", 4, 1.0)
    kappa_1: float = _sub("kappa", 1, 1.0)
    kappa_2: float = _sub("kappa", 2, 1.0)
    kappa_3: float = _sub("kappa", 3, 1.0)
    kappa_4: float = _sub("kappa", 4, 1.0)
    zeta_1: float = _sub("zeta", 1, 1.0e-4)
    zeta_2: float = _sub("zeta", 2, 0.01)
    zeta_3: float = _sub("zeta", 3, 1.0)
    zeta_4: float = _sub("zeta", 4, 1.0)
    # the current-loop gains of the PID's cascade design for the drive's timing, the outer
    # two capped by the barrier's feasibility (cosim.design.stability.drs_blf_design, Jacobi,
    # 1 ms); epsilon_j / 2 is subsystem j's proportional gain
    epsilon_1: float = _sub("epsilon", 1, 10.0)
    epsilon_2: float = _sub("epsilon", 2, 2700.0)
    epsilon_3: float = _sub("epsilon", 3, 4.0)
    epsilon_4: float = _sub("epsilon", 4, 3.3)
    rho_1: float = _sub("rho", 1, 0.010)
    rho_2: float = _sub("rho", 2, 0.05)
    rho_3: float = _sub("rho", 3, 60.0)
    rho_4: float = _sub("rho", 4, 20.0)
    theta0_1: float = _sub("theta0", 1, 1.0)
    theta0_2: float = _sub("theta0", 2, 1.0)
    theta0_3: float = _sub("theta0", 3, 1.0)
    theta0_4: float = _sub("theta0", 4, 1.0)
    tau_min: float = shared("tau_min")
    tau_max: float = shared("tau_max")
    u_q_min: float = shared("u_q_min")
    u_q_max: float = shared("u_q_max")
    u_d_min: float = shared("u_d_min")
    u_d_max: float = shared("u_d_max")
    k_tau: float = shared("k_tau")
    current_loop: bool = shared("current_loop")
    barrier_margin: float = param(
        0.01,
        unit="1",
        bounds="(0, 1)",
        description="Relative band inside rho_j where the barrier term phi_j is held "
        "(0 < margin < 1)",
        source="chosen: 1 % (docs/controller.md)",
    )
    step_size: float = shared("step_size")


#: (phi, violated) for error e and bound rho, phi held beyond (1 - margin) rho
barrier_phi = drs_blf_law.barrier

#: "interpreted" runs emla_controller_fmu/drs_blf_law.py as Python even where its compiled
#: form is there; "compiled" makes a missing compiled form an error; unset or "auto":
#: compiled if there
LAW_ENV = "EMLA_COSIM_LAW"
LAW_CHOICES = CHOICES
#: the hash of the drs_blf_law.py this module runs, taken when it is imported
_LAW_SHA256 = file_sha256(drs_blf_law.__file__)


def _import_compiled() -> ModuleType:
    # the guarded import: built by fmu_build.compiled, may be missing (no module to check)
    from . import _drs_blf_law_compiled  # type: ignore[attr-defined]

    module: ModuleType = _drs_blf_law_compiled
    return module


def law_module() -> tuple[ModuleType, str]:
    """(module, kind): the module whose ``DrsBlfLaw`` the controllers run, "compiled"
    (``emla_controller_fmu._drs_blf_law_compiled``, built by ``fmu_build.compiled`` from
    ``drs_blf_law.py``; in the controller FMUs' resources) or "interpreted (why)": the
    same numbers to the last bit either way.  ``$EMLA_COSIM_LAW`` forces either."""
    return choose(
        drs_blf_law,
        _import_compiled,
        _LAW_SHA256,
        LAW_ENV,
        "law",
        "emla_controller_fmu/drs_blf_law.py",
    )


def _values(*fields: str, doc: str) -> property:
    """A read-only attribute: the list of the law's ``fields``, built when read."""
    get = attrgetter(*(f"law.{f}" for f in fields))
    return property(lambda self: list(get(self)), doc=doc)


def _value(field: str, doc: str) -> property:
    """A read-only attribute: the law's ``field``."""
    return property(attrgetter(f"law.{field}"), doc=doc)


class DrsBlfController:
    """Discrete-time DRS-BLF.  ``step`` returns (u_q, u_d); outputs stay as attributes.

    ``command(...)`` computes the outputs for the inputs of t_k from the committed state and
    the state of t_k+1 it leads to, without committing it; ``commit()`` makes that the
    state; ``step(...)`` is both.  An FMU evaluates ``command`` whenever its inputs change
    and ``commit``s at ``doStep`` (``fmu_src.feedthrough.FeedthroughSlave``).

    Outputs of the last ``command``: u1, tau_ref, i_q_ref, u_q, u_d, e (4 floats), phi (4),
    saturated (3 bools: torque, u_q, u_d), and the state it leads to: theta_next (4, the
    estimates for the next step), violated_next (4 bools), events_next (4 ints),
    constraint_events_next (total).  Committed state: theta, violated, events,
    constraint_events (after ``step``/``commit`` equal to the ``_next`` values).

    The state and the outputs are kept by the typed law, ``law``
    (``drs_blf_law.DrsBlfLaw``, compiled where the build could), one attribute per value;
    ``command`` and ``commit`` are the law's own, and the attributes above read it (the
    lists are built when read).  The hot paths (the FMUs' readers,
    ``cosim.engine.direct_loop``) read the law's values directly.
    """

    #: the paper's law has no integral; ``DrsBlfIController`` (``drs_blf_i``) sets it True
    INTEGRAL = False

    def __init__(self, params: DrsBlfParameters | None = None):
        self.params = params if params is not None else DrsBlfParameters()
        module, self.law_kind = law_module()
        # the law's arithmetic and state, typed (drs_blf_law; compiled where the build could)
        self.law: drs_blf_law.DrsBlfLaw = module.DrsBlfLaw(self.params, self.INTEGRAL)
        # SPEED: the law's methods themselves, so that a sample is one call into it
        # (docs/benchmarks.md, "The controller's state in its typed law")
        self.command = self.law.command
        self.commit = self.law.commit

    def reset(self) -> None:
        """The state of the start (the estimates at theta0_j)."""
        P = self.params
        self.law.reset(P.theta0_1, P.theta0_2, P.theta0_3, P.theta0_4)

    def step(
        self, x_ref: float, v_ref: float, x: float, v: float, i_q: float, i_d: float
    ) -> tuple[float, float]:
        """``command`` then ``commit``: one sample of the controller."""
        out: tuple[float, float] = self.command(x_ref, v_ref, x, v, i_q, i_d)
        self.commit()
        return out

    theta = _values("th1", "th2", "th3", "th4", doc="committed estimates theta_1..4")
    violated = _values("vi1", "vi2", "vi3", "vi4", doc="committed violations (4 bools)")
    events = _values("ev1", "ev2", "ev3", "ev4", doc="committed event counters (4 ints)")
    constraint_events = _value("total", doc="committed events in all")
    e = _values("e1", "e2", "e3", "e4", doc="errors of the last command")
    phi = _values("phi1", "phi2", "phi3", "phi4", doc="barrier terms of the last command")
    saturated = _values("sat_t", "sat_q", "sat_d", doc="torque, u_q, u_d saturated")
    u1 = _value("u1", doc="virtual velocity command of the last command")
    tau_ref = _value("tau_ref", doc="torque command of the last command [N m]")
    i_q_ref = _value("i_q_ref", doc="q current reference of the last command [A]")
    u_q = _value("u_q", doc="q voltage command of the last command [V]")
    u_d = _value("u_d", doc="d voltage command of the last command [V]")
    theta_next = _values("th1n", "th2n", "th3n", "th4n", doc="estimates after a commit")
    violated_next = _values("vn1", "vn2", "vn3", "vn4", doc="violations after a commit")
    events_next = _values("evn1", "evn2", "evn3", "evn4", doc="event counters after a commit")
    constraint_events_next = _value("totaln", doc="events in all after a commit")

    def get_snapshot(self) -> tuple[Any, ...]:
        """The committed state and the outputs of the last ``command`` (to be restored
        after a ``commit``, when the two belong together)."""
        return (
            tuple(self.theta),
            tuple(self.e),
            tuple(self.phi),
            tuple(self.violated),
            tuple(self.events),
            self.constraint_events,
            tuple(self.saturated),
            (self.u1, self.tau_ref, self.i_q_ref, self.u_q, self.u_d),
        )

    def set_snapshot(self, snap: tuple[Any, ...]) -> None:
        self._restore(snap, 0.0, False)

    def _restore(self, snap: tuple[Any, ...], tau_i: float, held: bool) -> None:
        (theta, e, phi, violated, events, total, saturated, outs) = snap
        self.law.restore(
            [float(v) for v in theta],
            [float(v) for v in e],
            [float(v) for v in phi],
            [bool(v) for v in violated],
            [int(v) for v in events],
            int(total),
            [bool(v) for v in saturated],
            [float(v) for v in outs],
            tau_i,
            held,
        )
