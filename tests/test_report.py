"""`balbot report`: the page opens, its figures exist, it is reproducible, its numbers are right."""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import typer
from conftest import assert_close, need
from typer.testing import CliRunner

from balbot_cli import __version__
from balbot_cli.cli.commands.report import report_cmd
from balbot_cli.errors import ParameterError
from balbot_cli.estimate.filters import continuous_pair
from balbot_cli.render.report import (
    FIGURES,
    build_report,
    render_html,
    render_report,
    render_summary,
    report_dirname,
)
from balbot_cli.robot.params import default_params_text, parse_params

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SVG_ROOT = "{http://www.w3.org/2000/svg}svg"


class _Page(HTMLParser):
    """Collects what a reader sees: image sources, headings, tables."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.imgs: list[dict[str, str | None]] = []
        self.headings: list[str] = []
        self.tables = 0
        self.scripts = 0
        self._in_heading = False
        self._text = ""

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.imgs.append(dict(attrs))
        elif tag == "table":
            self.tables += 1
        elif tag == "script":
            self.scripts += 1
        elif tag in ("h1", "h2", "h3"):
            self._in_heading, self._text = True, ""

    def handle_endtag(self, tag):
        if tag in ("h1", "h2", "h3") and self._in_heading:
            self.headings.append(self._text.strip())
            self._in_heading = False

    def handle_data(self, data):
        if self._in_heading:
            self._text += data


def _parse(html_text: str) -> _Page:
    page = _Page()
    page.feed(html_text)
    page.close()
    return page


def _local_app() -> typer.Typer:
    app = typer.Typer(add_completion=False)
    app.command()(report_cmd)
    return app


@pytest.fixture(scope="module")
def lab_report():
    return build_report(None)


@pytest.fixture(scope="module")
def lab_files(lab_report, tmp_path_factory):
    """The library's rendering, written to a folder as the command would."""
    files = render_report(lab_report)
    folder = tmp_path_factory.mktemp("lib") / "lab-robot"
    folder.mkdir()
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return folder, files


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """`balbot report` without -o, from a fresh working directory."""
    cwd = tmp_path_factory.mktemp("cli")
    old = Path.cwd()
    os.chdir(cwd)
    try:
        result = CliRunner().invoke(_local_app(), [], catch_exceptions=False)
    finally:
        os.chdir(old)
    return cwd, result


# --------------------------------------------------------------------------- the page
def test_files_are_the_page_summary_and_figures(lab_files):
    _, files = lab_files
    assert sorted(files) == sorted(["report.html", "summary.md", "tune.html", *FIGURES])


def test_the_tuning_page_is_balbot_tunes_and_the_report_links_it(lab_files, tmp_path):
    """tune.html is the page `balbot tune` writes for the same robot (the same bytes), and
    the report's section links it (issue 27: "and a section of balbot report")."""
    from balbot_cli.cli.app import main

    _, files = lab_files
    assert main(["tune", "-o", str(tmp_path / "t.html")]) == 0
    assert files["tune.html"] == (tmp_path / "t.html").read_bytes()
    page = files["report.html"].decode("utf-8")
    assert '<h2 id="tune">Tune in the browser</h2>' in page
    assert '<a href="tune.html">tune.html</a>' in page and "1,080 designs" in page


def test_html_parses_and_every_image_exists_and_is_valid(lab_files):
    folder, files = lab_files
    page = _parse(files["report.html"].decode("utf-8"))
    srcs = [img.get("src") for img in page.imgs]
    assert sorted(srcs) == sorted(FIGURES)
    for img in page.imgs:
        src = img["src"]
        assert img.get("alt"), f"{src}: no alt text"
        assert "/" not in src and ":" not in src, f"{src}: not a relative file next to the page"
        data = (folder / src).read_bytes()
        assert data, f"{src}: empty"
        if src.endswith(".png"):
            assert data.startswith(PNG_MAGIC)
        else:
            root = ET.fromstring(data)
            assert root.tag == SVG_ROOT, f"{src}: root element {root.tag}"
    assert page.scripts == 0


