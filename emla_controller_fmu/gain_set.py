"""The controllers' parameter sets: the fields both declare (command limits, motor
constant, current-loop switch, sample time) and the ``GainSet`` mixin of their frozen
dataclasses (checks, named gains, copies), stdlib only."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, fields, replace
from typing import Any, TypeVar

from emla_spec.paramspec import ParameterSet, check_fields, check_order, param

#: The command limits, the motor constant and the sample time shared by DrsBlfParameters
#: and PidParameters, written once: :func:`shared` declares the field in either class.
_SHARED: dict[str, dict[str, Any]] = {
    "tau_min": dict(
        default=-98.0,
        unit="N.m",
        description="Lower torque command limit (< tau_max)",
        source="paper: safe maximum torque 98 N m",
    ),
    "tau_max": dict(
        default=98.0,
        unit="N.m",
        description="Upper torque command limit (motor's safe maximum 98 N m)",
        source="paper: safe maximum torque 98 N m (i_q = 86.6 A)",
    ),
    "u_q_min": dict(
        default=-300.0,
        unit="V",
        description="Lower q-axis voltage command limit (< u_q_max)",
        source="sqrt(300^2 + 75^2) = 309 V inside the inverter's U_dc / sqrt 3",
    ),
    "u_q_max": dict(
        default=300.0,
        unit="V",
        description="Upper q-axis voltage command limit",
        source="as u_q_min",
    ),
    "u_d_min": dict(
        default=-75.0,
        unit="V",
        description="Lower d-axis voltage command limit (< u_d_max)",
        source="as u_q_min",
    ),
    "u_d_max": dict(
        default=75.0,
        unit="V",
        description="Upper d-axis voltage command limit",
        source="as u_q_min",
    ),
    "k_tau": dict(
        default=1.6 / math.sqrt(2.0),
        unit="N.m/A",
        bounds="> 0",
        description="Nominal motor constant 1.5 p psi_pm used for i_q_ref = tau_ref / k_tau (> 0)",
        source="paper eq 4: 1.5 p psi_pm = Kt_rms / sqrt 2 of the motor table",
    ),
    "current_loop": dict(
        default=True,
        description="True: the controller closes the current loop and writes "
        "u_q, u_d (voltage interface); False: a servo drive closes it from tau_ref (torque "
        "interface): u_q = u_d = 0 and the current-loop state is held",
        source='docs/controller.md, "Interfaces"',
    ),
    "step_size": dict(
        default=1e-3,
        unit="s",
        bounds="> 0",
        description="Controller sample time (in the FMU: its communication "
        "step; not an FMU parameter)",
        source="the drive's 1 kHz sampling",
    ),
}


_G = TypeVar("_G", bound="GainSet")


def shared(name: str) -> Any:
    """A fresh field for the shared parameter *name* (see ``_SHARED``; its default's
    type: a float, or a bool for a switch)."""
    return param(**_SHARED[name])


class GainSet(ParameterSet):
    """Mixin of the controllers' frozen parameter dataclasses: named gains and copies
    (``with_`` from ``ParameterSet``).

    Subclasses set ``_OWNER`` (for messages) and ``_GAINS`` (the tuned gain names).
    """

    _OWNER = "controller"
    _GAINS: tuple[str, ...] = ()
    #: the shared command limits (``_SHARED``), each pair checked lower < upper
    _LIMITS = (("tau_min", "tau_max"), ("u_q_min", "u_q_max"), ("u_d_min", "u_d_max"))

    def __post_init__(self) -> None:
        """Switches are booleans; finite values, then each field's bounds, then the
        command limits' order."""
        for f in fields(self):
            if isinstance(f.default, bool) and not isinstance(getattr(self, f.name), bool):
                raise ValueError(
                    f"{self._OWNER} parameter {f.name}={getattr(self, f.name)!r} must be a boolean"
                )
        check_fields(self._OWNER, self, skip_bools=True)
        for lo, hi in self._LIMITS:
            check_order(self._OWNER, lo, getattr(self, lo), hi, getattr(self, hi))

    def gains(self) -> dict[str, float]:
        return {n: getattr(self, n) for n in self._GAINS}

    def with_gains(self: _G, vector: Iterable[float]) -> _G:
        """A copy with the gains from a vector ordered as ``_GAINS``."""
        vector = list(vector)
        if len(vector) != len(self._GAINS):
            raise ValueError(
                f"{self._OWNER} gain vector has {len(vector)} entries, expected "
                f"{len(self._GAINS)} ({', '.join(self._GAINS)})"
            )
        return replace(self, **dict(zip(self._GAINS, (float(v) for v in vector), strict=True)))

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def check_inputs(
    owner: str, x_ref: float, v_ref: float, x: float, v: float, i_q: float, i_d: float
) -> None:
    """ValueError naming the first non-finite controller input (call only when one is)."""
    for name, val in (
        ("x_ref", x_ref),
        ("v_ref", v_ref),
        ("x", x),
        ("v", v),
        ("i_q", i_q),
        ("i_d", i_d),
    ):
        if not math.isfinite(val):
            raise ValueError(f"{owner} input {name}={val!r} is not finite")
