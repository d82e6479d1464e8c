"""`balbot tune`: one self-contained interactive HTML page over a precomputed design sweep.

Every slider position is one design of the sweep (:func:`balbot_cli.analysis.tune.tune_space`;
nothing is interpolated): its K, Ki, implemented margins, verdict, settling times and peak
voltage are the sweep's columns, its curves those of
:func:`balbot_cli.analysis.tune.tune_curves`.

The page is BokehJS standalone, built in the browser: the installed Bokeh's own minified
JavaScript (``bokeh``, ``bokeh-widgets``, ``bokeh-api``) is inlined, with the designs as one
JSON object of base64 little-endian typed arrays (float64 for every number the page shows
as text, float32 for the curves) and a small program (:data:`_PROGRAM`) that builds the
plots and widgets through BokehJS's ``Bokeh.Plotting`` API and swaps the sources' data
when a control moves.  Opening it needs no server, no network and no Python; building it
imports none of Bokeh's Python model classes (about 3 s of a build when every model is
made in Python and serialized).  No timestamp, no random id: the same input gives the same
bytes.

What a move changes is cheap to redraw: the data glyphs are on the plots' overlay layer
(BokehJS then repaints that layer alone, not the axes, legends and static glyphs; every
range is fixed, so no move recomputes a range or the layout), and the readout, verdict and
command are plain HTML built once, of which a move changes the text (a Bokeh ``Div`` or a
rebuilt ``innerHTML`` costs a style and layout pass of the page).  bench/bench_tune.py
measures the response.
"""

from __future__ import annotations

import base64
import html
import json
import re
from pathlib import Path

import numpy as np

from ..analysis.tune import BODE_POINTS, TRACE_POINTS, TuneSpace

__all__ = ["tune_page", "BOKEH_BUNDLES"]

#: BokehJS bundles inlined, in load order (the core, the widgets, the plotting API).
BOKEH_BUNDLES = ("bokeh", "bokeh-widgets", "bokeh-api")

_SLIDER_KEYS = ("r", "qi", "q_gamma", "q_theta", "q_gamma_dot", "q_theta_dot", "fc")
_CHOICE_KEYS = ("order", "ts")
_LABELS = {
    "r": "R [1/V²]", "qi": "q_I (integral weight) [1/(rad·sample)²]",
    "q_gamma": "q_γ [1/rad²]", "q_theta": "q_θ [1/rad²]",
    "q_gamma_dot": "q_γ̇ [s²/rad²]", "q_theta_dot": "q_θ̇ [s²/rad²]",
    "fc": "filter crossover fc [Hz]", "order": "filter order", "ts": "sample time Ts [s]",
}

#: The sweep's floor keys as the verdict of ``balbot design`` names them (the worst
#: scenario of the voltage and ground-force floors is not a sweep column).
_FLOOR_NAMES = {
    "gain_margin_down": "lower gain margin", "gain_margin_up": "upper gain margin",
    "phase_margin": "phase margin", "disk_margin": "disk margin",
    "peak_sensitivity": "peak |S|", "voltage_headroom": "peak voltage",
    "friction": "ground force / load", "settling_time_tilt": "settling time (tilt)",
    "settling_time_step": "settling time (step)",
}

#: The sweep's columns the page shows as numbers (float64: the readouts are exact).
_NUMERIC = ("settling_time", "settling_time_tilt", "peak_voltage", "K_gamma", "K_theta",
            "K_gamma_dot", "K_theta_dot", "Ki", "gain_min_implemented",
            "gain_max_implemented", "phase_margin_implemented", "disk_alpha_implemented",
            "peak_sensitivity_implemented", "spectral_radius_implemented",
            *_SLIDER_KEYS, *_CHOICE_KEYS)


def _num(v: float) -> str:
    """A number as the CLI takes it back exactly (``repr``)."""
    return repr(float(v))


def _quote(text: str) -> str:
    return text if re.fullmatch(r"[A-Za-z0-9_./:=+-]+", text) else "'" + text.replace(
        "'", "'\\''") + "'"


