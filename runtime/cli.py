"""The ``ehafdd`` command line (also ``python -m runtime``): the parser and every handler.

Exit codes: 0 ok, 1 failed or stale, 2 usage or bad input.  Nothing runs at import time.  Each
handler parses, calls a library function and prints; it holds no logic of its own.  Whatever a
command needs from the model side (a variant's folder, calibrate's fit, the verbs ``generate``,
``observability`` and ``tune``) it calls through :mod:`runtime.crossing`, the one module of the
runtime that imports modelgen.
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
                  "bank generated with those constants (compiled into the cache) -- and, unless "
                  "given, the model, bank configuration and sample period it was calibrated for")
PERIOD_HELP = ("run the bank generated for this sample period in seconds, e.g. 1e-4 for 10 kHz "
               "(a variant in the cache; discretisation chosen from the model's fastest "
               "dynamics, or S:rk4:N / S:euler:N); default the model's own T")


def _add_period_option(parser: argparse.ArgumentParser) -> None:
    """The one ``--sample-period S`` option of every command that builds or runs a bank."""
    parser.add_argument("--sample-period", metavar="S", help=PERIOD_HELP)


def _wants_variant(args) -> bool:
    """True when ``--constants`` or ``--sample-period`` asks for a variant of the model."""
    return bool(getattr(args, "constants", None) or getattr(args, "sample_period", None))


def _bank_ref(args, model: str) -> str:
    """The bank ``--model``, ``--constants`` and ``--sample-period`` select
    (:func:`runtime.crossing.bank_ref`)."""
    from .crossing import bank_ref
    return bank_ref(model, getattr(args, "constants", None),
                    sample_period=getattr(args, "sample_period", None))


def _precision_ref(args, model: str, precision: str) -> str:
    """:func:`_bank_ref` of ``model`` in ``precision`` (:func:`runtime.crossing.precision_ref`)."""
    from .crossing import precision_ref
    return precision_ref(model, precision, getattr(args, "constants", None),
                         getattr(args, "sample_period", None))


def _as_calibrated(args, config_option: str = "config", default_model: str | None = "eha"
                   ) -> None:
    """With ``--constants``: fill what the command line left out (``--model``, the bank
    configuration, ``--sample-period``) with what the constants were calibrated for
    (:func:`runtime.crossing.made_for`), saying so on stderr; a file among them that changed
    since the calibration is used and named.  Then a model still not named is
    ``default_model`` (None: the scenario's or the campaign file's)."""
    if not getattr(args, "constants", None):
        if args.model is None:
            args.model = default_model
        return
    from .crossing import made_for
    made = made_for(args.constants)
    took = []
    if getattr(args, "model", None) is None and made["model"]:
        args.model = made["model"]
        took.append(f"model {made['model']}")
    if getattr(args, config_option, None) is None and made["config"]:
        setattr(args, config_option, made["config"])
        took.append(f"bank configuration {made['config']}")
    if getattr(args, "sample_period", None) is None and made["sample_period"]:
        args.sample_period = made["sample_period"]
        took.append(f"sample period {made['sample_period']} s")
    if took:
        print(f"ehafdd {args.command}: --constants {args.constants}: as calibrated, "
              + ", ".join(took), file=sys.stderr)
    for path in made["changed"]:
        print(f"ehafdd {args.command}: warning: {path} changed (or is gone) since these constants "
              "were calibrated with it; recalibrate if the change matters", file=sys.stderr)
    if args.model is None:
        args.model = default_model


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
    o.add_argument("--model", help="model name or .py file (default: the one --constants was "
                   "calibrated for, else eha)")
    o.add_argument("--json", help="write the report as JSON to this path")
    o.add_argument("--md", help="write the report as Markdown to this path (PNG beside it)")
    o.add_argument("--config", help="bank configuration TOML for the EKF runs (default: the "
                   "model's declared tuning)")
    o.add_argument("--constants", help=CONSTANTS_HELP)
    o.add_argument("--scenario", help="scenario TOML: analyse its command, duration and [plant] "
                   "(as `study` reads it; its faults are not simulated) instead of the default "
                   "command 0.5 + 0.5 sin(18 t) in the truth's command unit for 0.5 s")
    o.add_argument("--simulate", default="all", metavar="N", type=_count_or_all,
                   help="check the robustness tolerances of the N constants the first-order "
                   "analysis finds weakest by simulation: fault-free runs of the compiled bank "
                   "with this configuration, the plant's constant moved until a flag rises "
                   "(default all; 0: the first-order figures only, faster)")

    t = sub.add_parser("tune", help="a first bank configuration from the observability report "
                       "and the faults to detect")
    t.add_argument("--model", default="eha", help="model name or .py file (default eha)")
    t.add_argument("--out", required=True, help="the bank configuration TOML to write")
    t.add_argument("--fault", default="", help="smallest relative change to detect per fault, "
                   "e.g. winding=0.6,friction=1.5 (default 0.5 each)")
    s = sub.add_parser("study", help="run one fault study from a scenario file")
    s.add_argument("scenario", help="scenario TOML file")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--config", help="bank configuration TOML (default: the model's declared tuning)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    s.add_argument("--no-recording", action="store_true", help="skip writing the CSV recording")
    s.add_argument("--no-html", action="store_true", help="skip report.html, the interactive report")
    s.add_argument("--model", help="the bank to run (default: the scenario's model)")
    s.add_argument("--precision", choices=("double", "float"), default="double",
                   help="float runs the single-precision build <model>_f32")
    s.add_argument("--constants", help=CONSTANTS_HELP)

    p = sub.add_parser("paper", help="reproduce the paper's five cases (fault-free and four "
                       "faults) and its D-matrix")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--model", help="bank to run (default: the one --constants was calibrated "
                   "for, else eha)")
    p.add_argument("--precision", choices=("double", "float"), default="double",
                   help="float runs the single-precision build <model>_f32")
    p.add_argument("--config", help="bank configuration TOML")
    p.add_argument("--cases", help="folder with paper.toml and the paper's scenario files "
                   "(default: examples/paper of the source, or the installed copy)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-html", action="store_true", help="skip each case's report.html")
    p.add_argument("--constants", help=CONSTANTS_HELP)

    d = sub.add_parser("diagnose", help="run the bank on a recording (t, inputs, measurements)")
    d.add_argument("recording", help="recording file, by extension .csv, .mat, .parquet, .h5/.hdf5, "
                   ".tdms or .mf4/.mdf (all but CSV need pip install 'ehafdd[formats]'), sampled "
                   "at the model's T or an integer multiple of it (docs/plants-and-recordings.md)")
    d.add_argument("--columns", metavar="MAP.toml", help="column map: signal = { column = "
                   "\"lvdt_mm\", unit = \"mm\" } per signal (t, inputs, measurements)")
    d.add_argument("--column", action="append", metavar="SIGNAL=COLUMN[:UNIT]",
                   help="map one signal (repeatable; replaces that signal's entry of "
                   "--columns), e.g. x=lvdt_mm:mm or pm=:bar")
    d.add_argument("--out", required=True, help="output folder")
    d.add_argument("--model", help="bank to run (default: the one --constants was calibrated "
                   "for, else eha); the recording's "
                   "columns must be its inputs and measurements")
    d.add_argument("--config", help="bank configuration TOML")
    d.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    d.add_argument("--no-html", action="store_true", help="skip report.html, the interactive report")
    d.add_argument("--constants", help=CONSTANTS_HELP)
    d.add_argument("--fault-start", type=float, metavar="S",
                   help="when the fault is known to have begun (s, on the recording's time "
                   "axis, e.g. from the test log): detection and isolation delays and false "
                   "alarms are reported against it")

    k = sub.add_parser("calibrate", help="fit the model's calibratable constants to fault-free "
                       "recordings; write constants.toml for --constants")
    k.add_argument("recordings", nargs="+", metavar="RECORDING",
                   help="fault-free recordings (t and the model's inputs and measurements; any "
                   "format diagnose reads)")
    k.add_argument("--model", default="eha", help="model name or .py file (default eha)")
    k.add_argument("--out", required=True, help="output folder")
    k.add_argument("--config", metavar="BANK.toml", help="the bank configuration these constants "
                   "are for: recorded in constants.toml, so that --constants alone runs it")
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
    b.add_argument("--recording", action="store_true", help="only time `ehafdd diagnose` of a "
                   "10 s recording at the model's rate in every format (CSV, MAT, Parquet, HDF5, "
                   "TDMS, MDF4) against the exported C replay tool on the same samples")
    b.add_argument("--fleet", action="store_true", help="also time the fleet campaign "
                   "(examples/campaign-fleet.toml: 20 per-unit calibrations and 2,440 runs; "
                   "minutes, off by default)")
    b.add_argument("--hours", action="store_true", help="also time the hours campaign "
                   "(examples/campaign-hours.toml with examples/banks/eha-long-runs.toml: 2,200 "
                   "fault-free runs of 5 s; minutes, off by default)")

    x = sub.add_parser("export", help="write the on-line FDD of a model as a C99 package")
    x.add_argument("--model", help="model to export (default: the one --constants was "
                   "calibrated for, else eha)")
    x.add_argument("--precision", choices=("double", "float"), default="double",
                   help="float exports the single-precision build <model>_f32")
    x.add_argument("--config", help="bank configuration TOML (default: the model's declared "
                   "tuning)")
    x.add_argument("--constants", help=CONSTANTS_HELP)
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
    ds = sub.add_parser("design", help="design a bank configuration for a campaign's plants and "
                        "drift: thresholds per flag from a fault-free draw, flags that cannot "
                        "see the campaign's faults switched off, validated on the campaign")
    ds.add_argument("campaign", help="campaign TOML file (its [plant], [plant.drift], commands "
                    "and fault groups are what the design is for)")
    ds.add_argument("--out", required=True, help="the bank configuration TOML to write")
    ds.add_argument("--model", help="design for this model instead of the campaign file's")
    ds.add_argument("--bank", help="base bank configuration (filters kept) instead of the "
                    "campaign file's `bank` or the model's declared tuning")
    ds.add_argument("--runs", type=_positive_int, help="runs of the fault-free draw (default: "
                    "the campaign's fault-free runs)")
    ds.add_argument("--workers", type=_positive_int, help="local worker processes (default: "
                    "CPU count)")
    ds.add_argument("--false-alarms-per-hour", type=float, metavar="R", help="the rate the "
                    "thresholds are designed for, shared by the flags (default: the campaign's "
                    "target_false_alarms_per_hour)")
    ds.add_argument("--work", help="folder of the design's campaigns (default: beside --out, "
                    "named after it); rerun to resume")
    ds.add_argument("--no-validation", action="store_true", help="do not run the campaign "
                    "itself with the designed file")
    ds.add_argument("--constants", help=CONSTANTS_HELP)
    ds.add_argument("--draw-duration", type=float, metavar="S", help="run length of the "
                    "fault-free draw, s (default the campaign's): design on the run length the "
                    "bank will monitor for")
    ds.add_argument("--nuisance", default="none", metavar="auto|none|C[,C...]",
                    help="estimate drifting constants as random walks (a model variant written "
                    "into the work folder): auto, those whose declared drift the base "
                    "configuration cannot tolerate; or the constants named (default none)")
    for command in (g, o, s, p, d, k, x, c, ds):
        _add_period_option(command)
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
    _as_calibrated(args, default_model=None)
    from .engine.bank import Bank
    from .io.scenario import load_scenario
    from .io.tomlio import read_toml
    from .studies.study import run_study
    named = args.model or read_toml(args.scenario, ScenarioError).get("model", "eha")
    if not isinstance(named, str):
        raise ScenarioError(f"{args.scenario}: model: expected a model name, got {named!r}")
    ref = _precision_ref(args, named, args.precision)
    # --model / --precision / --constants: the scenario is checked against the bank it runs
    scenario = load_scenario(args.scenario, model=None if ref == named else ref)
    bank = Bank(ref, args.config) if ref != scenario.model or _wants_variant(args) else None
    if bank is not None and scenario.model != ref:
        scenario = dataclasses.replace(scenario, model=ref)
    res = run_study(scenario, args.out, args.config, figures=not args.no_figures,
                    recording=not args.no_recording, bank=bank, html=not args.no_html)
    _warn_evidence("study", res)
    print(_summary_line(res))
    print(f"wrote {Path(args.out) / 'result.json'}")
    return 0


def cmd_diagnose(args) -> int:
    """``ehafdd diagnose``: replay a recording through the bank; warns on unused columns, a slow
    rate and gaps."""
    _as_calibrated(args)
    from .io.columns import column_map_from_options
    from .studies.study import run_recording
    cmap = column_map_from_options(args.columns, args.column)
    res = run_recording(args.recording, args.out, _bank_ref(args, args.model),
                        args.config, figures=not args.no_figures, column_map=cmap,
                        fault_start_s=args.fault_start, html=not args.no_html)
    if res["ignored_columns"]:
        print(f"ehafdd diagnose: warning: columns {', '.join(res['ignored_columns'])} are not "
              f"used by model {res['model']!r} (recorded for another model? pass --model, or "
              "map them with --columns / --column)", file=sys.stderr)
    info = res["recording_info"]
    if info["model_steps_per_sample"] > 1:
        print(f"ehafdd diagnose: recording sampled at {info['rate_hz']:.6g} Hz: the bank predicts "
              f"{info['model_steps_per_sample']} model steps per sample", file=sys.stderr)
    for g in info["gaps"]:
        at = f"line {g['line']}" if "line" in g else f"sample {g['sample']}"
        print(f"ehafdd diagnose: warning: {at}: {g['missing_samples']} samples missing "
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
    _as_calibrated(args)
    from .studies.paper import run_paper
    model = _precision_ref(args, args.model, args.precision)
    table = run_paper(args.out, model=model,
                      config=args.config, figures=not args.no_figures, cases=args.cases,
                      html=not args.no_html)
    print(table["markdown_table"])
    print(f"wrote {Path(args.out) / 'dmatrix.md'} and {Path(args.out) / 'dmatrix.json'}")
    return 0 if table["all_match"] else 1


def cmd_design(args) -> int:
    """``ehafdd design``: a bank configuration designed for a campaign's plants and drift."""
    _as_calibrated(args, "bank", default_model=None)
    import dataclasses
    from .io.campaign_file import load_campaign
    from .studies.design import design_bank
    model_ref = _bank_ref(args, args.model) if args.model else None
    camp = load_campaign(args.campaign, model=model_ref)
    if args.bank and not Path(args.bank).is_file():
        raise ConfigError(f"{args.bank} is not a file; pass a bank configuration TOML",
                          field="bank")
    if args.model or args.bank:
        camp = dataclasses.replace(camp, model=model_ref or camp.model,
                                   bank=str(Path(args.bank)) if args.bank else camp.bank)
    folder = (model_ref or _bank_ref(args, camp.model)) if _wants_variant(args) else None
    calibrate = None
    if camp.calibration is not None and args.constants:
        raise ConfigError("this campaign calibrates each unit of its fleet ([calibration]); "
                          "drop the constants or the [calibration] table", field="constants")
    if camp.calibration is not None:
        from .crossing import calibrate_fleet
        # the fit is of the model as the user named it (a model file, not its cache folder)
        calibrate = (lambda c, out: calibrate_fleet(  # noqa: E731
            c, out, args.sample_period, model=args.model))
    kwargs = dict(work=args.work, runs=args.runs, workers=args.workers,
                  validate=not args.no_validation, calibrate=calibrate, bank_folder=folder,
                  false_alarms_per_hour=args.false_alarms_per_hour,
                  draw_duration_s=args.draw_duration)
    if args.nuisance != "none":
        if args.constants or args.sample_period:
            raise ConfigError("--nuisance writes a model variant of its own; calibrate or "
                              "choose the period of that variant instead", field="nuisance")
        from .crossing import design_with_nuisance
        res = design_with_nuisance(camp, args.out, args.model or camp.model,
                                   None if args.nuisance == "auto" else
                                   [c.strip() for c in args.nuisance.split(",") if c.strip()],
                                   args.sample_period, **kwargs)
    else:
        res = design_bank(camp, args.out, **kwargs)
    nz = res.get("nuisance")
    if nz:
        for c, why in nz["why"].items():
            print(f"  {c}: estimated as a random walk ({why})")
        for c, why in (nz.get("not_estimated") or {}).items():
            print(f"  {c}: {why}")
        if nz["model_file"]:
            print(f"  the model variant: {nz['model_file']} (pass it as --model to campaign, "
                  "study, export)")
        else:
            print("  no constant needs it: the design is without nuisance random walks")
    ff = res["fault_free_draw"]
    print(f"{camp.name}: fault-free draw of {ff['runs']} runs of {ff['duration_s']:g} s "
          f"({ff['hours']:.3g} h, seed "
          f"{ff['seed']}); thresholds for {res['target_false_alarms_per_hour']:g} false "
          "alarm(s) per hour")
    for f in res["flags"]:
        print(f"  {f['column']:<5} {f['parameter']:>8} {f['estimator']}: "
              f"{'on ' if f['on'] else 'off'} {f['threshold']:<8g} peak {f['peak']:<8g} {f['why']}")
    for fault, v in res["smallest_isolable_change"].items():
        print(f"  {fault}: isolable from a change of {v:g} (first order)" if v is not None
              else f"  {fault}: not isolable with the flags left")
    for c, d in (res.get("drift_tolerance") or {}).items():
        if "skipped" in d:
            print(f"  drift of {c} (up to {100 * d['declared']:.3g} %): not checked, {d['skipped']}")
        elif d["tolerance"] is None:
            print(f"  drift of {c} (up to {100 * d['declared']:.3g} %): no flag rises up to "
                  f"{100 * d['tolerated_up_to']:.3g} % (simulated)")
        else:
            print(f"  drift of {c} (up to {100 * d['declared']:.3g} %): tolerated up to "
                  f"{100 * d['tolerance']:.3g} % ("
                  + (f"{d['flag']} rises first" if d.get("flag") else d.get("breaks", "breaks"))
                  + ", simulated)"
                  + (": WARNING, the declared drift goes past it and will raise false alarms"
                     if d["exceeds"] else ""))
    v = res["validation"]
    if v is not None:
        iso = ", ".join(f"{c} {100 * p:.1f} %" for c, p in v["isolation"].items())
        print(f"validation on {camp.name}: isolation {iso}; {v['false_alarms']} false alarm(s) "
              f"in {v['fault_free_hours']:.3g} h (95 % bound {v['upper95_per_hour']:.3g} per "
              "hour)")
        for c, w in (v.get("weak_classes") or {}).items():
            read = ", ".join(f"{n} {d}" for d, n in w["read"].items())
            print(f"  WARNING: {c} is isolated in {100 * w['isolation']:.1f} % of its runs "
                  f"(they read: {read}); the flags this file leaves cannot tell it")
    print(f"wrote {args.out} and {Path(res['work']) / 'design.json'}")
    return 0


