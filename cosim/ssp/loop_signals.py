"""The closed loop's signals a user plots, as the outputs of an exported SSP's system and of
the closed-loop FMU (``cosim.ssp.export``, ``cosim.ssp.container``): one table, so that
both give the same names.

Each signal is exposed under its short name (``x``, ``x_ref``, ``u_q``...: the names the
recordings, metrics and plots know, ``cosim.results.recording.ALIASES``) and comes from
the component output that carries it in the loop (the load force from the load
component's ``F_L``, the force the plant receives).  A signal whose component has no such
output (a user's FMU in place of ours, a controller without constraint events) is left
out.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

from emla_spec.registry import DEFAULT_INTERFACE, Interface


@dataclass(frozen=True)
class Signal:
    """A loop signal: exposed as ``name``, read from ``component.variable``."""

    name: str
    component: str
    variable: str


#: (component, variable) in the order they are exposed; the exposed name is the variable's
_COMMON = (
    ("trajectory", "x_ref"),
    ("trajectory", "v_ref"),
    ("plant", "x"),
    ("plant", "v"),
    ("plant", "x_true"),
    ("plant", "v_true"),
    ("plant", "i_q"),
    ("plant", "i_d"),
    ("plant", "tau_m"),
    ("plant", "omega_m"),
    ("load", "F_L"),
    ("controller", "u_q"),
    ("controller", "u_d"),
    ("controller", "tau_ref"),
    ("controller", "i_q_ref"),
    ("controller", "e_1"),
    ("controller", "e_2"),
    ("controller", "constraint_events"),
)
#: the servo drive's own signals, where the drive closes the current loop
_DRIVE = (
    ("plant", "drive_u_q"),
    ("plant", "drive_u_d"),
    ("plant", "drive_i_q_ref"),
    ("plant", "drive_limited"),
)

#: the input a host may drive in place of the load profile: (name, component, variable)
LOAD_INPUT = Signal("F_L", "plant", "F_L")


def loop_signals(
    has_output: Callable[[str, str], bool],
    interface: Interface = DEFAULT_INTERFACE,
    *,
    skip: Iterable[str] = (),
) -> list[Signal]:
    """The loop's signals whose component has the output (``has_output(component,
    variable)``), the drive's with an interface where the drive closes the current loop;
    ``skip``: components left out (the load where a host drives the force)."""
    left_out = set(skip)
    wanted = _COMMON + (_DRIVE if interface.drive else ())
    return [
        Signal(var, comp, var)
        for comp, var in wanted
        if comp not in left_out and has_output(comp, var)
    ]