def _typed(a: np.ndarray, dtype: str) -> dict[str, object]:
    """A typed array for the page: ``{"dtype", "data"}``, ``data`` the base64 of the
    little-endian bytes (float32: clipped to +-1e30 first, so a huge value stays finite)."""
    arr = np.asarray(a)
    if dtype == "float32":
        arr = np.clip(np.asarray(arr, float), -1e30, 1e30)
    out = np.ascontiguousarray(arr, dtype=np.dtype(dtype).newbyteorder("<")).ravel()
    return {"dtype": dtype, "data": base64.b64encode(out.tobytes()).decode("ascii")}


def _geometric(vals) -> bool:
    v = np.asarray(vals, float)
    if v.size < 3 or np.any(v <= 0):
        return False
    r = v[1:] / v[:-1]
    return bool(np.allclose(r, r[0], rtol=1e-9)) and not np.allclose(np.diff(v), v[1] - v[0])


def _bokeh_js() -> tuple[str, list[str]]:
    """The installed Bokeh's version and its minified bundles (:data:`BOKEH_BUNDLES`), read
    from the package's static folder without importing Bokeh."""
    import importlib.metadata
    import importlib.util

    from ..errors import BalbotError

    spec = importlib.util.find_spec("bokeh")
    if spec is None or not spec.submodule_search_locations:
        raise BalbotError("balbot tune needs Bokeh (pip install bokeh)")
    static = Path(next(iter(spec.submodule_search_locations))) / "server" / "static" / "js"
    try:
        texts = [(static / f"{name}.min.js").read_text("utf-8") for name in BOKEH_BUNDLES]
    except OSError as exc:
        raise BalbotError(f"balbot tune: Bokeh's JavaScript is missing ({exc})") from None
    return importlib.metadata.version("bokeh"), texts


