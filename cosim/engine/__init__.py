"""What runs a system: one FMU instance through fmpy (``fmi``), the fixed-step master
(``master``) with its compiled hot loop, supervised runs in a child process
(``isolation``), the per-process master cache and the direct (FMI-free) closed loop.

Imports ``cosim.base``, ``cosim.results`` and ``cosim.system``.
"""
