"""Analyses of a model: observability, identifiability, isolability, robustness, and
calibration from recordings (arrays in, never the runtime)."""
