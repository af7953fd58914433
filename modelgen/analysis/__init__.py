"""Analyses of a model: observability, identifiability, isolability."""
