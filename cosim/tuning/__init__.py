"""Tuning the controllers' gains: the optimisers (Jaya, CMA-ES), the stop rule, the
objective and its penalties, the evaluation executor, ``tune()`` and its outputs.

Imports every wing below it (base to experiment).
"""
