"""The manifest: the machine-readable half of the contract in ``generated/<model>/``.

It records everything the runtime needs without importing modelgen: names, units, scales and
display units of every quantity, the constants with their values, the bank's measurement sets,
the dimensions, the carried-state layout, the C function signatures, the tool versions that
shaped the output (CasADi's is written into its C), and the sha256 of each generated file.
"""

from __future__ import annotations

import hashlib
import json

import casadi as ca

from ehafdd.contract import FORMAT_VERSION   # the contract's, shared with the runtime

from ..analysis.isolability import fault_signature_matrix
from ..spec import AugmentedParameter, ModelSpec, Quantity

GENERATOR_VERSION = "0.1.0"


def sha256_text(text: str) -> str:
    """The sha256 of ``text`` encoded as UTF-8, as hex (the manifest's file hashes)."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _quantity(q: Quantity, kind: str, spec: ModelSpec) -> dict:
    d = {"name": q.name, "kind": kind, "unit": q.unit, "scale": q.scale,
         "description": q.description, "display_unit": q.display_unit or q.unit,
         "display_factor": q.display_factor if q.display_unit else 1.0}
    if isinstance(q, AugmentedParameter):
        d.update(nominal_constant=q.nominal, nominal=spec.constant(q.nominal).value,
                 bounds=list(q.bounds), fault=q.fault, flag=q.flag)
    return d


def _range(q: Quantity) -> list[float] | None:
    """A channel's declared plausible range ``[lo, hi]`` in SI, or None (undeclared: JSON holds
    no infinity)."""
    rng = getattr(q, "range", None)
    return None if rng is None else [float(rng[0]), float(rng[1])]


def build_manifest(spec: ModelSpec, files: dict[str, str], layout: dict[str, int],
                   status_bits: dict[str, int], functions: dict, sources: list[str],
                   extra: dict | None = None) -> dict:
    """Assemble the manifest dict (deterministic: every list in declaration order)."""
    meas_names = [m.name for m in spec.measurements]
    manifest = {
        "format_version": FORMAT_VERSION,
        "kind": "estimator_bank",
        "model": spec.name,
        "description": spec.description,
        "T": spec.T,
        "discretisation": spec.discretisation,
        "truth": spec.truth,
        "dims": {"n_x": spec.n_x, "n_w": len(spec.input_states), "n_u": len(spec.inputs),
                 "n_y": len(spec.measurements), "n_p": len(spec.constants),
                 "n_est": len(spec.bank)},
        "states": [_quantity(q, "state", spec) for q in spec.states]
        + [_quantity(q, "parameter", spec) for q in spec.parameters],
        "input_states": [_quantity(q, "input_state", spec) for q in spec.input_states],
        "inputs": [dict(_quantity(q, "input", spec), sensor=getattr(q, "sensor", "") or q.name,
                        noise_std=getattr(q, "noise_std", 0.0), range=_range(q))
                   for q in spec.inputs],
        "measurements": [dict(_quantity(m, "measurement", spec), sensor=m.sensor,
                              noise_std=m.noise_std, range=_range(m)) for m in spec.measurements],
        "constants": [{"name": c.name, "value": c.value, "unit": c.unit, "why": c.why,
                       "display_unit": c.display_unit or c.unit,
                       "display_factor": c.display_factor if c.display_unit else 1.0,
                       "calibrate": (None if c.calibrate is None
                                     else [float(c.calibrate[0]), float(c.calibrate[1])])}
                      for c in spec.constants],
        "bank": [{"name": e.name, "measurements": list(e.measurements),
                  "measurement_indices": [meas_names.index(x) for x in e.measurements],
                  "sensors": [spec.measurement(x).sensor for x in e.measurements]}
                 for e in spec.bank],
        "sensors": list(spec.sensors()),
        "faults": fault_catalogue(spec),
        "dmatrix": fault_signature_matrix(spec).as_dict(),
        "default_config": _plain(spec.tuning),
        "state_layout": layout,
        "status_bits": status_bits,
        "functions": functions,
        "library": {"sources": sources, "language": "c99", "libm": True},
        "tools": {"casadi": ca.__version__, "generator": f"ehafdd {GENERATOR_VERSION}"},
        "notes": list(spec.notes),
    }
    if extra:
        manifest.update(extra)
    manifest["files"] = {path.split("/", 1)[1]: sha256_text(text)
                         for path, text in sorted(files.items())}
    return manifest


def fault_catalogue(spec: ModelSpec) -> list[dict]:
    """The bank's fault targets: each sensor (with the measurements it produces) and each
    process fault (with the augmented parameter it changes and that parameter's flag)."""
    out = [{"name": s, "kind": "sensor",
            "measurements": [m.name for m in spec.measurements if m.sensor == s]}
           for s in spec.sensors()]
    out += [{"name": q.fault, "kind": "process", "parameter": q.name, "flag": q.flag,
             "nominal_constant": q.nominal} for q in spec.parameters]
    return out


def _plain(obj):
    """A tuning mapping as JSON data (sorted keys, so the manifest stays deterministic)."""
    if isinstance(obj, dict) or hasattr(obj, "items"):
        return {str(k): _plain(v) for k, v in sorted(obj.items())}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def dumps(manifest: dict) -> str:
    """The manifest as JSON text: indented, keys in insertion order, no NaN, newline-terminated
    (deterministic)."""
    return json.dumps(manifest, indent=2, sort_keys=False, allow_nan=False) + "\n"