def cmd_campaign(args) -> int:
    """``ehafdd campaign``: a campaign file's seeded runs (``--model``, ``--bank``,
    ``--no-calibration`` override the file)."""
    _as_calibrated(args, "bank", default_model=None)
    from .io.campaign_file import load_campaign
    from .io.detector_config import TEST_TITLES
    from .studies.campaign import run_campaign
    model_ref = _bank_ref(args, args.model) if args.model else None
    camp = load_campaign(args.config, model=model_ref)
    if args.model or args.no_calibration or args.bank:
        import dataclasses
        from .io.campaign_file import plan_runs
        if args.bank and not Path(args.bank).is_file():
            raise ConfigError(f"--bank: {args.bank} is not a file; pass a bank configuration "
                              "TOML (e.g. examples/banks/eha_flow-drift.toml)")
        camp = dataclasses.replace(camp, model=model_ref or camp.model,
                                   bank=str(Path(args.bank)) if args.bank else camp.bank,
                                   calibration=None if args.no_calibration else camp.calibration)
        plan_runs(camp)                        # every drawn scenario valid for this bank too
    folder = (model_ref or _bank_ref(args, camp.model)) if _wants_variant(args) else None
    if camp.calibration is not None and args.constants:
        raise ConfigError("--constants: this campaign calibrates each unit of its fleet "
                          "([calibration]); drop --constants or the [calibration] table")
    unit_folders = calibrations = None
    if camp.calibration is not None:
        from .crossing import calibrate_fleet
        unit_folders, calibrations = calibrate_fleet(camp, args.out, args.sample_period,
                                                     model=args.model)
        for u, f in calibrations.items():
            print(f"{camp.name}: unit {u}: calibration "
                  + ("accepted" if f["accepted"] else "NOT accepted (runs the nominal bank)"),
                  file=sys.stderr)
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
    cu = (s.get("fleet") or {}).get("calibrated_units")
    if cu:
        th = cu["threshold"]
        iso = "-" if th["correct_isolation"] is None else f"{100 * th['correct_isolation']:.1f} %"
        print(f"  calibration refused for unit(s) {', '.join(s['fleet']['refused_units'])} (they "
              f"run on the nominal constants); on the {cu['units']} others, "
              f"{TEST_TITLES['threshold'].strip()}: correct isolation {iso}, "
              f"{th['false_alarms']} false alarm(s) in {th['fault_free_hours']} h")
    reasons = sorted({v["reason"] for tests in s["verdict"].values() for v in tests.values()
                      if v.get("reason")})
    for r in reasons:
        print(f"ehafdd campaign: note: {r}", file=sys.stderr)
    out = Path(args.out)
    print(f"wrote {out / 'summary.json'}, {out / 'summary.md'}, {out / 'bank-designed.toml'} "
          f"and {len(s['roc_png'])} ROC PNGs")
    return 0


