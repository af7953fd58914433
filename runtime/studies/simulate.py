"""The truth simulation and the EKF bank side by side over a scenario (:func:`simulate`).

The work is in compiled loops (the truth's and the bank's generated C, the bank's loop also
evaluating the residual flags at every sample), chunk by chunk, so long runs never hold every
sample: Python only prepares, carries state between chunks and collects the (decimated)
histories, flags and counters the diagnosis and the figures need.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..engine.bank import Bank
from ..engine.truth import Schedule, SensorFault, Truth
from ..errors import ScenarioError
from ..fdi.health import DropoutTracker, sanitize
from ..io.plant import plant_record, plant_vector
from ..io.recording import RecordingWriter
from ..io.scenario import Scenario
from .data import CHUNK, StudyData, _decimation
from .evaluation import evaluate_bank
from .monitors import channel_ranges, excitation_monitor, noise_tracker, stuck_tracker

PIPELINE_CHUNK = 25_000    # samples per call when the truth runs ahead on a second thread
PIPELINE_EDGE = 5_000      # the first and the last chunk of a pipelined run: the bank waits for
                           # the truth's first chunk, the truth for the bank's last


def fault_records(scenario: Scenario, truth: Truth, bank: Bank, p: np.ndarray | None = None):
    """Translate scenario faults into the truth's sensor-fault and schedule records.

    A process fault's ``scale`` multiplies the plant's own nominal (``p``, default the truth's).
    """
    p = truth.p if p is None else p
    modes = truth.manifest["fault_modes"]
    param_of = bank.manifest.parameter_of_fault()
    sensor_faults, schedules = [], []
    for i, f in enumerate(scenario.faults):
        end = f.end_s if f.end_s is not None else math.inf
        if f.is_sensor:
            if f.target not in truth.targets:
                raise ScenarioError(f"{scenario.source}: fault[{i}].target: the truth model "
                                    f"{truth.model} has no {f.target!r} sensor; expected one of "
                                    f"{', '.join(truth.targets)}")
            value = f.scale if f.mode == "gain" and f.scale is not None else (f.value or 0.0)
            sensor_faults.append(SensorFault(truth.targets.index(f.target), modes.index(f.mode),
                                             f.start_s, end, value, f.feedback))
        else:
            name = param_of.get(f.target)
            if name is None or name not in truth.scheduled:
                raise ScenarioError(f"{scenario.source}: fault[{i}].target: {f.target!r} is not a "
                                    f"parameter of model {bank.model!r}")
            nominal = float(p[truth.constant_names.index(f"{name}_nom")])
            new = f.value if f.value is not None else f.scale * nominal
            t1 = f.start_s if f.mode == "step" else f.end_s
            schedules.append(Schedule(truth.scheduled.index(name), f.start_s, t1, nominal, new))
    return sensor_faults, schedules


def simulate(scenario: Scenario, bank: Bank, truth: Truth, recording_path: Path | None = None,
             decimate: int | None = None, keep_channels: bool = False) -> StudyData:
    """Run the truth and the bank side by side over the scenario; optionally write the recording.

    A bank generated for a longer period than the truth's (``--sample-period``) sees every R-th
    sample of the truth, which is simulated at its own fine step (``R = bank.T / truth.T``, an
    integer): a plant and its controller sampled by a slower monitor.

    ``keep_channels`` keeps the channels the bank read at the stored samples
    (``StudyData.channels``, for the HTML report).
    """
    T = bank.T
    R = truth_ratio(bank, truth)
    n = int(round(scenario.duration_s / T)) + 1
    d = decimate or _decimation(n)
    p = plant_vector(scenario.plant, truth.manifest, f"{scenario.source}: plant", base=truth.p)
    sensor_faults, schedules = fault_records(scenario, truth, bank, p)
    carry = truth.start(np.random.SeedSequence(scenario.seed), p=p)
    state = bank.initial_state()
    command = (scenario.command.offset_deg, scenario.command.amplitude_deg,
               scenario.command.omega_rad_s)
    est, nis, tru, ks, fl, inf, chans = [], [], [], [], [], [], []
    fset = bank.flag_settings()
    drop = DropoutTracker(bank.input_names + bank.measurement_names, T)
    stuck = stuck_tracker(bank)
    noise = noise_tracker(bank)
    exc, excited = excitation_monitor(bank), []
    lo, hi = channel_ranges(bank)
    n_u = len(bank.input_names)
    rejected = np.zeros(len(lo), dtype=np.int64)
    writer = (RecordingWriter(recording_path, bank.input_names + bank.measurement_names, T)
              if recording_path is not None else None)
    # Multi-chunk runs simulate the truth on a second thread, PIPELINE_CHUNK samples ahead of the
    # bank, and do the per-chunk Python work on its inputs there too (signals, dropouts, the
    # excitation at the samples the bank will store, the recording): the C calls release the
    # GIL, so the main thread only runs the bank and the pipeline costs about max(truth, bank).
    # The chunks carry every state, so the results do not depend on the chunk length.
    # (chunk lengths count the truth's samples: R per bank sample)
    long_run = n * R > CHUNK
    size = max(1, PIPELINE_CHUNK // R) if long_run else n
    starts = _chunk_starts(n, size, max(1, PIPELINE_EDGE // R) if long_run else size)

    ends = dict(zip(starts, starts[1:] + [n]))

    def produce(a: int):
        m = ends[a] - a
        c0 = time.thread_time()
        rec, tr = truth.run(carry, m * R, command, sensor_faults, schedules, decimate=d * R)
        stage["truth"] += time.thread_time() - c0
        # inputs and measurements by name: sensor columns, or the truth's known reference
        u = truth.signals(bank.input_names, rec, a * R, command)[::R]
        y = truth.signals(bank.measurement_names, rec, a * R, command)[::R]
        if writer is not None:                        # what the sensors read
            writer.write(np.column_stack([u, y]))
        # one rule for a bad sample: not finite or outside its declared range is missing
        u, bad_u = sanitize(u, lo[:n_u], hi[:n_u])
        y, bad_y = sanitize(y, lo[n_u:], hi[n_u:])
        rejected[:n_u] += bad_u
        rejected[n_u:] += bad_y
        drop.update(u, y)
        both = np.column_stack([u, y])
        stuck.update(both)
        noise.update(both)
        excited.append(exc.update(u, np.arange(a + (-a) % d, a + m, d)))
        if keep_channels:                             # at the samples the bank stores
            chans.append(both[(-a) % d::d].copy())
        return u, y, tr

    stage = {"truth": 0.0, "bank": 0.0}       # each on the thread that runs it
    pool = ThreadPoolExecutor(1) if len(starts) > 1 else None
    try:
        ahead = pool.submit(produce, 0) if pool is not None else None
        for i, a in enumerate(starts):
            u, y, tr = ahead.result() if pool is not None else produce(a)
            if pool is not None and i + 1 < len(starts):
                ahead = pool.submit(produce, starts[i + 1])
            c0 = time.thread_time()
            run = bank.run(u, y, state=state, decimate=d, keep_P=False, flags=fset,
                           keep_nu=False)
            stage["bank"] += time.thread_time() - c0
            fl.append(run.flags)
            inf.append(run.informed)
            est.append(run.x)
            nis.append(run.nis)
            tru.append(tr)
            ks.append(run.k)
    finally:
        if pool is not None:
            pool.shutdown()
    k = _join(ks)
    t = k * T
    estimates = _join(est)
    if writer is not None:
        writer.close()
    ev = evaluate_bank(bank, t, estimates, run.status, run.diverged_k, k, d * T,
                       _join(excited), _join(fl) if fset is not None else None,
                       _join(inf) if fset is not None else None)
    return StudyData(t, estimates, _join(nis), _join(tru), truth.outputs, ev,
                     run.status, run.diverged_k, run.missing, d, n, drop, exc,
                     plant_record(scenario.plant, truth.manifest, p), stage, stuck, rejected,
                     noise, (t, _join(chans)) if keep_channels else None)


def truth_ratio(bank: Bank, truth: Truth) -> int:
    """Truth samples per bank sample, ``bank.T / truth.T``: an integer >= 1.

    Raises
    ------
    ScenarioError
        The bank's period is not an integer multiple of the truth's.
    """
    R = int(round(bank.T / truth.T))
    if R < 1 or abs(R * truth.T - bank.T) > 1e-9 * bank.T:
        raise ScenarioError(f"model {bank.model!r} has T = {bank.T} s but its truth "
                            f"{truth.model} has T = {truth.T} s; generate the bank for an "
                            f"integer multiple of the truth's period (sample period "
                            f"{max(1, R) * truth.T:g} s)", field="sample_period")
    return R


def _chunk_starts(n: int, size: int, edge: int) -> list[int]:
    """First samples of the chunks of an ``n``-sample run: ``edge`` samples first, then chunks of
    ``size``, the last split so that it holds at most ``edge``."""
    if n <= edge:
        return [0]
    starts = [0] + list(range(edge, n, size))
    if n - starts[-1] > edge:
        starts.append(n - edge)
    return starts


def _join(parts: list) -> np.ndarray:
    """The chunks' histories as one array (a single chunk as it is, without a copy)."""
    return parts[0] if len(parts) == 1 else np.concatenate(parts)
