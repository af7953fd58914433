"""The emitter of ``ehafdd export``: a self-contained C99 package of the on-line FDD of one model.

Everything model-specific comes from the generated folder's ``manifest.json`` (dimensions,
names, scales, D-matrix structure, state layout) and from the bank configuration (tuning,
thresholds, persistence, settling, warm-up, dropout and excitation settings); the C templates in
``templates/`` are filled by plain ``@NAME@`` substitution, so the output is deterministic.

The package::

    README.md  Makefile  CMakeLists.txt  manifest.json  export.json
    src/<m>.h <m>_bank.c <m>_casadi.c   the generated bank, copied unchanged
    src/<m>_fdd.h <m>_fdd.c             the FDD step around it (the library)
    tools/<m>_replay.c                  replay / --check / --bench tool
    tools/<m>_fuzz.c                    the sanitizer fuzz (``make fuzz``)
    conformance/<case>.csv .expected    recordings and the runtime's outputs on them
"""

from __future__ import annotations

import json
import math
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.atomic import staged_directory, write_json
from ..engine.bank import precision_model, recovery_settings
from ..io.config import BankConfig, load_config
from ..fdi.diagnosis import NONE, UNKNOWN, dmatrix_from_manifest, quiet, restrict
from ..fdi.health import NOISE_FACTOR, channel_range, dropout_samples, noise_limit
from ..errors import ConfigError
from .template import fill, template_text
from ..contract.loader import generated_dir, load_manifest
from ..contract.manifest import as_manifest

def c_ident(name: str) -> str:
    """``name`` as the upper-case part of a C identifier (every character not a letter or digit
    becomes ``_``)."""
    return re.sub(r"[^A-Za-z0-9]", "_", name).upper()


@dataclass(frozen=True)
class Real:
    """How the package writes its floating-point type."""

    name: str          # "double" / "float"
    dtype: type
    suffix: str
    sqrt: str

    def lit(self, v: float) -> str:
        """``v`` as a C literal of this floating-point type (rounded to it, with its suffix).

        Raises
        ------
        ValueError
            ``v`` is not finite (the package holds no NaN or infinite constant).
        """
        v = self.dtype(v)
        if not np.isfinite(v):
            raise ValueError(f"internal: non-finite constant {v!r} for the C package")
        s = repr(float(v)) if self.dtype is np.float64 else "%.9g" % float(v)
        if not any(c in s for c in ".en"):
            s += ".0"
        return s + self.suffix

    def array(self, values) -> str:
        """The values of ``values`` (flattened) as a wrapped C initialiser list of this type's
        literals."""
        vals = [self.lit(v) for v in np.asarray(values, dtype=float).ravel()]
        return _wrap(vals)


DOUBLE = Real("double", np.float64, "", "sqrt")
FLOAT = Real("float", np.float32, "f", "sqrtf")


def _wrap(items: list[str], per_line: int = 6) -> str:
    if len(items) <= per_line:
        return ", ".join(items)
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "\n    " + ",\n    ".join(lines) + "\n"


def _strings(names) -> str:
    return _wrap([json.dumps(str(n)) for n in names])


def _bound(v: float) -> str:
    return ("-inf" if v < 0 else "inf") if math.isinf(v) else f"{v:g}"


def _ints(values) -> str:
    return _wrap([str(int(v)) for v in values], 16)


def resolve_source(model: str, precision: str = "double", source_dir: str | Path | None = None
                   ) -> tuple[Path, dict]:
    """The generated folder and its (verified) manifest.

    ``source_dir`` is any folder holding a ``manifest.json`` with its generated C (a model
    variant with other constants, issue #13's cache folder, works the same way); by default the
    installed ``generated/<model>`` in ``precision``.
    """
    if source_dir is None:
        name = precision_model(model, precision)
        folder = generated_dir() / name
        return folder, load_manifest(name)
    folder = Path(source_dir)
    path = folder / "manifest.json"
    if not path.is_file():
        raise ConfigError(f"{folder} has no manifest.json; pass a folder written by "
                          "`ehafdd generate`", field="source")
    manifest = json.loads(path.read_text())
    import hashlib
    for fname, digest in manifest.get("files", {}).items():
        f = folder / fname
        if not f.is_file() or hashlib.sha256(f.read_bytes()).hexdigest() != digest:
            raise ConfigError(f"{f} is missing or does not match its manifest; "
                              "regenerate the folder", field="source")
    return folder, manifest