def test_page_has_every_table_of_the_issue(lab_report, lab_files):
    text = lab_files[1]["report.html"].decode("utf-8")
    page = _parse(text)
    heads = page.headings
    for needed in ("Design report: lab-robot", "Parameters", "Composite body",
                   "inertia about the CoM [g·m²]", "Linearized model", "M [kg·m²]",
                   "Fv (without back-EMF) [N·m·s/rad]", "G [N·m/rad]", "A", "B",
                   "Discrete model (exact zero-order hold, Ts = 0.01 s)", "Φ (Phi)", "Γ (Gamma)",
                   "Controller gains", "Closed-loop poles", "Stability margins", "Tilt estimator",
                   "Scenario summary", "State order and sign conventions", "Nonlinear model",
                   "Transfer functions and zeros", "Naive estimators (handout)",
                   "Choosing the crossover: noise against bias", "Root locus over R",
                   "Sensitivity peaks", "Firmware"):
        assert needed in heads, f"missing heading {needed!r}; have {heads}"
    assert page.tables >= 25
    for needle in (lab_report.params.sha256, f"balbot {__version__}", "K[theta]", "Ki", "Nu",
                   "damping ζ", "ωn [rad/s]", "phase margin", "disk margin α", "gain interval",
                   "settling time [s]", "peak |u| [V]", "final position [m]", "g·m²", "N*m*s/rad"):
        assert needle in text, needle
    # the scenario table has one row per scenario and model
    assert text.count("<td>nonlinear</td>") == len(lab_report.scenarios) == 3


def test_summary_md_has_the_key_numbers(lab_report, lab_files):
    md = lab_files[1]["summary.md"].decode("utf-8")
    for needle in ("## Composite body", "## Open-loop poles", "## Gains", "## Closed-loop poles",
                   "## Margins", "## Scenarios", lab_report.params.sha256, "| K[theta] |"):
        assert needle in md, needle
    k_theta = lab_report.design.K[1]
    assert f"{k_theta:.6e}" in md


# --------------------------------------------------------------------------- reproducible
def _digests(files: dict[str, bytes]) -> dict[str, str]:
    return {name: hashlib.sha256(data).hexdigest() for name, data in files.items()}


def test_rerender_is_byte_identical(cli_run, lab_files):
    """A second build and rendering in the same process (the command's, `cli_run`) gives the
    same bytes: no state carried between reports; and no date in the figures."""
    cwd, result = cli_run
    assert result.exit_code == 0, result.output
    again = {p.name: p.read_bytes() for p in (cwd / "reports" / "lab-robot").iterdir()}
    assert _digests(again) == _digests(lab_files[1])
    for name in FIGURES:
        assert b"<dc:date>" not in again[name] and b"<dc:date>" not in lab_files[1][name]


def test_fresh_process_renders_the_same_bytes(lab_files):
    code = ("import hashlib, json;"
            "from balbot_cli.render.report import build_report, render_report;"
            "f = render_report(build_report(None));"
            "print(json.dumps({k: hashlib.sha256(v).hexdigest() for k, v in f.items()}))")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONHASHSEED": "12345"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, cwd=ROOT, check=True, timeout=900)  # a hang guard only
    assert json.loads(out.stdout) == _digests(lab_files[1])


# --------------------------------------------------------------------------- the command
def test_command_writes_every_file_to_the_default_folder(cli_run, lab_files):
    cwd, result = cli_run
    assert result.exit_code == 0, result.output
    folder = cwd / "reports" / "lab-robot"
    written = {p.name: p.read_bytes() for p in folder.iterdir()}
    assert _digests(written) == _digests(lab_files[1])  # same bytes as the library
    lines = result.stderr.splitlines()
    assert lines == [f"wrote {Path('reports') / 'lab-robot' / name}" for name in lab_files[1]]
    assert result.stdout == ""


