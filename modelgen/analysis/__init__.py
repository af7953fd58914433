"""Model-side analyses that take data arrays (never the runtime): calibration, and (being moved
here) observability, identifiability and isolability."""