def _json_script(obj: object) -> str:
    """JSON for a ``<script type="application/json">`` (``<`` escaped: no ``</script>``)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")


def _finite(v: float) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def tune_page(space: TuneSpace, *, params: str | None = None, latency: float | None = None,
              sweep_file: str | None = None) -> str:
    """The HTML page of ``space`` (:func:`balbot_cli.analysis.tune.tune_space`), as text.

    ``params``: the PARAMS text of the copied command (``None``: the embedded robot);
    ``latency``: the ``--latency`` given [s] (copied into the command); ``sweep_file``: a
    sweep CSV of the same grid, for the ``--from-sweep FILE --row N`` line.

    Raises
    ------
    BalbotError
        Bokeh is not installed.
    """
    version, bundles = _bokeh_js()
    result, cv = space.result, space.curves
    c = result.columns
    n = result.size
    axes = {k: tuple(float(v) for v in result.grids.get(k, (result.defaults.get(k),)))
            for k in (*_SLIDER_KEYS, *_CHOICE_KEYS)}
    keys = list(axes)
    stride: dict[str, int] = {}
    s = 1
    for k in reversed(keys):  # itertools.product order: the last key varies fastest
        stride[k] = s
        s *= len(axes[k])
    verdicts = [str(v) for v in c["verdict"]]
    ready = np.array([v == "ready" for v in verdicts], dtype=bool)
    # open on the fastest-settling ready design (else the first)
    base_row = int(np.nanargmin(np.where(ready, c["settling_time"], np.nan))) \
        if ready.any() and np.isfinite(c["settling_time"][ready]).any() else 0
    start = {k: (base_row // stride[k]) % len(axes[k]) for k in keys}
    swept = [k for k in keys if len(axes[k]) > 1]
    fixed = [f"{_LABELS[k]} = {int(axes[k][0]) if k == 'order' else f'{axes[k][0]:.4g}'}"
             for k in keys if len(axes[k]) == 1]

    arrays = {k: _typed(c[k], "float64") for k in _NUMERIC}
    arrays.update({
        "t_of": _typed(cv.t_of, "int32"), "times": _typed(cv.times, "float32"),
        "step_pos": _typed(cv.step_pos, "float32"), "step_u": _typed(cv.step_u, "float32"),
        "tilt_theta": _typed(cv.tilt_theta, "float32"),
        "tilt_u": _typed(cv.tilt_u, "float32"),
        "f": _typed(_per_ts(cv.f, cv.t_of, cv.times.shape[0]), "float32"),
        "mag": _typed(cv.mag, "float32"), "phase": _typed(cv.phase, "float32"),
        "pole_re": _typed(cv.poles.real, "float32"), "pole_im": _typed(cv.poles.imag, "float32"),
    })
    fin = np.isfinite(c["settling_time"]) & np.isfinite(c["peak_voltage"])
    params_text = (_quote(params) + " ") if params else ""
    lat_text = f" --latency {_num(latency)}" if latency is not None else ""
    v_lim = float(result.battery_limit)
    data = {
        "kind": "balbot-tune", "robot": result.robot, "size": n, "keys": swept,
        "axes": {k: list(axes[k]) for k in swept}, "stride": {k: stride[k] for k in swept},
        "start": {k: start[k] for k in swept},
        "labels": {k: _LABELS[k] + (" (log grid)" if _geometric(axes[k]) else "")
                   for k in swept},
        "choices": [k for k in swept if k in _CHOICE_KEYS],
        "fixed": "; ".join(fixed), "trace_points": TRACE_POINTS, "bode_points": BODE_POINTS,
        "poles": int(cv.poles.shape[1]), "battery_limit": _finite(v_lim),
        "verdict": verdicts,
        "failed": [", ".join(_FLOOR_NAMES.get(f, f) for f in str(v).split(";") if f)
                   for v in c["failed"]],
        "levels": {level: [int(i) for i in np.flatnonzero(
            fin & np.array([v == level for v in verdicts], dtype=bool))]
            for level in ("unstable", "fragile", "ready")},
        "pareto": [int(i) for i in np.asarray(result.pareto, dtype=int)],
        "command": {"prefix": "balbot design" + (" " + params_text.strip() if params_text
                                                 else ""),
                    "suffix": lat_text + " -o design.json", "params": params_text,
                    "latency": lat_text,
                    "sweep_file": _quote(sweep_file) if sweep_file else ""},
        "arrays": arrays,
    }
    title = f"balbot tune: {result.robot}"
    limit = (f"±{v_lim:.3g} V, {result.requirements.get('voltage_headroom', 0):.0%} of the"
             f" lowest battery voltage {result.battery_low:.3g} V")
    intro = (f"{n:,} designs precomputed by <code>balbot sweep</code> (latency "
             f"{result.latency * 1e3:.3g} ms); every slider position is one computed design, "
             "nothing is interpolated. The responses are the linear loop as implemented "
             "(filters, encoders, latency), sampled at Ts; the verdict and numbers are the "
             "sweep's (the same as <code>balbot design --json</code>).")
    captions = (
        "<b>Step</b>: wheel position r·γ for a 0.1 m set-point ramped at the set-point speed; "
        "<b>tilt</b>: θ released at rest from 5 deg; red: the commanded motor voltage u [V], "
        f"dashed: the battery limit {html.escape(limit)}. <b>Bode</b>: L = K (zI − Φ)⁻¹ Γ of "
        "the implemented loop broken at the plant input, up to the Nyquist frequency. "
        "<b>Nyquist</b>: L (solid) and its mirror (dashed), the margins of the table marked: "
        "−1/k at the lower and upper gain margins k (squares), the phase margin on the unit "
        "circle (triangle) and the circle |1 + L| = 1/peak |S| around −1 (orange). "
        "<b>Poles</b>: eigenvalues of the implemented closed loop, stable inside the unit "
        "circle. <b>Scatter</b>: every design by verdict, the Pareto front of the ready "
        "designs (settling time, peak voltage, phase margin) and this design (star).")
    scripts = "".join(f'<script type="text/javascript">\n{js}\n</script>\n' for js in bundles)
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"<title>{html.escape(title)}</title>\n"
        f"<!-- written by balbot tune; BokehJS {html.escape(version)} inlined -->\n"
        f"<style>{_CSS}</style>\n{scripts}</head>\n<body>\n"
        f"<h2>{html.escape(title)}</h2>\n<div class=\"intro\">{intro}</div>\n"
        "<div class=\"top\"><div id=\"tune-controls\"></div>"
        "<div id=\"tune-info\"></div></div>\n<div id=\"tune-plots\"></div>\n"
        f"<div class=\"intro\">{captions}</div>\n"
        f"<script type=\"application/json\" id=\"tune-data\">{_json_script(data)}</script>\n"
        f"<script type=\"text/javascript\">\n{_PROGRAM}</script>\n</body>\n</html>\n")


def _per_ts(per_design: np.ndarray, t_of: np.ndarray, count: int) -> np.ndarray:
    """The rows (count, W) of a per-design array that depends on the design's Ts alone (its
    first design at each Ts; NaN where none has one)."""
    out = np.full((count, per_design.shape[1]), np.nan)
    for j in range(count):
        rows = np.flatnonzero((t_of == j) & np.isfinite(per_design[:, 0]))
        if rows.size:
            out[j] = per_design[rows[0]]
    return out


_CSS = """
body { font: 13px sans-serif; margin: 8px; color: #111; }
h2 { margin: 4px 0; }
.intro { max-width: 940px; margin: 4px 0 8px; }
.top { display: flex; align-items: flex-start; gap: 12px; }
#tune-controls { width: 340px; }
#tune-info { width: 600px; min-height: 380px; }
#tune-info table { font: 13px monospace; border-collapse: collapse; }
#tune-info td { padding: 0 6px 0 0; }
#tune-command { white-space: pre-wrap; font: 12px monospace; background: #f4f4f4;
  padding: 6px; margin: 0; user-select: all; }