def tuning_manifest(manifest: dict) -> dict:
    """A float build is tuned like the model it is a variant of."""
    return dict(manifest, model=manifest["variant_of"]) if manifest.get("variant_of") else manifest


EXC_BLOCKS = 16      # blocks of the excitation window (rule R2)
MAX_DIAGNOSES = 32   # capacity of the C diagnoses list (entries beyond are counted)
MAX_FAULTS = 16      # D-matrix rows the C sequence monitor takes (a bitmask table of subsets)
MULTIPLE = "multiple"   # the C diagnosis code of several faults at once


def range_literal(real: Real, v: float) -> str:
    """A range bound in the package's type: an infinite bound (or one beyond the type) is
    HUGE_VAL[F], a finite one rounded to the type."""
    inf = "HUGE_VALF" if real is FLOAT else "HUGE_VAL"
    big = float(np.finfo(real.dtype).max)
    if math.isinf(v) or abs(v) > big:
        return ("-" if v < 0 else "") + inf
    return real.lit(v)


def ambiguous_sets(matrix: np.ndarray) -> list[int]:
    """For every set of D-matrix rows (bitmask m, bit i = row i) of two rows or more: 1 when
    another set of as many rows or fewer has the same union of rows (rule R5: such a candidate
    is ``unknown``), else 0."""
    rows = np.asarray(matrix, dtype=bool)
    n = rows.shape[0]
    union = np.zeros((1 << n, rows.shape[1]), dtype=bool)
    size = np.zeros(1 << n, dtype=int)
    for m in range(1, 1 << n):
        low = (m & -m).bit_length() - 1
        union[m] = union[m & (m - 1)] | rows[low]
        size[m] = size[m & (m - 1)] + 1
    keys = [u.tobytes() for u in union]
    smallest: dict[bytes, list[int]] = {}
    for m in range(1 << n):
        smallest.setdefault(keys[m], []).append(m)
    out = [0] * (1 << n)
    for m in range(1 << n):
        if size[m] >= 2:
            out[m] = int(any(o != m and size[o] <= size[m] for o in smallest[keys[m]]))
    return out


