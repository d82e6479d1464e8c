"""`balbot tune`'s page in a real browser (headless Chromium through Playwright): load it from
file://, move each slider and choice through BokehJS's models, read the displayed K,
margins, verdict and copy command from the DOM and compare them with `balbot design --json`
for that grid point (the independent oracle: the design command); every plot's data source
holds that design's curves (the arrays the page embeds) and changes with it, the Nyquist
plot's margin marks sit at the design command's margins, no console error, no request but
the file itself (every request is routed: any other is aborted and fails the test).

Speed is not asserted here (bench/bench_tune.py measures the response to a slider).
``BALBOT_SCREENSHOT=docs/tune.png`` also saves a screenshot of the default page there (the
README's); by default nothing is written into the repository.  Without chromium or
playwright the tests skip with one line (in CI, the CI variable set, they fail).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import need
from test_tune import embedded

from balbot_cli.cli.app import main

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--no-first-run", "--disable-sync"]
#: the page's sources, and the columns each must change with the design
SOURCES = {"step": ("pos", "u"), "tilt": ("theta", "u"), "bode": ("mag", "phase"),
           "nyquist": ("re", "im"), "poles": ("re", "im"), "current": ("x", "y"),
           "gain_margins": ("x",), "phase_margin": ("x", "y")}
#: a small second grid: the Ts choice and the q_gamma_dot, q_theta_dot sliders (fixed by the
#: default grid), 16 designs
SMALL = ["--r", "200,500", "--ts", "0.005,0.01", "--q-gamma-dot", "0.5,2",
         "--q-theta-dot", "0.5,2", "--order", "2", "--fc", "0.2", "--qi", "0.1",
         "--q-gamma", "32.828063500117445", "--q-theta", "13131.225400046977"]


def _sync_api():
    try:
        from playwright import sync_api
    except ImportError:
        reason = ("playwright not installed (install: pip install -e '.[dev]', or pip install"
                  " playwright)")
        if os.environ.get("CI"):
            pytest.fail(reason + " [CI: a missing tool is a failure]", pytrace=False)
        pytest.skip(reason)
    return sync_api


@pytest.fixture(scope="module")
def browser():
    sync_api = _sync_api()
    need("chromium")
    with tempfile.TemporaryDirectory() as profile, sync_api.sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(profile), executable_path=shutil.which("chromium"), args=ARGS, headless=True,
            viewport={"width": 1000, "height": 1500})
        yield ctx
        ctx.close()


def build(tmp_path, name, *args) -> Path:
    out = tmp_path / name
    assert main(["tune", "-o", str(out), *args]) == 0
    return out


def open_page(ctx, path: Path):
    page = ctx.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    refused: list[str] = []

    def route(r):
        if r.request.url.startswith("file:"):
            r.continue_()
        else:
            refused.append(r.request.url)
            r.abort()

    page.route("**/*", route)
    page.goto(path.as_uri())
    page.wait_for_function("() => window.balbotTune && window.balbotTune.ready",
                           timeout=120_000)
    page.locator("#tune-verdict").wait_for()
    return page, errors, refused


def shown(page) -> dict:
    def val(name):
        return float(page.locator(f"#tune-{name}").get_attribute("data-value"))
    return {"index": int(page.locator("#tune-index").inner_text()),
            "K": [val(k) for k in ("K_gamma", "K_theta", "K_gamma_dot", "K_theta_dot")],
            "Ki": val("Ki"), "pm": val("phase_margin_implemented"),
            "alpha": val("disk_alpha_implemented"), "gm_down": val("gain_margin_down"),
            "gm_up": val("gain_margin_up"), "rho": val("spectral_radius_implemented"),
            "verdict": page.locator("#tune-verdict").inner_text(),
            "failed": page.locator("#tune-failed").inner_text(),
            "text_K_theta": page.locator("#tune-K_theta").inner_text(),
            "command": page.locator("#tune-command").inner_text()}


def design_json(command: str, capsys) -> dict:
    args = command.split()
    assert args[:2] == ["balbot", "design"] and args[-2:] == ["-o", "design.json"]
    capsys.readouterr()
    assert main([*args[1:-2], "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def check_against_design(s: dict, marks: dict, capsys) -> dict:
    j = design_json(s["command"].splitlines()[0], capsys)
    for got, want in zip(s["K"], j["K"], strict=True):
        assert got == pytest.approx(want, rel=1e-9)
    assert s["Ki"] == pytest.approx(j["Ki"], rel=1e-9)
    mi = j["margins_implemented"]
    assert s["pm"] == pytest.approx(mi["phase_deg"], rel=1e-6)
    assert s["alpha"] == pytest.approx(mi["disk"]["alpha"], rel=1e-6)
    assert s["gm_down"] == pytest.approx(-20 * math.log10(mi["gain_min"]), rel=1e-6, abs=1e-9)
    if math.isfinite(mi["gain_max"]):
        assert s["gm_up"] == pytest.approx(20 * math.log10(mi["gain_max"]), rel=1e-6)
    assert s["rho"] == pytest.approx(j["implemented"]["spectral_radius"], rel=1e-9)
    assert s["verdict"] == j["verdict"]["level"]
    # the sweep does not keep the worst scenario of the voltage and ground-force floors
    failed = [re.sub(r"^(peak voltage|ground force / load) \(.*\)$", r"\1", f["name"])
              for f in j["verdict"]["failed"]]
    assert [f for f in s["failed"].split(", ") if f] == failed
    # the displayed text: 4 significant digits of the same number
    assert float(s["text_K_theta"]) == pytest.approx(j["K"][1], rel=5e-4)
    # the Nyquist plot's marks: -1/k at the gain margins, the phase margin on |L| = 1
    want = sorted(-1.0 / g for g in (mi["gain_min"], mi["gain_max"])
                  if g > 0 and math.isfinite(g))
    assert sorted(marks["gain_margins"]["x"]) == pytest.approx(want, rel=1e-9)
    pm = math.radians(mi["phase_deg"] - 180.0)
    assert marks["phase_margin"]["x"] == pytest.approx([math.cos(pm)], rel=1e-9, abs=1e-12)
    assert marks["phase_margin"]["y"] == pytest.approx([math.sin(pm)], rel=1e-9, abs=1e-12)
    return j


#: set a control to its next position (wrapping) as a user's drag would, wait for the next
#: painted frame; the sources before and after
MOVE = """async ([name, sources]) => {
  const T = window.balbotTune;
  const grab = () => Object.fromEntries(Object.entries(sources).map(([s, cols]) => {
    const d = T.sources[s].data;
    return [s, Object.fromEntries(cols.map(c => [c, Array.from(d[c])]))];
  }));
  const m = Object.values(T.controls).find(c => c.name === name);
  const before = grab();
  if ('active' in m && m.labels) { m.active = (m.active + 1) % m.labels.length; }
  else { m.value = m.value >= m.end ? m.start : m.value + 1; }
  await new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)));
  return {before: before, after: grab()};
}"""

GRAB = """(sources) => Object.fromEntries(Object.entries(sources).map(([s, cols]) => {
  const d = window.balbotTune.sources[s].data;
  return [s, Object.fromEntries(cols.map(c => [c, Array.from(d[c])]))];
}))"""


def _same(a, b) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def check_sources(after: dict, d: dict, i: int) -> None:
    """The sources hold design ``i``'s curves (float32, as embedded), nothing more."""
    n = d["K_gamma"].size
    p, w = d["step_pos"].size // n, d["mag"].size // n

    def sl(a, k, m):
        return d[a][k * m:(k + 1) * m]
    assert _same(after["step"]["pos"], sl("step_pos", i, p))
    assert _same(after["step"]["u"], sl("step_u", i, p))
    assert _same(after["tilt"]["theta"], sl("tilt_theta", i, p))
    assert _same(after["tilt"]["u"], sl("tilt_u", i, p))
    assert _same(after["bode"]["mag"], sl("mag", i, w))
    assert _same(after["bode"]["phase"], sl("phase", i, w))
    loop = 10 ** (sl("mag", i, w).astype(float) / 20) * np.exp(
        1j * np.radians(sl("phase", i, w).astype(float)))
    np.testing.assert_allclose(after["nyquist"]["re"], loop.real, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(after["nyquist"]["im"], loop.imag, rtol=1e-9, atol=1e-12)
    n_pole = d["pole_re"].size // n
    re_ = sl("pole_re", i, n_pole)
    assert _same(after["poles"]["re"], re_[np.isfinite(re_)])
    assert _same(after["current"]["x"], [d["settling_time"][i]])
    assert _same(after["current"]["y"], [d["peak_voltage"][i]])


def move_all(page, d, controls, capsys) -> None:
    """Move each control once, then the first two again; check each position."""
    first = shown(page)
    marks = page.evaluate(GRAB, SOURCES)
    check_against_design(first, marks, capsys)
    check_sources(marks, d, first["index"])  # the first design, drawn on open
    stable = np.isfinite(d["step_pos"].reshape(d["K_gamma"].size, -1)).all(axis=1)
    for name in [*controls, *controls[:2]]:
        before = shown(page)
        r = page.evaluate(MOVE, [name, SOURCES])
        now = shown(page)
        assert now["index"] != before["index"], name
        assert now["command"] != before["command"], name
        check_against_design(now, r["after"], capsys)
        check_sources(r["after"], d, now["index"])
        for src, cols in SOURCES.items():  # every view changed with the design
            if src in ("step", "tilt") and not (stable[before["index"]]
                                                or stable[now["index"]]):
                continue
            assert any(not _same(r["before"][src][c], r["after"][src][c]) for c in cols), \
                (name, src)


def _controls(page) -> list[str]:
    return page.evaluate("() => Object.values(window.balbotTune.controls).map(m => m.name)")


def test_the_default_page_follows_every_slider(browser, tmp_path, capsys):
    path = build(tmp_path, "tune.html")
    assert path.stat().st_size < 10e6
    page, errors, refused = open_page(browser, path)
    controls = _controls(page)
    assert sorted(controls) == sorted(
        ["r-slider", "qi-slider", "q_gamma-slider", "q_theta-slider", "fc-slider",
         "order-choice"]), controls
    shot = os.environ.get("BALBOT_SCREENSHOT")
    if shot:  # the README's picture (the page as it opens), on request only
        out = Path(shot) if Path(shot).is_absolute() else ROOT / shot
        page.screenshot(path=str(out), clip={"x": 0, "y": 0, "width": 960, "height": 1100},
                        scale="css", type="png")
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    move_all(page, embedded(path.read_bytes()), controls, capsys)
    assert errors == []
    assert refused == []
    page.close()


def test_the_ts_choice_and_rate_weights(browser, tmp_path, capsys):
    path = build(tmp_path, "small.html", *SMALL)
    page, errors, refused = open_page(browser, path)
    controls = _controls(page)
    assert sorted(controls) == sorted(["r-slider", "q_gamma_dot-slider", "q_theta_dot-slider",
                                       "ts-choice"]), controls
    move_all(page, embedded(path.read_bytes()), controls, capsys)
    assert errors == []
    assert refused == []
    page.close()


def test_a_request_off_the_file_is_seen(browser, tmp_path):
    """The network check is not vacuous: a page that asks for a remote script is caught."""
    path = tmp_path / "remote.html"
    path.write_text('<!DOCTYPE html><html><head><script src="https://example.invalid/x.js">'
                    '</script><script>window.balbotTune = {ready: true};</script></head>'
                    '<body><span id="tune-verdict">x</span></body></html>')
    page, errors, refused = open_page(browser, path)
    assert refused == ["https://example.invalid/x.js"]
    page.close()
