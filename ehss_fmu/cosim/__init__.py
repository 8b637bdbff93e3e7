"""Co-simulation: the fmpy-based SSP master."""
