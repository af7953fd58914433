"""The channel monitors a run carries beside the bank, made from the bank's manifest and residual
settings: the excitation monitor, the stuck and noise trackers, and the channels' declared
ranges and noise (inputs, then measurements)."""

from __future__ import annotations

import numpy as np

from ehafdd.contract import samples

from ..engine.bank import Bank
from ..fdi.health import (ExcitationMonitor, NoiseTracker, StuckTracker, channel_range,
                          dropout_samples)


def excitation_monitor(bank: Bank) -> ExcitationMonitor:
    """The bank's excitation monitor: limits from the inputs' declared noise and the residual
    settings."""
    rc = bank.config.residuals
    limits = [rc.excitation_factor * q.get("noise_std", 0.0) for q in bank.manifest["inputs"]]
    return ExcitationMonitor(limits, samples(rc.excitation_window_s, bank.T),
                             samples(rc.warmup_s, bank.T))


def channel_ranges(bank: Bank) -> tuple[np.ndarray, np.ndarray]:
    """The declared plausible range of every channel (inputs, then measurements), SI;
    ``-inf``/``inf`` where the model declares none (:func:`runtime.fdi.health.sanitize`)."""
    def make():
        rng = [channel_range(c) for c in bank.manifest["inputs"] + bank.manifest["measurements"]]
        lo, hi = (np.array(b) for b in zip(*rng))
        lo.setflags(write=False)
        hi.setflags(write=False)
        return lo, hi
    return bank.cached("channel_ranges", make)


def stuck_tracker(bank: Bank) -> StuckTracker:
    """Channels frozen at one value for the dropout time's samples at T, counted in recorded
    samples (a recording slower than T needs as many of its own, a longer time: the exported
    FDD counts the same, without knowing the recording's rate)."""
    return StuckTracker(bank.input_names + bank.measurement_names,
                        dropout_samples(bank.config.residuals.dropout_s, bank.T))


def channel_noise(bank: Bank) -> np.ndarray:
    """The declared noise std of every channel (inputs, then measurements), SI (0: none)."""
    return np.array([float(c.get("noise_std") or 0.0)
                     for c in bank.manifest["inputs"] + bank.manifest["measurements"]])


def noise_tracker(bank: Bank) -> NoiseTracker:
    """Channels far noisier than declared, over blocks of the dropout time's samples at T
    (recorded samples, as :func:`stuck_tracker`)."""
    return NoiseTracker(bank.input_names + bank.measurement_names, channel_noise(bank),
                        dropout_samples(bank.config.residuals.dropout_s, bank.T))
