"""Results of a run: the recording (columns by name, NPZ and CSV files), the metrics as
pure functions of it, the plots and the HTML results page.

Imports only ``cosim.base``.
"""
