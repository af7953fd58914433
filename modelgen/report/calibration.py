"""Writing a calibration: ``constants.toml``, ``report.json``, ``report.md`` and its figure.

Every file is written atomically (temporary file in the same folder, then renamed) with the
permissions the umask allows (:func:`modelgen.generate.file_mode`).
"""

from __future__ import annotations

import datetime
import io
import json
import math
import os
from pathlib import Path

import numpy as np

from ..emit.generate import write_atomic
from ..analysis.calibration import CalibrationResult

FIGURE = "calibration.png"


def _clean(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (np.floating, np.integer)):
        return _clean(obj.item())
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if math.isfinite(v) else '"nan"'
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def constants_toml(res: CalibrationResult, recordings: list[dict], accepted: bool,
                   made_for: dict | None = None) -> str:
    """The constants file: the fitted values with std and 95 % interval, the held ones, the
    model and recordings (with their sha256) they came from, and what they were made for
    (``made_for``: the model file, the bank configuration -- each ``{path, sha256}`` -- and the
    sample period), which ``--constants`` alone then runs."""
    now = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()
    lines = ["# Calibrated constants (SI), written by `ehafdd calibrate`.",
             "# Use with --constants on study, paper, diagnose, campaign, observability and export.",
             "", "[calibration]", f"model = {_toml_value(res.model)}",
             f"created = {_toml_value(now)}", f"accepted = {_toml_value(accepted)}",
             f"method = {_toml_value(res.method['kind'])}",
             f"fitted = {_toml_value(list(res.fitted))}"]
    if res.warnings:
        lines.append(f"warnings = {_toml_value(res.warnings)}")
    made = made_for or {}
    for key in ("model_file", "bank"):
        if made.get(key):
            lines += [f"{key} = {_toml_value(made[key]['path'])}",
                      f"{key}_sha256 = {_toml_value(made[key]['sha256'])}"]
    if made.get("sample_period"):
        lines.append(f"sample_period = {_toml_value(str(made['sample_period']))}")
    for rec in recordings:
        lines += ["", "[[calibration.recording]]", f"path = {_toml_value(rec['path'])}",
                  f"sha256 = {_toml_value(rec['sha256'])}", f"role = {_toml_value(rec['role'])}",
                  f"duration_s = {_toml_value(rec['duration_s'])}"]
    for name, f in res.fitted.items():
        lines += ["", f"[constants.{name}]", f"value = {_toml_value(f['value'])}",
                  f"std = {_toml_value(f['std'])}",
                  f"interval95 = {_toml_value(f['interval95'])}",
                  f"nominal = {_toml_value(f['nominal'])}", f"unit = {_toml_value(f['unit'])}"]
    for name, h in res.held.items():
        lines += ["", f"[held.{name}]", f"value = {_toml_value(h['value'])}",
                  f"unit = {_toml_value(h['unit'])}", f"why = {_toml_value(h['why'])}"]
    return "\n".join(lines) + "\n"


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def report_markdown(res: CalibrationResult, figure: str | None) -> str:
    """The calibration report as Markdown: warnings, fitted and held constants, symmetries,
    correlation, fit, method (``figure``: the PNG to link, or None)."""
    L = [f"# Calibration of model `{res.model}`", ""]
    if res.warnings:
        L += ["**Warnings -- these constants were not accepted as the new nominal:**", ""]
        L += [f"- {w}" for w in res.warnings] + [""]
    L += ["## Fitted constants", "",
          "| constant | value | std | 95 % interval | nominal | change | GN std | inflation |",
          "|---|---|---|---|---|---|---|---|"]
    for n, f in res.fitted.items():
        ch = "-" if f["change_rel"] is None else f"{100 * f['change_rel']:+.2f} %"
        infl = "-" if f["inflation"] is None else f"{f['inflation']:.2f}"
        lo, hi = f["interval95"]
        L.append(f"| {n} [{f['unit']}] | {_fmt(f['value'])} | {_fmt(f['std'])} | "
                 f"[{_fmt(lo)}, {_fmt(hi)}] | {_fmt(f['nominal'])} | {ch} | "
                 f"{_fmt(f['std_gauss_newton'])} | {infl} |")
    L += ["", "std: Gauss-Newton covariance inflated for autocorrelated residuals (Newey-West, "
          f"bandwidth {res.method['newey_west_bandwidth_grid_steps']} grid steps of "
          f"{res.method['grid_s'] * 1e6:.0f} us); inflation = std / plain Gauss-Newton std.", "",
          "## Held constants", "", "| constant | value | why |", "|---|---|---|"]
    for n, h in res.held.items():
        L.append(f"| {n} [{h['unit']}] | {_fmt(h['value'])} | {h['why']} |")
    L += ["", "## Symmetries (what the data cannot separate)", ""]
    if res.symmetries:
        for s in res.symmetries:
            how = (f"sensitivities parallel to {abs(s['cosine']):.4f}" if "cosine" in s
                   else f"relative singular value {s['sigma_rel']:.2g}")
            dirs = ", ".join(f"{k} {v:+.2f}" for k, v in s["direction"].items())
            L.append(f"- {{{', '.join(s['constants'])}}} ({how}; unseen direction of relative "
                     f"changes: {dirs}): {s['meaning']}")
    else:
        L.append("- none found")
    L += ["", "## Correlation of the fitted constants", "",
          "| | " + " | ".join(res.correlation["names"]) + " |",
          "|---" * (len(res.correlation["names"]) + 1) + "|"]
    for n, row in zip(res.correlation["names"], res.correlation["matrix"]):
        L.append(f"| {n} | " + " | ".join(f"{x:+.2f}" for x in row) + " |")
    chans = list(next(iter(res.fit_pct.values())))
    L += ["", "## Fit", "", "| recording | role | " +
          " | ".join(f"fit {m} [%] | without noise | colour {m}" for m in chans) + " |",
          "|---|---|" + "---|---|---|" * len(chans)]
    roles = {r["name"]: "fit" for r in res.recordings}
    roles.update({r["name"]: "validation" for r in res.validation})
    clean = res.method.get("fit_without_noise_pct", {})
    for rec, f in res.fit_pct.items():
        cells = " | ".join(f"{f[m]:.2f} | {clean.get(rec, {}).get(m, float('nan')):.2f} | "
                           f"{res.colour[rec][m]:.2f}" for m in f)
        L.append(f"| {rec} | {roles.get(rec, '')} | {cells} |")
    L += ["", "fit % = 100 (1 - |y - y_sim| / |y - mean y|) on the block-averaged grid; without "
          "noise: the same with the declared sensor noise's share of |y - y_sim|^2 removed (what "
          "the model misses; the acceptance test, >= 98 %); colour = residual RMS / its white "
          "part (1 for white residuals).", ""]
    m = res.method
    L += ["## Method", "", f"- {m['kind']}; grid {m['grid_s'] * 1e6:.0f} us "
          f"({m['samples_per_grid_step']} samples per step), shooting nodes every "
          f"{m['node_s'] * 1e3:.2f} ms, {m['iterations']} iterations ({m['status']}), "
          f"{res.seconds:.1f} s in all.", f"- equation-error start: {m['equation_error']}.", ""]
    if figure:
        L += [f"![measured and simulated]({figure})", ""]
    return "\n".join(L)


