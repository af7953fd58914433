/* ehafdd report viewer: canvas panels on one time axis (brush, synchronised zoom, hover readout).
   Reads the JSON block #ehafdd-data written by runtime/report/html.py; no network, no library.
   When done, <body data-status> is "ok" (or "error: ..."), each canvas has data-drawn (points or
   bars drawn); with #selftest in the address the page zooms to the fault and records the result
   in <body data-selftest>. */
(function () {
  "use strict";
  var body = document.body;
  window.addEventListener("error", function (e) {
    body.setAttribute("data-status", "error: " + (e.message || e.type));
  });

  var COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf",
                "#bcbd22"];
  var EVENT_COLORS = {fault: "#d62728", flag: "#ff7f0e", alarm: "#e6550d", isolated: "#1f4e9c",
                      cleared: "#777777", held: "#8c6d31", diverged: "#7b0000",
                      recovered: "#2ca02c", stuck: "#9467bd", dropout: "#d62728"};
  var ML = 74, MR = 12, MT = 8, MB = 22;             // plot margins, CSS px

  function decode(text, Kind) {
    var s = atob(text), n = s.length, bytes = new Uint8Array(n);
    for (var i = 0; i < n; i++) bytes[i] = s.charCodeAt(i);
    return new Kind(bytes.buffer);
  }
  function times(P) {                                // the kept samples' times, s
    if (P.t) return decode(P.t, Float64Array);
    var rows = decode(P.index, Int32Array), t = new Float64Array(rows.length);
    for (var i = 0; i < rows.length; i++) t[i] = P.t0 + rows[i] * P.dt;
    return t;
  }
  function el(tag, attrs, text) {
    var e = document.createElement(tag);
    for (var k in attrs || {}) e.setAttribute(k, attrs[k]);
    if (text !== undefined && text !== null) e.textContent = String(text);
    return e;
  }
  function fmt(v, digits) {
    if (v === null || v === undefined) return "-";
    if (typeof v !== "number") return String(v);
    if (!isFinite(v)) return String(v);
    var a = Math.abs(v);
    if (a !== 0 && (a >= 1e6 || a < 1e-3)) return v.toExponential((digits || 4) - 1);
    return Number(v.toPrecision(digits || 4)).toString();
  }
  function rgba(hex, a) {
    var n = parseInt(hex.slice(1), 16);
    return "rgba(" + (n >> 16) + "," + ((n >> 8) & 255) + "," + (n & 255) + "," + a + ")";
  }
  function ms(v) { return v === null || v === undefined ? "-" : (v * 1e3).toFixed(1) + " ms"; }
  function secs(v) { return v === null || v === undefined ? "-" : v.toFixed(4) + " s"; }
  function lowerBound(a, x) {                        // first index with a[i] >= x
    var lo = 0, hi = a.length;
    while (lo < hi) { var mid = (lo + hi) >> 1; if (a[mid] < x) lo = mid + 1; else hi = mid; }
    return lo;
  }
  function niceTicks(lo, hi, n) {
    var span = hi - lo;
    if (!(span > 0)) return [lo];
    var step = Math.pow(10, Math.floor(Math.log10(span / n))), err = span / n / step;
    step *= err >= 7.5 ? 10 : err >= 3.5 ? 5 : err >= 1.5 ? 2 : 1;
    var out = [], first = Math.ceil(lo / step) * step;
    for (var v = first; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    return out;
  }

  var D = JSON.parse(document.getElementById("ehafdd-data").textContent);
  var R = D.result || {};
  var T0 = D.t_range[0], T1 = D.t_range[1] > D.t_range[0] ? D.t_range[1] : D.t_range[0] + 1;
  var view = {t0: T0, t1: T1};
  var hoverT = null, brush = null;
  var estIndex = {};
  D.estimators.forEach(function (e, i) { estIndex[e] = i; });

  // -- header and summary ------------------------------------------------------------------------
  var head = document.getElementById("head");
  head.appendChild(el("h1", {}, D.title));
  head.appendChild(el("div", {"class": "sub"}, "model " + D.model +
    (R.recording ? " | recording " + R.recording : "") + " | " + (R.samples || "?") +
    " samples, stored every " + (R.stored_every || 1)));
  var summary = document.getElementById("summary");
  function item(label, value, cls) {
    var d = el("div", cls ? {"class": cls} : {});
    d.appendChild(el("b", {}, label + ": "));
    d.appendChild(document.createTextNode(value));
    summary.appendChild(d);
  }
  var verdictCls = "verdict" + (R.correct === true ? " ok" : R.correct === false ? " bad" : "");
  item("diagnosis", R.diagnosis + (R.signature_text ? " (" + R.signature_text + ")" : "") +
       (R.expected ? " | expected " + R.expected + (R.correct ? ", correct" : ", wrong") : ""),
       verdictCls);
  item("reason", R.diagnosis_reason || "-");
  item("first alarm", R.first_alarm ? R.first_alarm + " at " + secs(R.first_alarm_at_s) : "none");
  item("fault start", secs(R.fault_start_s));
  item("detected", ms(R.detection_time_s));
  item("isolated", ms(R.isolation_time_s));
  if (R.diagnoses && R.diagnoses.length) {
    item("in order", R.diagnoses.map(function (d) {
      return d.fault + " from " + secs(d.start_s) +
        (d.cleared_at_s !== null && d.cleared_at_s !== undefined ? " (cleared " + secs(d.cleared_at_s) + ")" : "");
    }).join("; "));
  }
  if (R.excitation && R.excitation.held) item("held", "not excited since " + secs(R.excitation.held_since_s));
  if (R.false_alarm) item("false alarm", "flagged before the fault (or with no fault)", "verdict bad");

  // -- panels -------------------------------------------------------------------------------------
  var panels = [];
  var host = document.getElementById("panels");

  function makePanel(title, unit, height, draw, legendItems) {
    var box = el("div", {"class": "panel"});
    var h = el("h2", {}, title + " ");
    if (unit) h.appendChild(el("span", {"class": "unit"}, "[" + unit + "]"));
    box.appendChild(h);
    var legend = el("div", {"class": "legend"});
    box.appendChild(legend);
    var canvas = el("canvas", {"data-drawn": "0"});
    canvas.style.height = height + "px";
    box.appendChild(canvas);
    host.appendChild(box);
    var p = {canvas: canvas, height: height, draw: draw, legend: legend, items: legendItems || [],
             values: []};
    (legendItems || []).forEach(function (it, i) {
      legend.appendChild(el("span", {"class": "chip", style: "background:" + it.color +
        (it.dashed ? ";background:repeating-linear-gradient(90deg," + it.color + " 0 4px,transparent 4px 7px)" : "")}));
      legend.appendChild(document.createTextNode(it.name + " "));
      var v = el("span", {"class": "val"});
      legend.appendChild(v);
      p.values[i] = v;
    });
    panels.push(p);
    attach(p, canvas);
    return p;
  }

  function geometry(p) {
    var c = p.canvas, dpr = window.devicePixelRatio || 1;
    var w = Math.max(200, c.clientWidth), h = p.height;
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
    }
    var ctx = c.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    return {ctx: ctx, w: w, h: h, x0: ML, x1: w - MR, y0: MT, y1: h - MB};
  }
  function xOf(g, t) { return g.x0 + (t - view.t0) / (view.t1 - view.t0) * (g.x1 - g.x0); }
  function tOf(g, x) { return view.t0 + (x - g.x0) / (g.x1 - g.x0) * (view.t1 - view.t0); }

  function timeAxis(g, labels) {
    var ctx = g.ctx, ticks = niceTicks(view.t0, view.t1, Math.max(2, (g.x1 - g.x0) / 90));
    ctx.strokeStyle = "#eee"; ctx.fillStyle = "#555"; ctx.font = "11px sans-serif";
    ctx.textAlign = "center"; ctx.lineWidth = 1;
    var step = ticks.length > 1 ? ticks[1] - ticks[0] : view.t1 - view.t0;
    var dig = Math.max(0, Math.min(7, -Math.floor(Math.log10(step) + 1e-9)));
    ticks.forEach(function (t) {
      var x = Math.round(xOf(g, t)) + 0.5;
      ctx.beginPath(); ctx.moveTo(x, g.y0); ctx.lineTo(x, g.y1); ctx.stroke();
      if (labels) ctx.fillText(t.toFixed(dig), x, g.y1 + 14);
    });
    ctx.strokeStyle = "#999";
    ctx.strokeRect(g.x0 + 0.5, g.y0 + 0.5, g.x1 - g.x0, g.y1 - g.y0);
  }
  function shade(g, stretches, color, y0, y1) {
    var ctx = g.ctx;
    ctx.fillStyle = color;
    (stretches || []).forEach(function (s) {
      if (s[1] < view.t0 || s[0] > view.t1) return;
      var a = Math.max(g.x0, xOf(g, s[0])), b = Math.min(g.x1, xOf(g, s[1]));
      ctx.fillRect(a, y0 === undefined ? g.y0 : y0, Math.max(1, b - a), (y1 === undefined ? g.y1 : y1) - (y0 === undefined ? g.y0 : y0));
    });
  }
  function events(g, labels) {
    var ctx = g.ctx, lastX = -1e9, row = 0;
    ctx.font = "10px sans-serif"; ctx.textAlign = "left";
    D.events.forEach(function (e) {
      if (e.t < view.t0 || e.t > view.t1) return;
      var x = Math.round(xOf(g, e.t)) + 0.5;
      ctx.strokeStyle = EVENT_COLORS[e.kind] || "#444"; ctx.lineWidth = 1;
      ctx.setLineDash(e.kind === "fault" ? [5, 3] : [2, 2]);
      ctx.beginPath(); ctx.moveTo(x, g.y0); ctx.lineTo(x, g.y1); ctx.stroke();
      ctx.setLineDash([]);
      if (labels) {
        row = x - lastX < 110 ? row + 1 : 0; lastX = x;
        ctx.fillStyle = EVENT_COLORS[e.kind] || "#444";
        ctx.fillText(e.label, x + 3, g.y0 + 10 + 11 * (row % 4));
      }
    });
  }
  function overlay(g) {                               // hover line and brush, on every panel
    var ctx = g.ctx;
    if (brush) {
      var a = Math.max(g.x0, xOf(g, Math.min(brush.a, brush.b))), b = Math.min(g.x1, xOf(g, Math.max(brush.a, brush.b)));
      ctx.fillStyle = "rgba(30,90,200,0.15)"; ctx.fillRect(a, g.y0, b - a, g.y1 - g.y0);
    }
    if (hoverT !== null && hoverT >= view.t0 && hoverT <= view.t1) {
      var x = Math.round(xOf(g, hoverT)) + 0.5;
      ctx.strokeStyle = "rgba(0,0,0,0.45)"; ctx.lineWidth = 1;
      ctx.beginPath(); ctx.moveTo(x, g.y0); ctx.lineTo(x, g.y1); ctx.stroke();
    }
  }

  function seriesPanel(P) {
    var t = times(P), series = P.series.map(function (s, i) {
      var est = s.estimator !== undefined ? estIndex[s.estimator] : i;
      return {name: s.name, v: decode(s.values, Float32Array), truth: !!s.truth,
              color: s.truth ? "#000" : COLORS[est % COLORS.length], estimator: s.estimator};
    });
    var bands = P.bands || [], same = bands.length > 0 && bands.every(function (b) {
      return b.lo === bands[0].lo && b.hi === bands[0].hi; });
    var items = series.map(function (s) { return {name: s.name, color: s.color, dashed: s.truth}; });
    var p = makePanel(P.title, P.unit, P.kind === "estimate" ? 200 : 130, function (g) {
      var i0 = Math.max(0, lowerBound(t, view.t0) - 1), i1 = Math.min(t.length, lowerBound(t, view.t1) + 1);
      var lo = Infinity, hi = -Infinity, drawn = 0;
      series.forEach(function (s) {
        for (var i = i0; i < i1; i++) { var v = s.v[i]; if (v < lo) lo = v; if (v > hi) hi = v; }
      });
      bands.forEach(function (b) { lo = Math.min(lo, b.lo); hi = Math.max(hi, b.hi); });
      if (!isFinite(lo)) { lo = 0; hi = 1; }
      if (hi - lo < 1e-12 * Math.max(1, Math.abs(hi))) { lo -= 0.5; hi += 0.5; }
      var pad = (hi - lo) * 0.06; lo -= pad; hi += pad;
      var yOf = function (v) { return g.y1 - (v - lo) / (hi - lo) * (g.y1 - g.y0); };
      var ctx = g.ctx;
      if (P.kind === "estimate") {
        Object.keys(D.dead).forEach(function (e) { shade(g, D.dead[e], "rgba(120,120,120,0.18)"); });
        bands.forEach(function (b) {
          if (same && b !== bands[0]) return;
          ctx.fillStyle = same ? "rgba(150,150,150,0.22)" : rgba(COLORS[estIndex[b.estimator] % COLORS.length], 0.1);
          var y0 = yOf(b.hi), y1 = yOf(b.lo);
          ctx.fillRect(g.x0, y0, g.x1 - g.x0, y1 - y0);
        });
      } else {
        shade(g, P.missing, "rgba(214,39,40,0.15)");
      }
      timeAxis(g, true);
      ctx.fillStyle = "#555"; ctx.font = "11px sans-serif"; ctx.textAlign = "right";
      niceTicks(lo, hi, Math.max(2, (g.y1 - g.y0) / 40)).forEach(function (v) {
        var y = Math.round(yOf(v)) + 0.5;
        ctx.strokeStyle = "#f0f0f0"; ctx.beginPath(); ctx.moveTo(g.x0, y); ctx.lineTo(g.x1, y); ctx.stroke();
        ctx.fillText(fmt(v, 4), g.x0 - 4, y + 4);
      });
      ctx.save();
      ctx.beginPath(); ctx.rect(g.x0, g.y0, g.x1 - g.x0, g.y1 - g.y0); ctx.clip();
      series.forEach(function (s) {
        ctx.strokeStyle = s.color; ctx.lineWidth = s.truth ? 1.3 : 1;
        ctx.setLineDash(s.truth ? [6, 3] : []);
        ctx.beginPath();
        var pen = false;
        for (var i = i0; i < i1; i++) {
          var v = s.v[i];
          if (v !== v) { pen = false; continue; }         // NaN: missing, a gap in the line
          var x = xOf(g, t[i]), y = yOf(v);
          if (pen) ctx.lineTo(x, y); else ctx.moveTo(x, y);
          pen = true; drawn++;
        }
        ctx.stroke();
      });
      ctx.setLineDash([]);
      ctx.restore();
      if (same) {
        ctx.fillStyle = "#666"; ctx.textAlign = "left";
        ctx.fillText("threshold band \u00b1" + fmt(bands[0].threshold * 100, 3) + " %", g.x0 + 4, yOf(bands[0].hi) - 3 < g.y0 + 10 ? g.y0 + 10 : yOf(bands[0].hi) - 3);
      }
      events(g, false);
      overlay(g);
      p.canvas.setAttribute("data-drawn", String(drawn));
      if (hoverT !== null) {
        var k = Math.min(t.length - 1, lowerBound(t, hoverT));
        if (k > 0 && Math.abs(t[k - 1] - hoverT) < Math.abs(t[k] - hoverT)) k--;
        series.forEach(function (s, j) { p.values[j].textContent = fmt(s.v[k], 5); });
      } else {
        series.forEach(function (s, j) { p.values[j].textContent = ""; });
      }
    }, items);
    if (!same) {
      bands.forEach(function (b) {
        p.legend.appendChild(document.createTextNode(" | " + b.estimator + " band \u00b1" + fmt(b.threshold * 100, 3) + " %"));
      });
    }
    return p;
  }

  function flagPanel() {
    var lanes = D.flags, lane = 16, EV = 48, h = MT + MB + EV + 28 + lane * lanes.length;
    var p = makePanel("flags and diagnosis timeline", "", h, function (g) {
      var ctx = g.ctx, drawn = 0, cy = g.y0 + EV, top = cy + 28;
      shade(g, D.unexcited, "rgba(140,109,49,0.16)");
      if (D.warmup) shade(g, [D.warmup], "rgba(120,120,120,0.12)");
      timeAxis(g, true);
      ctx.font = "11px sans-serif";
      // candidate timeline: one bar per stretch of the candidate
      var tl = R.timeline || [], names = [];
      for (var i = 0; i < tl.length; i++) {
        var a = tl[i].t_s, b = i + 1 < tl.length ? tl[i + 1].t_s : D.t_range[1], c = tl[i].candidate;
        if (names.indexOf(c) < 0) names.push(c);
        if (b < view.t0 || a > view.t1) continue;
        var xa = Math.max(g.x0, xOf(g, a)), xb = Math.min(g.x1, xOf(g, b));
        ctx.fillStyle = c === "none" ? "#e8f3e8" : c === "unknown" ? "#f4e3c1" : "#cfe0f5";
        ctx.fillRect(xa, cy + 2, Math.max(1, xb - xa), 20);
        if (xb - xa > 40) { ctx.fillStyle = "#223"; ctx.textAlign = "left"; ctx.fillText(c, xa + 3, cy + 16); }
        drawn++;
      }
      lanes.forEach(function (f, j) {
        var y = top + j * lane, e = estIndex[f.estimator];
        ctx.fillStyle = "#333"; ctx.textAlign = "right";
        ctx.fillText(f.name, g.x0 - 4, y + lane - 4);
        ctx.strokeStyle = "#eee"; ctx.beginPath(); ctx.moveTo(g.x0, y + lane - 0.5); ctx.lineTo(g.x1, y + lane - 0.5); ctx.stroke();
        if (D.dead[f.estimator]) shade(g, D.dead[f.estimator], "rgba(80,80,80,0.25)", y + 2, y + lane - 2);
        ctx.fillStyle = COLORS[(e === undefined ? j : e) % COLORS.length];
        f.on.forEach(function (s) {
          if (s[1] < view.t0 || s[0] > view.t1) return;
          var xa = Math.max(g.x0, xOf(g, s[0])), xb = Math.min(g.x1, xOf(g, s[1]));
          ctx.fillRect(xa, y + 3, Math.max(1, xb - xa), lane - 6);
          drawn++;
        });
      });
      ctx.fillStyle = "#333"; ctx.textAlign = "right"; ctx.fillText("candidate", g.x0 - 4, cy + 16); ctx.fillText("events", g.x0 - 4, g.y0 + 12);
      events(g, true);
      overlay(g);
      p.canvas.setAttribute("data-drawn", String(drawn + lanes.length));
      if (hoverT !== null) {
        var up = lanes.filter(function (f) {
          return f.on.some(function (s) { return hoverT >= s[0] && hoverT < s[1]; }); }).map(function (f) { return f.name; });
        var cand = "-";
        for (var k = 0; k < tl.length && tl[k].t_s <= hoverT; k++) cand = tl[k].candidate;
        p.values[0].textContent = "t = " + hoverT.toFixed(5) + " s | candidate " + cand + " | flags up: " + (up.join(" ") || "none");
      } else {
        p.values[0].textContent = "";
      }
    }, [{name: "", color: "transparent"}]);
    p.legend.insertBefore(document.createTextNode("bars: flag up; grey: warm-up, estimator not live; brown: inputs not exciting (flags held). "), p.legend.firstChild);
    return p;
  }

  // the overview strip: the whole run, the view as a rectangle (a brush)
  var ov = {canvas: document.getElementById("overview-canvas"), height: 46, overview: true,
            legend: document.getElementById("overview-legend"), values: []};
  ov.legend.textContent = "whole run (drag to choose the time range)";
  ov.draw = function () {
    var c = ov.canvas, dpr = window.devicePixelRatio || 1, w = Math.max(200, c.clientWidth), h = ov.height;
    c.style.height = h + "px";
    if (c.width !== Math.round(w * dpr)) { c.width = Math.round(w * dpr); c.height = Math.round(h * dpr); }
    var ctx = c.getContext("2d"); ctx.setTransform(dpr, 0, 0, dpr, 0, 0); ctx.clearRect(0, 0, w, h);
    var g = {ctx: ctx, w: w, h: h, x0: ML, x1: w - MR, y0: 2, y1: h - 2};
    var X = function (t) { return g.x0 + (t - T0) / (T1 - T0) * (g.x1 - g.x0); };
    ctx.strokeStyle = "#999"; ctx.strokeRect(g.x0 + 0.5, g.y0 + 0.5, g.x1 - g.x0, g.y1 - g.y0);
    var n = D.flags.length || 1, drawn = 0;
    D.flags.forEach(function (f, j) {
      ctx.fillStyle = "rgba(214,39,40,0.7)";
      f.on.forEach(function (s) {
        ctx.fillRect(X(s[0]), g.y0 + 2 + j * (g.y1 - g.y0 - 4) / n, Math.max(1, X(s[1]) - X(s[0])), (g.y1 - g.y0 - 4) / n - 1);
        drawn++;
      });
    });
    D.events.forEach(function (e) {
      ctx.strokeStyle = EVENT_COLORS[e.kind] || "#444";
      ctx.beginPath(); ctx.moveTo(X(e.t) + 0.5, g.y0); ctx.lineTo(X(e.t) + 0.5, g.y1); ctx.stroke();
    });
    ctx.fillStyle = "rgba(30,90,200,0.18)"; ctx.strokeStyle = "rgba(30,90,200,0.9)";
    var a = X(view.t0), b = X(view.t1);
    ctx.fillRect(a, g.y0, Math.max(2, b - a), g.y1 - g.y0);
    ctx.strokeRect(a + 0.5, g.y0 + 0.5, Math.max(2, b - a), g.y1 - g.y0);
    if (ov.brush) {
      ctx.fillStyle = "rgba(30,90,200,0.3)";
      ctx.fillRect(X(Math.min(ov.brush.a, ov.brush.b)), g.y0, Math.abs(X(ov.brush.b) - X(ov.brush.a)), g.y1 - g.y0);
    }
    ctx.fillStyle = "#555"; ctx.font = "11px sans-serif"; ctx.textAlign = "right";
    ctx.fillText(T0.toFixed(3), g.x0 - 4, g.y1 - 4);
    c.setAttribute("data-drawn", String(drawn + 1));
    ov.g = g; ov.tOf = function (x) { return T0 + (x - g.x0) / (g.x1 - g.x0) * (T1 - T0); };
  };

  // -- interaction ----------------------------------------------------------------------------------
  var pending = false;
  function redraw() {
    if (pending) return;
    pending = true;
    window.requestAnimationFrame(function () { pending = false; drawAll(); });
  }
  function drawAll() {
    panels.forEach(function (p) { var g = geometry(p); p.g = g; p.draw(g); });
    ov.draw();
    document.getElementById("range").textContent = "showing " + view.t0.toFixed(5) + " to " +
      view.t1.toFixed(5) + " s (" + ms(view.t1 - view.t0) + ")";
  }
  function setView(a, b) {
    var lo = Math.min(a, b), hi = Math.max(a, b), minSpan = (T1 - T0) * 1e-6;
    if (hi - lo < minSpan) { var m = (lo + hi) / 2; lo = m - minSpan / 2; hi = m + minSpan / 2; }
    if (hi - lo > T1 - T0) { lo = T0; hi = T1; }
    if (lo < T0) { hi += T0 - lo; lo = T0; }
    if (hi > T1) { lo -= hi - T1; hi = T1; }
    view.t0 = Math.max(T0, lo); view.t1 = Math.min(T1, hi);
    redraw();
  }
  function localX(canvas, ev) { return ev.clientX - canvas.getBoundingClientRect().left; }
  function attach(p, canvas) {
    canvas.addEventListener("pointerdown", function (ev) {
      if (!p.g) return;
      var x = localX(canvas, ev);
      if (x < p.g.x0 || x > p.g.x1) return;
      canvas.setPointerCapture(ev.pointerId);
      brush = {a: tOf(p.g, x), b: tOf(p.g, x), panel: p};
    });
    canvas.addEventListener("pointermove", function (ev) {
      if (!p.g) return;
      var t = tOf(p.g, Math.max(p.g.x0, Math.min(p.g.x1, localX(canvas, ev))));
      hoverT = t;
      if (brush && brush.panel === p) brush.b = t;
      redraw();
    });
    canvas.addEventListener("pointerup", function () {
      if (brush && brush.panel === p) {
        var px = Math.abs(xOf(p.g, brush.b) - xOf(p.g, brush.a));
        var a = brush.a, b = brush.b;
        brush = null;
        if (px > 3) setView(a, b); else redraw();
      }
    });
    canvas.addEventListener("pointerleave", function () { if (!brush) { hoverT = null; redraw(); } });
    canvas.addEventListener("dblclick", function () { setView(T0, T1); });
    canvas.addEventListener("wheel", function (ev) {
      if (!(ev.shiftKey || ev.ctrlKey) || !p.g) return;
      ev.preventDefault();
      var t = tOf(p.g, localX(canvas, ev)), f = (ev.deltaY || ev.deltaX) > 0 ? 1.25 : 0.8;
      setView(t - (t - view.t0) * f, t + (view.t1 - t) * f);
    }, {passive: false});
  }
  ov.canvas.addEventListener("pointerdown", function (ev) {
    if (!ov.g) return;
    ov.canvas.setPointerCapture(ev.pointerId);
    var t = ov.tOf(localX(ov.canvas, ev));
    ov.brush = {a: t, b: t};
  });
  ov.canvas.addEventListener("pointermove", function (ev) {
    if (ov.brush) { ov.brush.b = ov.tOf(localX(ov.canvas, ev)); redraw(); }
  });
  ov.canvas.addEventListener("pointerup", function () {
    if (!ov.brush) return;
    var a = ov.brush.a, b = ov.brush.b, span = view.t1 - view.t0;
    ov.brush = null;
    if (Math.abs(ov.g.x1 - ov.g.x0) * Math.abs(b - a) / (T1 - T0) > 3) setView(a, b);
    else setView(a - span / 2, a + span / 2);                 // a click centres the view there
  });
  ov.canvas.addEventListener("dblclick", function () { setView(T0, T1); });
  var fw = D.full_window_s;
  document.getElementById("btn-all").addEventListener("click", function () { setView(T0, T1); });
  var bf = document.getElementById("btn-fault");
  if (fw) bf.addEventListener("click", function () { setView(fw[0], fw[1]); });
  else bf.disabled = true;
  document.getElementById("btn-out").addEventListener("click", function () {
    var m = (view.t0 + view.t1) / 2, s = view.t1 - view.t0; setView(m - s, m + s); });
  function pan(dir) { var s = view.t1 - view.t0; setView(view.t0 + dir * s * 0.25, view.t1 + dir * s * 0.25); }
  document.getElementById("btn-left").addEventListener("click", function () { pan(-1); });
  document.getElementById("btn-right").addEventListener("click", function () { pan(1); });
  document.addEventListener("keydown", function (ev) {
    if (ev.key === "ArrowLeft") pan(-1); else if (ev.key === "ArrowRight") pan(1);
  });
  window.addEventListener("resize", redraw);

  // -- tables -----------------------------------------------------------------------------------
  var tables = document.getElementById("tables");
  function table(title, head, rows) {
    if (!rows.length) return;
    tables.appendChild(el("h3", {}, title));
    var tb = el("table"), tr = el("tr");
    head.forEach(function (h) { tr.appendChild(el("th", {}, h)); });
    tb.appendChild(tr);
    rows.forEach(function (r) {
      var row = el("tr");
      r.forEach(function (c) { row.appendChild(el("td", typeof c === "number" ? {"class": "num"} : {}, typeof c === "number" ? fmt(c, 6) : c)); });
      tb.appendChild(row);
    });
    tables.appendChild(tb);
  }
  var ed = R.estimates_display || {}, faults = [];
  Object.keys(ed).forEach(function (e) { Object.keys(ed[e]).forEach(function (f) { if (faults.indexOf(f) < 0) faults.push(f); }); });
  table("final estimates (mean of the last " + ms(R.final_window_s) + ")", ["estimator"].concat(faults.map(function (f) {
    var u = ""; for (var e in ed) { if (ed[e][f]) { u = ed[e][f].unit; break; } } return f + " [" + u + "]"; })),
    Object.keys(ed).map(function (e) { return [e].concat(faults.map(function (f) { return ed[e][f] ? ed[e][f].value : "-"; })); })
      .concat(R.truth_display ? [["truth"].concat(faults.map(function (f) { return R.truth_display[f] ? R.truth_display[f].value : "-"; }))] : []));
  table("diagnoses in order", ["fault", "from", "isolated on", "cleared", "fault start", "isolation time"],
    (R.diagnoses || []).map(function (d) { return [d.fault, secs(d.start_s), Array.isArray(d.isolated_on) ? d.isolated_on.join("+") : String(d.isolated_on), secs(d.cleared_at_s), secs(d.fault_start_s), ms(d.isolation_time_s)]; }));
  table("timeline (every change of the candidate)", ["t", "candidate"], (R.timeline || []).map(function (x) { return [secs(x.t_s), x.candidate]; }));
  var fh = R.filter_health || {};
  table("filter health", ["estimator", "live at the end", "diverged", "reason", "diverged at", "recoveries", "recovered at", "missing samples"],
    Object.keys(fh).map(function (e) { var h = fh[e]; return [e, h.live ? "yes" : "no", h.ever_diverged ? "yes" : "no", h.reason || "-", secs(h.diverged_at_s), h.recoveries, secs(h.recovered_at_s),
      Object.keys(h.missing_samples || {}).map(function (m) { return m + " " + h.missing_samples[m]; }).join(", ")]; }));
  var sc = R.sensor_channels || {};
  table("channels", ["channel", "missing samples", "longest gap", "dropout", "rejected (bad values)", "frozen", "noisy (x declared)"],
    Object.keys(sc).map(function (c) { var r = sc[c]; return [c, r.missing_samples, ms(r.longest_gap_s), r.dropout ? "yes, from " + secs(r.gap_start_s) : "no", r.rejected_samples,
      r.stuck ? fmt(r.stuck_value, 6) + " since " + secs(r.stuck_since_s) : "no", r.noisy ? "yes (" + fmt(r.noise_ratio, 3) + ")" : "no"]; }));
  var ev = R.evidence || {};
  if (ev.reason || ev.excitation_reason) table("evidence", ["what", "says"], [["data", ev.reason || "enough"], ["excitation", ev.excitation_reason || "enough"]]);

  // -- build the panels, draw, report the status --------------------------------------------------
  D.panels.filter(function (P) { return P.kind === "estimate"; }).forEach(seriesPanel);
  flagPanel();
  D.panels.filter(function (P) { return P.kind !== "estimate"; }).forEach(seriesPanel);
  drawAll();
  body.setAttribute("data-panels", String(panels.length));
  if (/selftest/.test(window.location.hash)) {
    // zoom to the fault (or the middle half) as a click on the button would, then check that every
    // panel drew its data in the same time range
    if (fw) setView(fw[0], fw[1]); else setView(T0 + (T1 - T0) / 4, T0 + 3 * (T1 - T0) / 4);
    drawAll();
    var drawn = panels.map(function (p) { return Number(p.canvas.getAttribute("data-drawn")); });
    body.setAttribute("data-selftest", (drawn.every(function (n) { return n > 0; }) ? "ok" : "empty") +
      " view=" + view.t0.toFixed(6) + "," + view.t1.toFixed(6) + " drawn=" + drawn.join(","));
  }
  if (body.getAttribute("data-status") === "loading") body.setAttribute("data-status", "ok");
})();
