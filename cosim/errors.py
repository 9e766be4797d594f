"""Exceptions of the co-simulation layer (subclasses of built-ins, as callers expect)."""

from __future__ import annotations


class CosimError(RuntimeError):
    """A co-simulation could not be set up or did not finish."""


class SimulationAborted(CosimError):
    """A run stopped early; ``result`` holds everything recorded up to the failing step."""

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result
