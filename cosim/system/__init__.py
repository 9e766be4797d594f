"""The closed loop as data: components (FMUs with their parameter values), connections,
the schedules a master injects, algebraic-loop detection and the component swap of a
scenario's ``[components.<role>]``.

Imports ``cosim.base`` (and nothing that runs an FMU).
"""