def _packed_bits(bits: list[int]) -> list[int]:
    out = [0] * ((len(bits) + 7) // 8)
    for i, b in enumerate(bits):
        out[i >> 3] |= (b & 1) << (i & 7)
    return out


def _thresholds(rc, parameters, estimators) -> dict:
    """The configuration's thresholds as the package's summary states them."""
    m = rc.threshold_matrix(parameters, estimators)
    out = {}
    for p, row in zip(parameters, m):
        vals = [float(v) if np.isfinite(v) else None for v in row]
        out[p] = vals[0] if len(set(vals)) == 1 else dict(zip(estimators, vals))
    return out


def diagnosis_names(manifest: dict) -> list[str]:
    """The exported FDD's diagnosis codes in order: none, unknown, the D-matrix faults, the
    other sensors of the channels, then ``multiple`` (several faults at once)."""
    dm = dmatrix_from_manifest(manifest)
    channels = manifest["inputs"] + manifest["measurements"]
    sensor_of = [c.get("sensor") or c["name"] for c in channels]
    extra = [s for s in dict.fromkeys(sensor_of) if s not in dm.faults]
    return [NONE, UNKNOWN, *dm.faults, *extra, MULTIPLE]


def k_wrap(manifest: dict, warmup: int) -> int:
    """The exported FDD keeps the bank's sample counter in [K, 2K): K a multiple of the
    positive-definiteness schedule (stride x estimators), at least the warm-up and 2^20, with 2K
    below 2^24 (exact in a float)."""
    period = max(1, int(manifest.get("positive_definite_test_every_samples") or 1))
    k = period * -(-max(2 ** 20, warmup) // period)
    if 2 * k >= 2 ** 24:
        raise ConfigError(f"manifest {manifest['model']}: a warm-up of {warmup} samples does not "
                          "fit the exported FDD's float sample counter; shorten warmup_s")
    return k


def substitutions(manifest: dict, config: BankConfig) -> dict[str, str]:
    """Every placeholder value of the templates, from the manifest and the configuration."""
    m = manifest
    real = FLOAT if m.get("precision") == "float32" else DOUBLE
    d, lay = m["dims"], m["state_layout"]
    P = m["model"]
    T = float(m["T"])
    rc = config.residuals
    dm = dmatrix_from_manifest(m)
    dm = quiet(dm, rc.quiet_mask(dm.parameters, dm.estimators))
    # (n_est, n_par) thresholds, one per estimator and parameter; inf switches a flag off, and
    # the D-matrix is then the one of the flags left (as the runtime's Bank.dmatrix)
    thr = rc.threshold_matrix(dm.parameters, dm.estimators).T
    dm = restrict(dm, np.isfinite(thr.T).reshape(-1))
    states = m["states"]
    params = as_manifest(m).parameter_indices           # positions in the state vector
    n_est, n_par = d["n_est"], len(params)
    channels = m["inputs"] + m["measurements"]
    sensor_of = [c.get("sensor") or c["name"] for c in channels]
    extra = [s for s in dict.fromkeys(sensor_of) if s not in dm.faults]
    if MULTIPLE in dm.faults or MULTIPLE in extra:
        raise ConfigError(f"manifest {P}: a fault or sensor is named {MULTIPLE!r}, the exported "
                          "FDD's code of several faults at once; rename it")
    if n_par * n_est > 64 or len(channels) > 32:
        raise ConfigError(f"manifest {P}: {n_par * n_est} flags and {len(channels)} channels; the "
                          "exported FDD keeps up to 64 flags and 32 channels in bit masks")
    if len(dm.faults) > MAX_FAULTS:
        raise ConfigError(f"manifest {P}: {len(dm.faults)} faults; the exported FDD's sequence "
                          f"monitor takes up to {MAX_FAULTS} D-matrix rows")
    diag_names = diagnosis_names(m)
    code = {n: i for i, n in enumerate(diag_names)}
    idents = [c_ident(n) for n in diag_names]
    if len(set(idents)) != len(idents):
        raise ConfigError(f"manifest {P}: fault names {', '.join(diag_names)} do not give distinct "
                          "C identifiers; rename one")
    big = float(np.finfo(real.dtype).max)
    lo = np.clip(config.lo, -big, big)
    hi = np.clip(config.hi, -big, big)
    scale = np.array([s["scale"] for s in states])
    flag_ref = np.array([states[i]["scale"] / states[i]["nominal"] for i in params])
    man = as_manifest(m)
    n_on = man.samples(rc.persistence_s, 1)
    n_off = man.samples(rc.clear_s, 1)
    warmup = man.samples(rc.warmup_s)
    n_settle = man.samples(rc.settle_s, 1)
    window = man.samples(rc.excitation_window_s, 2)
    block = max(1, window // EXC_BLOCKS)
    need_n = int(math.ceil((rc.warmup_s + rc.persistence_s + rc.settle_s) / T - 1e-6)) + 1
    recover_n = recovery_settings(rc, T)["recover_n"]
    ranges = [channel_range(c) for c in channels]
    n_fault = len(dm.faults)
    touches = [sum(1 << e for e in range(n_est) if dm.touches[i][e])     # the derived rows,
               for i in range(n_fault)]                                  # quiet ones included
    limits = [rc.excitation_factor * q.get("noise_std", 0.0) for q in m["inputs"]]
    kinds = dm.kinds
    n_sensor_rows = sum(k == "sensor" for k in kinds)
    fault_param = [0 if k == "sensor" else i - n_sensor_rows for i, k in enumerate(kinds)]
    voiced = dm.voiced()         # a sensor row asks only the estimators with a flag left
    uses = [[int(dm.uses[i][e] and voiced[e]) if k == "sensor" else 0 for e in range(n_est)]
            for i, k in enumerate(kinds)]
    pu = P.upper()
    enum = ["enum {"] + [f"  {pu}_DIAG_{idents[i]} = {i},   /* {n} */"
                         for i, n in enumerate(diag_names)] + ["};"]
    fmt_sig = lambda e: f"{e['name']} = ({', '.join(e['measurements'])})"   # noqa: E731
    return {
        "P": P, "PU": pu, "MODEL": m.get("variant_of") or P, "REAL": real.name,
        "ZERO": real.lit(0.0), "SQRT": real.sqrt, "T": repr(T),
        "EXTRA_WARN": " -Wdouble-promotion" if real is FLOAT else "",
        "LIBM": f"{real.sqrt} and fabs/fmin/fmax-class functions only (the README lists the "
                "object's symbols)",
        "CONFIG_SOURCE": Path(config.source).name,
        "BANK_TEXT": "; ".join(fmt_sig(e) for e in m["bank"]),
        "INPUT_TEXT": ", ".join(f"{q['name']} [{q['unit']}]" for q in m["inputs"]),
        "MEAS_TEXT": ", ".join(f"{q['name']} [{q['unit']}]" for q in m["measurements"]),
        "CHANNEL_TEXT": ", ".join(c["name"] for c in channels),
        "STATUS_TEXT": ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in m["status_bits"].items()),
        "DROPOUT_S": repr(rc.dropout_s),
        "NEST": n_est, "NX": d["n_x"], "NU": d["n_u"], "NY": d["n_y"], "NP": d["n_p"],
        "NPAR": n_par, "NFLAGS": n_par * n_est, "NCHAN": len(channels), "NDIAG": len(diag_names),
        "NFAULT": len(dm.faults),
        "OFF_Z": lay["z"], "OFF_P": lay["P"], "OFF_STATUS": lay["status"],
        "OFF_FLAG": lay["flag"],
        "OFF_Z0": lay.get("z0", -1), "OFF_P0": lay.get("P0", -1),
        "OFF_RECOVER_N": lay.get("recover_n", -1),
        "OFF_REJOIN_WARMUP_N": lay.get("rejoin_warmup_n", -1),
        "OFF_WARM_UNTIL": lay.get("warm_until", -1), "OFF_RECOVERIES": lay.get("recoveries", -1),
        "OFF_INFORMED": lay.get("informed", -1),
        "K_WRAP": k_wrap(m, warmup),
        "OFF_INFORMED_FRAC2": lay.get("informed_frac2", -1),
        "INFORMED_FRAC2": real.lit(rc.informed_fraction ** 2),
        "INFORMED_FRACTION": repr(rc.informed_fraction),
        "RECOVER_N": recover_n, "NEED_N": need_n, "NEED_EXCITED": n_on + n_settle,
        "EXC_BLOCKS": EXC_BLOCKS, "EXC_BLOCK": block, "EXC_RING": EXC_BLOCKS - 1,
        "MAX_DIAGNOSES": MAX_DIAGNOSES, "DIAG_MULTIPLE": code[MULTIPLE],
        "NZ_LIMIT": _wrap([range_literal(real, noise_limit(c.get("noise_std") or 0.0))
                           for c in channels]),
        "NOISE_FACTOR": repr(NOISE_FACTOR),
        "RANGE_LO": _wrap([range_literal(real, lo_) for lo_, _ in ranges]),
        "RANGE_HI": _wrap([range_literal(real, hi_) for _, hi_ in ranges]),
        "RANGE_TEXT": "; ".join(f"{c['name']} [{_bound(a)}, {_bound(b)}] {c['unit']}"
                                for c, (a, b) in zip(channels, ranges)),
        "FAULT_TOUCHES": _ints(touches),
        "AMBIGUOUS": _ints(_packed_bits(ambiguous_sets(dm.matrix))),
        "AMBIG_BYTES": ((1 << n_fault) + 7) // 8,
        "ACTIVE": (1 << n_est) - 1,
        "N_ON": n_on, "N_OFF": n_off, "N_SETTLE": n_settle, "WARMUP_N": warmup,
        "EXC_WINDOW": window, "EXC_MIN_N": window // 10,
        "DROPOUT_N": dropout_samples(rc.dropout_s, T),
        "CONST_P": real.array([c["value"] for c in m["constants"]]),
        "CONST_Q": real.array(config.q), "CONST_R": real.array(config.r),
        "CONST_LO": real.array(lo), "CONST_HI": real.array(hi),
        "CONST_Z0": real.array(config.z0), "CONST_P0": real.array(config.p0),
        "FL_REF": real.array(flag_ref), "FL_THR": _wrap([real.lit(v) if np.isfinite(v) else "INFINITY"
                                             for v in thr.ravel()]),
        "SCALE": real.array(scale), "EXC_LIMIT2": real.array(np.square(limits)),
        "ONE": real.lit(1.0), "FABS_SUFFIX": real.suffix,
        "PD_STRIDE": m.get("positive_definite_stride_samples", 0),
        "PD_EVERY": m.get("positive_definite_test_every_samples", 0),
        "FAULT_IS_PARAM": _ints([k == "process" for k in kinds]),
        "FAULT_PARAM": _ints(fault_param),
        "FAULT_USES": _wrap(["{" + ", ".join(map(str, u)) + "}" for u in uses], 4),
        "DMATRIX": _wrap(["{" + ", ".join(map(str, r)) + "}" for r in dm.matrix.tolist()], 2),
        "DMATRIX_MAY": _wrap(["{" + ", ".join(map(str, r)) + "}"
                              for r in (dm.matrix if dm.may is None else dm.may).tolist()], 2),
        "HAS_QUIET": int(dm.may is not None),
        "CHANNEL_SENSOR": _ints([code[s] for s in sensor_of]),
        "DIAG_ENUM": "\n".join(enum),
        "DIAG_NAMES": _strings(diag_names), "FLAG_NAMES": _strings(dm.columns),
        "FLAG_PREFIXES": _strings(dm.flags),
        "FLAG_FAULT": _ints([code[states[i]["fault"]] for i in params]),
        "EST_NAMES": _strings(dm.estimators), "STATE_NAMES": _strings(s["name"] for s in states),
        "PARAM_INDEX": _ints(params), "CHANNEL_NAMES": _strings(c["name"] for c in channels),
    }


def settings(manifest: dict, config: BankConfig, subs: dict) -> dict:
    """What was baked in, for export.json (and the README)."""
    rc = config.residuals
    return {
        "model": subs["MODEL"], "generated": manifest["model"], "precision": subs["REAL"],
        "constants_file": manifest.get("constants_file"),   # a calibrated variant's (path, sha256)
        "model_file": manifest.get("model_file"),   # a model file's (path, sha256)
        "sample_period": manifest.get("sample_period"),     # a period variant's (T, method)
        "T_s": manifest["T"], "config": Path(config.source).name,
        # per parameter a number, or per estimator where they differ (None: that flag is off)
        "thresholds_rel": _thresholds(rc, as_manifest(manifest).parameter_names,
                                      [e["name"] for e in manifest["bank"]]),
        "persistence_samples": subs["N_ON"], "clear_samples": subs["N_OFF"],
        "settle_samples": subs["N_SETTLE"], "warmup_samples": subs["WARMUP_N"],
        "dropout_samples": subs["DROPOUT_N"], "stuck_samples": subs["DROPOUT_N"],
        "excitation_window_samples": subs["EXC_WINDOW"],
        "excitation_blocks": subs["EXC_BLOCKS"], "excitation_block_samples": subs["EXC_BLOCK"],
        "needed_samples": subs["NEED_N"], "needed_excited_samples": subs["NEED_EXCITED"],
        "recover_samples": subs["RECOVER_N"] if "recover_n" in manifest["state_layout"] else None,
        "channel_ranges": {c["name"]: [None if math.isinf(v) else v for v in channel_range(c)]
                           for c in manifest["inputs"] + manifest["measurements"]},
        "max_diagnoses": subs["MAX_DIAGNOSES"], "bank_counter_wrap": subs["K_WRAP"],
        "positive_definite_test_every_samples": subs["PD_EVERY"],
        "excitation_limits": [rc.excitation_factor * q.get("noise_std", 0.0)
                              for q in manifest["inputs"]],
        "diagnosis_names": json.loads("[" + subs["DIAG_NAMES"].replace("\n", "") + "]"),
        "flag_names": json.loads("[" + subs["FLAG_NAMES"].replace("\n", "") + "]"),
        "channels": json.loads("[" + subs["CHANNEL_NAMES"].replace("\n", "") + "]"),
    }


def export_package(out: str | Path, model: str = "eha", precision: str = "double",
                   config: str | Path | BankConfig | None = None,
                   source_dir: str | Path | None = None, conformance: bool = True,
                   measure: bool = True) -> dict:
    """Write the C package of ``model``'s FDD to ``out`` (replaced atomically when complete).

    Parameters
    ----------
    out : the package folder
    model, precision : the generated model (``float``: its ``_f32`` build)
    config : bank configuration TOML (default: the model's shipped one) or a BankConfig
    source_dir : a generated folder to export instead (manifest + C), e.g. a calibrated variant
    conformance : simulate the conformance recordings and their expected outputs
    measure : compile, size and time the package (x86-64, and ARM when arm-none-eabi-gcc is
        installed) and write the numbers into README.md

    Returns the export summary (``export.json``) with ``measurements`` when measured.
    """
    folder, manifest = resolve_source(model, precision, source_dir)
    if isinstance(config, BankConfig):
        cfg = config
    else:
        cfg = load_config(tuning_manifest(manifest), config)
    subs = substitutions(manifest, cfg)
    P = subs["P"]
    summary = settings(manifest, cfg, subs)
    out = Path(out)
    with staged_directory(out, last="export.json") as stage:
        (stage / "src").mkdir()
        (stage / "tools").mkdir()
        for name in manifest["library"]["sources"] + [f"{P}.h", f"{P}_casadi.c"]:
            if not (stage / "src" / name).exists():
                shutil.copyfile(folder / name, stage / "src" / name)
        shutil.copyfile(folder / "manifest.json", stage / "manifest.json")
        files = {"fdd.h": f"src/{P}_fdd.h", "fdd.c": f"src/{P}_fdd.c",
                 "replay.c": f"tools/{P}_replay.c", "fuzz.c": f"tools/{P}_fuzz.c",
                 "Makefile": "Makefile",
                 "CMakeLists.txt": "CMakeLists.txt"}
        for tpl, dst in files.items():
            (stage / dst).write_text(fill(template_text(tpl), subs, tpl), encoding="utf-8")
        cases = []
        if conformance:
            from .conformance import write_conformance
            cases = write_conformance(stage / "conformance", manifest, cfg, source_dir)
        summary["conformance"] = cases
        measurements = None
        if measure:
            from .measure import measure_package
            measurements = measure_package(stage, P, subs["REAL"])
        summary["measurements"] = measurements
        from .readme import readme_text
        (stage / "README.md").write_text(readme_text(subs, summary), encoding="utf-8")
        write_json(stage / "export.json", summary)
    return summary
