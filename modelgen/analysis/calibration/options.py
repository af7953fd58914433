"""The numerical choices of a calibration (:class:`Options`; defaults justified in
docs/calibration.md)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Options:
    """Numerical choices (defaults justified in docs/calibration.md)."""

    grid_s: float = 1e-4          # RK4 step and comparison grid
    node_s: float = 1e-3          # multiple-shooting node spacing
    min_duration_s: float = 0.1   # shorter recordings are refused
    max_scaled_std: float = 0.05  # a constant is identified when its std <= this x its scale
    max_condition: float = 1e4    # condition number of the fitted sensitivity columns
    min_fit_pct: float = 98.0     # fit % (sensor noise removed) below which the fit is poor
    max_colour: float = 3.0       # coloured residual RMS / white residual RMS above which it warns
    max_iter: int = 200
    excitation_factor: float = 5.0   # input std must exceed this x its sensor noise
    nw_min_lag_s: float = 0.005   # Newey-West bandwidth at least this long (the plant's memory)
    max_interval_of_range: float = 0.2  # Fisher 95 % interval of a constant / its declared range
    edge_of_range: float = 1e-3   # a constant this close to a bound (x the range) sits at it
