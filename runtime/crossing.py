"""The one crossing from the runtime into modelgen: the model side's verbs and variants, as the
command line needs them.

The runtime's numerics never import :mod:`modelgen`; the CLI (:mod:`runtime.cli`) parses,
calls and prints, and every call it makes into the model side goes through this module -- the
variant folder a ``--model PATH.py``, ``--constants`` or ``--sample-period`` names, the fit of
``calibrate`` (the recordings read by the runtime, the constants fitted by modelgen),
:func:`make_bank` (the public call from a name, a model file or a spec to a running bank), the
calibration of a fleet's units, and the model-side verbs ``generate``, ``observability`` and
``tune``.  Nothing else in ``runtime/`` imports modelgen (``tests/unit/test_layering.py``).
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

from .errors import ConfigError, RecordingError
from .io.recording import read_recording


# -- banks: a shipped model, a model file, a calibrated or sample-period variant -----------------

def is_model_file(model) -> bool:
    """Whether ``model`` names a model file (``path.py`` or ``path.py:NAME``), not a model."""
    text = str(model)
    return text.endswith(".py") or ".py:" in text


def accepted(path) -> bool | None:
    """The ``[calibration] accepted`` flag of a constants file (None when absent/unreadable)."""
    from .io.tomlio import tomllib
    try:
        with open(path, "rb") as fh:
            return (tomllib.load(fh).get("calibration") or {}).get("accepted")
    except (OSError, tomllib.TOMLDecodeError):
        return None


def bank_ref(model: str, constants: str | None = None, precision: str = "double",
             sample_period: str | None = None) -> str:
    """The bank a model reference selects, as the runtime loads it: a shipped (or generated)
    model's name unchanged, else the folder modelgen emits into the cache -- a model file (with
    its truth beside it), a calibrated variant, a sample-period variant, each keyed by its
    content.

    Raises
    ------
    ConfigError
        ``constants`` is a file ``ehafdd calibrate`` did not accept.
    """
    if not constants and not sample_period and not is_model_file(model):
        return model
    from modelgen.variant import variant_folder
    if constants and accepted(constants) is False:
        raise ConfigError(f"{constants} was not accepted by `ehafdd calibrate` (see the "
                          "warnings in its report.md); recalibrate on a fault-free recording",
                          field="constants")
    if not is_model_file(model) and model.endswith("_f32"):
        model, precision = model[:-4], "float"
    return str(variant_folder(model, constants or None, precision, sample_period=sample_period))


def make_bank(model="eha", constants: str | None = None, sample_period=None,
              precision: str = "double", config=None):
    """A running :class:`~runtime.engine.bank.Bank` from a model: a shipped model's name, a model
    file (``path.py``, ``path.py:NAME``) or a :class:`~modelgen.spec.ModelSpec` built in Python,
    with a calibration's ``constants`` file and/or for another ``sample_period`` (seconds).

    The model is generated into the cache (keyed by its content, so an unchanged spec costs one
    emission and reuses the compiled library) and compiled on first use.  ``config`` is a bank
    configuration (a TOML path or a ``BankConfig``); None takes the model's default tuning.

    Examples
    --------
    >>> import ehafdd
    >>> spec = ehafdd.get_model("eha")
    >>> bank = ehafdd.make_bank(spec)
    >>> bank.state_names, bank.T
    (['x', 'v', 'Pm', 'Ksd', 'beta'], 1e-05)
    >>> slow = ehafdd.make_bank(spec, sample_period=1e-4)     # the bank for 10 kHz data
    >>> slow.T, slow.manifest["sample_period"]["discretisation"]
    (0.0001, 'rk4:1')
    """
    from .engine.bank import Bank
    period = None if sample_period is None else str(sample_period)
    if isinstance(model, (str, Path)):
        return Bank(precision_ref(str(model), precision, constants, period), config)
    from modelgen.spec import ModelSpec
    if not isinstance(model, ModelSpec):
        raise ConfigError(f"expected a model name, a model file or a ModelSpec; got "
                          f"{type(model).__name__}", field="model")
    from modelgen.variant import variant_folder
    return Bank(str(variant_folder(model, constants or None, precision, sample_period=period)),
                config)


def precision_ref(model: str, precision: str, constants: str | None = None,
                  sample_period: str | None = None) -> str:
    """:func:`bank_ref` of ``model`` in ``precision`` (a name: its ``<model>_f32`` build)."""
    from .engine.bank import precision_model
    if is_model_file(model):
        return bank_ref(model, constants, precision, sample_period)
    return bank_ref(precision_model(model, precision), constants, sample_period=sample_period)


# -- calibrate: the runtime reads the recordings, modelgen fits ----------------------------------

def sha256_file(path) -> str:
    """The sha256 of a file's bytes, as hex (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_arrays(path: str, inputs: list[str], measurements: list[str], T: float) -> dict:
    """One recording as the arrays calibration takes (t, inputs, measurements) and its sha256."""
    rec = read_recording(path, inputs + measurements, T)
    t, values = rec.t, rec.data
    n_u = len(inputs)
    return {"name": str(path), "t": t, "u": values[:, :n_u], "y": values[:, n_u:],
            "sha256": sha256_file(path), "path": str(Path(path).resolve()),
            "duration_s": float(t[-1] - t[0])}


