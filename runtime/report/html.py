"""The self-contained interactive HTML report of one study or replay (``report.html``).

One file, no network at view time: the viewer (``templates/report.js``, a small hand-written
canvas plotter with a time brush and synchronised zoom) and its style sheet are inlined, the
data are one JSON block.  Long traces are min/max decimated (:mod:`runtime.report.decimate`)
to a few thousand samples per panel, every sample kept around the fault and the first alarm;
values are float32 and times float64, base64-encoded.  Names, units and display units come
from the manifest and the result: nothing here names a model's sensor, fault or parameter.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import numpy as np

from ehafdd.template import fill
from ehafdd.template import template_text as shared_template_text

from ..io.atomic import json_safe, write_text
from .decimate import intervals, minmax_indices

FORMAT = 1
N_BUCKETS = 500            # buckets per panel outside the full-resolution window
FULL_MAX_ROWS = 4000       # largest number of samples kept whole around the fault
FULL_MARGIN_ROWS = 200     # kept whole before the first event and after the last one
MAX_INTERVALS = 400        # gap stretches shown per channel (closer ones merged)
TEMPLATES = "templates"


def template_text(name: str) -> str:
    """The text of the template file ``name`` from ``runtime/report/templates/``.

    Parameters
    ----------
    name : str
        File name (``report.html``, ``report.js``, ``report.css``).

    Returns
    -------
    str
        The file's text.
    """
    return shared_template_text("runtime.report", name, folder=TEMPLATES)


def encode(values: np.ndarray, dtype: str) -> str:
    """Base64 of ``values`` as little-endian ``dtype`` (``"<f4"``, ``"<f8"``); NaN stays NaN.

    Parameters
    ----------
    values : ndarray
        The numbers.
    dtype : str
        NumPy dtype of the bytes (``<f4`` for values, ``<f8`` for times).

    Returns
    -------
    str
        ASCII base64 text (``Float32Array``/``Float64Array`` in the page).

    Examples
    --------
    >>> decode(encode(np.array([1.5, np.nan]), "<f4"), "<f4").tolist()[0]
    1.5
    """
    return base64.b64encode(np.ascontiguousarray(values, dtype=dtype).tobytes()).decode("ascii")


def decode(text: str, dtype: str) -> np.ndarray:
    """The inverse of :func:`encode`.

    Parameters
    ----------
    text : str
        Base64 text.
    dtype : str
        NumPy dtype of the bytes.

    Returns
    -------
    ndarray
        The numbers.
    """
    return np.frombuffer(base64.b64decode(text), dtype=dtype)


def time_base(t: np.ndarray, rows: np.ndarray) -> dict:
    """How the page gets the time of the kept ``rows``: ``{"t0", "dt"}`` when the samples are
    evenly spaced (``t0 + row * dt`` within a millionth of a sample), else ``{"t": base64
    float64}`` of ``t[rows]`` (a recording's jittered time stamps).

    Parameters
    ----------
    t : (n,) ndarray
        The samples' times, s.
    rows : (n_kept,) ndarray of int
        The kept samples.

    Returns
    -------
    dict
        ``t0`` and ``dt`` (floats), or ``t``.

    Examples
    --------
    >>> time_base(np.arange(5) * 0.5 + 1.0, np.array([0, 4]))
    {'t0': 1.0, 'dt': 0.5}
    """
    n = len(t)
    if n >= 2:
        dt = (float(t[-1]) - float(t[0])) / (n - 1)
        if dt > 0 and np.max(np.abs(t - (t[0] + np.arange(n) * dt))) <= 1e-6 * dt:
            return {"t0": float(t[0]), "dt": dt}
    elif n == 1:
        return {"t0": float(t[0]), "dt": 1.0}
    return {"t": encode(t[rows], "<f8")}


def full_window(result: dict, t: np.ndarray) -> tuple[int, int] | None:
    """The stored rows ``[a, b)`` kept whole: from the fault start (or the first flag) to the
    first alarm and the settled diagnosis, with a margin, at most :data:`FULL_MAX_ROWS`.

    Parameters
    ----------
    result : dict
        The run's ``result.json`` content (``fault_start_s``, ``first_flag_at_s``,
        ``first_alarm_at_s``, ``diagnosis_settled_at_s``, ``diagnoses``).
    t : (n_t,) ndarray
        Times of the stored rows, s.

    Returns
    -------
    (int, int) or None
        The row range; None when the run has no fault start and no flag.
    """
    first = [result.get("fault_start_s"), result.get("first_flag_at_s")]
    first = [x for x in first if x is not None]
    if not first or len(t) == 0:
        return None
    later = [result.get("first_flag_at_s"), result.get("first_alarm_at_s"),
             result.get("diagnosis_settled_at_s")]
    later += [d.get("start_s") for d in result.get("diagnoses") or []]
    t_a = min(first)
    t_b = max([x for x in later if x is not None and x >= t_a] or [t_a])
    a = max(0, int(np.searchsorted(t, t_a)) - FULL_MARGIN_ROWS)
    b = min(len(t), int(np.searchsorted(t, t_b, side="right")) + FULL_MARGIN_ROWS, a + FULL_MAX_ROWS)
    return (a, b)


def _series_panel(kind: str, title: str, unit: str, t: np.ndarray, traces: list[tuple],
                  window: tuple[int, int] | None, **extra) -> dict:
    """A panel of traces on one time axis, decimated together (one row set for all)."""
    values = np.column_stack([v for _, v, _ in traces]) if traces else np.zeros((len(t), 0))
    rows = minmax_indices(values, N_BUCKETS, window)
    return {"kind": kind, "title": title, "unit": unit, "n_samples": int(len(t)),
            "index": encode(rows, "<i4"), **time_base(t, rows),
            "series": [{"name": name, "values": encode(v[rows], "<f4"), **style}
                       for name, v, style in traces], **extra}


def _merged(stretches: list[list[float]], limit: int) -> list[list[float]]:
    """``stretches`` with the closest neighbours merged until at most ``limit`` remain."""
    if len(stretches) <= limit:
        return stretches
    if limit <= 1:
        return [[stretches[0][0], stretches[-1][1]]]
    gaps = np.array([b[0] - a[1] for a, b in zip(stretches, stretches[1:])])
    cut = np.sort(gaps)[len(gaps) - (limit - 1)]                 # keep the limit-1 widest gaps
    out = [list(stretches[0])]
    for s, g in zip(stretches[1:], gaps):
        if g < cut or len(out) >= limit:
            out[-1][1] = s[1]
        else:
            out.append(list(s))
    return out


def _events(result: dict) -> list[dict]:
    """The instants the timeline marks, from the result (every panel draws them)."""
    ev = []

    def add(t, kind, label):
        if t is not None:
            ev.append({"t": float(t), "kind": kind, "label": label})

    starts = {result.get("fault_start_s")} | {d.get("fault_start_s")
                                              for d in result.get("diagnoses") or []}
    for s in sorted(x for x in starts if x is not None):
        add(s, "fault", "fault start")
    add(result.get("first_flag_at_s"), "flag", "first flag")
    if result.get("first_alarm"):
        add(result.get("first_alarm_at_s"), "alarm", f"first alarm: {result['first_alarm']}")
    for d in result.get("diagnoses") or []:
        add(d.get("start_s"), "isolated", f"isolated: {d['fault']}")
        add(d.get("cleared_at_s"), "cleared", f"cleared: {d['fault']}")
    exc = result.get("excitation") or {}
    add(exc.get("held_since_s"), "held", "held: not excited since")
    for e, h in (result.get("filter_health") or {}).items():
        add(h.get("diverged_at_s"), "diverged", f"{e} diverged ({h.get('reason') or ''})")
        add(h.get("recovered_at_s"), "recovered", f"{e} recovered")
    for c, r in (result.get("sensor_channels") or {}).items():
        add(r.get("stuck_since_s"), "stuck", f"{c} frozen")
        if r.get("dropout"):
            add(r.get("gap_start_s"), "dropout", f"{c} dropout")
    return sorted(ev, key=lambda e: e["t"])


def report_payload(name: str, bank, data, result: dict) -> dict:
    """The data block of ``report.html``: panels, flags, stretches, events and the result.

    Parameters
    ----------
    name : str
        The run's name (the page title).
    bank : Bank
        The bank that ran (manifest names and units, thresholds, D-matrix columns).
    data : StudyData
        The run's stored histories (``data.channels`` for the measured channels, if kept).
    result : dict
        The run's ``result.json`` content (diagnosis, timeline, health, embedded whole).

    Returns
    -------
    dict
        JSON-able: ``panels`` (one per estimated parameter with its per-estimator threshold
        bands, then one per channel), ``flags`` (per D-matrix column its ``[on, off]``
        stretches), ``dead`` (per estimator the stretches it was not live), ``unexcited``,
        ``warmup``, ``events``, ``full_window_s``, ``result``.
    """
    m = bank.manifest
    states = m["states"]
    t = np.asarray(data.t, dtype=float)
    ev = data.evaluation
    window = full_window(result, t)
    thresholds = bank.threshold_matrix()               # (n_params, n_est), inf: no flag
    panels = []
    par = [i for i, s in enumerate(states) if s["kind"] == "parameter"]
    for j, i in enumerate(par):
        s = states[i]
        f = float(s.get("display_factor", 1.0))
        unit = s.get("display_unit", s["unit"])
        traces = []
        for e, en in enumerate(bank.names):
            traces.append((f"{en} ({', '.join(m['bank'][e]['measurements'])})",
                           data.estimates[:, e, i] * f, {"estimator": en}))
        if data.truth is not None and s["name"] in data.truth_names:
            traces.append(("truth", data.truth[:, data.truth_names.index(s["name"])] * f,
                           {"truth": True}))
        nominal = float(s["nominal"]) * f
        bands = [{"estimator": en, "threshold": float(thresholds[j, e]),
                  "lo": nominal * (1 - float(thresholds[j, e])),
                  "hi": nominal * (1 + float(thresholds[j, e]))}
                 for e, en in enumerate(bank.names) if np.isfinite(thresholds[j, e])]
        panels.append(_series_panel(
            "estimate", f"{s['name']}: {s.get('description', '')} (flag {s.get('flag', '')})",
            unit, t, traces, window, parameter=s["name"], fault=s.get("fault"),
            nominal=nominal, bands=bands))
    if data.channels is not None:
        tc, vc = data.channels
        tc = np.asarray(tc, dtype=float)
        cw = None
        if window is not None and len(tc):
            cw = (int(np.searchsorted(tc, t[window[0]])),
                  int(np.searchsorted(tc, t[min(window[1], len(t)) - 1], side="right")))
        for c, q in enumerate(m["inputs"] + m["measurements"]):
            f = float(q.get("display_factor", 1.0))
            gaps = _merged(intervals(~np.isfinite(vc[:, c]), tc), MAX_INTERVALS)
            panels.append(_series_panel(
                "channel", f"{q['name']}: {q.get('description', '')} ({q['kind']}"
                + (f", sensor {q['sensor']}" if q.get("sensor") else "") + ")",
                q.get("display_unit", q["unit"]), tc,
                [(q["name"], vc[:, c] * f, {"channel": q["name"]})], cw,
                channel=q["name"], missing=gaps))
    cols = bank.dmatrix().columns
    flag_est = m["dmatrix"].get("flag_estimator") or [bank.names[k % len(bank.names)]
                                                       for k in range(len(cols))]
    flags = [{"name": c, "estimator": flag_est[k], "on": intervals(ev.flags[:, k], t)}
             for k, c in enumerate(cols)]
    enabled = ev.inputs[3] if len(ev.inputs) > 3 else None
    rc = bank.config.residuals
    return {
        "format": FORMAT,
        "title": name,
        "model": m["model"],
        "estimators": list(bank.names),
        "t_range": [float(t[0]), float(t[-1])] if len(t) else [0.0, 0.0],
        "full_window_s": ([float(t[window[0]]), float(t[max(window[0], window[1] - 1)])]
                          if window is not None else None),
        "panels": panels,
        "flags": flags,
        "dead": {en: intervals(~ev.valid[:, e], t) for e, en in enumerate(bank.names)},
        "unexcited": intervals(~np.asarray(enabled, dtype=bool), t) if enabled is not None
        else [],
        "warmup": [float(t[0]), float(t[0]) + rc.warmup_s] if len(t) else None,
        "events": _events(result),
        "result": json_safe(result),
    }


def render(payload: dict) -> str:
    """``report.html``: the template with the style, the script and the data inlined.

    Parameters
    ----------
    payload : dict
        :func:`report_payload`.

    Returns
    -------
    str
        The whole page.
    """
    data = json.dumps(json_safe(payload), separators=(",", ":"), allow_nan=False)
    data = data.replace("<", "\\u003c")      # '<' only in strings: '</script>' stays inside
    subs = {"TITLE": html.escape(f"{payload['title']} ({payload['model']})"),
            "STYLE": template_text("report.css"), "SCRIPT": template_text("report.js"),
            "DATA": data}

    return fill(template_text("report.html"), subs, "report.html")   # one pass


def write_report(path: str | Path, name: str, bank, data, result: dict) -> Path:
    """Write ``report.html`` of one run atomically.

    Parameters
    ----------
    path : str or Path
        The file to write.
    name, bank, data, result
        As :func:`report_payload`.

    Returns
    -------
    Path
        ``path``.
    """
    return write_text(path, render(report_payload(name, bank, data, result)))
