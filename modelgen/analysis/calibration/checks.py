"""The checks of a fit, per recording and channel, and the warnings they raise: the fit % with
and without the declared sensor noise, the colour of the residual, its stationarity, and whether
the fit converged.

A warning keeps the constants from being accepted as the nominal (a fault in the recording must
not become the nominal); the rules that refuse a fit are :mod:`.refusals`'.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .data import _Prepared
from .model import _Model
from .options import Options
from .shooting import _Solution


@dataclass(frozen=True)
class _ChannelStats:
    """The checks of one recording, each ``{measurement: value}``."""

    fit_pct: dict                # 100 (1 - |y - y_hat| / |y - mean y|)
    colour: dict                 # residual RMS / its white part
    stationarity: dict           # largest / smallest residual RMS of five equal windows
    fit_without_noise_pct: dict  # the fit % with the sensor noise's share of the residual removed


def _channel_stats(md: _Model, d: _Prepared, Yhat: np.ndarray) -> _ChannelStats:
    """Per measurement: fit %, colour (residual RMS / its white part) and stationarity (the
    largest over the smallest residual RMS of five equal windows: a fault in the recording
    makes the best compromise fit one part of it and miss the other)."""
    fit, colour, station, model_fit = {}, {}, {}, {}
    for j, m in enumerate(md.spec.measurements):
        y, e = d.Y[j], d.Y[j] - Yhat[j]
        den = np.linalg.norm(y - y.mean())
        fit[m.name] = float(100 * (1 - np.linalg.norm(e) / den)) if den > 0 else float("nan")
        # the same with the declared sensor noise's share of the residual removed: what the
        # model misses, independent of the sample rate and the noise level
        noise2 = len(e) * (md.sigma[j] ** 2 / d.sub)
        miss = math.sqrt(max(float(e @ e) - noise2, 0.0))
        model_fit[m.name] = float(100 * (1 - miss / den)) if den > 0 else float("nan")
        white = math.sqrt(max(np.var(np.diff(e)) / 2, 1e-300))
        colour[m.name] = float(np.std(e) / white)
        w = [float(np.sqrt(np.mean(c ** 2))) for c in np.array_split(e, 5)]
        station[m.name] = max(w) / max(min(w), 1e-300)
    return _ChannelStats(fit, colour, station, model_fit)


def _warnings(stats: dict[str, _ChannelStats], sol: _Solution, where: str,
              opt: Options) -> list[str]:
    """The warnings of a fit: per recording (``stats``, by name) a poor fit or a coloured
    residual of a channel, then a fit that did not converge (on the recordings ``where``)."""
    warnings = []
    for rec, s in stats.items():
        for ch, pct in s.fit_without_noise_pct.items():
            if not pct >= opt.min_fit_pct:
                warnings.append(f"{rec}: fit of {ch} without the sensor noise is {pct:.1f} % "
                                f"(< {opt.min_fit_pct} %; with it {s.fit_pct[ch]:.1f} %): the "
                                "model does not explain this recording -- a fault in it, or an "
                                "unmodelled effect; do not use these constants as the nominal")
        for ch, c in s.colour.items():
            if not c <= opt.max_colour:
                warnings.append(f"{rec}: the {ch} residual is not white (coloured/white RMS "
                                f"{c:.2f} > {opt.max_colour}): systematic misfit -- a fault in "
                                "the recording, or an effect the model lacks")
    if sol.status != "converged":
        warnings.append(f"{where}: the fit did not converge "
                        f"({sol.status} after {sol.iterations} "
                        "iterations): no model of this structure explains the recording -- a "
                        "fault in it, or an effect the model lacks")
    return warnings
