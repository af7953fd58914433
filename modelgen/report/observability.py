"""The observability report for people and tools: JSON, Markdown and a PNG, written atomically."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from ..emit.generate import write_atomic

# -- output ---------------------------------------------------------------------------------------

def _clean(obj):
    """JSON-ready copy: numpy to Python, non-finite floats to None, private keys dropped."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def _drop_arrays(obj):
    if isinstance(obj, dict):
        return {k: _drop_arrays(v) for k, v in obj.items()
                if k not in ("t", "ranks", "conditions") or not isinstance(v, np.ndarray)}
    if isinstance(obj, list):
        return [_drop_arrays(v) for v in obj]
    return obj


def to_json(report: dict) -> str:
    """The report as JSON text (no NaN or inf: an unbounded value is null)."""
    return json.dumps(_clean(_drop_arrays(report)), indent=2, allow_nan=False) + "\n"


def write_figure(report: dict, path: Path) -> Path:
    """PNG of the Gramian's smallest singular value along the trajectory (and the estimates)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig_data = report["_figure"]
    series = fig_data["series"]
    has_ekf = any(len(v) > 2 for v in series.values())
    n_par = len(report["state_names"]) - len(report["model_vs_truth_rms"])
    fig, axes = plt.subplots(2 + (n_par if has_ekf else 0), 1, figsize=(8, 7 + 2 * has_ekf),
                             sharex=True)
    ax = axes[0]
    for name, v in series.items():
        t, smin = v[0], v[1]
        ax.semilogy(t + 0.5 * report["short_window_s"], np.maximum(smin, 1e-300), label=name)
    ax.axvspan(report["window"]["start_s"], report["window"]["start_s"]
               + report["window"]["length_s"], color="0.9", zorder=0, label="report window")
    ax.set_ylabel(f"min sv of Gramian\n({report['short_window_s'] * 1e3:.0f} ms windows)")
    ax.legend(fontsize=8, ncol=4)
    ax.set_title(f"{report['model']}: observability along the nominal trajectory "
                 f"({report['command']['offset']:g} + {report['command']['amplitude']:g} "
                 f"sin({report['command']['omega_rad_s']:g} t) {report['command']['unit']})")
    ax = axes[1]
    t, z = fig_data["t"], fig_data["z"]
    scales = report["state_scales"]
    for i, name in enumerate(report["state_names"][:len(report["model_vs_truth_rms"])]):
        ax.plot(t, z[:, i], label=f"{name} / {scales[i]:g}")
    ax.set_ylabel("truth state (scaled)")
    ax.legend(fontsize=8, ncol=4)
    if has_ekf:
        for j in range(n_par):
            ax = axes[2 + j]
            for name, v in series.items():
                ax.plot(v[2], v[3][:, j], lw=0.7, label=name)
            ax.axhline(1.0, color="k", lw=0.5)
            ax.set_ylabel(f"EKF {report['state_names'][-n_par + j]} / nominal")
            ax.legend(fontsize=8, ncol=4)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    import io
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=110)
    finally:
        plt.close(fig)
    return write_atomic(path, buf.getvalue())


def _fmt(x, digits: int = 3) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "**no**"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if not math.isfinite(x):
        return "unbounded"
    return f"{x:.{digits}g}"


def _pct(x) -> str:
    if x is None:
        return "n/a"
    return "unbounded" if not math.isfinite(x) else f"{100 * x:.3g} %"


def _table(head: Sequence[str], rows: Sequence[Sequence]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out + [""]


def to_markdown(report: dict, figure: str | None = None) -> str:
    """The report as Markdown for people (tables; ``figure`` the PNG's file name)."""
    r = report
    E = r["estimators"]
    faults = list(next(iter(E.values()))["crlb_rel_std"])
    n = r["n_states"]
    cmd = r["command"]
    L = [f"# Observability, identifiability and isolability: `{r['model']}`", "",
         f"{r['description']}.  Bank: " + ", ".join(f"{k} ({'+'.join(v['measurements'])})"
                                                   for k, v in E.items())
         + f"; {n} estimator states ({', '.join(r['state_names'])}).", "",
         *([f"Model file `{r['model_file']['path']}` (sha256 {r['model_file']['sha256']}).", ""]
           if r.get("model_file") else []),
         *([f"Operating point: scenario `{r['scenario']['name']}` "
            f"(`{r['scenario']['scenario']}`: its command, duration and plant).", ""]
           if r.get("scenario") else []),
         f"Nominal trajectory: the truth model `{r['truth']}` (closed loop, noise-free, nominal "
         f"parameters) driven by {cmd['offset']:g} + {cmd['amplitude']:g} "
         f"sin({cmd['omega_rad_s']:g} t) {cmd['unit']} for {r['run_s']:g} s at "
         f"T = {r['T'] * 1e6:g} us.  Report window: "
         f"{r['window']['start_s']:g} s + {r['window']['length_s']:.4g} s (one period of the "
         f"command; {r['window']['samples']} samples).  Sensor noise (std per sample): "
         + ", ".join(f"{k} {v:g}" for k, v in r["noise_std"].items())
         + f" (SI).  Filter tuning: `{r['config']}`.  Computed in {r['runtime_s']:.1f} s.", ""]
    if r["warnings"]:
        L += ["**Warnings**", ""] + [f"- {w}" for w in r["warnings"]] + [""]
    L += ["## Summary", ""]
    head = ["estimator", "measurements", "nonlinear rank", "observable", "cond (codistr.)",
            "linearised rank", "Gramian min sv", "Gramian cond"]
    for f in faults:
        head += [f"CRLB {f}", f"EKF spread {f}", f"identifiable {f}"]
    rows = []
    for k, e in E.items():
        row = [k, "+".join(e["measurements"]), f"{e['nonlinear_rank']} / {n}",
               _fmt(e["observable"]),
               _fmt(e["condition_number"]), f"{e['linearized_rank']} / {n}",
               _fmt(e["gramian_min_singular_value"]), _fmt(e["gramian_condition_number"])]
        for f in faults:
            row += [_pct(e["crlb_rel_std"][f]), _pct(e["ekf_rel_std"][f]),
                    _fmt(e["identifiable"][f])]
        rows.append(row)
    L += _table(head, rows)
    L += ["CRLB: Cramer-Rao lower bound on the relative std over the report window (constant "
          "parameters, no prior).  EKF spread: std of the estimate / truth - 1 of the shipped "
          "filter over the same window of a fault-free noisy run.  A parameter is flagged "
          "practically unidentifiable when 3 x CRLB exceeds its residual threshold.", ""]

    L += ["## Nonlinear observability", "",
          "The codistribution is spanned by the gradients d(L^k h_j)/dz, k = 0 .. n-1, of the "
          "Lie derivatives of each measurement along the dynamics, built symbolically with "
          "CasADi.  "
          f"Input side: {r['input_treatment']}; the gradients are taken with respect to the "
          "estimator state only (the input state is known).  Rank test: singular values above "
          "s_max * max(m, n) * eps after dividing every row by its norm (rows of different "
          "derivative order differ by (1/s)^k); columns in the model's scaled coordinates.", ""]
    head = ["estimator", "generic rank", "rank along trajectory (min)", "full-rank fraction",
            "cond median", "cond max (at t)", "cond, rows not equilibrated", "rank test in SI"]
    rows = [[k, f"{e['nonlinear_rank_generic']} / {n}", f"{e['nonlinear_rank']} / {n}",
             _fmt(e["full_rank_fraction"]), _fmt(e["condition_number"]),
             f"{_fmt(e['condition_number_max'])} ({e['condition_number_t_worst']:.3f} s)",
             _fmt(e["condition_number_unequilibrated"]), f"{e['nonlinear_rank_si']} / {n}"]
            for k, e in E.items()]
    L += _table(head, rows)
    L += ["The same matrix in SI units (x in m, Ksd in N m/rad, beta in Pa, ...) has columns "
          "that differ by about twelve orders of magnitude, so a plain rank test finds only the "
          "well-scaled directions (last column): it is not a statement about observability.", "",
          "Where the rank drops (each row: rank at a special point):", ""]
    points = [p["point"] for p in next(iter(E.values()))["rank_drops"]]
    L += _table(["point"] + list(E), [[pt] + [f"{e['rank_drops'][i]['rank']} / {n}"
                                             for e in E.values()] for i, pt in enumerate(points)])
    L += ["At rest every state derivative is zero, so the parameters (which act only through "
          "the motion: Ksd multiplies x, beta multiplies the net flow into the chambers) have zero "
          "gradient at every order: the parameter columns vanish.  Away from equilibrium the "
          "higher Lie derivatives restore the rank even where one state crosses zero.", ""]

    L += ["## Frozen linearisation", "",
          "At points of the trajectory the model is frozen: A = d xdot/dz, C = dh/dz (scaled), and "
          "the observability matrix [C; CA; ...; CA^(n-1)] is ranked here and by python-control's "
          "`obsv` (reference), rows equilibrated.  PBH: rank [A; C] at the eigenvalue 0.", ""]
    head = ["estimator", "t [s]", "rank", "obsv rank", "PBH rank [A;C]",
            "singular values (equilibrated)"]
    rows = []
    for k, e in E.items():
        for p in e["linearized_points"]:
            rows.append([k, f"{p['t']:.4f}", p["rank"], p["rank_obsv"], p["pbh_rank"],
                         ", ".join(_fmt(s, 2) for s in p["singular_values"])])
    L += _table(head, rows)
    n_par = len(faults)
    L += [f"Why a single-output subset stays at rank {n} - 1 although its nonlinear rank is full: "
          f"the {n_par} parameter states are constant, so {n_par} rows of A are zero and "
          f"rank A <= {n - n_par}; the eigenvalue 0 then has geometric multiplicity >= {n_par}, "
          f"and one output can observe at most one independent eigenvector per eigenvalue "
          f"(PBH: rank [A; C] <= {n - n_par} + 1 = {n - n_par + 1} < {n}).  A frozen linearisation "
          "sees each parameter only as a constant offset of the derivatives it multiplies; the "
          "nonlinear (and the time-varying) analysis sees it through the trajectory's variation -- "
          "its effect scales with x, v, Pm and i_v as they change, which separates the two "
          "parameters from each other and from the states.  Two outputs (E1) give two "
          "independent directions at the eigenvalue 0, and the frozen rank can be full.", ""]

    L += ["## Observability Gramian of the time-varying linearisation", "",
          "W = sum_k Phi(k, k0)' H' H Phi(k, k0) over the report window, Phi the product of the "
          "EKF's own discrete Jacobians F along the estimator model driven by the trajectory's "
          "input (scaled states and outputs, unweighted).  The empirical Gramian simulates the "
          "nonlinear discrete model from z(k0) +- eps e_i (eps = 1e-4) and agrees with it.  The "
          "Fisher information is the same sum weighted by R^-1.", ""]
    L += _table(["estimator", "min sv", "max sv", "cond", "empirical min sv"],
                [[k, _fmt(e["gramian_min_singular_value"]), _fmt(e["gramian_max_singular_value"]),
                  _fmt(e["gramian_condition_number"]),
                  _fmt(e["empirical_gramian_min_singular_value"])] for k, e in E.items()])
    if figure:
        L += [f"![Smallest singular value of the Gramian along the trajectory]({figure})", "",
              f"The figure shows the smallest singular value of the Gramian of consecutive "
              f"{r['short_window_s'] * 1e3:.0f} ms windows along the trajectory, the trajectory, "
              "and the EKF estimates of the fault-free run.", ""]
    L += ["### Excitation sweep", "",
          "The same window for commands of other amplitude and frequency (offset unchanged): "
          "Gramian min singular value / CRLB of each parameter.  More amplitude or frequency "
          "means more variation of the states through which the parameters are seen.", ""]
    q0 = r.get("range_state") or {"name": "x", "unit": "m", "display_unit": "mm",
                                  "display_factor": 1e3}
    unit = q0["display_unit"] or q0["unit"]
    head = ["amplitude", "omega [rad/s]", f"{q0['name']} range [{unit}]"]
    for k in E:
        head += [f"{k} min sv"] + [f"{k} CRLB {f}" for f in faults]
    rows = []
    for s in r["sweep"]:
        row = [f"{s['command']['amplitude']:g}", f"{s['command']['omega_rad_s']:g}",
               f"{s['state_range'][0] * q0['display_factor']:.3g} .. "
               f"{s['state_range'][1] * q0['display_factor']:.3g}"]
        for k in E:
            es = s["estimators"][k]
            row += [_fmt(es["gramian_min_singular_value"])]
            row += [_pct(es["crlb_rel_std"][f]) for f in faults]
        rows.append(row)
    L += _table(head, rows)

    L += ["## Identifiability of the parameters", "",
          "Fisher information of (initial augmented state) from the measured outputs along the "
          "estimator model's trajectory, weighted by the sensors' noise; the parameters are "
          "states, "
          "so the sensitivity to the initial augmented state is exactly the parameter "
          "sensitivity.  CRLB = sqrt(diag(FIM^-1)) relative to nominal.  The input noise is not in "
          "the bound (errors in variables); the EKF run includes it.", ""]
    head = ["estimator", "parameter", "CRLB window", "CRLB whole run",
            "CRLB short windows (median)",
            "EKF spread", "EKF bias", "EKF own sqrt(P)", "limit (threshold / 3)", "identifiable",
            "in short windows"]
    rows = []
    for k, e in E.items():
        for f in faults:
            rows.append([k, f, _pct(e["crlb_rel_std"][f]), _pct(e["crlb_rel_std_run"][f]),
                         _pct(e["crlb_rel_std_short_window"][f]),
                         _pct(e["ekf_rel_std"][f]), _pct(e.get("ekf_rel_bias", {}).get(f)),
                         _pct(e.get("ekf_rel_std_predicted", {}).get(f)),
                         _pct(e["identifiable_limit"][f]), _fmt(e["identifiable"][f]),
                         _fmt(e["identifiable_short_window"][f])])
    L += _table(head, rows)
    L += ["Reading the table: the CRLB assumes the parameters constant over the window and no "
          "prior; the EKF models them as random walks (the configured Q), so it forgets old data "
          "within milliseconds to follow a fault quickly, and its spread is set by that memory: "
          "compare it with the bound over short windows and with the filter's own sqrt(P).  The "
          "EKF bias is model error (the lumped estimator model against the two-chamber truth), "
          "which no bound on the variance covers.  Where the data are weak the filter's estimate "
          "stays near its prior -- the nominal value, which in a fault-free run is also the "
          "truth -- so a small fault-free spread there does not mean the parameter is well "
          "determined: its own sqrt(P) and the short-window bound say how well a *change* would "
          "be followed.  A single-output estimator separates the two parameters only through the "
          "trajectory's variation, which short windows hardly contain; the widest bound is beta "
          "from the pressure alone, whose EKF estimate is weak and noise-driven.", ""]

    ph = r["physical_parameters"]
    L += ["## Physical parameters from model parameters", "",
          "The model coefficients (the linearisation at rest, as the paper's A21 ... B31) as "
          "functions of the physical parameters.  Indirect approach (Isermann): estimate the "
          "coefficients, then solve for the physical parameters.", ""]
    L += _table(["coefficient", "row", "column", "value (SI)", "in physical parameters"],
                [[c["name"], c["row"], c["column"], _fmt(c["value"], 4), f"`{c['formula']}`"]
                 for c in ph["coefficients"]])
    L += [f"Rank of the exponent matrix: {ph['rank']} for {len(ph['parameters'])} physical "
          f"parameters involved ({', '.join(ph['parameters'])}).", "",
          "- Recoverable from the coefficients alone: "
          + (", ".join(ph["recoverable_alone"]) or "none") + ".",
          "- Only in combination: " + (", ".join(ph["only_in_combination"]) or "none") + ".",
          "- Not involved in the coefficients: " + (", ".join(ph["not_involved"]) or "none") + ".",
          "- Scalings that leave every coefficient unchanged (multiply each parameter by "
          "lambda^power): " + ("; ".join("{" + ", ".join(f"{k}: {v:+d}" for k, v in s.items()) + "}"
                                         for s in ph["invariant_scalings"]) or "none") + ".", ""]
    head = ["augmented parameter", "fault", "carried by",
            "recoverable once these are known (minimal sets)"]
    rows = [[k, v["fault"], ", ".join(v["coefficients"]),
             "; ".join("{" + ", ".join(s) + "}" if s else "nothing"
                       for s in v["minimal_known_sets"])
             or "not recoverable"] for k, v in ph["augmented"].items()]
    L += _table(head, rows)
    L += ["The bank estimates the augmented parameters directly with the other constants at their "
          "declared values -- one of the known sets above; without them only the invariant "
          "combinations are determined.", ""]

    sig = r["signature_matrix"]
    L += ["## Isolability", "",
          "Theoretical fault signature matrix: a sensor fault disturbs every flag of an estimator "
          "that uses that sensor; a process fault raises its parameter's flag in every estimator "
          "that observes the parameter (nonlinear rank test).", ""]
    L += _table(["fault"] + sig["flags"],
                [[f] + row for f, row in zip(sig["faults"], sig["matrix"])])
    L += ["Distinguishable pairs (different rows): "
          + (", ".join(f"{a}/{b}" for a, b in r["isolable_pairs"]) or "none") + ".", "",
          "Not distinguishable: " + (", ".join(f"{a}/{b}" for a, b in r["not_isolable_pairs"])
                                     or "none") + ".", "",
          "Strongly isolable (each raises a flag the other does not): "
          + (", ".join(f"{a}/{b}" for a, b in r["strongly_isolable_pairs"]) or "none") + ".", "",
          _inputs_note(r.get("inputs")), ""]
    L += _robustness_section(r)
    return "\n".join(L)


def _robustness_section(r: dict) -> list[str]:
    """The tolerance table, sorted by the smallest tolerance: which constant the bank cannot
    afford to get wrong."""
    rb = r.get("robustness")
    if not rb:
        return []
    w = rb["weakest"]
    L = ["## Robustness to errors in the model's constants", "",
         "Sensitivity `S = d(estimate / nominal) / d(constant_model / constant_true)` of every "
         "estimator's parameter estimate (first-order bias of the misspecified EKF with the bank's "
         "tuning, averaged over the window), and the tolerance `(threshold - |b0|) / |S|`: the "
         "relative error of the constant that moves the estimate from its fault-free bias `b0` "
         "to its flag's threshold, i.e. a false alarm on a fault-free actuator.", ""]
    if w:
        sim = w.get("simulated") or {}
        if "tolerance" in sim:
            side = {1: " (larger than nominal)", -1: " (smaller than nominal)"}.get(
                sim.get("sign"), "")
            by = (f"the {sim['flag']} flag rises on a fault-free actuator{side}"
                  if sim.get("flag") else f"{sim['breaks']}{side}" if sim.get("breaks")
                  else "no flag rises")
            L += [f"**The bank cannot afford to get `{w['constant']}` wrong by more than "
                  f"{_pct(w['tolerance'])}**: beyond it {by} (simulated).", ""]
        else:
            lim = w.get("nonlinear", w)
            L += [f"**The bank cannot afford to get `{w['constant']}` wrong by more than "
                  f"{_pct(w['tolerance'])}**: beyond it {lim['estimator']}'s {lim['fault']} "
                  "estimate leaves its threshold on a fault-free actuator.", ""]
    rows = [[x["constant"], x["estimator"], x["fault"], f"{x['sensitivity']:+.3g}",
             "flag off" if x.get("flag_off") else _pct(x["tolerance"])]
            for x in rb["ranking"][:15]]
    L += _table(["constant", "estimator", "estimate", "sensitivity", "tolerance"], rows)
    checked = rb.get("simulated")
    L += ["", "Per constant, sorted by the smallest tolerance (the first ones checked with the "
          "nonlinear filters, which a large error seldom leaves linear"
          + ("; and by simulation: fault-free noisy runs of the compiled bank with the "
             "configuration in use, its flags, thresholds and persistence, on the same command, "
             "the plant's constant moved until a flag's persisted peak reaches its threshold -- "
             "what a campaign sees; the tolerance is then the simulated one" if checked else "")
          + "):", ""]
    rows = []
    for c, x in rb.get("per_constant", {}).items():
        nl = x.get("nonlinear")
        lim = nl if nl and nl.get("estimator") else x
        model_side = x.get("model_side", x["tolerance"])
        row = [c, _pct(x["tolerance"]), f"{lim['estimator']} {lim['fault']}",
               _pct(x["first_order"]), _pct(model_side) + (f" ({nl['method']})" if nl else "")]
        if checked:
            sm = x.get("simulated") or {}
            if "tolerance" in sm:
                ratio = x["ratio_model_to_simulated"]
                sign = {1: " +", -1: " -"}.get(sm.get("sign"), "")
                first = sm.get("flag") or sm.get("breaks")
                row += [_pct(sm["tolerance"]) + (f"{sign}, {first}" if first else ""),
                        ("yes" if x["agrees"] else "**no**")
                        + (f" ({ratio:.2g}x)" if math.isfinite(ratio) and ratio > 0 else "")]
            else:
                row += [sm.get("skipped", "not checked"), "-"]
        rows.append(row)
    head = ["constant", "tolerance", "limited by (model side)", "first-order", "model side"]
    if checked:
        head += ["simulated (sign, first flag)",
                 f"model side within {checked['agree_factor']:g}x"]
    L += _table(head, rows)
    return L + [""]


def _inputs_note(inputs) -> str:
    measured = [i for i in inputs or [] if i.get("sensor")]
    if inputs is not None and not measured:
        return ("The inputs (" + ", ".join(i["name"] for i in inputs) + ") are known exactly, "
                "not measured: no sensor fault reaches every estimator through them.")
    return ("The inputs (measured, e.g. the coil current) drive every estimator: a fault on their "
            "sensor would raise every flag; the spec declares no fault for them (as in the "
            "paper).")


def write_report(report: dict, json_path: str | Path | None = None,
                 md_path: str | Path | None = None) -> list[Path]:
    """Write JSON and/or Markdown (with the PNG beside it, ``<stem>_gramian.png``) atomically."""
    written = []
    if json_path:
        p = Path(json_path)
        write_atomic(p, to_json(report).encode("utf-8"))
        written.append(p)
    if md_path:
        p = Path(md_path)
        png = p.with_name(f"{p.stem}_gramian.png")
        write_figure(report, png)
        write_atomic(p, to_markdown(report, png.name).encode("utf-8"))
        written += [p, png]
    return written


