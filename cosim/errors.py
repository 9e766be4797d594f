"""Exceptions of the co-simulation layer (subclasses of built-ins, as callers expect)."""

from __future__ import annotations


class CosimError(RuntimeError):
    """A co-simulation could not be set up or did not finish."""


class SimulationAborted(CosimError):
    """A run stopped early; ``result`` holds everything recorded up to the failing step."""

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


class RunInterrupted(SimulationAborted):
    """A run stopped by SIGINT (Ctrl-C), also when the signal arrived inside an FMU's own
    Python code (a pythonfmu FMU turns the KeyboardInterrupt into fmi2Fatal)."""
