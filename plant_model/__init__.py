"""EMLA + PMSM physics in pure Python (standard library only: it runs inside FMUs)."""

from .model import EmlaModel, equilibrium_state, make_rhs, make_terms, stored_energy
from .parameters import EmlaParameters, parameter_names
from .plant import EmlaPlant

__all__ = [
    "EmlaModel",
    "EmlaParameters",
    "EmlaPlant",
    "equilibrium_state",
    "make_rhs",
    "make_terms",
    "parameter_names",
    "stored_energy",
]
