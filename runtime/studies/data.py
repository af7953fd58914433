"""What one run of the bank produced: :class:`StudyData` (the stored histories, time first, the
evaluation and the monitors' trackers), and how long runs are cut into compiled calls and
decimated for storage."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..fdi.health import DropoutTracker, ExcitationMonitor, NoiseTracker, StuckTracker
from ..fdi.residuals import Evaluation

CHUNK = 100_000            # samples per compiled call
MAX_STORED = 100_000       # decimate histories so that a run keeps at most this many samples


@dataclass(frozen=True)
class StudyData:
    """What one run produced (time first); ``truth`` is None for recorded data."""

    t: np.ndarray                 # (n_t,) s, stored samples
    estimates: np.ndarray         # (n_t, n_est, n_x) SI
    nis: np.ndarray               # (n_t, n_est) normalised innovation squared (NaN: no update)
    truth: np.ndarray | None      # (n_t, n_truth_outputs) SI
    truth_names: list[str]
    evaluation: Evaluation
    status: np.ndarray
    diverged_k: np.ndarray
    missing: np.ndarray
    decimate: int
    n_samples: int
    dropouts: DropoutTracker | None = None
    excitation: ExcitationMonitor | None = None
    plant: dict | None = None     # the simulated plant (runtime.io.plant.plant_record); None: recorded
    # CPU time (s) in the truth's and the bank's compiled loops, ``truth`` and ``bank``, each on
    # the thread that ran that stage (each ``run`` call with its thin wrapper); None: recorded
    stage_cpu_s: dict | None = None
    stuck: StuckTracker | None = None
    rejected: np.ndarray | None = None    # (n_channels,) bad values (infinite, out of range)
                                          # taken as missing samples
    noise: NoiseTracker | None = None
    # the channels the bank read (inputs, then measurements; SI, NaN: missing or rejected) and
    # their times: (t (n_c,), values (n_c, n_u + n_z)); None where not kept
    channels: tuple[np.ndarray, np.ndarray] | None = None


def _decimation(n: int) -> int:
    return max(1, math.ceil(n / MAX_STORED))
