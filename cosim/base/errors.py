"""Exceptions of the co-simulation layer (subclasses of built-ins, as callers expect)."""

from __future__ import annotations

from typing import Any


class CosimError(RuntimeError):
    """A co-simulation could not be set up or did not finish."""


class SimulationAborted(CosimError):
    """A run stopped early; ``result`` holds everything recorded up to the failing step."""

    def __init__(self, message: str, result: Any = None) -> None:
        super().__init__(message)
        # a cosim.results.recording.Recording, or None: Any, as the base imports no wing
        # above it
        self.result: Any = result


class RunInterrupted(SimulationAborted):
    """A run stopped by SIGINT (Ctrl-C) or SIGTERM (``signum``), also when the signal
    arrived inside an FMU's own Python code (a pythonfmu FMU turns the KeyboardInterrupt
    into fmi2Fatal)."""

    def __init__(self, message: str, result: Any = None, signum: int = 2) -> None:
        super().__init__(message, result)
        #: the signal that stopped the run (2: SIGINT, 15: SIGTERM); the command's exit
        #: status is 128 + signum
        self.signum = signum


class TuningError(CosimError):
    """A tuning run could not be set up (gains, bounds, search boxes, executor, checkpoint)."""
