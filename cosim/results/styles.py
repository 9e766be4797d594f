"""How the plots show each controller and what each figure shows, without matplotlib:
the colour and line style of every controller (from the registry, a free palette colour
for any other), the voltage that reaches the motor in either interface, and the caption of
each figure of ``cosim.results.plots`` (the results page prints them).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable

import numpy as np

from cosim.results.recording import FloatArray, Recording
from emla_spec import registry

#: what each figure of ``plot_experiment`` shows (its file is ``<prefix>_<kind>.png``): the
#: caption under it on the results page (``cosim.results.page``)
CAPTIONS = {
    "tracking": "Position (top) and velocity (bottom) of each controller against the reference "
    "(dashed black), the whole run and zooms on the start, the load step and the first stroke. "
    "Look at the offset each controller keeps once the load is on.",
    "errors": "The four subsystem errors e1 to e4 of each controller against the safety bounds "
    "rho_j (dotted): an error beyond its bound is a constraint event.",
    "torque": "The torque command (solid) and the air-gap torque the motor produced (dashed) "
    "against the motor's torque limit (dotted).",
    "electrical": "The q and d currents against the current limit, and the voltage magnitude "
    "|u_dq| that reaches the motor (the controller's command in the voltage interface, the "
    "servo drive's in the torque interface) against the inverter's limit.",
    "barrier": "The DRS-BLF's virtual velocity command u1 and torque command u2 split into "
    "their proportional part (grey) and their barrier and adaptive part (blue): how much of "
    "each command the barrier provides.",
    "load": "The load force of the external actuator, positive inward: the 25 kN the paper "
    "applies once the unloaded tracking is done.",
}


#: matplotlib's qualitative palette: the colours of controllers the registry gives none
PALETTE = (
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
)


def motor_voltage(r: Recording) -> FloatArray | None:
    """|u_dq| that reaches the motor: the servo drive's voltages where the drive closes the
    current loop (the torque interface: the controller's u_q, u_d are not used there), the
    controller's commands otherwise; None where they were not recorded."""
    drive = isinstance(r, Recording) and r.interface.drive
    q, d = ("drive_u_q", "drive_u_d") if drive else ("u_q", "u_d")
    if q in r and d in r:
        return np.asarray(np.hypot(r[q], r[d]))
    return None


def styles(labels: Iterable[str]) -> dict[str, dict[str, str]]:
    """{label: {"color": ..., "ls": ...}} for the plotted controllers (labels or keys): the
    registry's colour and line style of each of ours; a controller registered without a
    colour, or a user's FMU, gets the next palette colour no registered controller uses,
    in the order given, so that no two curves share a colour."""
    by_name = {c.label: c for c in registry.CONTROLLERS} | {c.key: c for c in registry.CONTROLLERS}
    taken = {c.color for c in registry.CONTROLLERS if c.color}
    free = [c for c in PALETTE if c not in taken] or list(PALETTE)
    out: dict[str, dict[str, str]] = {}
    k = 0
    for lab in labels:
        spec = by_name.get(lab)
        if spec is not None and spec.color:
            out[lab] = {"color": spec.color, "ls": spec.line}
        else:
            out[lab] = {"color": free[k % len(free)], "ls": spec.line if spec else "-"}
            k += 1
    return out


def plain(text: str) -> str:
    """*text* as matplotlib shows it literally: a ``$`` escaped, so that a name given by a
    user (a variable ``z$\\undefinedcommand$``) is never parsed as mathtext, which fails
    the whole figure."""
    return text.replace("$", r"\$")


_FILE_SAFE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def file_part(name: str) -> str:
    """*name* (a component's, from a user's system) as a part of a result file's name:
    itself if it is letters, digits, ``.``, ``_`` and ``-`` (no ``..``), else those kept,
    every other character ``_``, and 8 hex digits of its hash (two names never share a
    file)."""
    if _FILE_SAFE.fullmatch(name) and ".." not in name:
        return name
    kept = re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_")[:40] or "component"
    return f"{kept}-{hashlib.sha256(name.encode('utf-8', 'surrogatepass')).hexdigest()[:8]}"