.fixed { font-style: italic; margin-top: 6px; }
"""

#: The page's program: decode the designs, build the plots and controls with BokehJS, and
#: show the design the controls select (``balbotTune.update``; ``balbotTune.controls``,
#: ``.sources``, ``.arrays`` and ``.data`` for the browser test and the benchmark).
_PROGRAM = r"""
"use strict";
(function () {
const DATA = JSON.parse(document.getElementById("tune-data").textContent);
const TYPES = {float64: Float64Array, float32: Float32Array, int32: Int32Array};
const D = {};
for (const [k, a] of Object.entries(DATA.arrays)) {
  let u;
  if (Uint8Array.fromBase64) { u = Uint8Array.fromBase64(a.data); }  // native where it exists
  else {
    const s = atob(a.data);
    u = new Uint8Array(s.length);
    for (let j = 0; j < s.length; j++) u[j] = s.charCodeAt(j);
  }
  D[k] = new TYPES[a.dtype](u.buffer);
}
const N = DATA.size, P = DATA.trace_points, W = DATA.bode_points, NP = DATA.poles;
const VLIM = DATA.battery_limit;
const plt = Bokeh.Plotting;
const named = {};
const src = (name, data) => (named[name] = new Bokeh.ColumnDataSource({data: data, name: name}));
const step = src("step", {t: [], pos: [], u: []});
const tilt = src("tilt", {t: [], theta: [], u: []});
const bode = src("bode", {f: [], mag: [], phase: []});
const nyq = src("nyquist", {re: [], im: [], im_neg: []});
const gm = src("gain_margins", {x: [], y: []});
const pm = src("phase_margin", {x: [], y: []});
const sdisk = src("sensitivity_circle", {x: [], y: []});
const poles = src("poles", {re: [], im: []});
const cur = src("current", {x: [], y: []});
const TOOLS = "pan,wheel_zoom,box_zoom,reset,save";
// what a move changes is drawn on the plots' overlay layer: BokehJS then repaints that layer
// alone (not the axes, grids, legends and the static glyphs); every range is fixed, so no
// move recomputes a range or the layout
const DYN = "overlay";
// a renderer of the overlay level in a legend leaves the legend's glyphs unpainted (BokehJS
// 3.9): the legend shows a twin on the glyph level holding one NaN point (drawn nowhere)
function dyn(p, kind, x, y, attrs) {
  const {legend_label, source, ...visual} = attrs;
  const r = p[kind](x, y, Object.assign({source: source, level: DYN}, visual));
  if (legend_label) p[kind]([NaN], [NaN], Object.assign({legend_label: legend_label}, visual));
  return r;
}
const fig = (title, xl, yl, extra) => {
  const p = plt.figure(Object.assign({title: title, width: 460, height: 250,
    x_axis_label: xl, y_axis_label: yl, tools: TOOLS, toolbar_location: "right"}, extra));
  p.title.text_font_size = "12px";
  return p;
};
const range = (a, b) => new Bokeh.Range1d({start: a, end: b});
const span = (loc, dim, attrs) => new Bokeh.Span(Object.assign(
  {location: loc, dimension: dim, line_dash: "dashed", line_color: "black"}, attrs || {}));
const F = (name) => ({field: name});
function volts(p, source) {
  if (VLIM === null) return;
  p.extra_y_ranges = {volts: range(-1.2 * VLIM, 1.2 * VLIM)};
  p.add_layout(new Bokeh.LinearAxis({y_range_name: "volts", axis_label: "motor voltage u [V]"}),
               "right");
  dyn(p, "line", F("t"), F("u"), {source: source, y_range_name: "volts", line_color: "#d62728",
                          line_width: 1.2, legend_label: "u [V]"});
  for (const sign of [1, -1]) {
    p.add_layout(span(sign * VLIM, "width", {y_range_name: "volts", line_color: "#d62728",
                                              line_alpha: 0.6}));
  }
}
const finite = (a) => Array.from(a).filter(Number.isFinite);
const extent = (a, pad) => {
  const v = finite(a);
  if (!v.length) return [0, 1];
  let lo = Math.min(...v), hi = Math.max(...v);
  if (!(hi > lo)) { lo -= 0.5; hi += 0.5; }
  return [lo - pad * (hi - lo), hi + pad * (hi - lo)];
};
const tSpan = extent(D.times, 0.02), fSpan = [Math.min(...finite(D.f)), Math.max(...finite(D.f))];
const pStep = fig("Position step 0.1 m, as implemented", "time t [s]", "position r·γ [m]",
                  {y_range: range(-0.05, 0.16), x_range: range(tSpan[0], tSpan[1])});
dyn(pStep, "line", F("t"), F("pos"), {source: step, line_width: 2, legend_label: "position [m]"});
pStep.add_layout(span(0.1, "width", {line_dash: "dotted", line_color: "gray"}));
volts(pStep, step);
const pTilt = fig("Tilt recovery from 5 deg, as implemented", "time t [s]", "tilt θ [deg]",
                  {y_range: range(-6, 6), x_range: pStep.x_range});
dyn(pTilt, "line", F("t"), F("theta"), {source: tilt, line_width: 2, legend_label: "θ [deg]"});
volts(pTilt, tilt);
const pMag = fig("Loop at the plant input, as implemented: |L|", "frequency f [Hz]",
                 "|L| [dB]", {x_axis_type: "log", y_range: range(-60, 60),
                              x_range: range(fSpan[0], fSpan[1])});
dyn(pMag, "line", F("f"), F("mag"), {source: bode, line_width: 2});
pMag.add_layout(span(0, "width"));
const pPh = fig("Phase of L (−180°: the margins' crossings)", "frequency f [Hz]", "∠L [deg]",
                {x_axis_type: "log", x_range: pMag.x_range, y_range: range(-540, 180)});
dyn(pPh, "line", F("f"), F("phase"), {source: bode, line_width: 2, line_color: "#2ca02c"});
pPh.add_layout(span(-180, "width"));
const circle = (cx, cy, r) => {
  const x = [], y = [];
  for (let j = 0; j <= 180; j++) {
    x.push(cx + r * Math.cos(j * Math.PI / 90)); y.push(cy + r * Math.sin(j * Math.PI / 90));
  }
  return [x, y];
};
const unit = circle(0, 0, 1);
const pNyq = fig("Nyquist of L, as implemented, margins marked", "Re L [-]", "Im L [-]",
                 {x_range: range(-3, 1.5), y_range: range(-2, 2), width: null, height: null,
                  frame_width: 360, frame_height: 320});
pNyq.line(unit[0], unit[1], {line_color: "gray", line_dash: "dashed"});
dyn(pNyq, "line", F("re"), F("im"), {source: nyq, line_width: 2, legend_label: "L(e^{jωTs})"});
dyn(pNyq, "line", F("re"), F("im_neg"), {source: nyq, line_width: 1, line_dash: "dashed"});
dyn(pNyq, "line", F("x"), F("y"), {source: sdisk, line_color: "#e08a00", line_width: 1.5,
                           legend_label: "|1 + L| = 1/peak |S|"});
pNyq.scatter([-1], [0], {marker: "cross", size: 12, line_width: 2, line_color: "black"});
dyn(pNyq, "scatter", F("x"), F("y"), {source: gm, marker: "square", size: 9, fill_color: null,
                              line_color: "#c62828", line_width: 2,
                              legend_label: "−1/k: gain margins"});
dyn(pNyq, "scatter", F("x"), F("y"), {source: pm, marker: "triangle", size: 10, fill_color: null,
                              line_color: "#7b1fa2", line_width: 2,
                              legend_label: "phase margin"});
pNyq.legend.location = "top_right";
pNyq.legend.label_text_font_size = "10px";
const pZ = fig("Closed-loop poles as implemented (z-plane)", "Re z [-]", "Im z [-]",
               {x_range: range(-1.15, 1.15), y_range: range(-1.15, 1.15), width: null,
                height: null, frame_width: 320, frame_height: 320});
pZ.line(unit[0], unit[1], {line_color: "gray", line_dash: "dashed"});
dyn(pZ, "scatter", F("re"), F("im"), {source: poles, marker: "x", size: 9, line_width: 2,
                              line_color: "#1f77b4"});
const sSpan = extent(D.settling_time, 0.04), vSpan = extent(D.peak_voltage, 0.06);
const pPar = fig("Every design: step settling time vs peak voltage", "step settling time [s]",
                 "peak motor voltage [V]", {width: 940, x_range: range(sSpan[0], sSpan[1]),
                                             y_range: range(vSpan[0], vSpan[1])});
const PAL = {ready: "#1a7f37", fragile: "#e08a00", unstable: "#c62828"};
for (const [level, rows] of Object.entries(DATA.levels)) {
  if (!rows.length) continue;
  pPar.scatter(rows.map(i => D.settling_time[i]), rows.map(i => D.peak_voltage[i]),
               {size: 4, alpha: 0.5, color: PAL[level], legend_label: level});
}
if (DATA.pareto.length) {
  pPar.scatter(DATA.pareto.map(i => D.settling_time[i]), DATA.pareto.map(i => D.peak_voltage[i]),
               {marker: "diamond", size: 7, fill_color: null, line_color: "black",
                legend_label: "Pareto front (ready)"});
}
dyn(pPar, "scatter", F("x"), F("y"), {source: cur, marker: "star", size: 16, color: "#7b1fa2",
                              legend_label: "this design"});
if (VLIM !== null) pPar.add_layout(span(VLIM, "width", {line_color: "#d62728"}));
pPar.legend.location = "top_right";
for (const p of [pStep, pTilt]) {
  p.legend.location = "top_right"; p.legend.label_text_font_size = "10px";
}

// controls: a slider over each swept weight's grid values (its index), buttons for choices
const ctl = {}, widgets = [];
for (const k of DATA.keys) {
  const vals = DATA.axes[k], name = k + (DATA.choices.includes(k) ? "-choice" : "-slider");
  let w;
  if (DATA.choices.includes(k)) {
    widgets.push(new Bokeh.Widgets.Div({text: "<b>" + DATA.labels[k] + "</b>"}));
    w = new Bokeh.Widgets.RadioButtonGroup({
      labels: vals.map(v => k === "order" ? String(v) : String(v) + " s"),
      active: DATA.start[k], name: name});
  } else {
    const fmt = new Bokeh.CustomJSTickFormatter({args: {vals: vals}, code:
      "const v = vals[Math.round(tick)];" +
      "return Number(v).toPrecision(4).replace(/\\.?0+(e|$)/, '$1');"});
    w = new Bokeh.Widgets.Slider({start: 0, end: vals.length - 1, step: 1,
      value: DATA.start[k], title: DATA.labels[k], width: 320, format: fmt, name: name});
  }
  ctl[k] = w;
  widgets.push(w);
}
if (DATA.fixed) widgets.push(new Bokeh.Widgets.Div({text: "<div class='fixed'>" + DATA.fixed
                                                    + "</div>"}));

function index() {
  let i = 0;
  for (const k of DATA.keys) {
    const m = ctl[k];
    i += (DATA.choices.includes(k) ? m.active : m.value) * DATA.stride[k];
  }
  return i;
}
function fmt(v) {
  if (v === null || v === undefined || Number.isNaN(v)) return "n/a";
  if (!Number.isFinite(v)) return v > 0 ? "inf" : "-inf";
  return Number(v).toPrecision(4).replace(/\.?0+(e|$)/, "$1");
}
const sl = (a, i, n) => a.slice(i * n, (i + 1) * n);  // a copy (BokehJS keeps the buffer)
const db = (g, up) => up ? (Number.isFinite(g) ? 20 * Math.log10(g) : Infinity)
                         : (g > 0 ? -20 * Math.log10(g) : Infinity);
const COLORS = {ready: "#1a7f37", fragile: "#b35900", unstable: "#c62828"};
const CMD = DATA.command;

// the readout, verdict and command: built once; a move changes their text only
const READOUT = [["K_gamma", "K_γ", "V/rad"], ["K_theta", "K_θ", "V/rad"],
  ["K_gamma_dot", "K_γ̇", "V/(rad/s)"], ["K_theta_dot", "K_θ̇", "V/(rad/s)"],
  ["Ki", "K_i", "V/(rad·sample)"], null, ["gain_margin_down", "gain margin ↓", "dB"],
  ["gain_margin_up", "gain margin ↑", "dB"], ["phase_margin_implemented", "phase margin", "deg"],
  ["disk_alpha_implemented", "disk margin α", "-"],
  ["peak_sensitivity_implemented", "peak |S|", "-"],
  ["spectral_radius_implemented", "max |z|", "-"], ["settling_time", "step settling", "s"],
  ["settling_time_tilt", "tilt settling", "s"], ["peak_voltage", "peak voltage", "V"]];
document.getElementById("tune-info").innerHTML =
  `<div style="display:flex;gap:16px;align-items:flex-start"><div style="width:260px">` +
  `<div id="tune-verdict-box" style="padding:6px 10px;border-radius:6px;color:white;` +
  `font:600 15px sans-serif"><span id="tune-verdict"></span>` +
  `<div id="tune-failed-line" style="font:400 12px sans-serif">failed floors: ` +
  `<span id="tune-failed"></span></div></div></div>` +
  `<div><table><tr><td colspan=3><b>design #<span id="tune-index"></span></b></td></tr>` +
  READOUT.map(r => r === null ? `<tr><td colspan=3><b>as implemented</b></td></tr>`
    : `<tr><td>${r[1]}</td><td id="tune-${r[0]}"></td><td>${r[2]}</td></tr>`).join("") +
  `</table></div></div>` +
  `<div style="margin-top:6px"><b>copy command</b> (the chosen design, saved for ` +
  `export-gains) <button id="tune-copy" type="button">copy</button></div>` +
  `<pre id="tune-command"></pre>`;
const byId = (id) => document.getElementById(id);
const EL = {box: byId("tune-verdict-box"), verdict: byId("tune-verdict"),
            failed: byId("tune-failed"), failedLine: byId("tune-failed-line"),
            index: byId("tune-index"), command: byId("tune-command"), cells: {}};
for (const r of READOUT) { if (r !== null) EL.cells[r[0]] = byId("tune-" + r[0]); }
byId("tune-copy").onclick = () => {
  const range = document.createRange();
  range.selectNodeContents(EL.command);
  const sel = window.getSelection(); sel.removeAllRanges(); sel.addRange(range);
  if (navigator.clipboard) navigator.clipboard.writeText(EL.command.textContent).catch(() => {});
};

function update() {
  const t0 = performance.now();
  const i = index(), tj = D.t_of[i];
  const t = sl(D.times, tj, P);
  step.data = {t: t, pos: sl(D.step_pos, i, P), u: sl(D.step_u, i, P)};
  tilt.data = {t: t, theta: sl(D.tilt_theta, i, P), u: sl(D.tilt_u, i, P)};
  const mag = sl(D.mag, i, W), ph = sl(D.phase, i, W);
  bode.data = {f: sl(D.f, tj, W), mag: mag, phase: ph};
  const re = new Float64Array(W), im = new Float64Array(W), imn = new Float64Array(W);
  for (let j = 0; j < W; j++) {
    const a = Math.pow(10, mag[j] / 20), q = ph[j] * Math.PI / 180;
    re[j] = a * Math.cos(q); im[j] = a * Math.sin(q); imn[j] = -im[j];
  }
  nyq.data = {re: re, im: im, im_neg: imn};
  const col = (k) => D[k][i];
  const gx = [];
  for (const g of [col("gain_min_implemented"), col("gain_max_implemented")]) {
    if (g > 0 && Number.isFinite(g)) gx.push(-1 / g);
  }
  gm.data = {x: gx, y: gx.map(() => 0)};
  const pmd = col("phase_margin_implemented");
  pm.data = Number.isFinite(pmd) ? {x: [Math.cos((pmd - 180) * Math.PI / 180)],
                                    y: [Math.sin((pmd - 180) * Math.PI / 180)]}
                                 : {x: [], y: []};
  const ps = col("peak_sensitivity_implemented");
  const sc = (ps > 0 && Number.isFinite(ps)) ? circle(-1, 0, 1 / ps) : [[], []];
  sdisk.data = {x: sc[0], y: sc[1]};
  const pr = [], pi = [];
  const rr = sl(D.pole_re, i, NP), ii = sl(D.pole_im, i, NP);
  for (let j = 0; j < NP; j++) { if (!Number.isNaN(rr[j])) { pr.push(rr[j]); pi.push(ii[j]); } }
  poles.data = {re: pr, im: pi};
  cur.data = {x: [col("settling_time")], y: [col("peak_voltage")]};
  const verdict = DATA.verdict[i], failed = DATA.failed[i];
  EL.box.style.background = COLORS[verdict];
  EL.verdict.textContent = verdict;
  EL.failed.textContent = failed;
  EL.failedLine.style.display = failed ? "" : "none";
  EL.index.textContent = String(i);
  const vals = {
    K_gamma: col("K_gamma"), K_theta: col("K_theta"), K_gamma_dot: col("K_gamma_dot"),
    K_theta_dot: col("K_theta_dot"), Ki: col("Ki"),
    gain_margin_down: db(col("gain_min_implemented"), false),
    gain_margin_up: db(col("gain_max_implemented"), true), phase_margin_implemented: pmd,
    disk_alpha_implemented: col("disk_alpha_implemented"), peak_sensitivity_implemented: ps,
    spectral_radius_implemented: col("spectral_radius_implemented"),
    settling_time: col("settling_time"), settling_time_tilt: col("settling_time_tilt"),
    peak_voltage: col("peak_voltage")};
  for (const [id, v] of Object.entries(vals)) {  // text and attribute changes only
    const c = EL.cells[id];
    c.textContent = fmt(v);
    c.dataset.value = String(v);
  }
  const q = ["q_gamma", "q_theta", "q_gamma_dot", "q_theta_dot"].map(k => String(col(k)));
  let text = CMD.prefix + ` --r ${String(col("r"))} --q ${q.join(",")} --qi ${String(col("qi"))}` +
    ` --ts ${String(col("ts"))} --order ${String(col("order"))} --fc ${String(col("fc"))}` +
    CMD.suffix;
  if (CMD.sweep_file) {
    text += `\nbalbot design ${CMD.params}--from-sweep ${CMD.sweep_file} --row ${i}` +
      `${CMD.latency} -o design.json`;
  }
  EL.command.textContent = text;
  window.balbotTune.last = {index: i, callback_ms: performance.now() - t0};
}
window.balbotTune = {data: DATA, arrays: D, controls: ctl, sources: named, update: update,
                     ready: false};
for (const k of DATA.keys) {
  const m = ctl[k];
  m.connect(DATA.choices.includes(k) ? m.properties.active.change : m.properties.value.change,
            update);
}
update();
const controls = new Bokeh.Column({children: widgets});
const plots = new Bokeh.Column({children: [[pStep, pTilt], [pMag, pPh], [pNyq, pZ]].map(
  r => new Bokeh.Row({children: r})).concat([pPar])});
// BokehJS does not clip renderers of the overlay level to the plot's frame; these are data
// glyphs, clipped as on the glyph level
function clip(views) {
  for (const v of views) {
    if (v.renderer_views instanceof Map) {
      for (const rv of v.renderer_views.values()) {
        if (rv.model.level === DYN) Object.defineProperty(rv, "needs_clip", {get: () => true});
      }
      v.request_repaint();
    }
    if (v.child_views) clip(v.child_views);
  }
}
Promise.all([plt.show(controls, "#tune-controls"), plt.show(plots, "#tune-plots")])
  .then(([, view]) => { clip([view]); window.balbotTune.ready = true; });
})();
"""
