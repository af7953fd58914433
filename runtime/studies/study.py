"""Fault studies: the truth simulation, the EKF bank beside it, residuals, flags and diagnosis.

The work is in compiled loops (the truth's and the bank's generated C, the bank's loop also
evaluating the residual flags at every sample), chunk by chunk, so long runs never hold every
sample: Python only prepares, carries state between chunks and collects the (decimated)
histories, flags and counters the diagnosis and the figures need.
"""

from __future__ import annotations

import math
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.atomic import staged_directory, write_json
from ..engine.bank import Bank
from ..io.config import BankConfig
from ..errors import ConfigError, ScenarioError
from ..fdi.health import (DropoutTracker, ExcitationMonitor, NoiseTracker, StuckTracker,
                          channel_range, dropout_samples, innovation_consistency, sanitize)
from ..io.plant import plant_record, plant_vector
from ..io.recording import RecordingWriter, read_recording, to_model_rate
from ..fdi.diagnosis import NONE, UNKNOWN
from ..fdi.residuals import Evaluation, evaluate, evidence
from ..io.scenario import Scenario
from ..engine.truth import Schedule, SensorFault, Truth

CHUNK = 100_000            # samples per compiled call
PIPELINE_CHUNK = 25_000    # samples per call when the truth runs ahead on a second thread
PIPELINE_EDGE = 5_000      # the first and the last chunk of a pipelined run: the bank waits for
                           # the truth's first chunk, the truth for the bank's last
MAX_STORED = 100_000       # decimate histories so that a run keeps at most this many samples
FINAL_WINDOW_S = 0.05      # final estimates are averaged over this window at the end of a run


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


def _parameter_columns(bank: Bank) -> tuple[list[int], np.ndarray, list[str]]:
    params = bank.manifest.parameters
    return ([p.index for p in params], np.array([p.nominal for p in params]),
            [p.fault for p in params])


def _cached_parameter_columns(bank: Bank) -> tuple[list[int], np.ndarray, list[str]]:
    """:func:`_parameter_columns`, made once per bank configuration (read-only nominal)."""
    def make():
        idx, nominal, faults = _parameter_columns(bank)
        nominal.setflags(write=False)
        return tuple(idx), nominal, tuple(faults)
    idx, nominal, faults = bank.cached("parameter_columns", make)
    return list(idx), nominal, list(faults)


def excitation_monitor(bank: Bank) -> ExcitationMonitor:
    """The bank's excitation monitor: limits from the inputs' declared noise and the residual
    settings."""
    rc = bank.config.residuals
    limits = [rc.excitation_factor * q.get("noise_std", 0.0) for q in bank.manifest["inputs"]]
    return ExcitationMonitor(limits, round(rc.excitation_window_s / bank.T),
                             round(rc.warmup_s / bank.T))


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


