"""SSP 1.0 archives: the export of a scenario's closed loop (``export``), the scenario's
values as start values (``defaults``) and the reader that turns an SSP into a system the
master runs (``reader``).

Imports the wings below it (base, results, system, engine).
"""
