"""Figures of a fault study, like the paper's Figs. 5-8, in the paper's units.

One PNG per study: the Ksd and beta estimates of every estimator against the truth and the
threshold band, the residuals, and the flags over time.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from ..io.atomic import savefig

BINS = 2000      # a line is drawn as its min/max envelope in this many stretches of time (the
                 # figure is 900 px wide: each stretch is under half a pixel)


def preload() -> threading.Thread:
    """Import matplotlib (Agg) on a second thread, so that a figure drawn later does not wait
    for it: the recording's parse and the bank's loop, both compiled calls that release the
    GIL, run meanwhile.  Returns the thread (a daemon)."""
    def load():
        try:
            import matplotlib
            matplotlib.use("Agg")
            import matplotlib.pyplot  # noqa: F401
        except ImportError:           # study_figures reports it when it draws
            pass
    th = threading.Thread(target=load, name="ehafdd-preload-figures", daemon=True)
    th.start()
    return th


def envelope(t: np.ndarray, y: np.ndarray, bins: int = BINS) -> tuple[np.ndarray, np.ndarray]:
    """A line of many samples as what a figure can show: per stretch of ``t`` its smallest and
    largest value, at the stretch's first and last time, in the order they run.

    Parameters
    ----------
    t, y : (n,) ndarray
        Time and values (NaN breaks the line; a stretch all NaN stays a break).
    bins : int
        Number of stretches; a line of at most ``2 * bins`` samples is returned as it is.

    Returns
    -------
    t_out, y_out : (m,) ndarray
        ``m = 2 * bins`` points, or the line itself.
    """
    n = len(t)
    if n <= 2 * bins:
        return t, y
    start = (np.arange(bins) * n) // bins
    end = np.append(start[1:], n) - 1
    with np.errstate(invalid="ignore"):
        lo = np.fmin.reduceat(y, start)
        hi = np.fmax.reduceat(y, start)
    falling = y[start] > y[end]
    first = np.where(falling, hi, lo)
    second = np.where(falling, lo, hi)
    return (np.column_stack([t[start], t[end]]).ravel(),
            np.column_stack([first, second]).ravel())


def steps(t: np.ndarray, flag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 0/1 step signal reduced to its changes (and its ends): drawn with ``step="post"`` it
    is the same picture.

    Parameters
    ----------
    t : (n,) ndarray
        Time.
    flag : (n,) ndarray
        The signal.

    Returns
    -------
    t_out, flag_out : (m,) ndarray
        The samples where the signal changes, the first and the last.
    """
    if len(t) < 3:
        return t, flag
    keep = np.flatnonzero(np.diff(flag.astype(np.int8)) != 0) + 1
    keep = np.unique(np.concatenate([[0], keep, [len(t) - 1]]))
    return t[keep], flag[keep]