def check_paths(recordings: list[str], validate: list[str] | None) -> tuple[list, list]:
    """The fit and validation recordings without duplicates, in the order given.

    Raises
    ------
    RecordingError
        A recording is given both to fit and to validate.
    """
    paths = list(dict.fromkeys(recordings))
    val_paths = list(dict.fromkeys(validate or []))
    for p in val_paths:
        if p in paths:
            raise RecordingError(f"--validate {p}: this recording is also a fit recording; "
                                 "validate on another one")
    return paths, val_paths


def _spec(model: str, sample_period: str | None = None):
    from modelgen.cli_calibrate import period_spec, resolve_spec
    return period_spec(model, sample_period) if sample_period else resolve_spec(model)


def _data(r: dict):
    from modelgen.analysis.calibration import Data
    return Data(r["name"], r["t"], r["u"], r["y"], r["sha256"])


def calibrate(model: str, recordings: list[str], out: str | Path, fit: list[str] | None = None,
              validate: list[str] | None = None, sample_period: str | None = None,
              figures: bool = True, config: str | None = None):
    """``ehafdd calibrate``: fit ``model``'s constants to fault-free recordings and write the
    constants file and report into ``out``.  The constants file names what it was made for
    (the model, its file, the bank configuration ``config``, the sample period), which
    ``--constants`` alone then runs (:func:`made_for`).

    Returns
    -------
    result, outputs
        modelgen's calibration result (``fitted``, ``held``, ``fit_pct``, ``warnings``) and the
        paths written (``constants``, ``json``, ``markdown``).
    """
    from modelgen.analysis.calibration import calibrate as fit_constants
    from modelgen.report.calibration import write_outputs
    spec = _spec(model, sample_period)
    bank = None
    if config is not None:            # checked against the bank it is for, before the fit
        from .contract.loader import load_manifest
        from .io.config import load_config
        load_config(load_manifest(bank_ref(model, sample_period=sample_period), verify=False),
                    config)
        bank = _identity(config, "config")
    paths, val_paths = check_paths(recordings, validate)
    names = ([q.name for q in spec.inputs], [m.name for m in spec.measurements], spec.T)
    recs = [read_arrays(p, *names) for p in paths]
    vals = [read_arrays(p, *names) for p in val_paths]
    res = fit_constants(spec, [_data(r) for r in recs], fit, [_data(r) for r in vals])
    files = [{"path": r["path"], "sha256": r["sha256"], "role": role,
              "duration_s": r["duration_s"]}
             for role, rs in (("fit", recs), ("validation", vals)) for r in rs]
    made = {"model_file": _model_file(model), "sample_period": sample_period, "bank": bank}
    return res, write_outputs(res, out, files, figures=figures, made_for=made)


