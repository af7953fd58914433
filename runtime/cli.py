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

    s = sub.add_parser("study", help="run one fault study from a scenario file")
    s.add_argument("scenario", help="scenario TOML file")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--config", help="bank configuration TOML (default: the model's shipped one)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    s.add_argument("--no-recording", action="store_true", help="skip writing the CSV recording")
    s.add_argument("--model", help="the bank to run (default: the scenario's model)")
    s.add_argument("--precision", choices=("double", "float"), default="double",
                   help="float runs the single-precision build <model>_f32")

    p = sub.add_parser("paper", help="reproduce the paper's four fault studies and its D-matrix")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--model", default="eha", help="bank to run (default eha)")
    p.add_argument("--precision", choices=("double", "float"), default="double",
                   help="float runs the single-precision build <model>_f32")
    p.add_argument("--config", help="bank configuration TOML")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")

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

    b = sub.add_parser("bench", help="time the generated bank and the full pipeline against peers")
    b.add_argument("--json", help="write the measurements as JSON to this path")
    b.add_argument("--quick", action="store_true", help="fewer steps and repeats (a smoke run)")

    c = sub.add_parser("campaign", help="Monte Carlo fault campaign with detection statistics")
    c.add_argument("config", help="campaign TOML file")
    c.add_argument("--out", required=True, help="output folder (rerun with the same folder to resume)")
    c.add_argument("--workers", type=int, help="local worker processes (default: CPU count)")
    c.add_argument("--scheduler", help="address of a Dask distributed scheduler")
    return ap


def _dispatch(args) -> int:
    if args.command == "generate":
        from modelgen.cli import generate
        return generate(args.model, args.out, args.check, precision=args.precision)
    if args.command == "observability":
        from modelgen.observability import ReportOptions, cli as observability_cli
        options = ReportOptions(config=args.config) if args.config else None
        return observability_cli(args.model, args.json, args.md, options)
    if args.command == "bench":
        from .bench import cli_bench
        return cli_bench(args)
    if args.command == "campaign":
        from .campaign import cli_campaign
        return cli_campaign(args)
    from . import study
    if args.command == "study":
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
