"""The base of the master: errors, archive and path rules, atomic file output, checked
values from the command line, unit conversion and the progress line.

Imports nothing of the other wings.
"""
