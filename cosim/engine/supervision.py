"""How a run is supervised: in this process or in a child, with a time limit
(``Supervision``), as the command line's ``--isolate`` and ``--timeout`` options set it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cosim.base.errors import CosimError, SimulationAborted
from cosim.base.values import positive_number

#: default wall-clock limit of one run under ``emla-cosim check`` [s] (docs/scenarios.md)
CHECK_TIMEOUT_S = 1800.0


class RunTimeout(SimulationAborted):
    """A run went past its wall-clock limit (``--timeout``)."""


@dataclass(frozen=True)
class Supervision:
    """How a run is supervised: ``isolate`` (True: always in a child process; None/False:
    only when a component is foreign) and ``timeout`` (wall-clock seconds, None: none)."""

    isolate: bool | None = None
    timeout: float | None = None

    def __post_init__(self):
        t = self.timeout
        if t is not None and not (isinstance(t, (int, float)) and math.isfinite(t) and t > 0):
            raise CosimError(f"--timeout {t!r}: expected a positive number of seconds")


def add_arguments(p, *, default_timeout: float | None) -> None:
    """``--timeout`` and ``--isolate`` of ``run`` and ``check``."""
    shown = "none" if default_timeout is None else f"{default_timeout:g} s"
    p.add_argument(
        "--timeout",
        type=_seconds,
        default=default_timeout,
        metavar="SECONDS",
        help="wall-clock limit of each run; a run past it is stopped, naming the "
        f"component in its FMI call, and its rows are kept (default: {shown})",
    )
    p.add_argument(
        "--isolate",
        action="store_true",
        help="step our own FMUs in a supervised child process too (a user's FMU always is)",
    )


def _seconds(text: str) -> float:
    return positive_number(text, "a positive number of seconds")


def from_args(args) -> Supervision:
    return Supervision(
        isolate=bool(getattr(args, "isolate", False)) or None,
        timeout=getattr(args, "timeout", None),
    )