def cmd_bench(args) -> int:
    """``ehafdd bench [--json PATH] [--quick] [--campaign] [--recording]``: exit 0, or 1 when a
    method disagrees (or the campaign summaries differ between executors; with
    ``--recording``: when the formats' diagnoses differ)."""
    from .bench import format_report, run_bench
    from .io.atomic import write_json
    if getattr(args, "recording", False):
        from .bench.recording import bench_recording, format_recording, recording_targets
        res = bench_recording(quick=args.quick)
        res["targets"] = recording_targets(res)
        print(format_recording(res))
        if args.json:
            write_json(args.json, res)
            print(f"wrote {args.json}")
        verdicts = {r["diagnosis"] for r in res["rows"].values() if "diagnosis" in r}
        return 0 if len(verdicts) <= 1 else 1
    res = run_bench(quick=args.quick, campaign=getattr(args, "campaign", False),
                    fleet=getattr(args, "fleet", False), hours=getattr(args, "hours", False))
    print(format_report(res))
    from .crossing import calibration_bench
    key, rows, text = calibration_bench(args.quick)
    res[key] = rows
    print(text)
    if args.json:
        write_json(args.json, res)
        print(f"wrote {args.json}")
    return 0 if res["all_agree"] else 1


def cmd_calibrate(args) -> int:
    """``ehafdd calibrate``: fit the model's constants (:func:`runtime.crossing.calibrate`);
    prints the constants and the verdict, exit 1 when they are not accepted."""
    from .crossing import calibrate
    fit = [x.strip() for x in args.fit.split(",") if x.strip()] if args.fit else None
    res, out = calibrate(args.model, args.recordings, args.out, fit, args.validate,
                         args.sample_period, figures=not args.no_figures, config=args.config)
    for name, f in res.fitted.items():
        ch = "" if f["change_rel"] is None else f" ({100 * f['change_rel']:+.2f} % of nominal)"
        print(f"{name} = {f['value']:.6g} +- {f['std']:.2g} {f['unit']}{ch}")
    held = [n for n, h in res.held.items() if "not resolved" in h["why"]]
    if held:
        print(f"held (not identified by these recordings): {', '.join(held)}")
    for rec, f in res.fit_pct.items():
        print(f"{rec}: fit " + ", ".join(f"{m} {v:.2f} %" for m, v in f.items()))
    print(f"wrote {out['constants']}, {out['json']}, {out['markdown']}")
    if res.warnings:
        for w in res.warnings:
            print(f"ehafdd calibrate: warning: {w}", file=sys.stderr)
        print("ehafdd calibrate: warning: constants NOT accepted (written as "
              "constants.rejected.toml); check the recording for a fault", file=sys.stderr)
        return 1
    return 0


