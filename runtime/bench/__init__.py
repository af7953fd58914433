"""``ehafdd bench``: how fast the generated EKF bank and the full pipeline run, against peers.

One process, one data set: a noisy fault-free closed-loop run of the truth model
(``eha_truth``, command 0.5 + 0.5 sin(18 t) deg, seed 1).  On it this package times

* the generated bank in its C loop (``Bank.run`` over all N samples, no histories), and E1 alone;
* the floor: the same bank written by hand in C, specialised to the model's sparsity
  (``benchmarks/floor_eha.c`` of a source checkout: benchmark code, not product code), compiled
  with the runtime's own flags by :func:`runtime.contract.build.build_library`; the same two loads;
* the per-step peers, each over a shorter slice: one ctypes call of ``<m>_bank_run`` per sample
  (the call overhead), ``Bank.run`` per sample (the Python API), the generated step functions
  called through ``casadi.external`` (``casadi.Function`` per step), a plain numpy EKF and
  filterpy's ``ExtendedKalmanFilter``;
* the pipeline: the truth alone, a 10 s fault-free study in process (truth + bank + evaluation,
  :func:`runtime.studies.simulate.simulate`), ``ehafdd study`` end to end in a subprocess with
  and without the recording (warm compile cache), the peak RSS of a 100 s study, and ``ehafdd
  generate`` plus the compile of the EHA model from scratch.

Every method's estimates are compared with the generated bank's (scaled states relative to
``max(|z|, 1e-3)``, covariances on the scale of the standard deviations, as in
tests/codegen/test_reference_ekf.py); the command exits 1 when one disagrees.  Timings are medians
over repeats with their spread; the measured/target table marks what is met.  The numbers are
this machine's; the ratios, measured in the same run, are what carries between machines.

Units: "ns per sample" is the time to process one 10 us sample with the whole bank (E1, E2, E3);
rows marked E1 process one sample with E1 only.  A per-step peer's bank time is the sum of its
three estimators' times.

The package, by job: :mod:`.measure` (the settings, the data set, the timer, the agreement
with the generated bank), :mod:`.peers` (the floor, the numpy and filterpy EKFs, casadi),
:mod:`.loops` (the C loops and the per-step peers), :mod:`.pipeline` (the truth, the study in
process and end to end, its memory, regenerate + compile), :mod:`.result` (the JSON result and
its targets) and :mod:`.report` (the printed table); the rows beside them are
:mod:`.export` (the exported C step against the bank), :mod:`.campaign` (``--campaign``,
``--fleet``), :mod:`.recording` (``--recording``) and :mod:`.calibration` (the calibration
rows' recordings; modelgen times the fit).  :func:`run_bench` runs them in turn.  The peers
themselves are benchmark code outside the product (``benchmarks/eha_peers.py``,
``benchmarks/floor_eha.c``).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..engine.bank import Bank
from ..engine.truth import Truth
from ..errors import BuildError
from .loops import (_check_bank_run, time_bank_api_call, time_bank_floor_pairs, time_c_loops,
                    time_ctypes_call, time_per_estimator)
from .measure import FULL, MODEL, QUICK, Method, _progress, agreement, bench_data
from .peers import casadi_histories, casadi_run, casadi_steps, floor_bank, load_peers
from .pipeline import regenerate_compile, study_peak_rss, time_pipeline, time_study_cli, time_truth
from .report import format_report
from .result import _assemble

__all__ = ["run_bench", "format_report"]


def run_bench(quick: bool = False, campaign: bool = False, fleet: bool = False,
              hours: bool = False) -> dict:
    """Run every measurement; return the JSON-ready result (see the package docstring)."""
    cfg = QUICK if quick else FULL
    n, n_py = cfg["n"], cfg["n_py"]
    _progress("loading the bank and the truth (compiling if needed)")
    bank = Bank(MODEL)
    truth = Truth(bank.manifest["truth"])
    u, y = bench_data(n, bank, truth)
    notes: list[str] = []
    methods: dict[str, Method] = {}

    # reference runs of the generated bank: all N (decimated) and the per-step slice
    d_agree = max(1, n // 10_000)
    ref = bank.run(u, y, decimate=d_agree, keep_P=True)
    _check_bank_run(ref, f"{n} samples")
    ref_py = bank.run(u[:n_py], y[:n_py], decimate=1, keep_P=True)

    floor = None
    try:
        floor = floor_bank(bank)
    except (FileNotFoundError, ValueError, BuildError) as exc:
        notes.append(f"floor unavailable: {exc}")

    _progress(f"timing the C loops over {n} samples, {cfg['repeats']} repeats")
    methods.update(time_c_loops(bank, floor, u, y, cfg["repeats"]))
    if floor is not None:
        z, P, _, _ = floor.run(u, y, decimate=d_agree, keep_P=True)
        methods["floor"].agree = agreement(z, ref.z, P, ref.P, n)
        z1, P1, _, _ = floor.run(u, y, decimate=d_agree, keep_P=True, active=floor.active(["E1"]))
        methods["floor_e1"].agree = agreement(z1[:, 0], ref.z[:, 0], P1[:, 0], ref.P[:, 0], n)
        methods["floor"].note = methods["floor_e1"].note = "benchmarks/floor_eha.c"
    else:
        for key in ("floor", "floor_e1"):
            methods[key].reason = notes[-1]
    pairs = (time_bank_floor_pairs(bank, floor, u[:cfg["pair_n"]], y[:cfg["pair_n"]],
                                   cfg["pairs"]) if floor is not None else [])
    e1 = bank.run(u, y, decimate=d_agree, keep_P=True, estimators=["E1"])
    methods["bank_e1"].agree = agreement(e1.z[:, 0], ref.z[:, 0], e1.P[:, 0], ref.P[:, 0], n)

    _progress(f"timing the per-step peers over {n_py} samples, {cfg['py_repeats']} repeats")
    up, yp = u[:n_py], y[:n_py]
    m = time_ctypes_call(bank, up, yp, cfg["py_repeats"])
    if m.available:
        m.agree = agreement(m.final_z, ref_py.z[-1], over=n_py)
    methods[m.key] = m
    m, z_api = time_bank_api_call(bank, up, yp, cfg["py_repeats"])
    m.agree = agreement(z_api, ref_py.z, over=n_py)
    methods[m.key] = m

    try:
        fns, how = casadi_steps(bank)
        whole, one = time_per_estimator(
            "casadi", "casadi.Function (external) per step",
            lambda e, rows: casadi_run(fns[bank.names[e]], bank, e, up, yp),
            bank, up, yp, cfg["py_repeats"], ref_py.z, ref_py.P, finish=casadi_histories)
        whole.note = one.note = how
    except (ImportError, RuntimeError, FileNotFoundError) as exc:
        whole = Method("casadi", "casadi.Function (external) per step", "bank", reason=str(exc))
        one = Method("casadi_e1", "casadi.Function (external) per step", "E1", reason=str(exc))
    methods[whole.key], methods[one.key] = whole, one

    try:
        peers = load_peers()
        model = peers.EhaModel.from_manifest(bank.manifest)
        why_not = None
    except (FileNotFoundError, KeyError) as exc:
        why_not = f"numpy and filterpy peers unavailable: {exc}"
        notes.append(why_not)
    if why_not is None:
        whole, one = time_per_estimator(
            "numpy", "numpy EKF per step",
            lambda e, rows: peers.numpy_ekf(model, bank.config, e, rows, up, yp),
            bank, up, yp, cfg["py_repeats"], ref_py.z, ref_py.P)
    else:
        whole = Method("numpy", "numpy EKF per step", "bank", reason=why_not)
        one = Method("numpy_e1", "numpy EKF per step", "E1", reason=why_not)
    methods[whole.key], methods[one.key] = whole, one
    try:
        import filterpy  # noqa: F401
        if why_not is not None:
            raise ImportError(why_not)
        whole, one = time_per_estimator(
            "filterpy", "filterpy ExtendedKalmanFilter",
            lambda e, rows: peers.filterpy_ekf(model, bank.config, e, rows, up, yp),
            bank, up, yp, cfg["py_repeats"], ref_py.z, ref_py.P)
    except ImportError as exc:
        why = why_not or f"filterpy is not installed (pip install filterpy, or the test extra): {exc}"
        whole = Method("filterpy", "filterpy ExtendedKalmanFilter", "bank", reason=why)
        one = Method("filterpy_e1", "filterpy ExtendedKalmanFilter", "E1", reason=why)
    methods[whole.key], methods[one.key] = whole, one

    _progress(f"timing the pipeline: truth, {cfg['study_s']:g} s study in process")
    truth_ns = time_truth(truth, n, cfg["repeats"])
    pipeline = time_pipeline(bank, truth, cfg["study_s"], cfg["study_repeats"])

    with tempfile.TemporaryDirectory(prefix="ehafdd-bench-") as tmp_s:
        tmp = Path(tmp_s)
        _progress(f"ehafdd study end to end ({cfg['study_s']:g} s, warm cache)")
        cli = time_study_cli(cfg["study_s"], cfg["cli_repeats"], tmp)
        _progress(f"peak memory of a {cfg['memory_study_s']:g} s study")
        memory = study_peak_rss(cfg["memory_study_s"], tmp)
        _progress("regenerate and compile from scratch")
        regen = regenerate_compile(tmp)

    res = _assemble(cfg, quick, bank, methods, pipeline, truth_ns, cli, memory, regen, notes,
                    pairs)
    from .export import add_export_cost     # issue #16: the exported C step's cost
    _progress("the exported FDD step against the bank alone")
    res = add_export_cost(res, MODEL, quick)
    if fleet:
        from .campaign import add_fleet_row
        _progress("the fleet campaign: 20 calibrations, then its runs (minutes)")
        res = add_fleet_row(res, quick)
    if hours:
        from .campaign import add_hours_row
        _progress("the hours campaign: 2,200 fault-free runs of 5 s (minutes)")
        res = add_hours_row(res, quick)
    if campaign:
        from .campaign import add_campaign_row
        _progress("the campaign: one worker, the local pool, a local Dask cluster (minutes)")
        res = add_campaign_row(res, quick)
    return res
