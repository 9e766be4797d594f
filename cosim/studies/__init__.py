"""Studies over many tunings or runs: the seed study and the Monte-Carlo robustness
campaign.

Imports every wing below it (base to tuning).
"""
