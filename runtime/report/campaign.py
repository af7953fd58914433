"""The campaign's ``summary.md`` and ROC figures, for people."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.atomic import savefig
from ..io.detector_config import ALL_TESTS, TEST_TITLES, TESTS


def _ms(x) -> str:
    return "-" if x is None else f"{x * 1e3:.1f}"


def _pct(p: dict | None) -> str:
    if not p or p["p"] is None:
        return "-"
    return f"{100 * p['p']:.1f} % ({p['k']}/{p['n']})"


def summary_markdown(s: dict) -> str:
    """The campaign's ``summary.md`` from its summary dict: verdict, per fault class, confusion
    matrices, D-matrix, ROC, threshold design."""
    L = [f"# Campaign {s['campaign']}", "",
         f"{s['description']}" if s["description"] else "",
         f"Model `{s['model']}`, bank configuration `{s['bank_config']}`, campaign file "
         f"`{s['campaign_file']}` (sha256 `{s['sha256'][:12]}`), seed {s['seed']}, "
         f"{s['runs']['total']} runs of {s['duration_s']} s: {s['runs']['fault_free']} fault-free, "
         f"{s['runs']['faulty']} with a fault, {s['runs']['failed']} failed. Fault-free operating "
         f"time (fault-free runs and the time before each fault, after the warm-up): "
         f"{s['fault_free_hours']} h.", "",
         "Detection: a flag up at or after the fault start (delay from the start). Isolation: "
         "the final settled diagnosis equals the fault (delay: when it began to hold). False "
         "alarm: a flag before the fault start or in a fault-free run (counted once per run).", ""]
    L += ["## Verdict", "", "| runs | test | correct isolation | 95 % CI | false alarms | "
          "fault-free h | >= 99 % and none |", "|---|---|---|---|---|---|---|"]
    for name, tests in s["verdict"].items():
        for t, v in tests.items():
            ci = v["correct_isolation_ci95"]
            iso = "-" if v["correct_isolation"] is None else f"{100 * v['correct_isolation']:.1f} %"
            cis = "-" if not ci else f"{100 * ci[0]:.1f}-{100 * ci[1]:.1f} %"
            fa = "unknown" if v["false_alarms"] is None else v["false_alarms"]
            L.append(f"| {name} | {TEST_TITLES[t]} | {iso} | {cis} | "
                     f"{fa} | {v['fault_free_hours']} | "
                     f"{'yes' if v['meets_99_percent_and_no_false_alarm'] else 'no'} |")
    reasons = sorted({v["reason"] for tests in s["verdict"].values() for v in tests.values()
                      if v.get("reason")})
    if reasons:
        L += ["", "**Not known from these runs** (no evidence is not a result):", ""]
        L += [f"- {r}" for r in reasons]
    dead = {g: v for g, v in s.get("groups", {}).items() if v.get("reason")}
    if dead:
        L += ["", "**Groups without statistics:**", ""]
        L += [f"- {g}: {v['reason']} ({v['failed']} of {v['runs']} runs)" for g, v in dead.items()]
    blocks = [("all runs", s["statistics"])] + [(f"subset `{k}` (and the fault-free runs)",
                                                 v["tests"]) for k, v in s["subsets"].items()]
    for title, blk in blocks:
        L += ["", f"## Per fault class: {title}", ""]
        for t in ALL_TESTS:
            b = blk[t]
            L += [f"### {TEST_TITLES[t]}", "",
                  "| class | runs | P(detect) | P(isolate) | first alarm right | detection "
                  "median / p95 [ms] | isolation median / p95 [ms] |",
                  "|---|---|---|---|---|---|---|"]
            for c, v in b["classes"].items():
                if "detection" not in v:
                    L.append(f"| {c} | {v['runs']} | - | clean {_pct(v['clean'])} | - | - | - |")
                    continue
                dd, di = v["detection_delay"], v["isolation_delay"]
                L.append(f"| {c} | {v['runs']} | {_pct(v['detection'])} | {_pct(v['isolation'])} "
                         f"| {_pct(v['first_alarm_correct'])} | {_ms(dd['median_s'])} / "
                         f"{_ms(dd['p95_s'])} | {_ms(di['median_s'])} / {_ms(di['p95_s'])} |")
            fa = b["false_alarms"]
            if fa.get("reason"):
                L += ["", f"False alarms: unknown ({fa['reason']}).", ""]
            else:
                L += ["", f"False alarms: {fa['false_alarms']} in {fa['hours']} h "
                      f"({fa['per_hour']} per hour; 95 % upper bound {fa['upper95_per_hour']} "
                      f"per hour); fault-free runs only: "
                      f"{fa['fault_free_runs_only']['false_alarms']} in "
                      f"{fa['fault_free_runs_only']['hours']} h.", ""]
        if title == "all runs":
            L += ["### Per group (bank threshold / combined)", "",
                  "| group | runs | P(detect) | P(isolate) | isolation median / p95 [ms] | "
                  "combined P(isolate) | combined isolation median / p95 [ms] |",
                  "|---|---|---|---|---|---|---|"]
            for g, v in blk["threshold"]["groups"].items():
                c = blk["combined"]["groups"][g]
                if "detection" not in v:
                    L.append(f"| {g} | {v['runs']} | - | clean {_pct(v['clean'])} | - | "
                             f"clean {_pct(c['clean'])} | - |")
                    continue
                L.append(f"| {g} | {v['runs']} | {_pct(v['detection'])} | {_pct(v['isolation'])} | "
                         f"{_ms(v['isolation_delay']['median_s'])} / "
                         f"{_ms(v['isolation_delay']['p95_s'])} | {_pct(c['isolation'])} | "
                         f"{_ms(c['isolation_delay']['median_s'])} / "
                         f"{_ms(c['isolation_delay']['p95_s'])} |")
            L += ["", "## Confusion matrices (true fault x diagnosis)", ""]
            for t in ALL_TESTS:
                cm = blk[t]["confusion"]
                L += [f"### {TEST_TITLES[t]}", "",
                      "| true \\ diagnosis | " + " | ".join(cm["diagnosis"]) + " |",
                      "|---|" + "---|" * len(cm["diagnosis"])]
                for c, row in zip(cm["true"], cm["counts"]):
                    L.append(f"| {c} | " + " | ".join(str(v) for v in row) + " |")
                L.append("")
    L += ["## D-matrix with the innovation columns", "",
          "| fault | " + " | ".join(s["dmatrix"]["columns"]) + " |",
          "|---|" + "---|" * len(s["dmatrix"]["columns"])]
    for f, row in s["dmatrix"]["rows"].items():
        L.append(f"| {f} | " + " | ".join(str(v) for v in row) + " |")
    L += ["", "## ROC curves", "",
          "P(detect) over the faulty runs against false alarms per hour of fault-free time, "
          "sweeping every threshold of a test by a common factor (1 = the thresholds in use).", ""]
    for t in TESTS:
        L.append(f"![{TEST_TITLES[t]}]({s['roc'][t]['png']})")
        if s["roc"][t].get("reason"):
            L.append(f"({TEST_TITLES[t]}: {s['roc'][t]['reason']}.)")
    L += ["", f"## Threshold design ({s['target_false_alarms_per_hour']} false alarm(s) per hour "
          "per test, shared equally by its flags)", "",
          "Written into `bank-designed.toml`. *empirical*: the target is within what the "
          "fault-free time resolves; *tail*: extrapolated with an exponential tail fitted to the "
          "largest fault-free peaks (more fault-free time would confirm it).", "",
          "| test | flag | in use | predicted false alarms / h in use | designed | method |",
          "|---|---|---|---|---|---|"]
    for t, d in s["design"].items():
        for c, v in d["columns"].items():
            pr = "-" if v["predicted_per_hour_in_use"] is None else v["predicted_per_hour_in_use"]
            L.append(f"| {TEST_TITLES[t]} | {c} | {s['tests'][t]['thresholds'][c]} | "
                     f"{pr} | {v['threshold']} | {v['method']} |")
    for t, why in s.get("design_reason", {}).items():
        L.append(f"| {TEST_TITLES[t]} | - | - | - | not designed | {why} |")
    L += ["", "| test | P(detect) in use | P(detect) designed | predicted false alarms / h in use "
          "| false alarms here at design |", "|---|---|---|---|---|"]
    for t, d in s["design"].items():
        pd = "-" if d["p_detect"] is None else f"{100 * d['p_detect']:.1f} %"
        pu = "-" if d["p_detect_in_use"] is None else f"{100 * d['p_detect_in_use']:.1f} %"
        L.append(f"| {TEST_TITLES[t]} | {pu} | {pd} | "
                 f"{d['predicted_false_alarms_per_hour_in_use']} | {d['false_alarms']} |")
    if s["failed_runs"]:
        L += ["", "## Failed runs", ""] + [f"- run {f['run']}: {f['error']}"
                                           for f in s["failed_runs"]]
    L += fleet_markdown(s)
    return "\n".join(L) + "\n"


def fleet_markdown(s: dict) -> list[str]:
    """The fleet section: per unit, isolation and false alarms, and its calibration."""
    f = s.get("fleet")
    if not f:
        return []
    L = ["", "## Fleet", "",
         ("Each unit was calibrated on its own fault-free recording before its runs."
          if f["calibrated"] else "The bank runs with the model's nominal constants (no "
          "calibration)."), "",
         "| unit | runs | isolation (paper) | false alarms (paper) | isolation (combined) | "
         "false alarms (combined) | calibration | plant |", "|---|---|---|---|---|---|---|---|"]
    for u, e in f["units"].items():
        th, co = e["threshold"], e["combined"]
        cal = e.get("calibration")
        ctext = "-" if not cal else ("accepted" if cal["accepted"] else "**not accepted**")
        plant = ", ".join(f"{k} {100 * v['rel']:+.2g} %" if isinstance(v, dict) else f"{k} {v:g}"
                          for k, v in (e["plant"] or {}).items()) or "nominal"
        iso = (lambda x: "-" if x is None else f"{100 * x:.1f} %")
        L.append(f"| {u} | {e['runs']} | {iso(th['correct_isolation'])} | {th['false_alarms']} | "
                 f"{iso(co['correct_isolation'])} | {co['false_alarms']} | {ctext} | {plant} |")
    cu = f.get("calibrated_units")
    if cu:
        th = cu["threshold"]
        iso = "-" if th["correct_isolation"] is None else f"{100 * th['correct_isolation']:.1f} %"
        L += ["", f"The calibration of unit(s) {', '.join(f['refused_units'])} was refused: they "
              "run on the model's nominal constants. On the other "
              f"{cu['units']} units ({cu['runs']} runs), the paper's test isolates {iso} of the "
              f"faulty runs, with {th['false_alarms']} false alarm(s) in "
              f"{th['fault_free_hours']} h (95 % bound {th['upper95_per_hour']} per hour)."]
    L += ["", "`fleet.png` plots every run's relative constant errors (unit and drift) against "
          "its outcome: which constant causes the false alarms and the misses.", ""]
    return L


def fleet_figure(summary: dict, out: Path) -> str | None:
    """fleet.png: per relative constant, the runs' errors and outcomes (paper's test)."""
    f = summary.get("fleet")
    if not f or not f["relative_constants"]:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = f["relative_constants"]
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axes[0], names):
        pts = np.array([[np.nan if p[0] is None else p[0], p[1], p[2], p[3]]
                        for p in f["points"][name]], dtype=float).reshape(-1, 4)
        x = 100 * pts[:, 0]
        ff, fa, ok = pts[:, 1] > 0, pts[:, 2] > 0, pts[:, 3] > 0
        ax.scatter(x[ff & ~fa], np.zeros((ff & ~fa).sum()), s=6, c="0.6", label="fault-free, clean")
        ax.scatter(x[fa], np.ones(fa.sum()), s=10, c="tab:red", marker="x", label="false alarm")
        ax.scatter(x[~ff & ok], np.full((~ff & ok).sum(), 2), s=6, c="tab:green",
                   label="fault isolated")
        ax.scatter(x[~ff & ~ok], np.full((~ff & ~ok).sum(), 3), s=10, c="tab:orange", marker="x",
                   label="fault missed")
        ax.set_yticks([0, 1, 2, 3], ["clean", "false\nalarm", "isolated", "missed"])
        ax.set_xlabel(f"{name} error of the plant [%]")
    axes[0][0].legend(fontsize=6, loc="upper left")
    fig.suptitle(f"{summary['campaign']}: outcomes against the drawn constant errors", fontsize=9)
    fig.tight_layout()
    path = Path(out) / "fleet.png"
    savefig(fig, path)
    plt.close(fig)
    return str(path)


def _plain_log_axis(axis) -> None:
    """A log axis labelled with plain numbers (``1e-05``, ``0.1``, ``10``) and unlabelled minor
    ticks: matplotlib's default typesets every label as mathtext and labels minor ticks over
    short ranges, which took most of a campaign's four ROC figures' time (several seconds)."""
    from matplotlib.ticker import FuncFormatter, NullFormatter
    axis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


# the ROC figure's fixed margins (fractions of its 11 x 4.2 in): room for the twin axis's label
# between the panels; a fixed layout instead of tight_layout, which measures every tick label
ROC_MARGINS = {"left": 0.055, "right": 0.985, "bottom": 0.12, "top": 0.9, "wspace": 0.42}


def roc_figures(summary: dict, out: Path) -> list[str]:
    """One PNG per residual test: P(detect) per fault class and false alarms per hour over the
    threshold scale (left), and the ROC curve against the predicted false-alarm rate (right)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hours = summary["fault_free_hours"] or 0.0
    target = summary["target_false_alarms_per_hour"]
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    names = []
    for t in TESTS:
        roc = summary["roc"][t]
        lam = np.array(roc["scale"])
        mid = roc["scale"].index(1.0)
        curves = [("all faults", roc["p_detect"], "k", 2.0)]
        curves += [(c, v, colors[i % len(colors)], 1.2)
                   for i, (c, v) in enumerate(roc["p_detect_by_class"].items())]
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
        for label, y, col, lw in curves:
            if y[0] is None:
                continue
            a1.plot(lam, y, color=col, lw=lw, label=label)
            a1.plot(lam[mid], y[mid], "o", color=col, ms=4)
        a1.set_xscale("log")
        _plain_log_axis(a1.xaxis)
        a1.set_xlabel("threshold scale (1 = thresholds in use)")
        a1.set_ylabel("P(detect)")
        a1.set_ylim(-0.02, 1.02)
        a1.grid(alpha=0.3)
        if a1.get_legend_handles_labels()[0]:
            a1.legend(fontsize=7, loc="center left")
        if roc.get("reason"):                  # no faulty runs, or no fault-free time: say so
            import textwrap
            text = "\n".join(textwrap.fill(r, 60) for r in roc["reason"].split("; "))
            a1.text(0.5, 0.5, text, transform=a1.transAxes, ha="center", va="center",
                    fontsize=7, color="0.3")
        tw = a1.twinx()
        emp = np.array([np.nan if not v else v for v in roc["false_alarms_per_hour"]], float)
        lo = 1e-4 * target                     # rates below this are not worth resolving
        pred = np.array([np.nan if not v else max(v, lo)
                         for v in roc["predicted_false_alarms_per_hour"]], float)
        tw.plot(lam, pred, color="0.45", ls="--", lw=1.0, label="predicted false alarms / h")
        tw.plot(lam, emp, "x", color="0.3", ms=3, label="observed false alarms / h")
        tw.axhline(target, color="tab:red", ls=":", lw=0.8, label=f"target {target:g} / h")
        tw.set_yscale("log")
        _plain_log_axis(tw.yaxis)
        tw.set_ylim(bottom=0.5 * lo)
        tw.set_ylabel(f"false alarms per hour (clipped at {lo:g})")
        tw.legend(fontsize=7, loc="upper right")
        for label, y, col, lw in curves:
            if y[0] is None:
                continue
            a2.plot(pred, y, color=col, lw=lw, label=label)
            a2.plot(pred[mid], y[mid], "o", color=col, ms=4)
        a2.axvline(target, color="tab:red", ls=":", lw=0.8)
        if hours:
            a2.axvline(1.0 / hours, color="0.5", ls="--", lw=0.8,
                       label="one false alarm in the campaign")
        a2.set_xscale("log")
        _plain_log_axis(a2.xaxis)
        a2.set_xlim(left=0.5 * lo)
        a2.set_xlabel("predicted false alarms per hour of fault-free time (tail model)")
        a2.set_ylabel("P(detect)")
        a2.set_ylim(-0.02, 1.02)
        a2.grid(alpha=0.3)
        if a2.get_legend_handles_labels()[0]:
            a2.legend(fontsize=7, loc="lower right")
        fig.suptitle(f"{summary['campaign']}: {TEST_TITLES[t]} (dots: thresholds in use)",
                     fontsize=10)
        fig.subplots_adjust(**ROC_MARGINS)
        savefig(fig, out / roc["png"])
        plt.close(fig)
        names.append(roc["png"])
    return names