def write_figure(res: CalibrationResult, path: Path) -> Path:
    """Draw measured against simulated outputs and the residuals of every recording into ``path``;
    returns it."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(res.traces)
    n_y = len(next(iter(res.traces.values()))["names"])
    fig, axes = plt.subplots(2 * n_y, len(names), figsize=(5.5 * len(names), 2.2 * 2 * n_y),
                             squeeze=False, sharex="col")
    for c, rec in enumerate(names):
        tr = res.traces[rec]
        for j, m in enumerate(tr["names"]):
            ax = axes[2 * j, c]
            ax.plot(tr["t"], tr["y"][j], lw=0.8, label="measured")
            ax.plot(tr["t"], tr["yhat"][j], lw=0.8, ls="--", label="simulated")
            ax.set_ylabel(f"{m} [SI]")
            ax.set_title(f"{rec} ({tr['role']}): {m}, fit {res.fit_pct[rec][m]:.1f} %",
                         fontsize=8)
            ax.legend(fontsize=7)
            ax = axes[2 * j + 1, c]
            ax.plot(tr["t"], tr["y"][j] - tr["yhat"][j], lw=0.5, color="C3")
            ax.set_ylabel(f"{m} residual")
        axes[-1, c].set_xlabel("t [s]")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return write_atomic(path, buf.getvalue())


def write_outputs(res: CalibrationResult, out: str | Path, recordings: list[dict], figures: bool = True,
                  made_for: dict | None = None) -> dict:
    """Write the calibration folder; returns the paths.  ``constants.toml`` only when the fit
    raised no warning (else ``constants.rejected.toml``, which ``--constants`` refuses);
    ``made_for`` as :func:`constants_toml` records it (also in ``report.json``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    accepted = not res.warnings
    paths = {}
    fig = None
    if figures:
        paths["figure"] = str(write_figure(res, out / FIGURE))
        fig = FIGURE
    name = "constants.toml" if accepted else "constants.rejected.toml"
    paths["constants"] = str(write_atomic(out / name, constants_toml(res, recordings,
                                                                      accepted, made_for).encode()))
    if accepted and (out / "constants.rejected.toml").exists():
        os.unlink(out / "constants.rejected.toml")
    if not accepted and (out / "constants.toml").exists():
        os.unlink(out / "constants.toml")   # a stale accepted file must not survive a bad refit
    data = _clean(dict(res.as_json(), accepted=accepted, files=paths,
                       recording_files=recordings, made_for=made_for or {}, seconds=res.seconds))
    paths["json"] = str(write_atomic(out / "report.json",
                                     (json.dumps(data, indent=2) + "\n").encode()))
    paths["markdown"] = str(write_atomic(out / "report.md",
                                         report_markdown(res, fig).encode()))
    return paths