def _identity(path: str, field: str) -> dict:
    """``{"path", "sha256"}`` of a file the constants are made for."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{path}: no such file; pass a bank configuration TOML", field=field)
    return {"path": str(p.resolve()), "sha256": sha256_file(p)}


def _model_file(model: str) -> dict | None:
    if not is_model_file(model):
        return None
    from modelgen.variant import model_file_identity
    return model_file_identity(model)


def made_for(constants: str) -> dict:
    """What a constants file was calibrated for: ``{"model", "config", "sample_period",
    "changed"}`` -- the model's name or its file, the bank configuration's path and the sample
    period (None where the calibration named none), and the files among them that changed
    since (their sha256 differs; they are still used, and the caller says so).

    Raises
    ------
    ConfigError
        The file cannot be read as TOML.
    """
    from .io.tomlio import tomllib
    try:
        with open(constants, "rb") as fh:
            cal = tomllib.load(fh).get("calibration") or {}
    except OSError as exc:
        raise ConfigError(f"{constants}: cannot be read ({exc.strerror})", field="constants") \
            from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{constants}: not valid TOML ({exc})", field="constants") from None
    changed = [cal[k] for k in ("model_file", "bank") if cal.get(k) and (
        not Path(cal[k]).is_file() or sha256_file(cal[k]) != cal.get(f"{k}_sha256"))]
    return {"model": cal.get("model_file") or cal.get("model"), "config": cal.get("bank"),
            "sample_period": cal.get("sample_period"), "changed": changed}


def design_with_nuisance(camp, out, model: str, constants: list[str] | None,
                         sample_period: str | None = None, **kwargs) -> dict:
    """``ehafdd design --nuisance``: the design of a model variant that estimates drifting
    constants as random walks (:func:`modelgen.nuisance.random_walk_variant`, written as a model
    file into the work folder, its walks' prior the declared drift).

    ``constants`` None (``auto``): the constants whose declared drift the base configuration
    -- its thresholds, sized for the faults the user wants to see -- cannot tolerate
    (:func:`runtime.studies.design.check_drift`), and which the model can carry, are the ones
    estimated; none: the plain design is the result.  (A design without walks would not do:
    it raises its thresholds until the draw's drift fits, and so tolerates it by construction,
    at the cost of the faults.)
    Otherwise the constants named, each of which the campaign must declare drifting.  The base
    configuration is the campaign's bank (or the model's declared tuning) with the walks'
    tuning added.  ``kwargs`` are :func:`runtime.studies.design.design_bank`'s; the result is
    its own, with ``nuisance`` (also in ``design.json``).
    """
    import dataclasses
    import json
    import tomli_w
    from modelgen.nuisance import random_walk_variant, variant_file_text
    from .io.atomic import write_json, write_text
    from .studies.campaign import _bank_files
    from .studies.design import check_drift, declared_drift, design_bank, drifting
    out = Path(out)
    work = Path(kwargs.pop("work", None) or out.with_name(out.stem + "-design"))
    declared = {d.name: declared_drift(d) for d in drifting(camp)}
    why: dict[str, str] = {}
    cannot: dict[str, str] = {}
    if constants is None:
        data0, det0, source0 = _bank_files(camp)
        if det0 is not None:
            data0 = {**data0, "detectors": det0}
        checked = check_drift(camp, kwargs.get("bank_folder") or camp.model, data0, source0)
        spec0 = _spec(model)
        walkable = set(spec0.constant_values()) - {p.nominal for p in spec0.parameters}
        for c, d in checked.items():
            if not d.get("exceeds"):
                continue
            if c not in walkable or spec0.constant_values()[c] == 0:
                cannot[c] = (f"not estimated: {c} is not a constant of {spec0.name} (or a "
                             "parameter's nominal); the bank cannot carry it")
                continue
            why[c] = (f"the base configuration tolerates {100 * d['tolerance']:.3g} % of its "
                      f"declared {100 * d['declared']:.3g} % drift")
        if not why:
            res = design_bank(camp, out, work=work, **kwargs)
            res["nuisance"] = {"constants": [], "model_file": None, "why": {},
                               "checked": checked, "not_estimated": cannot}
            write_json(work / "design.json", res)
            return res
    else:
        for c in constants:
            if c not in declared:
                raise ConfigError(f"{c}: the campaign declares no drift of it ([plant.drift] "
                                  "for a fleet, else a relative [plant] range); declare its "
                                  "range, the random walk's prior", field="nuisance")
            why[c] = f"named, declared drift {100 * declared[c]:.3g} %"
    drifts = {c: declared[c] for c in why}
    base = str(Path(model).resolve()) if is_model_file(model) else model
    spec = random_walk_variant(base, drifts)
    work.mkdir(parents=True, exist_ok=True)
    file = work / f"{spec.name}.py"
    write_text(file, variant_file_text(base, drifts, "; ".join(f"{c}: {w}"
                                                               for c, w in why.items())))
    ref = bank_ref(str(file))
    data, det, source = _bank_files(camp)
    data = json.loads(json.dumps(data))
    data["model"] = spec.name
    for table in ("q_rate", "p0_std"):
        add = spec.tuning.get("filter", {}).get(table, {})
        data.setdefault("filter", {}).setdefault(table, {}).update(
            {k: v for k, v in add.items() if k.startswith("k_")})
    thr = data.setdefault("residuals", {}).setdefault("threshold", {})
    thr.update({k: v for k, v in spec.tuning["residuals"]["threshold"].items()
                if k.startswith("k_") and k not in thr})
    if det is not None:
        data["detectors"] = det
    base_toml = work / f"{spec.name}-base.toml"
    write_text(base_toml, f"# {source} for {spec.name} ({file.name}), with the random walks' "
               "tuning (written by ehafdd design --nuisance)\n" + tomli_w.dumps(data))
    if kwargs.get("calibrate") is not None:
        kwargs["calibrate"] = (lambda c, o: calibrate_fleet(  # noqa: E731
            c, o, sample_period, model=str(file)))
    kwargs["bank_folder"] = ref
    camp2 = dataclasses.replace(camp, model=ref, bank=str(base_toml))
    res = design_bank(camp2, out, work=work, **kwargs)
    res["nuisance"] = {"constants": list(drifts), "drifts": drifts, "model_file": str(file),
                       "base_config": str(base_toml), "why": why,
                       "not_estimated": cannot}
    write_json(work / "design.json", res)
    return res


def calibrate_fleet(camp, out, sample_period: str | None = None, model: str | None = None
                    ) -> tuple[dict, dict]:
    """Calibrate every unit of a campaign's fleet (:func:`runtime.studies.fleet.calibrate_units`)
    with modelgen's fit; ``(unit -> calibrated bank folder, unit -> what it found)``.

    ``model``: the model as the user named it (a model file), when ``camp.model`` is the
    folder it was generated into; the fit and the calibrated variants are of it."""
    source = model or camp.model
    from modelgen.analysis.calibration import CalibrationRefused
    from modelgen.analysis.calibration import calibrate as fit_constants
    from modelgen.report.calibration import write_outputs
    from modelgen.variant import variant_folder
    from .studies import fleet
    spec = _spec(source)
    names = ([q.name for q in spec.inputs], [m.name for m in spec.measurements], spec.T)

    def fit_unit(path: Path, folder: Path):
        r = read_arrays(str(path), *names)
        try:
            res = fit_constants(spec, [_data(r)])
        except CalibrationRefused as exc:
            return None, {}, [str(exc)]
        files = write_outputs(res, folder, [{"path": r["path"], "sha256": r["sha256"],
                                             "role": "fit", "duration_s": r["duration_s"]}],
                              figures=False)
        fitted = {k: {"value": v["value"], "std": v["std"], "change_rel": v["change_rel"]}
                  for k, v in res.fitted.items()}
        return Path(files["constants"]), fitted, list(res.warnings)

    def variant(constants: str) -> str:
        return str(variant_folder(source, constants, sample_period=sample_period))

    return fleet.calibrate_units(camp, out, fit_unit, variant)


def calibration_bench(quick: bool):
    """Calibration rows of ``ehafdd bench``: the runtime records, modelgen calibrates;
    ``(key, rows, text)``."""
    from modelgen.analysis.calibration_bench import time_calibration
    from modelgen.models import get_model
    from .bench.calibration import bench_recordings, format_rows, plant_text
    rows = []
    # the default model on the plant's constants; the second-order valve's model on the whole
    # plant (its valve and Coulomb friction too), as docs/calibration.md calibrates them
    for model, whole in (("eha", False), ("eha_valve2", True)):
        for k, (t, u, y) in enumerate(bench_recordings(quick, whole)):
            row = time_calibration(get_model(model), t, u, y)
            row.update(model=model, plant=plant_text(whole), header=k == 0)
            rows.append(row)
    return "calibration", rows, format_rows(rows)


# -- the model-side verbs --------------------------------------------------------------------------

def generate(models, out, check: bool = False, precision: str | None = None,
             sample_period: str | None = None) -> int:
    """``ehafdd generate``: :func:`modelgen.cli.generate` (write or check ``generated/``), or a
    sample-period variant (:func:`modelgen.cli.generate_variant`); the exit code."""
    from modelgen.cli import generate as generate_models
    from modelgen.cli import generate_variant
    if sample_period:
        if check:
            raise ConfigError("--check with --sample-period: --check compares the shipped "
                              "generated/; a period variant is emitted into the cache on demand "
                              "(drop --check)")
        return generate_variant(models, out, sample_period, precision=precision)
    return generate_models(models, out, check, precision=precision)


def observability(model: str, json_path=None, md_path=None, config: str | None = None,
                  scenario: str | None = None, constants: str | None = None,
                  sample_period: str | None = None, simulate: int | None = None) -> int:
    """``ehafdd observability``: :func:`modelgen.cli.observability`, with a bank configuration
    and a scenario's operating point read by the runtime's parsers against the bank the model
    generates, and (``simulate``: how many constants, weakest first; None every one, 0 none)
    the robustness section's tolerances checked with the compiled bank
    (:func:`drift_check`); the exit code."""
    from modelgen.cli import observability as report
    from modelgen.cli_calibrate import observability_with_constants, period_spec
    tuning = point = None
    check = None if simulate == 0 else drift_check(model, config, scenario, constants,
                                                   sample_period, simulate)
    if config or scenario:
        from .contract.loader import load_manifest
        ref = bank_ref(model, constants, sample_period=sample_period)
        manifest = load_manifest(ref, verify=False)
        if config:
            from .io.config import load_config
            tuning = load_config(manifest, config).as_arrays()
        if scenario:
            point = operating_point(scenario, ref)
    target = period_spec(model, sample_period) if sample_period else model
    if constants:
        return observability_with_constants(report, target, constants, json_path, md_path,
                                            tuning=tuning, operating_point=point, check=check)
    return report(target, json_path, md_path, tuning=tuning, operating_point=point, check=check)


def drift_check(model: str, config: str | None, scenario: str | None, constants: str | None,
                sample_period: str | None, limit: int | None):
    """The observability report's check of its tolerances by simulation
    (:func:`runtime.studies.tolerance.check_report`): the bank ``model`` selects, with
    ``config`` (default its declared tuning) and its detectors, on the report's command and run
    length, on the scenario's plant (default nominal)."""
    def check(report: dict) -> dict:
        from .contract.loader import load_manifest
        from .io.scenario import load_scenario
        from .io.tomlio import read_toml
        from .studies.tolerance import OperatingPoint, bank_with_detectors, check_report
        ref = bank_ref(model, constants, sample_period=sample_period)
        if config:
            data, source = read_toml(Path(config), ConfigError), str(config)
        else:
            data = dict(load_manifest(ref).get("default_config") or {})
            source = "declared tuning"
        bank, det = bank_with_detectors(ref, data, source)
        plant = {}
        if scenario:
            sc = load_scenario(scenario, model=None if "/" not in str(ref) else ref)
            plant = sc.plant.as_table() if sc.plant else {}
        c = report["command"]
        point = OperatingPoint((float(c["offset"]), float(c["amplitude"]),
                                float(c["omega_rad_s"])), float(report["run_s"]), plant)
        print("ehafdd observability: checking the tolerances by simulation "
              f"({'every constant' if limit is None else f'{limit} weakest'})", file=sys.stderr)
        return check_report(bank, det, point, report["robustness"], limit)
    return check


def operating_point(path: str, ref: str) -> dict:
    """A scenario file's command, duration and plant (the truth's run-time vector), read as
    ``study`` reads it, for the observability report; its faults are not simulated."""
    from .contract.loader import load_manifest, truth_ref
    from .io.plant import plant_vector
    from .io.scenario import load_scenario
    sc = load_scenario(path, model=None if "/" not in str(ref) else ref)
    truth = load_manifest(truth_ref(ref), verify=False)
    p = plant_vector(sc.plant, truth, f"{path}: plant") if sc.plant else None
    return {"scenario": str(Path(path).resolve()), "name": sc.name,
            "command": sc.command.as_tuple(), "duration_s": sc.duration_s,
            "plant": None if p is None else [float(v) for v in p],
            "faults_ignored": len(sc.faults)}


def tune(model: str, out, magnitudes: dict[str, float]) -> int:
    """``ehafdd tune``: :func:`modelgen.cli.tune`; the exit code."""
    from modelgen.cli import tune as first_tuning
    return first_tuning(model, out, magnitudes)
