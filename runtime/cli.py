"""The ``ehafdd`` command line (also ``python -m runtime``).

Exit codes: 0 ok, 1 failed or stale, 2 usage or bad input.  Nothing runs at import time.  The
model-side verbs (``generate``, ``observability``) are handed to modelgen's own CLI functions;
everything else is the runtime's.
"""

from __future__ import annotations

import argparse
import sys

from .errors import (BuildError, ConfigError, ManifestError, RecordingError, ScenarioError)

USAGE_ERRORS = (ScenarioError, ConfigError, RecordingError)
CONSTANTS_HELP = ("constants file written by `ehafdd calibrate` (DIR/constants.toml): run the "
                  "bank generated with those constants (compiled into the cache)")


def _calibrate(args) -> int:
    """Read the recordings (runtime), fit (modelgen), write and print."""
    from modelgen.analysis.calibration import Data, calibrate
    from modelgen.analysis.calibration_report import write_outputs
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
    from .bench_calibration import bench_recordings, format_rows
    rows = [time_calibration(get_model("eha"), t, u, y) for t, u, y in bench_recordings(quick)]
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
                   "model's shipped one)")
    o.add_argument("--constants", help=CONSTANTS_HELP)

    s = sub.add_parser("study", help="run one fault study from a scenario file")
    s.add_argument("scenario", help="scenario TOML file")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--config", help="bank configuration TOML (default: the model's shipped one)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    s.add_argument("--no-recording", action="store_true", help="skip writing the CSV recording")
    s.add_argument("--model", help="the bank to run (default: the scenario's model)")
    s.add_argument("--precision", choices=("double", "float"), default="double",
                   help="float runs the single-precision build <model>_f32")
    s.add_argument("--constants", help=CONSTANTS_HELP)

    p = sub.add_parser("paper", help="reproduce the paper's four fault studies and its D-matrix")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--model", default="eha", help="bank to run (default eha)")
    p.add_argument("--precision", choices=("double", "float"), default="double",
                   help="float runs the single-precision build <model>_f32")
    p.add_argument("--config", help="bank configuration TOML")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--constants", help=CONSTANTS_HELP)

    d = sub.add_parser("diagnose", help="run the bank on a recorded CSV (t, i_c, x, pm)")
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

    c = sub.add_parser("campaign", help="Monte Carlo fault campaign with detection statistics")
    c.add_argument("config", help="campaign TOML file")
    c.add_argument("--out", required=True, help="output folder (rerun with the same folder to resume)")
    c.add_argument("--workers", type=int, help="local worker processes (default: CPU count)")
    c.add_argument("--scheduler", help="address of a Dask distributed scheduler")
    c.add_argument("--constants", help=CONSTANTS_HELP)
    return ap


def _dispatch(args) -> int:
    if args.command == "generate":
        from modelgen.cli import generate
        return generate(args.model, args.out, args.check, precision=args.precision)
    if args.command == "calibrate":
        return _calibrate(args)
    if args.command == "observability":
        from modelgen.observability import ReportOptions, cli as observability_cli
        options = ReportOptions(config=args.config) if args.config else None
        if args.constants:
            from modelgen.cli_calibrate import observability_with_constants
            return observability_with_constants(observability_cli, args.model, args.constants,
                                                args.json, args.md, options)
        return observability_cli(args.model, args.json, args.md, options)
    if args.command == "bench":
        from .bench import cli_bench
        return cli_bench(args, extra=_calibration_bench)
    if args.command == "campaign":
        from .campaign import cli_campaign
        if args.constants:
            from .campaign import load_campaign
            args.model_folder = _constants_folder(args, load_campaign(args.config).model)
        return cli_campaign(args)
    from . import study
    if args.command in ("paper", "diagnose"):
        args.model = _constants_folder(args, study.precision_model(
            args.model, getattr(args, "precision", "double")))
        args.precision = "double"       # the variant folder already has the precision
    if args.command == "study":
        if args.constants:
            scenario = study.load_scenario(args.scenario)
            model = study.precision_model(args.model or scenario.model, args.precision)
            args.model_folder = _constants_folder(args, model)
        return study.cli_study(args)
    if args.command == "paper":
        return study.cli_paper(args)
    if args.command == "diagnose":
        return study.cli_diagnose(args)
    raise AssertionError(args.command)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _dispatch(args)
    except USAGE_ERRORS as exc:
        print(f"ehafdd {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (ManifestError, BuildError) as exc:
        print(f"ehafdd {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # model-side errors arrive as ModelSpecError (a ValueError)
        if any(c.__name__ == "ModelSpecError" for c in type(exc).__mro__):
            print(f"ehafdd {args.command}: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