def live_mask(bank: Bank, estimates: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(n_t, n_est) bool: the estimators that are live at the stored samples ``k``.

    An estimator is dead while it has diverged (the bank stores its estimates as NaN) and
    while it warms up again after a recovery (the bank re-initialised it: its flags cannot rise
    for the warm-up, as after the start).
    """
    valid = np.isfinite(estimates[:, :, 0]) if estimates.size else np.ones(
        (len(k), len(bank.names)), dtype=bool)
    if valid.all() or len(k) < 2:
        return valid
    warm = bank.manifest.samples(bank.config.residuals.warmup_s)
    live = valid.copy()
    for e in range(valid.shape[1]):
        back = np.flatnonzero(valid[1:, e] & ~valid[:-1, e]) + 1     # rows of re-initialisation
        for r in back:
            live[(k >= k[r]) & (k < k[r] + warm), e] = False
    return live


def evaluate_bank(bank: Bank, t: np.ndarray, estimates: np.ndarray, status, diverged_k,
                  k: np.ndarray, dt: float, enabled: np.ndarray | None = None,
                  flags: np.ndarray | None = None,
                  informed: np.ndarray | None = None) -> Evaluation:
    """Flags, signatures and the diagnosis of a bank's stored estimates.

    Parameters
    ----------
    bank : Bank
        The bank that ran (D-matrix, thresholds and residual settings).
    t : (n_t,) ndarray
        Time of the stored samples, s.
    estimates : (n_t, n_est, n_x) ndarray
        Stored estimates, SI (NaN while an estimator is dead).
    status, diverged_k
        The run's divergence status and samples (:class:`BankRun`).
    k : (n_t,) ndarray
        Sample index of each stored row.
    dt : float
        Time between stored rows, s.
    enabled, flags, informed : ndarray, optional
        Excitation gate per row, the compiled loop's flags (n_t, n_est, n_par) and where the
        estimates are informed; None where not computed.

    Returns
    -------
    Evaluation
        :func:`runtime.fdi.residuals.evaluate` of the parameter columns.
    """
    idx, nominal, _ = _cached_parameter_columns(bank)
    rc = bank.config.residuals
    thresholds = bank.threshold_matrix()            # (n_params, n_est)
    valid = live_mask(bank, estimates, k)
    # the parameter columns as a view where they are contiguous (the residuals are computed from
    # them only when read)
    cols = (slice(idx[0], idx[-1] + 1) if idx and idx == list(range(idx[0], idx[-1] + 1))
            else idx)
    # the compiled loop's flags as they are, (n_t, n_est, n_par): evaluate reads them in D-matrix
    # column order; the candidates of signatures isolated before are kept per configuration
    return evaluate(bank.dmatrix(), t, estimates[:, :, cols], nominal,
                    thresholds, valid, rc.persistence_s, rc.clear_s, rc.settle_s, dt,
                    rc.warmup_s, enabled, flags, memo=bank.cached("isolation_memo", dict),
                    informed=informed)


def _column_order(flags: np.ndarray | None) -> np.ndarray | None:
    """(n_t, n_est, n_par) flags of the compiled loop -> D-matrix columns (parameter-major)."""
    if flags is None:
        return None
    return np.transpose(flags, (0, 2, 1)).reshape(flags.shape[0], -1)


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
                            f"integer multiple of the truth's period (--sample-period "
                            f"{max(1, R) * truth.T:g})")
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


def replay(bank: Bank, t: np.ndarray, data: np.ndarray, ratio: int = 1) -> StudyData:
    """Run the bank on recorded data (columns: the bank's inputs, then its measurements).

    ``ratio`` is the recording's sample period in model steps T: between two recorded samples
    the bank takes ``ratio - 1`` prediction steps without a measurement, its inputs interpolated
    (:func:`runtime.recording.to_model_rate`).  Those steps are not missing samples: the
    ``missing`` counters and the dropout tracker count recorded samples only.
    """
    n_u = len(bank.input_names)
    n_rec = len(t)
    n = (n_rec - 1) * ratio + 1 if n_rec else 0
    d = _decimation(n)
    state = bank.initial_state()
    est, nis, ks, fl, inf = [], [], [], [], []
    fset = bank.flag_settings()
    drop = DropoutTracker(bank.input_names + bank.measurement_names, bank.T * ratio)
    stuck = stuck_tracker(bank)
    noise = noise_tracker(bank)
    exc, excited = excitation_monitor(bank), []
    lo, hi = channel_ranges(bank)
    data, rejected = sanitize(data, lo, hi)    # a bad value is a missing sample
    rows = max(1, CHUNK // ratio)
    u_hold = np.full(n_u, np.nan)
    for a in range(0, n_rec, rows):
        b = min(n_rec, a + rows)
        u_next = data[b, :n_u] if b < n_rec else None
        u, y, _, u_hold = to_model_rate(data[a:b, :n_u], data[a:b, n_u:], ratio, u_hold, u_next)
        run = bank.run(u, y, state=state, decimate=d, keep_P=False, flags=fset, keep_nu=False)
        fl.append(run.flags)
        inf.append(run.informed)
        drop.update(data[a:b])
        stuck.update(data[a:b])
        noise.update(data[a:b])
        excited.append(exc.update(u, run.k))
        est.append(run.x)
        nis.append(run.nis)
        ks.append(run.k)
    k = np.concatenate(ks)
    estimates = np.concatenate(est)
    ts = t[0] + k * bank.T
    ev = evaluate_bank(bank, ts, estimates, run.status, run.diverged_k, k, d * bank.T,
                       np.concatenate(excited), np.concatenate(fl) if fset is not None else None,
                       np.concatenate(inf) if fset is not None else None)
    missing = run.missing if ratio == 1 else _recorded_missing(bank, data[:, n_u:], ratio, n,
                                                                run.status, run.diverged_k)
    return StudyData(ts, estimates, np.concatenate(nis), None, [], ev, run.status, run.diverged_k,
                     missing, d, n, drop, exc, None, None, stuck, rejected, noise, (t, data))


def _recorded_missing(bank: Bank, y: np.ndarray, ratio: int, n: int, status,
                      diverged_k) -> np.ndarray:
    """Per estimator and measurement, the missing recorded samples it met (as the compiled loop
    counts them at the model rate: updates from the second step on, until it diverged)."""
    missing = np.zeros((len(bank.names), len(bank.measurement_names)), dtype=np.int64)
    step = np.arange(len(y)) * ratio
    for e, entry in enumerate(bank.manifest["bank"]):
        end = int(diverged_k[e]) if status[e] else n
        rows = (step >= 1) & (step < end)
        for name in entry["measurements"]:
            j = bank.measurement_names.index(name)
            missing[e, j] = int(np.isnan(y[rows, j]).sum())
    return missing


# -- results ------------------------------------------------------------------------------------

def _final_mean(values: np.ndarray, t: np.ndarray, window: float) -> np.ndarray:
    sel = t >= t[-1] - window
    if not np.any(sel):
        return values[-1]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # a diverged estimator is all NaN
        return np.nanmean(values[sel], axis=0)


def _display(manifest_entry: dict, value: float) -> float:
    return value * manifest_entry["display_factor"]


def verdict(bank: Bank, data: StudyData, fault_start: float | None = None
            ) -> tuple[str, str, dict, list[dict]]:
    """The final diagnosis with its reason, the sensor channels' report and the innovation
    consistency (docs/failure-behaviour.md; the exported C's ``verdict`` is the same rule).

    In order: a sensor whose measurement dropped out longer than ``dropout_s`` is the
    diagnosis (two or more, or flags its row does not raise: ``unknown``); else what the
    flags say holds at the end (faults in sequence, :func:`flag_diagnosis`; with an estimator
    dead, on the live ones only, never ``none``); with channels far noisier than their
    sensors, ``unknown`` unless the flags name only those sensors or their rows raise exactly
    the flags; where the flags say ``unknown``, sensors frozen at one value whose D-matrix rows
    together raise exactly the flags are named; ``none`` with too little data or too little
    excitation after the warm-up is ``unknown`` (no evidence is not "no fault"); a verdict
    reached while the inputs no longer excite the plant is held (``excitation.held``).
    """
    rc = bank.config.residuals
    drops = channel_report(bank, data)
    sensors = {m["name"]: m.get("sensor") or m["name"]
               for m in bank.manifest["inputs"] + bank.manifest["measurements"]}
    dropped = sorted({sensors[c] for c, r in drops.items() if r["dropout"]})
    n_meas = [len(e["measurements"]) for e in bank.manifest["bank"]]
    consistency = innovation_consistency(data.t, data.nis, n_meas, rc.nis_window_s,
                                         rc.nis_factor, rc.nis_duration_s)
    if len(dropped) == 1:
        why = f"dropout of {dropped[0]} longer than {rc.dropout_s} s"
        extra = _unexplained_by(bank, data.evaluation, dropped[0])
        if extra:
            return UNKNOWN, (why + f", but {extra} are up too, which a lost {dropped[0]} does "
                             "not raise: the other channels are not trustworthy either (swapped "
                             "or mislabelled channels, or a second fault)"), drops, consistency
        return dropped[0], why, drops, consistency
    if len(dropped) > 1:
        return "unknown", f"dropouts of {', '.join(dropped)}", drops, consistency
    diagnosis, reason = _flag_verdict(bank, data, fault_start, drops, sensors)
    held = held_since(bank, data)
    if held is not None:
        reason += (f"; held: the inputs have not excited the plant since {held:.4f} s, so the "
                   "flags cannot be reassessed (they keep their last values)")
    return diagnosis, reason, drops, consistency


def _flag_verdict(bank: Bank, data: StudyData, fault_start, drops: dict,
                  sensors: dict) -> tuple[str, str]:
    ev = data.evaluation
    flagged = flag_diagnosis(ev)
    noisy = _noisy_verdict(bank, ev, drops, sensors, flagged)
    if noisy is not None:
        return noisy
    dead = [bank.names[e] for e in range(len(bank.names))
            if len(ev.valid) and not ev.valid[-1, e]]
    if flagged == UNKNOWN:
        named = _stuck_explains(bank, ev, drops, sensors)
        if named is not None:
            frozen = ", ".join(f"{c} at {drops[c]['stuck_value']:g} since "
                               f"{drops[c]['stuck_since_s']:.4f} s" for c in named[1])
            return named[0], (f"the flags raise the rows of {named[0]} together, and those "
                              f"sensors read one value for longer than the dropout time: "
                              f"{frozen}")
    if dead:
        why = (f"estimator(s) {', '.join(dead)} not live at the end (diverged, or warming up "
               "after a recovery): their flags are no evidence; isolated on the live "
               "estimators' flags")
        if flagged == UNKNOWN:
            why += ", which no single fault explains together with the divergence"
        return flagged, why
    if ev.invalid_estimators:
        why = (f"estimator(s) {', '.join(ev.invalid_estimators)} diverged and recovered; "
               "flags")
    else:
        why = "flags"
    if flagged == UNKNOWN:
        amb = _ambiguity(bank, ev)
        if amb:
            return UNKNOWN, why + f": {amb}"
    enough = data_evidence(bank, data, fault_start)
    if flagged == NONE and not enough["sufficient"]:         # no evidence is not "no fault"
        return UNKNOWN, f"too little data: {enough['reason']}"
    if flagged == NONE and not enough["excited"]:
        return UNKNOWN, f"not excited: {enough['excitation_reason']}"
    seq = ev.sequence or {}
    if len(seq.get("holding", [])) > 1:
        steps = "; ".join(f"{d['fault']} from {d['start_s']:.4f} s (isolated on "
                          + ("its signature" if d["isolated_on"] == "signature" else
                             f"the flags {'+'.join(d['isolated_on'])} does not explain")
                          + ")" for d in seq["diagnoses"] if d["fault"] in seq["holding"])
        return flagged, f"flags: faults in sequence, all holding at the end: {steps}"
    return flagged, why


def _noisy_verdict(bank: Bank, ev: Evaluation, drops: dict, sensors: dict, flagged: str):
    """The verdict when channels read far noisier than their sensors (``NoiseTracker``), else
    None.  A noisy channel of a sensor without a D-matrix row (an input), or flags that the
    noisy sensors do not explain: ``unknown``; the flags naming only noisy sensors: they stand;
    the noisy sensors' rows raising exactly the flags: those sensors."""
    from ..fdi.sequence import JOIN, label
    dm = bank.dmatrix()
    noisy = [c for c, r in drops.items() if r.get("noisy")]
    if not noisy or not len(ev.valid):
        return None
    text = ", ".join(f"{c} ({drops[c]['noise_ratio']:.3g} x its declared noise)" for c in noisy)
    why = f"the channels {text} read far noisier than their sensors"
    if any(sensors[c] not in dm.faults for c in noisy):
        return UNKNOWN, why + ": no fault can be read from the flags"
    names = [f for f in dm.faults if any(sensors[c] == f for c in noisy)]
    named = [] if flagged in (NONE, UNKNOWN) else flagged.split(JOIN)
    if named and set(named) <= set(names):
        return flagged, why + "; the flags name them"
    if _rows_raise_the_flags(dm, ev, names):
        return label(names), why + ", and their rows raise exactly the flags"
    return UNKNOWN, why + ": the flags cannot be read as a fault"


def _rows_raise_the_flags(dm, ev: Evaluation, faults: list[str]) -> bool:
    """The D-matrix rows of ``faults`` together raise exactly the flags of the diagnosis
    (``signature``: the last settled stretch's) on the estimators live at the end."""
    from ..fdi.diagnosis import live_columns
    rows = dm.matrix.astype(bool)
    union = np.logical_or.reduce([rows[dm.faults.index(f)] for f in faults])
    live = live_columns(dm, ~ev.valid[-1])
    return bool(np.array_equal(union[live], np.asarray(ev.signature, dtype=bool)[live]))


def _unexplained_by(bank: Bank, ev: Evaluation, sensor: str) -> str:
    """The final flags (of live estimators) that ``sensor``'s D-matrix row does not raise, as
    text ('' when its row explains them all, or the sensor has no row)."""
    from ..fdi.diagnosis import live_columns
    dm = bank.dmatrix()
    if sensor not in dm.faults or not len(ev.valid):
        return ""
    live = live_columns(dm, ~ev.valid[-1])
    extra = ev.final_flags.astype(bool) & ~dm.row(sensor).astype(bool) & live
    return ", ".join(c for c, x in zip(dm.columns, extra) if x)


def _stuck_explains(bank: Bank, ev: Evaluation, drops: dict, sensors: dict):
    """(label, channels) of the sensors frozen at the end whose D-matrix rows together raise
    exactly the flags of the diagnosis (``signature``: those of the last settled stretch, on
    the live estimators); None when there are none."""
    from ..fdi.sequence import label
    dm = bank.dmatrix()
    frozen = [c for c, r in drops.items() if r.get("stuck")]
    names = [f for f in dm.faults if any(sensors[c] == f for c in frozen)]
    if not names or not len(ev.valid) or not _rows_raise_the_flags(dm, ev, names):
        return None
    return label(names), [c for c in frozen if sensors[c] in names]


def _ambiguity(bank: Bank, ev: Evaluation) -> str | None:
    """Why the final flags are ``unknown`` when they are the rows of two sets of faults."""
    from ..fdi.sequence import ambiguous
    dm = bank.dmatrix()
    rows = dm.matrix.astype(bool)
    sig = ev.final_flags.astype(bool)
    from itertools import combinations
    for size in (2, 3):
        for combo in combinations(dm.faults, size):
            union = np.logical_or.reduce([rows[dm.faults.index(f)] for f in combo])
            if np.array_equal(union, sig):
                other = ambiguous(dm, combo)
                if other is not None:
                    return (f"{dm.format_row(sig.astype(int))} is raised by "
                            f"{'+'.join(combo)} and by {'+'.join(other)} alike")
    return None


def held_since(bank: Bank, data: StudyData) -> float | None:
    """When the inputs stopped exciting the plant, if they do not at the end (else None)."""
    exc = data.excitation
    if exc is None or exc.last or exc.unexcited_since is None:
        return None
    t0 = float(data.t[0]) if len(data.t) else 0.0
    return t0 + exc.unexcited_since * bank.T


def channel_report(bank: Bank, data: StudyData) -> dict:
    """Per channel: missing samples, the longest gap and dropout (``DropoutTracker``), the
    values rejected as bad (infinite or outside the declared range) and whether it is frozen
    at one value at the end (``StuckTracker``)."""
    rc = bank.config.residuals
    t0 = float(data.t[0]) if len(data.t) else 0.0
    out = data.dropouts.report(rc.dropout_s, t0) if data.dropouts else {}
    stuck = data.stuck.report(data.dropouts.T if data.dropouts else bank.T, t0) \
        if data.stuck else {}
    noisy = data.noise.report(channel_noise(bank)) if data.noise else {}
    lo, hi = channel_ranges(bank)
    for j, (name, r) in enumerate(out.items()):
        r["rejected_samples"] = int(data.rejected[j]) if data.rejected is not None else 0
        r["range"] = [None if not np.isfinite(lo[j]) else float(lo[j]),
                      None if not np.isfinite(hi[j]) else float(hi[j])]
        r.update(stuck.get(name, {"stuck": False, "stuck_value": None, "stuck_since_s": None}))
        r.update(noisy.get(name, {"noisy": False, "noise_level": None, "noise_ratio": None}))
    return out


def _diagnoses(scenario: Scenario | None, ev: Evaluation,
               fault_start: float | None = None) -> list[dict]:
    """The settled diagnoses in order, each with the start of the scenario's fault on that
    target (the first one starting before it) and the isolation delay from it.  Without a
    scenario (a recording), ``fault_start`` -- the time the user knows the fault began -- is the
    start for a diagnosis that settles after it."""
    out = []
    for d in (ev.sequence["diagnoses"] if ev.sequence else []):
        d = dict(d)
        if scenario is None and fault_start is not None:
            after = d["start_s"] >= fault_start - 1e-12
            d["fault_start_s"] = fault_start if after else None
            d["isolation_time_s"] = (d["start_s"] - fault_start) if after else None
        elif scenario is not None:
            starts = [f.start_s for f in scenario.faults
                      if f.target == d["fault"] and f.start_s <= d["start_s"] + 1e-12]
            d["fault_start_s"] = max(starts) if starts else None
            d["isolation_time_s"] = (d["start_s"] - d["fault_start_s"]) if starts else None
        out.append(d)
    return out


def flag_diagnosis(ev: Evaluation) -> str:
    """What the flags say holds at the end: faults in sequence joined by ``+``
    (:mod:`runtime.fdi.sequence`); for a single fault the paper's single-fault logic."""
    return ev.sequence["diagnosis"] if ev.sequence else ev.diagnosis


def data_evidence(bank: Bank, data: StudyData, fault_start: float | None = None) -> dict:
    """:func:`runtime.fdi.residuals.evidence` of one run with the bank's residual settings,
    and whether the inputs excited the plant long enough after the warm-up for a flag to rise
    and a diagnosis to settle (``excited``, ``excited_samples``, ``needed_excited_samples``,
    ``excitation_reason``)."""
    rc = bank.config.residuals
    t0 = float(data.t[0]) if len(data.t) else 0.0
    out = evidence(data.n_samples, bank.T, t0, rc.warmup_s, rc.persistence_s, rc.settle_s,
                   fault_start)
    need = bank.manifest.samples(rc.persistence_s, 1) + bank.manifest.samples(rc.settle_s, 1)
    got = data.excitation.excited_after_warmup if data.excitation else need
    out.update(excited=bool(got >= need), excited_samples=int(got),
               needed_excited_samples=int(need),
               excitation_reason=None if got >= need else (
                   f"the inputs excited the plant for {got} samples ({got * bank.T:g} s) after "
                   f"the warm-up; a flag needs persistence + settling = {need} samples "
                   f"({need * bank.T:g} s) of excitation to rise and settle: move the actuator "
                   "(a step or a sine) and record again"))
    return out


def result_dict(scenario: Scenario | None, bank: Bank, data: StudyData,
                recording: str | None, wall_s: float, fault_start_s: float | None = None) -> dict:
    """The ``result.json`` content of one study (SI, with the paper's units beside).

    ``fault_start_s`` is for a recording (no scenario): when the fault is known to have begun
    (from the test log), so that detection and isolation delays and false alarms are reported
    against it as for a study."""
    ev = data.evaluation
    dm = bank.dmatrix()
    idx, nominal, faults = _parameter_columns(bank)
    states = bank.manifest["states"]
    window = min(FINAL_WINDOW_S, (data.t[-1] - data.t[0]) / 5) if len(data.t) > 1 else 0.0
    final = _final_mean(data.estimates[:, :, idx], data.t, window)       # (n_est, n_p)
    last = data.estimates[-1][:, idx]
    estimates = {e: {faults[j]: float(final[ei, j]) for j in range(len(idx))}
                 for ei, e in enumerate(bank.names)}
    estimates_display = {e: {faults[j]: {"value": _display(states[idx[j]], final[ei, j]),
                                          "unit": states[idx[j]]["display_unit"]}
                             for j in range(len(idx))} for ei, e in enumerate(bank.names)}
    fault_start = scenario.fault_start_s if scenario else fault_start_s
    diagnosis, reason, drops, consistency = verdict(bank, data, fault_start)
    rel = (lambda x: None if x is None or fault_start is None else x - fault_start)
    out = {
        "scenario": scenario.name if scenario else None,
        "model": bank.manifest["model"],
        "constants_file": bank.manifest.get("constants_file"),
        "model_file": bank.manifest.get("model_file"),
        "sample_period": bank.manifest.get("sample_period"),   # a period variant's (T, method)
        "expected": scenario.expected() if scenario else None,
        "diagnosis": diagnosis,
        "diagnosis_reason": reason,
        "evidence": data_evidence(bank, data, fault_start),
        "flag_diagnosis": flag_diagnosis(ev),
        "single_fault_diagnosis": ev.diagnosis,
        "diagnoses": _diagnoses(scenario, ev, fault_start),
        "correct": (diagnosis == scenario.expected()) if scenario else None,
        "signature": dm.signature_dict(ev.signature),
        "signature_text": dm.format_row(ev.signature),
        "final_flags": dm.signature_dict(ev.final_flags),
        "exact_match": ev.exact,
        "fault_start_s": fault_start,
        "detection_time_s": rel(ev.first_flag_at) if fault_start is not None and ev.first_flag_at is not None and ev.first_flag_at >= fault_start else None,
        "isolation_time_s": rel(ev.settled_at) if fault_start is not None and ev.settled_at is not None and ev.settled_at >= fault_start else None,
        "first_flag_at_s": ev.first_flag_at,
        "diagnosis_settled_at_s": ev.settled_at,
        "first_alarm": ev.first_alarm,
        "first_alarm_at_s": ev.first_alarm_at,
        "false_alarm": bool(ev.first_flag_at is not None and (fault_start is None or ev.first_flag_at < fault_start)),
        "timeline": [{"t_s": tt, "candidate": c} for tt, c in
                     (ev.sequence["timeline"] if ev.sequence else ev.timeline)],
        "estimates": estimates,
        "estimates_last_sample": {e: {faults[j]: float(last[ei, j]) for j in range(len(idx))}
                                  for ei, e in enumerate(bank.names)},
        "estimates_display": estimates_display,
        "final_window_s": window,
        "nominal": {faults[j]: float(nominal[j]) for j in range(len(idx))},
        "thresholds_rel": {faults[j]: bank.config.residuals.threshold[states[idx[j]]["name"]]
                           for j in range(len(idx))},
        "thresholds_rel_per_estimator": {
            faults[j]: {e: (float(v) if np.isfinite(v) else None)       # None: no flag
                        for e, v in zip(bank.names, bank.threshold_matrix()[j])}
            for j in range(len(idx))},
        "filter_health": {e: {"status": int(data.status[ei]),
                              "diverged": bool(data.status[ei]),
                              "diverged_at_s": float(data.diverged_k[ei] * bank.T) if data.status[ei] else None,
                              "reason": _status_text(int(data.status[ei]), bank.manifest),
                              "live": bool(ev.valid[-1, ei]) if len(ev.valid) else True,
                              "ever_diverged": e in ev.invalid_estimators,
                              "recoveries": _recoveries(data, ei),
                              "recovered_at_s": _recovered_at(data, ei),
                              "missing_samples": {m: int(data.missing[ei, j])
                                                  for j, m in enumerate(bank.measurement_names)}}
                          for ei, e in enumerate(bank.names)},
        "invalid_estimators": ev.invalid_estimators,
        "sensor_channels": drops,
        "excitation": {"unexcited_fraction": data.excitation.fraction_unexcited()
                       if data.excitation else None,
                       "held": held_since(bank, data) is not None,
                       "held_since_s": held_since(bank, data),
                       "excited_samples_after_warmup": data.excitation.excited_after_warmup
                       if data.excitation else None,
                       "note": "flags keep their values where the inputs do not excite the "
                               "plant"},
        "innovations": {e: consistency[i] for i, e in enumerate(bank.names)},
        "plant": data.plant,
        "recording": recording,
        "samples": data.n_samples,
        "stored_every": data.decimate,
        "config": bank.config.source,
        "wall_time_s": round(wall_s, 4),
    }
    if data.truth is not None:
        names = data.truth_names
        truth_final = {}          # parameters the truth simulates (a nuisance one may not be)
        for j, f in enumerate(faults):
            if states[idx[j]]["name"] in names:
                truth_final[f] = float(data.truth[-1, names.index(states[idx[j]]["name"])])
        out["truth"] = truth_final
        out["truth_display"] = {f: {"value": _display(states[idx[j]], truth_final[f]),
                                    "unit": states[idx[j]]["display_unit"]}
                                for j, f in enumerate(faults) if f in truth_final}
        out["estimate_error_rel"] = {e: {f: estimates[e][f] / truth_final[f] - 1
                                         for f in truth_final} for e in bank.names}
    return out


def _recoveries(data: StudyData, e: int) -> int:
    """Times estimator ``e`` re-initialised itself after diverging (from its stored estimates:
    a finite row after NaN rows)."""
    ok = np.isfinite(data.estimates[:, e, 0]) if data.estimates.size else np.zeros(0, bool)
    return int(np.count_nonzero(ok[1:] & ~ok[:-1])) if len(ok) > 1 else 0


def _recovered_at(data: StudyData, e: int) -> float | None:
    """When estimator ``e`` last re-initialised itself (its first stored row after NaN rows)."""
    ok = np.isfinite(data.estimates[:, e, 0]) if data.estimates.size else np.zeros(0, bool)
    back = np.flatnonzero(ok[1:] & ~ok[:-1]) + 1 if len(ok) > 1 else np.zeros(0, int)
    return float(data.t[back[-1]]) if back.size else None


def _status_text(status: int, manifest: dict) -> str | None:
    if not status:
        return None
    return ", ".join(name.replace("_", " ") for name, bit in manifest["status_bits"].items()
                     if status & bit)


def run_study(scenario: Scenario, out: str | Path, config: BankConfig | str | None = None,
              figures: bool = True, recording: bool = True, bank: Bank | None = None,
              html: bool = True) -> dict:
    """Run one scenario; write ``result.json``, the recording, the figures and ``report.html``
    (the interactive report, :mod:`runtime.report.html`) to ``out``.

    The folder is built beside ``out`` and published when complete (see
    :func:`runtime.io.atomic.staged_directory`): a study killed at any moment leaves either the
    complete previous outputs, the complete new ones, or none.  ``result.json`` names the final
    paths (``recording``, ``figures``, ``report_html``).
    """
    t0 = time.perf_counter()
    out = Path(out)
    bank = bank or Bank(scenario.model, config)
    truth = Truth(bank.truth_ref)
    with staged_directory(out) as stage:
        rec_path = stage / "recording.csv" if recording else None
        data = simulate(scenario, bank, truth, rec_path, keep_channels=html)
        res = result_dict(scenario, bank, data, str(out / "recording.csv") if recording else None,
                          time.perf_counter() - t0)
        if figures:
            from ..report.figures import study_figures
            res["figures"] = [str(out / p.name) for p in study_figures(scenario.name, bank, data, stage)]
        _write_html(res, scenario.name, bank, data, stage, out, html)
        res["wall_time_s"] = round(time.perf_counter() - t0, 4)
        write_json(stage / "result.json", res)
    return res


def _write_html(res: dict, name: str, bank: Bank, data: StudyData, stage: Path, out: Path,
                html: bool) -> None:
    """Write ``report.html`` into the staging folder and name it in the result (None: not
    written)."""
    res["report_html"] = str(out / "report.html") if html else None
    if html:
        from ..report.html import write_report
        write_report(stage / "report.html", name, bank, data, res)


def diagnose_recording(path, model: str = "eha", config=None, column_map: dict | None = None,
                       fault_start_s: float | None = None, bank: Bank | None = None):
    """Diagnose a recording in memory: read, validate and replay it through the bank.

    Parameters
    ----------
    path : str, Path or pandas.DataFrame
        The recording (:func:`runtime.io.recording.read_recording`: any of its formats, or a
        DataFrame with the time as its index or a column).
    model, config
        The bank (a model name or generated folder, and its configuration).
    column_map : dict, optional
        signal -> {column, unit} (:mod:`runtime.io.columns`).
    fault_start_s : float, optional
        When the fault is known to have begun (s, on the recording's time axis).
    bank : Bank, optional
        A loaded bank to use instead of ``model`` and ``config``.

    Returns
    -------
    bank : Bank
    rec : Recording
    data : StudyData
    res : dict
        The ``result.json`` content (without ``figures``).

    Raises
    ------
    RecordingError
        The recording cannot be read or validated.
    ConfigError
        ``fault_start_s`` lies outside the recording.
    """
    t0 = time.perf_counter()
    bank = bank or Bank(model, config)
    units = {q["name"]: q["unit"] for q in bank.manifest["inputs"] + bank.manifest["measurements"]}
    signals = {name: units[name] for name in bank.input_names + bank.measurement_names}
    rec = read_recording(path, signals, bank.T, column_map,
                         max_gap_s=bank.config.residuals.dropout_s)
    if fault_start_s is not None and not (rec.t[0] <= fault_start_s <= rec.t[-1]):
        raise ConfigError(f"--fault-start {fault_start_s:g} s is outside the recording "
                          f"({rec.t[0]:g} to {rec.t[-1]:g} s): give the fault's start on the "
                          "recording's time axis")
    sd = replay(bank, rec.t, rec.data, rec.ratio)
    res = result_dict(None, bank, sd, rec.path, time.perf_counter() - t0, fault_start_s)
    res["scenario"] = recording_name(path)
    res["ignored_columns"] = list(rec.ignored)
    res["recording_info"] = rec.info()
    return bank, rec, sd, res


def recording_name(path) -> str:
    """A recording's name in results and figures: the file's stem, ``recording`` for a
    DataFrame."""
    return Path(path).stem if isinstance(path, (str, Path)) else "recording"


def run_recording(path, out: str | Path, model: str = "eha", config=None,
                  figures: bool = True, column_map: dict | None = None,
                  fault_start_s: float | None = None, html: bool = True) -> dict:
    """Diagnose a recording; write ``result.json``, figures and ``report.html`` to ``out``.

    ``path`` is a file in any format :func:`runtime.io.recording.read_recording` reads, or a
    pandas DataFrame.  ``column_map`` (signal -> {column, unit}, :mod:`runtime.io.columns`)
    names the columns and units of a test stand's file; the sample period may be any integer
    multiple of the model's T.  ``fault_start_s``: when the fault is known to have begun
    (seconds on the recording's time axis); the delays and false alarms are then reported
    against it.
    """
    if figures:
        from ..report.figures import preload
        preload()
    bank, _, sd, res = diagnose_recording(path, model, config, column_map, fault_start_s)
    out = Path(out)
    name = recording_name(path)
    with staged_directory(out) as stage:
        if figures:
            from ..report.figures import study_figures
            res["figures"] = [str(out / p.name) for p in study_figures(name, bank, sd, stage)]
        _write_html(res, name, bank, sd, stage, out, html)
        write_json(stage / "result.json", res)
    return res