def study_figures(name: str, bank, data, out: Path) -> list[Path]:
    """Draw a study's figure (estimates, residuals, flags) into ``out``; returns the PNG paths.

    Parameters
    ----------
    name : str
        The study's name (the file name and title).
    bank : Bank
        The bank that ran (names, states, thresholds from its manifest and configuration).
    data : StudyData
        The study's estimates, truth and evaluation.
    out : Path
        The folder to write into.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    states = bank.manifest["states"]
    idx = bank.manifest.parameter_indices
    ev = data.evaluation
    n_p = len(idx)
    fig, axes = plt.subplots(n_p + 2, 1, figsize=(9, 2.6 * (n_p + 2)), sharex=True)
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink"]
    t = data.t
    for a, i in enumerate(idx):
        s = states[i]
        f = s["display_factor"]
        ax = axes[a]
        for e, en in enumerate(bank.names):
            ax.plot(*envelope(t, data.estimates[:, e, i] * f), color=colors[e % len(colors)], lw=1.0,
                    label=f"{en} ({', '.join(bank.manifest['bank'][e]['measurements'])})")
        if data.truth is not None and s["name"] in data.truth_names:
            ax.plot(*envelope(t, data.truth[:, data.truth_names.index(s["name"])] * f), "k--",
                    lw=1.2,
                    label="truth")
        thr = bank.config.residuals.threshold[s["name"]]
        nom = s["nominal"] * f
        ax.axhspan(nom * (1 - thr), nom * (1 + thr), color="0.85", zorder=0,
                   label=f"nominal range (±{thr:.0%})")
        ax.set_ylabel(f"{s['name']} [{s['display_unit']}]")
        lo, hi = s["bounds"]
        ax.set_ylim(0, nom * min(hi, 3.2))
        ax.legend(loc="upper right", fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
    ax = axes[n_p]
    for a in range(n_p):
        for e in range(len(bank.names)):
            ax.plot(*envelope(t, ev.residual[:, a, e]), color=colors[e % len(colors)], lw=0.8,
                    ls="-" if a == 0 else ":", label=f"{states[idx[a]]['flag']}{e + 1}")
    for a, i in enumerate(idx):
        thr = bank.config.residuals.threshold[states[i]["name"]]
        ls = "-" if a == 0 else ":"
        ax.axhline(thr, color="0.4", lw=0.7, ls=ls)
        ax.axhline(-thr, color="0.4", lw=0.7, ls=ls)
        ax.annotate(f"{states[i]['flag']} threshold ±{thr:g}", (t[0], thr), fontsize=7,
                    color="0.3", xytext=(2, 2), textcoords="offset points")
    ax.set_ylim(-1.2, 2.5)
    ax.set_ylabel("residual (rel.)")
    ax.legend(loc="upper right", fontsize=7, ncol=6)
    ax.grid(alpha=0.3)
    ax = axes[n_p + 1]
    from ..fdi.diagnosis import dmatrix_from_manifest
    cols = dmatrix_from_manifest(bank.manifest).columns
    for j in range(len(cols)):
        ax.axhline(j + 0.4, color="0.85", lw=0.6, zorder=0)
        tj, fj = steps(t, ev.flags[:, j])
        ax.fill_between(tj, j, j + 0.8 * fj, step="post", color="tab:red", lw=0)
    ax.set_ylim(-0.2, len(cols))
    ax.set_yticks(np.arange(len(cols)) + 0.4)
    ax.set_yticklabels(cols)
    ax.set_xlabel("time [s]")
    seq = ev.sequence or {"diagnoses": [], "diagnosis": ev.diagnosis}
    for d in seq["diagnoses"]:                 # the settled diagnoses in order (the timeline)
        ax.axvline(d["start_s"], color="tab:blue", lw=0.9, ls="--")
        ax.annotate(d["fault"], (d["start_s"], len(cols) - 0.2), fontsize=7, color="tab:blue",
                    xytext=(2, -8), textcoords="offset points",
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none"})
        if d["cleared_at_s"] is not None:
            ax.axvline(d["cleared_at_s"], color="0.5", lw=0.7, ls=":")
    final = seq["diagnosis"]
    order = ", ".join(f"{d['fault']} from {d['start_s']:.3f} s" for d in seq["diagnoses"])
    ax.set_title(f"diagnosis: {final}"
                 + (f" (settled from {ev.settled_at:.3f} s)"
                    if ev.settled_at is not None and len(seq["diagnoses"]) < 2 else "")
                 + (f"; in order: {order}" if len(seq["diagnoses"]) > 1 else "")
                 + (f"; first alarm: {ev.first_alarm} at {ev.first_alarm_at:.3f} s"
                    if ev.first_alarm and ev.first_alarm != final
                    and len(seq["diagnoses"]) < 2 else ""),
                 fontsize=9)
    fig.suptitle(name)
    fig.tight_layout()
    path = savefig(fig, Path(out) / f"{name}.png")
    plt.close(fig)
    return [path]