def cmd_export(args) -> int:
    """``ehafdd export``: the C99 FDD package of one model (``--constants``: of the calibrated
    variant)."""
    _as_calibrated(args)
    from .export import export_package
    source = args.source
    from .crossing import is_model_file
    if _wants_variant(args) or is_model_file(args.model):
        if args.source:
            raise ConfigError("--source and --constants, --sample-period or a model file: give "
                              "one (they export the generated folder of the model they name)")
        source = _precision_ref(args, args.model, args.precision)
    summary = export_package(args.out, args.model, args.precision, args.config,
                             source_dir=source, conformance=not args.no_conformance,
                             measure=not args.no_measure)
    n = len(summary["conformance"])
    print(f"wrote {args.out}: {summary['generated']} ({summary['precision']}), "
          f"{n} conformance recording(s); build with `make -C {args.out} && make -C {args.out} "
          "check`")
    return 0


def cmd_generate(args) -> int:
    """``ehafdd generate``: write or ``--check`` ``generated/``, or a period variant
    (:func:`runtime.crossing.generate`)."""
    from .crossing import generate
    return generate(args.model, args.out, args.check, args.precision, args.sample_period)


def cmd_observability(args) -> int:
    """``ehafdd observability``: the model side's report (:func:`runtime.crossing.observability`;
    ``--config`` and ``--scenario`` read by the runtime's parsers)."""
    _as_calibrated(args)
    from .crossing import observability
    return observability(args.model, args.json, args.md, args.config, args.scenario,
                         args.constants, args.sample_period, args.simulate)


