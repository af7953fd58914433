"""The ``ehafdd`` command line (also ``python -m runtime``): the parser and every handler.

Exit codes: 0 ok, 1 failed or stale, 2 usage or bad input.  Nothing runs at import time.  The
model-side verbs (``generate``, ``observability``) are handed to modelgen's own CLI functions;
everything else is the runtime's.  Handlers live here, not in the numerics modules, so that no
numerics module needs to import another one back.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from .errors import (ConfigError, EhafddError, RecordingError, ScenarioError,
                     UnknownModelError)

USAGE_ERRORS = (ScenarioError, ConfigError, RecordingError, UnknownModelError)
CONSTANTS_HELP = ("constants file written by `ehafdd calibrate` (DIR/constants.toml): run the "
                  "bank generated with those constants (compiled into the cache)")


def _calibrate(args) -> int:
    """Read the recordings (runtime), fit (modelgen), write and print."""
    from modelgen.analysis.calibration import Data, calibrate
    from modelgen.report.calibration import write_outputs
    from modelgen.cli_calibrate import resolve_spec
    from .calibrate_cmd import check_paths, print_calibration, read_arrays
    spec = resolve_spec(args.model)
    fit = [x.strip() for x in args.fit.split(",") if x.strip()] if args.fit else None
    paths, val_paths = check_paths(args.recordings, args.validate)
    names = ([q.name for q in spec.inputs], [m.name for m in spec.measurements], spec.T)
    recs = [read_arrays(p, *names) for p in paths]
    vals = [read_arrays(p, *names) for p in val_paths]
    as_data = (lambda r: Data(r["name"], r["t"], r["u"], r["y"], r["sha256"]))  # noqa: E731
    res = calibrate(spec, [as_data(r) for r in recs], fit, [as_data(r) for r in vals])
    files = [{"path": r["path"], "sha256": r["sha256"], "role": role,
              "duration_s": r["duration_s"]}
             for role, rs in (("fit", recs), ("validation", vals)) for r in rs]
    return print_calibration(res, write_outputs(res, args.out, files,
                                                figures=not args.no_figures))


def _calibration_bench(quick: bool):
    """Calibration rows of ``ehafdd bench``: the runtime records, modelgen calibrates."""
    from modelgen.analysis.calibration_bench import time_calibration
    from modelgen.models import get_model
    from .bench_calibration import bench_recordings, format_rows, plant_text
    rows = []
    # the default model on the plant's constants; the second-order valve's model on the whole
    # plant (its valve and Coulomb friction too), as docs/calibration.md calibrates them
    for model, whole in (("eha", False), ("eha_valve2", True)):
        for k, (t, u, y) in enumerate(bench_recordings(quick, whole)):
            row = time_calibration(get_model(model), t, u, y)
            row.update(model=model, plant=plant_text(whole), header=k == 0)
            rows.append(row)
    return "calibration", rows, format_rows(rows)


def _constants_folder(args, model: str, precision: str = "double") -> str:
    """With ``--constants``: the calibrated variant's folder (emitted by modelgen into the
    cache), which the runtime loads like a generated/ model; else ``model`` unchanged."""
    if not getattr(args, "constants", None):
        return model
    from modelgen.errors import ModelSpecError
    from modelgen.variant import variant_folder
    from .calibrate_cmd import accepted
    if accepted(args.constants) is False:
        raise ModelSpecError(f"--constants: {args.constants} was not accepted by `ehafdd "
                             "calibrate` (see the warnings in its report.md); recalibrate on a "
                             "fault-free recording")
    if model.endswith("_f32"):
        model, precision = model[:-4], "float"
    return str(variant_folder(model, args.constants, precision))


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ehafdd", description="EKF-bank fault detection and "
                                 "isolation for electro-hydraulic actuators")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    g = sub.add_parser("generate", help="generate the C sources of the models into generated/")
    g.add_argument("--model", action="append", help="model name or path to a .py model file "
                   "(repeatable; default: every shipped model)")
    g.add_argument("--out", help="output folder (default: the package's generated/)")
    g.add_argument("--check", action="store_true", help="compare with generated/ byte for byte; "
                   "exit 1 naming each missing, stale or extra file")
    g.add_argument("--precision", choices=("double", "float"), help="only this precision: float "
                   "writes the single-precision builds generated/<model>_f32/ (default: both, "
                   "as shipped)")

    o = sub.add_parser("observability", help="observability, identifiability and isolability report")
    o.add_argument("--model", default="eha", help="model name or .py file (default eha)")
    o.add_argument("--json", help="write the report as JSON to this path")
    o.add_argument("--md", help="write the report as Markdown to this path (PNG beside it)")
    o.add_argument("--config", help="bank configuration TOML for the EKF runs (default: the "
                   "model's declared tuning)")
    o.add_argument("--constants", help=CONSTANTS_HELP)

    s = sub.add_parser("study", help="run one fault study from a scenario file")
    s.add_argument("scenario", help="scenario TOML file")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--config", help="bank configuration TOML (default: the model's declared tuning)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    s.add_argument("--no-recording", action="store_true", help="skip writing the CSV recording")
    s.add_argument("--model", help="the bank to run (default: the scenario's model)")
    s.add_argument("--precision", choices=("double", "float"), default="double",
                   help="float runs the single-precision build <model>_f32")
    s.add_argument("--constants", help=CONSTANTS_HELP)

    p = sub.add_parser("paper", help="reproduce the paper's five cases (fault-free and four "
                       "faults) and its D-matrix")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--model", default="eha", help="bank to run (default eha)")
    p.add_argument("--precision", choices=("double", "float"), default="double",
                   help="float runs the single-precision build <model>_f32")
    p.add_argument("--config", help="bank configuration TOML")
    p.add_argument("--cases", help="folder with paper.toml and the paper's scenario files "
                   "(default: examples/paper of the source, or the installed copy)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--constants", help=CONSTANTS_HELP)

    d = sub.add_parser("diagnose", help="run the bank on a recorded CSV (t, inputs, measurements)")
    d.add_argument("recording", help="CSV file, sampled at the model's T or an integer multiple "
                   "of it (docs/plants-and-recordings.md)")
    d.add_argument("--columns", metavar="MAP.toml", help="column map: signal = { column = "
                   "\"lvdt_mm\", unit = \"mm\" } per signal (t, inputs, measurements)")
    d.add_argument("--column", action="append", metavar="SIGNAL=COLUMN[:UNIT]",
                   help="map one signal (repeatable; replaces that signal's entry of "
                   "--columns), e.g. x=lvdt_mm:mm or pm=:bar")
    d.add_argument("--out", required=True, help="output folder")
    d.add_argument("--model", default="eha", help="bank to run (default eha); the recording's "
                   "columns must be its inputs and measurements")
    d.add_argument("--config", help="bank configuration TOML")
    d.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    d.add_argument("--constants", help=CONSTANTS_HELP)
    d.add_argument("--fault-start", type=float, metavar="S",
                   help="when the fault is known to have begun (s, on the recording's time "
                   "axis, e.g. from the test log): detection and isolation delays and false "
                   "alarms are reported against it")

    k = sub.add_parser("calibrate", help="fit the model's calibratable constants to fault-free "
                       "recordings; write constants.toml for --constants")
    k.add_argument("recordings", nargs="+", metavar="RECORDING.csv",
                   help="fault-free recordings (t and the model's inputs and measurements)")
    k.add_argument("--model", default="eha", help="model name or .py file (default eha)")
    k.add_argument("--out", required=True, help="output folder")
    k.add_argument("--fit", help="comma-separated constants to fit (default: every calibratable "
                   "constant the recordings identify)")
    k.add_argument("--validate", action="append", metavar="RECORDING.csv",
                   help="a recording to validate on (repeatable; not used in the fit)")
    k.add_argument("--no-figures", action="store_true", help="skip the PNG figure")

    b = sub.add_parser("bench", help="time the generated bank and the full pipeline against peers")
    b.add_argument("--json", help="write the measurements as JSON to this path")
    b.add_argument("--quick", action="store_true", help="fewer steps and repeats (a smoke run)")
    b.add_argument("--campaign", action="store_true",
                   help="also run the 1,000-run campaign on one worker, the local pool and a "
                        "local Dask cluster (minutes; with --quick the 40-run campaign)")
    b.add_argument("--fleet", action="store_true", help="also time the fleet campaign "
                   "(examples/campaign-fleet.toml: 20 per-unit calibrations and 2,440 runs; "
                   "minutes, off by default)")

    x = sub.add_parser("export", help="write the on-line FDD of a model as a C99 package")
    x.add_argument("--model", default="eha", help="model to export (default eha)")
    x.add_argument("--precision", choices=("double", "float"), default="double",
                   help="float exports the single-precision build <model>_f32")
    x.add_argument("--config", help="bank configuration TOML (default: the model's declared "
                   "tuning)")
    x.add_argument("--constants", help="calibrated constants (constants.toml of ehafdd calibrate)")
    x.add_argument("--source", help="a generated folder (manifest + C) to export instead")
    x.add_argument("--out", required=True, help="package folder")
    x.add_argument("--no-conformance", action="store_true", help="skip the conformance data")
    x.add_argument("--no-measure", action="store_true", help="skip the size and timing runs")

    c = sub.add_parser("campaign", help="Monte Carlo fault campaign with detection statistics")
    c.add_argument("config", help="campaign TOML file")
    c.add_argument("--out", required=True, help="output folder (rerun with the same folder to resume)")
    where = c.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_positive_int, help="local worker processes (default: "
                       "CPU count)")
    where.add_argument("--scheduler", help="address of a Dask distributed scheduler")
    c.add_argument("--constants", help=CONSTANTS_HELP)
    c.add_argument("--model", help="run this bank instead of the file's model (e.g. a changed "
                   "model beside the paper's, on the same drawn runs)")
    c.add_argument("--no-calibration", action="store_true", help="ignore the file's "
                   "[calibration]: the fleet's units run the model's nominal bank (what "
                   "calibration buys, side by side)")
    c.add_argument("--bank", help="bank configuration TOML instead of the file's `bank` (e.g. "
                   "examples/banks/eha_flow-drift.toml with --model eha_flow: the drift-tolerant "
                   "thresholds beside the paper's, on the same drawn runs)")
    return ap


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


# -- handlers -------------------------------------------------------------------------------------

def _summary_line(res: dict) -> str:
    det = res.get("detection_time_s")
    iso = res.get("isolation_time_s")
    ms = (lambda v: "-" if v is None else f"{v * 1e3:.1f} ms")
    line = (f"{res['scenario']}: diagnosis {res['diagnosis']} ({res['signature_text']}), "
            f"detected {ms(det)}, isolated {ms(iso)} after the fault")
    seq = res.get("diagnoses") or []
    if len(seq) > 1:                          # faults in sequence: each, in order
        line += "\n  in order: " + ", ".join(
            f"{d['fault']} from {d['start_s']:.3f} s"
            + (f" ({ms(d['isolation_time_s'])} after its fault)"
               if d.get("isolation_time_s") is not None else "")
            + (f", cleared at {d['cleared_at_s']:.3f} s" if d["cleared_at_s"] is not None else "")
            for d in seq)
    return line


def _warn_evidence(command: str, res: dict) -> None:
    """Warn on the console when the data were too short for a diagnosis to mean anything."""
    ev = res.get("evidence") or {}
    if ev and not ev["sufficient"]:
        print(f"ehafdd {command}: warning: too little data, diagnosis {res['diagnosis']}: "
              f"{ev['reason']}", file=sys.stderr)


def cmd_study(args) -> int:
    """``ehafdd study``: one seeded fault study of a scenario file; prints the summary line."""
    from .engine.bank import precision_model
    from .io.scenario import load_scenario
    from .studies.study import run_study
    scenario = load_scenario(args.scenario)
    model = precision_model(args.model or scenario.model, args.precision)
    if model != scenario.model:          # --model / --precision override the scenario's model
        scenario = dataclasses.replace(scenario, model=model)
    bank = None
    if args.constants:                   # the calibrated variant's folder, from modelgen
        from .engine.bank import Bank
        bank = Bank(_constants_folder(args, model), args.config)
    res = run_study(scenario, args.out, args.config, figures=not args.no_figures,
                    recording=not args.no_recording, bank=bank)
    _warn_evidence("study", res)
    print(_summary_line(res))
    print(f"wrote {Path(args.out) / 'result.json'}")
    return 0


def cmd_diagnose(args) -> int:
    """``ehafdd diagnose``: replay a recording through the bank; warns on unused columns, a slow
    rate and gaps."""
    from .io.columns import column_map_from_options
    from .studies.study import run_recording
    cmap = column_map_from_options(args.columns, args.column)
    res = run_recording(args.recording, args.out, _constants_folder(args, args.model),
                        args.config, figures=not args.no_figures, column_map=cmap,
                        fault_start_s=args.fault_start)
    if res["ignored_columns"]:
        print(f"ehafdd diagnose: warning: columns {', '.join(res['ignored_columns'])} are not "
              f"used by model {res['model']!r} (recorded for another model? pass --model, or "
              "map them with --columns / --column)", file=sys.stderr)
    info = res["recording_info"]
    if info["model_steps_per_sample"] > 1:
        print(f"ehafdd diagnose: recording sampled at {info['rate_hz']:.6g} Hz: the bank predicts "
              f"{info['model_steps_per_sample']} model steps per sample", file=sys.stderr)
    for g in info["gaps"]:
        print(f"ehafdd diagnose: warning: line {g['line']}: {g['missing_samples']} samples missing "
              f"after t = {g['t_s']:.6g} s (filled as missing samples)", file=sys.stderr)
    _warn_evidence("diagnose", res)
    if args.fault_start is None:
        print(f"{res['scenario']}: diagnosis {res['diagnosis']} ({res['signature_text']})")
    else:
        print(_summary_line(res) + (" (false alarm: flagged before it)"
                                    if res["false_alarm"] else ""))
    print(f"wrote {Path(args.out) / 'result.json'}")
    return 0


def cmd_paper(args) -> int:
    """``ehafdd paper``: the paper's cases and its Table 2; exit 1 when a case does not match the
    paper."""
    from .engine.bank import precision_model
    from .studies.paper import run_paper
    model = _constants_folder(args, precision_model(args.model, args.precision))
    table = run_paper(args.out, model=model,
                      config=args.config, figures=not args.no_figures, cases=args.cases)
    print(table["markdown_table"])
    print(f"wrote {Path(args.out) / 'dmatrix.md'} and {Path(args.out) / 'dmatrix.json'}")
    return 0 if table["all_match"] else 1


def cmd_campaign(args) -> int:
    """``ehafdd campaign``: a campaign file's seeded runs (``--model``, ``--bank``,
    ``--no-calibration`` override the file)."""
    from .io.campaign_file import load_campaign
    from .io.detector_config import TEST_TITLES
    from .studies.campaign import run_campaign
    camp = load_campaign(args.config)
    if args.model or args.no_calibration or args.bank:
        import dataclasses
        from .io.campaign_file import plan_runs
        if args.bank and not Path(args.bank).is_file():
            raise ConfigError(f"--bank: {args.bank} is not a file; pass a bank configuration "
                              "TOML (e.g. examples/banks/eha_flow-drift.toml)")
        camp = dataclasses.replace(camp, model=args.model or camp.model,
                                   bank=str(Path(args.bank)) if args.bank else camp.bank,
                                   calibration=None if args.no_calibration else camp.calibration)
        plan_runs(camp)                        # every drawn scenario valid for this bank too
    folder = _constants_folder(args, camp.model) if args.constants else None
    if camp.calibration is not None and args.constants:
        raise ConfigError("--constants: this campaign calibrates each unit of its fleet "
                          "([calibration]); drop --constants or the [calibration] table")
    unit_folders, calibrations = (_calibrate_units(camp, args.out)
                                  if camp.calibration is not None else (None, None))
    try:
        s = run_campaign(camp, args.out, workers=args.workers, scheduler=args.scheduler,
                         bank_folder=folder, unit_folders=unit_folders,
                         calibrations=calibrations)
    except ImportError as exc:
        print(f"ehafdd campaign: error: --scheduler needs dask.distributed ({exc}); "
              "install it with: pip install 'dask[distributed]'", file=sys.stderr)
        return 2
    except OSError as exc:
        if args.scheduler:
            print(f"ehafdd campaign: error: cannot reach the Dask scheduler at "
                  f"{args.scheduler!r}: {exc}", file=sys.stderr)
            return 2
        raise
    except Exception as exc:  # noqa: BLE001 -- a remote failure arrives as the cluster's own type
        if not args.scheduler or isinstance(exc, USAGE_ERRORS):
            raise
        print(f"ehafdd campaign: error: the Dask cluster at {args.scheduler!r} failed: "
              f"{type(exc).__name__}: {exc}. The scheduler and every worker must import ehafdd "
              "(install it there, or put the checkout on PYTHONPATH); runs already recorded in "
              f"{args.out} are kept, rerun to resume", file=sys.stderr)
        return 1
    ri = s["run_info"]
    print(f"{s['campaign']}: {s['runs']['total']} runs ({ri['runs_run']} run now, "
          f"{ri['runs_resumed']} already done) in {ri['wall_time_s']:.1f} s on "
          f"{ri['executor']} x {ri['workers']}")
    for name, tests in s["verdict"].items():
        for t in ("threshold", "combined"):
            v = tests[t]
            iso = "-" if v["correct_isolation"] is None else f"{100 * v['correct_isolation']:.1f} %"
            fa = (f"{v['false_alarms']} false alarm(s) in {v['fault_free_hours']} h"
                  if v["false_alarms"] is not None else "false alarms unknown (no fault-free "
                  "time)")
            print(f"  {name:>8} {TEST_TITLES[t]:>16}: correct isolation {iso}, {fa}")
    reasons = sorted({v["reason"] for tests in s["verdict"].values() for v in tests.values()
                      if v.get("reason")})
    for r in reasons:
        print(f"ehafdd campaign: note: {r}", file=sys.stderr)
    out = Path(args.out)
    print(f"wrote {out / 'summary.json'}, {out / 'summary.md'}, {out / 'bank-designed.toml'} "
          f"and {len(s['roc_png'])} ROC PNGs")
    return 0


def cmd_bench(args) -> int:
    """``ehafdd bench [--json PATH] [--quick] [--campaign]``: exit 0, or 1 when a method
    disagrees (or the campaign summaries differ between executors)."""
    from .bench import format_report, run_bench
    from .io.atomic import write_json
    res = run_bench(quick=args.quick, campaign=getattr(args, "campaign", False),
                    fleet=getattr(args, "fleet", False))
    print(format_report(res))
    key, rows, text = _calibration_bench(args.quick)
    res[key] = rows
    print(text)
    if args.json:
        write_json(args.json, res)
        print(f"wrote {args.json}")
    return 0 if res["all_agree"] else 1


def _calibrate_units(camp, out) -> tuple[dict, dict]:
    """Calibrate every unit of a fleet on its own fault-free recording (the runtime simulates
    and reads it, modelgen fits it); reuse what ``out`` already holds for an unchanged unit.

    Returns ``(unit -> calibrated bank folder, unit -> what the calibration found)``; a unit
    whose calibration is not accepted runs the model's nominal bank, and says so.
    """
    from modelgen.analysis.calibration import CalibrationRefused, Data, calibrate
    from modelgen.report.calibration import write_outputs
    from modelgen.cli_calibrate import resolve_spec
    from modelgen.variant import variant_folder
    from .calibrate_cmd import read_arrays
    from .contract.loader import load_manifest
    from .engine.bank import Bank
    from .engine.truth import Truth
    from .studies import fleet
    manifest = load_manifest(camp.model)
    spec = resolve_spec(camp.model)
    bank = Bank(camp.model)
    truth = Truth(manifest["truth"])
    names = ([q.name for q in spec.inputs], [m.name for m in spec.measurements], spec.T)
    folders, found = {}, {}
    for u in range(camp.units):
        rec = fleet.reusable(camp, u, manifest, out)
        if rec is None:
            d = fleet.unit_dir(out, u)
            path = fleet.unit_recording(camp, u, bank, truth, d / "recording.csv")
            r = read_arrays(str(path), *names)
            try:
                res = calibrate(spec, [Data(r["name"], r["t"], r["u"], r["y"], r["sha256"])])
            except CalibrationRefused as exc:
                rec = fleet.record_calibration(camp, u, manifest, out, d / "none", False, {},
                                               [str(exc)])
            else:
                files = write_outputs(res, d, [{"path": r["path"], "sha256": r["sha256"],
                                                "role": "fit", "duration_s": r["duration_s"]}],
                                      figures=False)
                fitted = {k: {"value": v["value"], "std": v["std"], "change_rel": v["change_rel"]}
                          for k, v in res.fitted.items()}
                rec = fleet.record_calibration(camp, u, manifest, out, Path(files["constants"]),
                                               not res.warnings, fitted, list(res.warnings))
            path.unlink(missing_ok=True)            # the recording is re-made on demand
        found[u] = {k: rec[k] for k in ("accepted", "fitted", "warnings")}
        if rec["accepted"]:
            folders[u] = str(variant_folder(camp.model, rec["constants"]))
        print(f"{camp.name}: unit {u}: calibration "
              + ("accepted" if rec["accepted"] else "NOT accepted (runs the nominal bank)"),
              file=sys.stderr)
    return folders, found


def cmd_export(args) -> int:
    """``ehafdd export``: the C99 FDD package of one model (``--constants``: of the calibrated
    variant)."""
    from .engine.bank import precision_model
    from .export import export_package
    source = args.source
    if args.constants:
        if args.source:
            raise ConfigError("--constants and --source: give one (--constants exports the "
                              "calibrated variant's generated folder)")
        source = _constants_folder(args, precision_model(args.model, args.precision))
    summary = export_package(args.out, args.model, args.precision, args.config,
                             source_dir=source, conformance=not args.no_conformance,
                             measure=not args.no_measure)
    n = len(summary["conformance"])
    print(f"wrote {args.out}: {summary['generated']} ({summary['precision']}), "
          f"{n} conformance recording(s); build with `make -C {args.out} && make -C {args.out} "
          "check`")
    return 0


def cmd_generate(args) -> int:
    """``ehafdd generate``: handed to :func:`modelgen.cli.generate` (write or ``--check``
    ``generated/``)."""
    from modelgen.cli import generate
    return generate(args.model, args.out, args.check, precision=args.precision)


def cmd_observability(args) -> int:
    """``ehafdd observability``: handed to :func:`modelgen.cli.observability` (a ``--config`` file
    is parsed here)."""
    from modelgen.cli import observability
    tuning = None
    if args.config:
        tuning = _tuning_for_modelgen(args.model, args.config)
    if args.constants:
        from modelgen.cli_calibrate import observability_with_constants
        return observability_with_constants(observability, args.model, args.constants,
                                            args.json, args.md, tuning=tuning)
    return observability(args.model, args.json, args.md, tuning=tuning)


def _tuning_for_modelgen(model: str, path: str) -> dict:
    """A user's bank configuration, validated by the runtime's parser, as modelgen's arrays."""
    from .contract.loader import load_manifest
    from .io.config import load_config
    cfg = load_config(load_manifest(model, verify=False), path)
    return cfg.as_arrays()


HANDLERS = {"generate": cmd_generate, "observability": cmd_observability, "study": cmd_study,
            "paper": cmd_paper, "diagnose": cmd_diagnose, "bench": cmd_bench,
            "campaign": cmd_campaign, "export": cmd_export, "calibrate": _calibrate}


def main(argv=None) -> int:
    """The ``ehafdd`` command line: parse ``argv`` and run the command's handler.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code: 0 ok, 1 failed or stale (a manifest or build error), 2 bad input (one line
        on stderr naming the file, field or line and the fix).
    """
    args = _parser().parse_args(argv)
    try:
        return HANDLERS[args.command](args)
    except BrokenPipeError:                  # output piped into e.g. `head`: not an error of ours
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except EhafddError as exc:              # every library error carries its exit code
        print(f"ehafdd {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
