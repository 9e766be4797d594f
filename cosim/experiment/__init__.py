"""A scenario and its run: the scenario file (``scenario``), gain files (``gains``), the run
through the FMU master with its metrics and results (``runner``), user FMUs and SSPs
(``byo``) and ``emla-cosim check`` (``checks``).

Imports every wing below it (base to design).
"""
