"""Co-simulation master, scenarios, metrics and tools around the EMLA FMUs."""
