"""Fault detection and isolation: residuals, flags, the D-matrix match, detectors, health."""