def _count_or_all(text: str) -> int | None:
    """``--simulate``: a count >= 0, or ``all`` (None)."""
    if text == "all":
        return None
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a number of constants >= 0 or 'all', "
                                         f"got {text!r}")
    return n


def cmd_tune(args) -> int:
    """``ehafdd tune``: a first bank configuration (:func:`runtime.crossing.tune`; ``--fault``
    parsed here)."""
    from .crossing import tune
    mags = {}
    for part in filter(None, (p.strip() for p in args.fault.split(","))):
        name, _, val = part.partition("=")
        try:
            mags[name.strip()] = float(val)
        except ValueError:
            raise ConfigError(f"--fault: {part!r}: expected NAME=REL, e.g. winding=0.6") from None
    return tune(args.model, args.out, mags)


HANDLERS = {"generate": cmd_generate, "observability": cmd_observability, "study": cmd_study,
            "paper": cmd_paper, "diagnose": cmd_diagnose, "bench": cmd_bench,
            "campaign": cmd_campaign, "design": cmd_design, "export": cmd_export, "calibrate": cmd_calibrate,
            "tune": cmd_tune}


#: The library arguments whose option is spelled otherwise (errors name the argument).
_OPTIONS = {"fault_start_s": "--fault-start", "draw_duration_s": "--draw-duration"}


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
        print(f"ehafdd {args.command}: error: {exc.for_command_line(_OPTIONS)}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
