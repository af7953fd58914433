"""``report.html`` (runtime.report.html): one self-contained page per study and replay.

The page parses, loads nothing from the network, embeds every estimator's trace, every flag and
every measured channel; the decoded traces equal the study's own histories at the kept samples
(float32) and keep every bucket's minimum and maximum; the flags' stretches give the flag
history back sample for sample; the embedded result is ``result.json``.  The replay's channels
are checked against the CSV file itself.  Where a Chromium is installed the page is opened
headless: no script error, every panel drawn, the zoom to the fault shared by all panels.
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest

from runtime.cli import main
from runtime.engine.bank import Bank
from runtime.engine.truth import Truth
from runtime.io.atomic import json_safe
from runtime.io.scenario import load_scenario
from runtime.report.decimate import bucket_size
from runtime.report.html import N_BUCKETS, decode, render, report_payload
from runtime.studies.study import result_dict, simulate

LVDT = "examples/paper/lvdt-failure.toml"


class Page(HTMLParser):
    """Every start tag with its attributes and the text of every script."""

    def __init__(self, text):
        super().__init__()
        self.tags, self.scripts, self._in = [], [], None
        self.feed(text)
        self.close()

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag == "script":
            self._in = [dict(attrs), ""]

    def handle_data(self, data):
        if self._in is not None:
            self._in[1] += data

    def handle_endtag(self, tag):
        if tag == "script" and self._in is not None:
            self.scripts.append(tuple(self._in))
            self._in = None


def parse(text: str) -> tuple[Page, dict]:
    page = Page(text)
    blocks = [body for attrs, body in page.scripts if attrs.get("type") == "application/json"]
    assert len(blocks) == 1
    return page, json.loads(blocks[0])


def assert_self_contained(text: str, page: Page):
    for tag, attrs in page.tags:
        for key in ("src", "href"):
            assert not re.match(r"\s*(https?:)?//", attrs.get(key) or ""), (tag, attrs)
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", text)
    assert not re.search(r"https?://", text)                    # not even in the script
    assert not [a for a, _ in page.scripts if "src" in a]       # every script inline
    assert not [t for t, a in page.tags if t == "link"]         # every style inline


def rows_of(panel) -> np.ndarray:
    return decode(panel["index"], "<i4").astype(np.int64)


def assert_decimated(full: np.ndarray, rows: np.ndarray, values: np.ndarray, window=None):
    """The kept values are the trace's (float32) and hold each bucket's min and max."""
    np.testing.assert_array_equal(values, full[rows].astype(np.float32))
    n = len(full)
    s = bucket_size(n, N_BUCKETS)
    kept = np.zeros(n, dtype=bool)
    kept[rows] = True
    f32 = full.astype(np.float32)
    for a in range(0, n, s):
        cell, k = f32[a:a + s], kept[a:a + s]
        if np.isfinite(cell).any():
            assert np.nanmin(cell[k]) == np.nanmin(cell) and np.nanmax(cell[k]) == np.nanmax(cell)
        if np.isnan(cell).any():
            assert np.isnan(cell[k]).any()
    if window is not None:
        assert kept[window[0]:window[1]].all()
    assert len(rows) <= 3 * N_BUCKETS * 6 + (window[1] - window[0] if window else 0) + 2


def covered(stretches, t):
    on = np.zeros(len(t), dtype=bool)
    for a, b in stretches:
        on |= (t >= a) & (t < b)
    return on


@pytest.fixture(scope="module")
def lvdt_study():
    bank = Bank("eha")
    scenario = load_scenario(LVDT)
    data = simulate(scenario, bank, Truth(bank.manifest["truth"]), keep_channels=True)
    result = result_dict(scenario, bank, data, None, 0.0)
    return bank, data, result


def test_the_page_embeds_every_trace_flag_and_channel_as_the_study_has_them(lvdt_study):
    bank, data, result = lvdt_study
    payload = report_payload("lvdt-failure", bank, data, result)
    text = render(payload)
    page, embedded = parse(text)
    assert_self_contained(text, page)
    assert embedded == json.loads(json.dumps(json_safe(payload)))
    assert embedded["result"] == json.loads(json.dumps(json_safe(result)))
    m = bank.manifest
    t = data.t
    # the full-resolution window starts before the fault and reaches past the isolation
    w0, w1 = embedded["full_window_s"]
    assert w0 < result["fault_start_s"] and w1 > result["diagnosis_settled_at_s"]
    window = (int(np.searchsorted(t, w0)), int(np.searchsorted(t, w1)) + 1)
    assert 1_000 < window[1] - window[0] <= 4_000
    estimates = [p for p in embedded["panels"] if p["kind"] == "estimate"]
    params = [s for s in m["states"] if s["kind"] == "parameter"]
    assert [p["parameter"] for p in estimates] == [s["name"] for s in params]
    for p, s in zip(estimates, params):
        i = [q["name"] for q in m["states"]].index(s["name"])
        assert p["unit"] == s["display_unit"]                  # from the manifest
        assert p["t0"] == t[0] and p["dt"] == pytest.approx(t[1] - t[0], rel=1e-12)
        rows = rows_of(p)
        np.testing.assert_allclose(p["t0"] + rows * p["dt"], t[rows], rtol=0, atol=1e-12)
        named = {x.get("estimator") for x in p["series"]}
        assert named >= set(bank.names)                        # every estimator
        for e, en in enumerate(bank.names):
            sv = next(x for x in p["series"] if x.get("estimator") == en)
            assert_decimated(data.estimates[:, e, i] * s["display_factor"], rows,
                             decode(sv["values"], "<f4"), window)
        truth = next(x for x in p["series"] if x.get("truth"))
        assert_decimated(data.truth[:, data.truth_names.index(s["name"])] * s["display_factor"],
                         rows, decode(truth["values"], "<f4"))
        thr = result["thresholds_rel"][s["fault"]]
        nominal = s["nominal"] * s["display_factor"]
        assert [(b["estimator"], b["lo"], b["hi"]) for b in p["bands"]] == [
            (en, pytest.approx(nominal * (1 - thr)), pytest.approx(nominal * (1 + thr)))
            for en in bank.names]
    # every flag, sample for sample, in D-matrix column order
    assert [f["name"] for f in embedded["flags"]] == bank.dmatrix().columns
    for k, f in enumerate(embedded["flags"]):
        np.testing.assert_array_equal(covered(f["on"], t), data.evaluation.flags[:, k])
    assert any(f["on"] for f in embedded["flags"])
    for e, en in enumerate(bank.names):
        np.testing.assert_array_equal(covered(embedded["dead"][en], t), ~data.evaluation.valid[:, e])
    # the measured channels, names and display units from the manifest
    channels = [p for p in embedded["panels"] if p["kind"] == "channel"]
    quantities = m["inputs"] + m["measurements"]
    assert [p["channel"] for p in channels] == [q["name"] for q in quantities]
    for c, (p, q) in enumerate(zip(channels, quantities)):
        assert p["unit"] == q["display_unit"]
        assert_decimated(data.channels[1][:, c] * q["display_factor"], rows_of(p),
                         decode(p["series"][0]["values"], "<f4"), window)
    # the diagnosis timeline's instants
    kinds = {(e["kind"], round(e["t"], 9)) for e in embedded["events"]}
    assert ("fault", 0.15) in kinds
    assert ("alarm", round(result["first_alarm_at_s"], 9)) in kinds
    assert ("isolated", round(result["diagnoses"][0]["start_s"], 9)) in kinds
    assert len(text) < 1_000_000                              # a page, not a data dump


def test_dead_and_unexcited_stretches_are_the_evaluation_s(lvdt_study):
    """An estimator not live (here: E2 from 0.2 s to 0.25 s and after 0.4 s, as the bank marks a
    diverged one) and the inputs not exciting the plant are shaded sample for sample."""
    bank, data, result = lvdt_study
    t = data.t
    valid = data.evaluation.valid.copy()
    valid[((t >= 0.2) & (t < 0.25)) | (t >= 0.4), 1] = False
    ev = dataclasses.replace(data.evaluation, valid=valid)
    _, embedded = parse(render(report_payload("x", bank, dataclasses.replace(data, evaluation=ev),
                                              result)))
    assert len(embedded["dead"]["E2"]) == 2 and embedded["dead"]["E1"] == []
    for e, en in enumerate(bank.names):
        np.testing.assert_array_equal(covered(embedded["dead"][en], t), ~valid[:, e])
    enabled = np.asarray(data.evaluation.inputs[3], dtype=bool)
    assert not enabled.all()
    np.testing.assert_array_equal(covered(embedded["unexcited"], t), ~enabled)
    assert embedded["warmup"] == [t[0], t[0] + bank.config.residuals.warmup_s]


def test_a_name_with_markup_stays_text(lvdt_study):
    bank, data, result = lvdt_study
    text = render(report_payload("</script><b>x", bank, data, {**result, "scenario": "<!--"}))
    page, embedded = parse(text)
    assert embedded["title"] == "</script><b>x" and embedded["result"]["scenario"] == "<!--"
    assert "<title></script>" not in text and not [t for t, _ in page.tags if t == "b"]


def csv_channels(path):
    raw = np.genfromtxt(path, delimiter=",", names=True)
    return raw["t"], np.column_stack([raw[n] for n in raw.dtype.names[1:]])


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """``ehafdd study`` of the LVDT case, then ``ehafdd diagnose`` of its recording taken every
    other sample with a 0.3 ms hole in the pressure channel (and once with ``--no-html``)."""
    d = tmp_path_factory.mktemp("html")
    assert main(["study", LVDT, "--out", str(d / "study"), "--no-figures"]) == 0
    t, v = csv_channels(d / "study" / "recording.csv")
    t, v = t[::2], v[::2]
    v[9_000:9_015, 2] = np.nan                                 # pm missing
    with open(d / "rec2.csv", "w") as fh:
        fh.write("t,i_c,x,pm\n")
        for tt, row in zip(t, v):
            fh.write(",".join([repr(float(tt))] + ["" if np.isnan(x) else repr(float(x))
                                                   for x in row]) + "\n")
    assert main(["diagnose", str(d / "rec2.csv"), "--out", str(d / "diag"), "--no-figures",
                 "--fault-start", "0.15"]) == 0
    assert main(["diagnose", str(d / "rec2.csv"), "--out", str(d / "plain"), "--no-figures",
                 "--no-html"]) == 0
    return d


def test_study_and_diagnose_write_report_html_beside_result_json(reports):
    d = reports
    for name in ("study", "diag"):
        res = json.loads((d / name / "result.json").read_text())
        assert res["report_html"] == str(d / name / "report.html")
        text = (d / name / "report.html").read_text()
        page, embedded = parse(text)
        assert_self_contained(text, page)
        got = {k: v for k, v in embedded["result"].items() if k != "wall_time_s"}
        assert got == {k: v for k, v in res.items() if k != "wall_time_s"}
    assert not list(d.glob(".*partial*"))                      # staged, then published
    plain = json.loads((d / "plain" / "result.json").read_text())
    assert plain["report_html"] is None and not (d / "plain" / "report.html").exists()


def test_the_replay_page_shows_the_recorded_channels_and_their_hole(reports):
    d = reports
    _, embedded = parse((d / "diag" / "report.html").read_text())
    t, v = csv_channels(d / "rec2.csv")
    bank = Bank("eha")
    quantities = bank.manifest["inputs"] + bank.manifest["measurements"]
    channels = [p for p in embedded["panels"] if p["kind"] == "channel"]
    for c, (p, q) in enumerate(zip(channels, quantities)):
        rows = rows_of(p)
        np.testing.assert_allclose(p["t0"] + rows * p["dt"], t[rows], rtol=0, atol=1e-9)
        assert_decimated(v[:, c] * q["display_factor"], rows, decode(p["series"][0]["values"],
                                                                     "<f4"))
        hole = [[a, b] for a, b in p["missing"]]
        assert hole == ([[pytest.approx(t[9_000], abs=1e-9), pytest.approx(t[9_015], abs=1e-9)]]
                        if q["name"] == "pm" else [])
    res = embedded["result"]
    assert res["sensor_channels"]["pm"]["missing_samples"] == 15
    assert res["diagnosis"] == "lvdt"


def chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.mark.skipif(chromium() is None, reason="no Chromium installed (Debian: apt-get install "
                    "chromium): the page is not opened in a browser")
def test_the_page_renders_in_a_headless_browser(reports, tmp_path):
    page = reports / "diag" / "report.html"
    base = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
            f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000",
            "--window-size=1280,2200", "--enable-logging=stderr", "--v=0"]
    dom = subprocess.run(base + ["--dump-dom", page.as_uri() + "#selftest"],
                         capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert "Uncaught" not in dom.stderr, dom.stderr[-2000:]
    body = re.search(r"<body([^>]*)>", dom.stdout).group(1)
    attrs = dict(re.findall(r'([\w-]+)="([^"]*)"', body))
    assert attrs["data-status"] == "ok"
    _, embedded = parse(page.read_text())
    n_panels = len(embedded["panels"]) + 1                      # and the flags' panel
    assert int(attrs["data-panels"]) == n_panels
    ok, view, drawn = attrs["data-selftest"].split(" ")
    assert ok == "ok"                                           # every panel drew in the zoom
    w = embedded["full_window_s"]
    assert [float(x) for x in view[len("view="):].split(",")] == pytest.approx(w, abs=1e-6)
    assert len(drawn[len("drawn="):].split(",")) == n_panels
    counts = [int(x) for x in re.findall(r'<canvas data-drawn="(\d+)"', dom.stdout)]
    assert len(counts) == n_panels and min(counts) > 0
    shot = tmp_path / "page.png"
    run = subprocess.run(base + [f"--screenshot={shot}", page.as_uri()], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0 and shot.is_file(), run.stderr[-2000:]
    import matplotlib.image
    img = matplotlib.image.imread(shot)[..., :3]
    drawn_px = np.mean(np.any(img < 0.9, axis=-1))
    assert 0.03 < drawn_px < 0.6                                # panels drawn, not a blank page