def test_refused_parameter_file_leaves_no_report(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(default_params_text().replace('mass = "456 g"', 'mass = "-456 g"'), "utf-8")
    out = tmp_path / "out" / "rep"
    result = CliRunner().invoke(_local_app(), [str(bad), "-o", str(out)])
    assert isinstance(result.exception, ParameterError)
    assert "body[0].mass" in str(result.exception)
    assert not (tmp_path / "out").exists()


def test_registered_command_refuses_cleanly(tmp_path, capsys):
    from balbot_cli.cli.app import app, main

    if "report" not in {c.name for c in app.registered_commands}:
        pytest.skip("`report` is not registered in balbot_cli/cli/app.py yet")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 1\n", "utf-8")
    out = tmp_path / "rep"
    assert main(["report", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("balbot: error: ") and err.count("\n") == 1
    assert not out.exists()


def test_design_file_and_design_options_are_exclusive(tmp_path):
    # PARAMS given: without it the command would first read the parameter file d.json names
    params = tmp_path / "robot.toml"
    params.write_text(default_params_text(), "utf-8")
    result = CliRunner().invoke(_local_app(), [str(params), "--design", str(tmp_path / "d.json"),
                                               "--r", "10", "-o", str(tmp_path / "rep")])
    assert "--design: cannot be combined with --r" in str(result.exception)
    assert not (tmp_path / "rep").exists()


# --------------------------------------------------------------------------- escaping
def test_text_from_the_parameter_file_is_escaped():
    text = default_params_text().replace('name = "lab-robot"',
                                         'name = "<script>alert(1)</script> & co"')
    text = text.replace('name = "chassis"', 'name = "<b>chassis</b>"')
    params = parse_params(text.encode("utf-8"), source="<img src=x onerror=alert(1)>.toml")
    report = build_report(params, t_end=0.5)
    page = render_html(report)
    assert "<script" not in page and "<b>chassis" not in page and "<img src=x" not in page
    assert "&lt;script&gt;alert(1)&lt;/script&gt; &amp; co" in page
    assert "&lt;b&gt;chassis&lt;/b&gt;" in page
    assert _parse(page).scripts == 0
    assert "<script" not in render_summary(report)  # render_report's summary.md
    assert report_dirname(params.robot.name) == "script-alert-1-script-co"
    for name in ("..", "/", "", "a/../b", "ü"):
        safe = report_dirname(name)
        assert safe and "/" not in safe and safe not in (".", "..")


# --------------------------------------------------------------------------- numbers
def test_bode_sum_is_one_at_every_plotted_frequency(lab_report):
    for b in (lab_report.bode, *lab_report.bode_orders):
        assert_close(np.abs(b.total), np.ones_like(b.f), rtol=0.0, atol=1e-12,
                     what=f"|H + (1 - H)|, order {b.order}")
        # the sum curve is the sum of the two plotted curves (to rounding, relative to |den|)
        assert_close(b.H + b.HP, b.total, rtol=0.0, atol=1e-9, what="H + HP")
        assert b.f[0] > 0 and b.f[-1] == pytest.approx(0.5 / lab_report.design.Ts, rel=1e-12)


def test_bode_magnitude_at_crossover_matches_the_continuous_pair(lab_report):
    """Backward Euler maps s to (1 - e^{-s Ts})/Ts = s (1 - s Ts/2 + ...): at the crossover the
    discrete frequency variable is off by |ω Ts/2| = π fc Ts relatively, and |d ln H/d ln s| at
    s Tc = j is below 1 for orders 1..3 (0.71, 0.63, ...); so the magnitudes agree within
    2 π fc Ts (= 2.2 % for the lab's 0.35 Hz at 100 Hz)."""
    ts = lab_report.design.Ts
    for b in lab_report.bode_orders:
        pair = continuous_pair(b.order, 1.0 / (2.0 * math.pi * b.fc))
        s = 2j * math.pi * b.fc
        h_cont = abs(np.polyval(pair.lp_num, s) / np.polyval(pair.den, s))
        assert b.f[b.i_fc] == b.fc
        assert_close(abs(b.H[b.i_fc]), h_cont, rtol=2.0 * math.pi * b.fc * ts,
                     what=f"|H(fc)|, order {b.order}")
    # the closed forms themselves: 1/sqrt(2), sqrt(5)/2, sqrt(13)/sqrt(8)
    expected = {1: 1 / math.sqrt(2), 2: math.sqrt(5) / 2, 3: math.sqrt(13 / 8)}
    for b in lab_report.bode_orders:
        pair = continuous_pair(b.order, 1.0)
        assert_close(abs(np.polyval(pair.lp_num, 1j) / np.polyval(pair.den, 1j)),
                     expected[b.order], rtol=1e-14)


def test_estimator_error_curves_converge_to_the_closed_forms(lab_report):
    """The report's curves against scipy.signal.lfilter of each filter's 1 - H(z) driven by
    the integrated gyro error (at rest, exact accelerometer: theta_hat = [1 - H] theta_g),
    sample by sample; then their ends against the closed forms."""
    from scipy.signal import lfilter

    e = lab_report.estimator
    t_end = float(e.t[-1])
    ts = e.filters[0].Ts
    for f, bias_run, drift_run in zip(e.filters, e.bias_error, e.drift_error, strict=True):
        for run, gyro in ((bias_run, np.full(len(e.t), e.bias)), (drift_run, e.drift * e.t)):
            ref = lfilter(f.hp_num, f.hp_den, np.cumsum(ts * gyro))
            assert_close(run, ref, rtol=0, atol=1e-9 * max(1.0, np.max(np.abs(ref))),
                         what=f"order {f.order}: the report's curve vs lfilter")
        scale_b = f.Tc * e.bias  # the order-1 bias error, the size of these errors
        want_b = f.bias_error.value * e.bias
        assert_close(bias_run[-1], want_b, rtol=1e-3, atol=1e-3 * scale_b * (want_b == 0),
                     what=f"bias error, order {f.order}")
        d = f.drift_error
        want_d = (d.value if d.bounded else d.slope * t_end + d.offset) * e.drift
        scale_d = f.Tc ** 2 * e.drift
        assert_close(drift_run[-1], want_d, rtol=1e-3, atol=1e-3 * scale_d * (want_d == 0),
                     what=f"drift error, order {f.order}")
    # the lab's backward-Euler filters: order 1 keeps Tc*b, orders >= 2 reject the bias
    assert e.filters[0].bias_error.value == pytest.approx(e.filters[0].Tc, rel=1e-12)
    assert not e.filters[0].drift_error.bounded


def test_scenarios_are_the_catalogues(lab_report):
    """The report runs the reference scenarios of balbot_cli.design.scenarios (the catalogue every
    command uses): 5 deg tilt recovery, 0.1 m step, 1 V disturbance from 1 s, 10 s each."""
    runs = {r.scenario.key: r for r in lab_report.scenarios}
    assert sorted(runs) == ["disturbance", "step", "tilt"]
    assert runs["tilt"].nonlinear.options.theta0 == pytest.approx(math.radians(5))
    assert runs["step"].nonlinear.options.setpoint == 0.1
    assert runs["step"].nonlinear.options.theta0 == 0.0
    assert runs["disturbance"].nonlinear.options.disturbance == 1.0
    assert runs["disturbance"].nonlinear.options.disturbance_at == 1.0
    for run in runs.values():
        assert not run.nonlinear.summary.fell
        assert run.nonlinear.t[-1] == pytest.approx(10.0)
        assert run.nonlinear.summary.verdict == "settled"


def test_sections_follow_the_handout_and_figures_sit_in_them(lab_files):
    """body, model, estimators, design, verification, firmware; every figure inline, numbered
    in page order, with a one-line caption."""
    text = lab_files[1]["report.html"].decode("utf-8")
    order = ["parameters", "body", "eom", "model", "discrete", "tfs", "filter", "gains",
             "poles", "locus", "margins", "scenarios", "firmware"]
    pos = [text.index(f'<h2 id="{a}">') for a in order]
    assert pos == sorted(pos)
    imgs = re.findall(r'<img src="([^"]+)"', text)
    assert imgs == list(FIGURES)
    caps = re.findall(r"<figcaption>Figure (\d+)\. ([^<]+)</figcaption>", text)
    assert [int(n) for n, _ in caps] == list(range(1, len(FIGURES) + 1))
    assert all("\n" not in c and len(c) < 260 for _, c in caps)
    # each figure after its own section's heading: the plant's in the model, the loop views
    # in the margins, the scenarios in the verification
    for fig, section in (("fig_plant_bode.svg", "tfs"), ("fig_tradeoff.svg", "filter"),
                         ("fig_root_locus.svg", "locus"), ("fig_nyquist.svg", "margins"),
                         ("fig_scenarios.svg", "scenarios")):
        i = order.index(section)
        start = pos[i]
        end = pos[i + 1] if i + 1 < len(pos) else len(text)
        assert start < text.index(f'src="{fig}"') < end, fig


def test_report_numbers_are_the_views(lab_report, lab_files):
    """The RHP zero, the peak |S| and the trade-off's chosen fc on the page are the views'."""
    text = lab_files[1]["report.html"].decode("utf-8")
    (lim,) = lab_report.views.tfs.limits()
    assert f"+{lim['rhp_zero']:.4g} rad/s" in text
    ideal = lab_report.views.loops[0]
    assert f"<td class=\"num\">{ideal.peak_S:.4g}</td>" in text
    to = lab_report.views.estimator.tradeoff
    assert to.fc[to.i_chosen] == lab_report.filter.tilt.fc


def test_the_mujoco_section_is_verify_s_numbers(lab, lab_report, lab_files):
    """With MuJoCo installed the report carries `balbot verify`'s agreement figures (the
    default report, `mujoco=None`, includes the section when the package is installed, as
    it is with the dev extra); `mujoco=False` leaves the section out."""
    import math

    from balbot_cli.sim.verify import run_verify

    r = lab_report
    assert r.mujoco is not None
    v = run_verify(lab)
    assert [s.agreement.theta_max for s in r.mujoco.scenarios] == \
        [s.agreement.theta_max for s in v.scenarios]
    assert r.mujoco.scenarios[0].agreement.theta_max < math.radians(0.1)
    assert "<h2 id=\"mujoco\">Verification in MuJoCo</h2>" in lab_files[1]["report.html"].decode()
    assert "## Verification in MuJoCo" in lab_files[1]["summary.md"].decode()
    # the section's absence does not depend on the simulated time: a short report suffices
    off = build_report(lab, robust_runs=0, mujoco=False, t_end=0.5)
    assert off.mujoco is None and "Verification in MuJoCo" not in render_html(off)


# --------------------------------------------------------------------------- the page, read
def test_parameter_tables_are_titled_by_the_files_toml_tables(lab_files):
    """Every table of the parameter file (tomllib, the oracle) is a heading [name] of the
    Parameters section; no heading is a Python attribute name such as [battery_]."""
    import tomllib

    text = lab_files[1]["report.html"].decode("utf-8")
    section = text[text.index('<h2 id="parameters">'):text.index('<h2 id="body">')]
    titles = {m.group(1) for m in re.finditer(r"<h3>\[\[?([A-Za-z_]+)\]\]?", section)}
    assert "<h3>[[body]] chassis</h3>" in section and "<h3>top-level keys</h3>" in section
    doc = tomllib.loads(default_params_text())
    tables = {k for k, v in doc.items()
              if isinstance(v, dict) or (isinstance(v, list) and v and isinstance(v[0], dict))}
    assert {"battery", "pwm", "encoder", "imu"} <= tables
    assert tables <= titles, f"tables of the file without a heading: {tables - titles}"
    assert not [t for t in titles if t.endswith("_")], titles


def test_velocity_window_carries_its_unit():
    """A time window is shown in s (the file's "30 ms" read by tomllib and scaled by hand),
    a whole number of samples as samples."""
    import tomllib

    from balbot_cli.render.report import _param_rows

    text = default_params_text()
    given = tomllib.loads(text)["estimator"]["velocity_window"]
    assert given == "30 ms"
    rows = {k: (v, u) for k, v, u in _param_rows(parse_params(text.encode()).robot)}
    value, unit = rows["estimator.velocity_window"]
    assert unit == "s"
    assert_close(float(value), 30e-3, rtol=1e-12, what="30 ms in s")
    samples = parse_params(text.replace('velocity_window = "30 ms"', "velocity_window = 3")
                           .encode()).robot
    assert {k: (v, u) for k, v, u in _param_rows(samples)}["estimator.velocity_window"] \
        == ("3", "samples")
    # every key of the table as the file spells it, with no trailing underscore
    assert not [k for k in rows if k.split(".")[0].endswith("_")]


def _report_check():
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import report_check
    finally:
        sys.path.remove(str(ROOT / "tools"))
    chromium = report_check.find_chromium()
    if chromium is None:
        need("chromium")  # skips naming the install (under CI: fails)
        pytest.skip("chromium not found by tools/report_check.py")
    return report_check, chromium


def test_page_in_chromium_every_section_drawn_nothing_overflows(lab_files, tmp_path):
    """The lab report in headless Chromium (tools/report_check.py, DOM only): every <h2>, figure
    and image drawn with a size, nothing wider than the text column (the LaTeX block wraps).
    The same check on a copy with the LaTeX wrap removed and a figure file deleted names both
    faults, so it can fail."""
    import shutil

    rc, chromium = _report_check()
    folder, files = lab_files
    page = folder / "report.html"
    dom, _ = rc.inspect(chromium, page, screenshots=False)
    source = rc.read_source(page)
    assert len(source.sections) >= 13 and source.figures == len(FIGURES)
    assert rc.problems(source, dom, None) == []
    assert [s["id"] for s in dom["sections"]] == source.sections

    bad = tmp_path / "bad"
    shutil.copytree(folder, bad)
    html_text = files["report.html"].decode("utf-8")
    assert "pre.latex { white-space: pre-wrap;" in html_text
    (bad / "report.html").write_text(html_text.replace("pre.latex { white-space: pre-wrap;",
                                                       "pre.latex { white-space: pre;")
                                     .replace("pre { max-width: 100%; overflow-x: auto;",
                                              "pre { max-width: 100%;"), "utf-8")
    (bad / "fig_nyquist.svg").unlink()
    dom, _ = rc.inspect(chromium, bad / "report.html", screenshots=False)
    found = rc.problems(rc.read_source(bad / "report.html"), dom, None)
    assert any(p.startswith("pre#") or p.startswith("pre.mono") for p in found), found
    assert "image fig_nyquist.svg did not load" in found, found


def test_filter_figures_legends_cover_no_label_and_figure_4_legend_no_curve(lab_report):
    """Laid out by matplotlib (Agg, no pixels): in Figures 3 and 4 (the filter's Bode plots,
    each with an "fc" label inside the axes) no legend box meets a text label of its axes,
    and Figure 4's legend covers no point of its curves."""
    import matplotlib
    import matplotlib.style
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from balbot_cli.render.figures import RC
    from balbot_cli.render.report import figure_makers

    makers = figure_makers(lab_report)
    checked = 0
    with matplotlib.style.context("default"), matplotlib.rc_context(RC):
        for name in ("fig_bode.svg", "fig_bode_orders.svg"):
            fig = makers[name]()
            canvas = FigureCanvasAgg(fig)
            fig.draw_without_rendering()
            renderer = canvas.get_renderer()
            for ax in fig.axes:
                leg = ax.get_legend()
                if leg is None:
                    continue
                box = leg.get_window_extent(renderer)
                labels = [t for t in ax.texts if t.get_visible() and t.get_text().strip()]
                assert any(t.get_text().startswith(("fc = ", "crossover fc")) for t in labels)
                for t in labels:
                    assert not box.overlaps(t.get_window_extent(renderer)), \
                        f"{name}: the legend covers {t.get_text()!r}"
                    checked += 1
                if name == "fig_bode_orders.svg":
                    for line in ax.get_lines():
                        xy = line.get_transform().transform(line.get_xydata())
                        xy = xy[np.all(np.isfinite(xy), axis=1)]
                        inside = ((xy[:, 0] > box.x0) & (xy[:, 0] < box.x1)
                                  & (xy[:, 1] > box.y0) & (xy[:, 1] < box.y1))
                        assert not np.any(inside), f"Figure 4's legend covers {line.get_label()}"
    assert checked >= 2


def test_the_page_has_both_estimators_side_by_side(lab_report, lab_files):
    """The margins section lists the same gains judged with the complementary filter (the
    report's verdict) and the Kalman filter: its row carries kalman_verdict's numbers,
    computed here from the report's design."""
    from balbot_cli.design.kalman_loop import kalman_verdict

    _, files = lab_files
    page = files["report.html"].decode()
    kal = kalman_verdict(lab_report.design_result)
    assert lab_report.estimators["complementary"] is lab_report.verdict
    i = page.index("Kalman filter (steady state)")
    row = page[i:page.index("</tr>", i)]
    assert kal.level in row and f"{kal.margins.phase_deg:.3g}" in row
    assert f"{kal.margins.disk_alpha:.3g}" in row
