"""`balbot tune`: the page is produced, self-contained, deterministic, bounded in size; the
designs it embeds are `balbot design --json`'s (the independent oracle: the design command,
one design at a time, not the batched sweep), and its curves are those of the design
command's implemented loop (`api.design(...).loop`), simulated here sample by sample and
evaluated on the unit circle by a plain solve (not the batched basis, the blocked
simulation or the superposed ramp of the page's numerics)."""

from __future__ import annotations

import base64
import json
import math
import re

import numpy as np
import pytest
from conftest import assert_close

import balbot_cli.api as bb
from balbot_cli.analysis.tune import DEFAULT_FACTORS, MAX_DESIGNS, default_grid, tune_space
from balbot_cli.cli.app import main
from balbot_cli.errors import OptionError
from balbot_cli.render.tune import BOKEH_BUNDLES

GRID = ["--r", "100,500,2000", "--q-theta", "3000,13131.225400046977", "--fc", "0.15,0.25",
        "--order", "1,2", "--qi", "0.1", "--q-gamma", "32.828063500117445"]


def _page(tmp_path, name, *extra):
    out = tmp_path / name
    assert main(["tune", "-o", str(out), *GRID, *extra]) == 0
    return out.read_bytes()


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    return _page(tmp_path_factory.mktemp("tune"), "tune.html")


def page_data(page: bytes) -> dict:
    """The page's designs: its JSON object (``<script id="tune-data">``)."""
    m = re.search(rb'<script type="application/json" id="tune-data">(.*?)</script>', page, re.S)
    assert m
    return json.loads(m.group(1))


def embedded(page: bytes) -> dict[str, np.ndarray]:
    """The page's typed arrays (base64, little endian), decoded."""
    out = {}
    for key, v in page_data(page)["arrays"].items():
        dtype = {"float64": "<f8", "float32": "<f4", "int32": "<i4"}[v["dtype"]]
        out[key] = np.frombuffer(base64.b64decode(v["data"]), dtype=dtype)
    return out


def test_the_page_is_self_contained(page):
    text = page.decode()
    assert text.startswith("<!DOCTYPE html>")
    assert not re.search(r"<script[^>]*\bsrc=", text)          # every script inlined
    markup = re.sub(r"(?s)<script\b[^>]*>.*?</script>", "", text)
    assert not re.search(r"<(link|img|iframe|object|embed)\b", markup)  # nothing to fetch
    assert text.count("<script") == len(BOKEH_BUNDLES) + 2       # Bokeh, the data, the program
    assert 'id="tune-info"' in text and "balbotTune" in text


def test_the_page_is_deterministic(page, tmp_path):
    assert _page(tmp_path, "again.html") == page


def test_the_page_size_is_bounded(page):
    # 24 designs: BokehJS (~1.8 MB) and about 5.5 kB a design (the curves as float32 base64)
    d = embedded(page)
    assert d["K_gamma"].size == 24
    assert len(page) < 1.85e6 + 24 * 6e3, len(page)


def test_the_default_grid_fits_a_page():
    lab = bb.load_robot()
    grid = default_grid({"r": 500.0, "qi": 0.1, "q_gamma": 32.8, "q_theta": 13131.0,
                         "fc": 0.2})
    assert math.prod(len(v) for v in grid.values()) == math.prod(
        len(f) for f in DEFAULT_FACTORS.values()) * 2 == 1080 <= MAX_DESIGNS
    assert grid["r"] == (50.0, 158.0, 500.0, 1580.0, 5000.0) and grid["order"] == (1.0, 2.0)
    # the keys not given keep the default grid: 1000 R x 3 q_theta x 3 q_I x 3 q_gamma x 4 fc
    # x 2 orders
    with pytest.raises(OptionError, match=r"^--r: the grid has 216,000 designs"):
        tune_space(lab, {"r": "1:10:1000", "q_theta": "1,2,3"})
    with pytest.raises(OptionError, match=r"unknown key 'q'"):
        tune_space(lab, {"q": [1.0]})


def design_json(d, i, capsys) -> dict:
    """``balbot design --json`` of design ``i`` of the page's arrays ``d``."""
    q = ",".join(repr(float(d[k][i])) for k in ("q_gamma", "q_theta", "q_gamma_dot",
                                                  "q_theta_dot"))
    capsys.readouterr()
    assert main(["design", "--json", "--r", repr(float(d["r"][i])), "--q", q, "--qi",
                 repr(float(d["qi"][i])), "--ts", repr(float(d["ts"][i])), "--order",
                 str(int(d["order"][i])), "--fc", repr(float(d["fc"][i]))]) == 0
    return json.loads(capsys.readouterr().out)


def test_the_embedded_designs_are_the_design_commands(page, capsys):
    d = embedded(page)
    verdicts = page_data(page)["verdict"]
    for i in (0, 7, 23):
        j = design_json(d, i, capsys)
        assert_close([d[k][i] for k in ("K_gamma", "K_theta", "K_gamma_dot", "K_theta_dot")],
                     j["K"], rtol=1e-9, atol=0.0)
        assert_close(d["Ki"][i], j["Ki"], rtol=1e-9, atol=0.0)
        mi = j["margins_implemented"]
        assert_close(d["phase_margin_implemented"][i], mi["phase_deg"], rtol=1e-6, atol=0.0)
        assert_close(d["gain_min_implemented"][i], mi["gain_min"], rtol=1e-6, atol=0.0)
        assert_close(d["disk_alpha_implemented"][i], mi["disk"]["alpha"], rtol=1e-6, atol=0.0)
        assert_close(d["spectral_radius_implemented"][i], j["implemented"]["spectral_radius"],
                     rtol=1e-9, atol=0.0)
        assert verdicts[i] == j["verdict"]["level"]


def _oracle(d, i):
    """Design ``i``'s curves from the design command's implemented loop: poles by ``eig``,
    ``L(e^{jw}) = K (zI - Phi)^{-1} Gamma`` by one solve per frequency, and the tilt
    recovery and ramped step by a plain loop over the samples with the ramp as the input."""
    from balbot_cli.design.readiness import loop_inputs, tilt_start
    from balbot_cli.design.scenarios import STEP, T_END, TILT, ramp
    from balbot_cli.design.sweep import sweep_base

    lab = bb.load_robot()
    base = sweep_base(lab)
    des = bb.design(lab, r=float(d["r"][i]), qi=float(d["qi"][i]), ts=float(d["ts"][i]),
                    q=[float(d[k][i]) for k in ("q_gamma", "q_theta", "q_gamma_dot",
                                                 "q_theta_dot")],
                    estimator={"order": int(d["order"][i]), "fc": float(d["fc"][i])})
    loop, ts = des.loop, float(d["ts"][i])
    phi, gam, k = (np.asarray(a, float) for a in (loop.Phi, loop.Gamma, loop.K))
    n = phi.shape[0]
    poles = np.linalg.eigvals(phi - gam @ k)
    p = d["step_pos"].size // d["K_gamma"].size
    w_pts = d["mag"].size // d["K_gamma"].size
    f = d["f"].reshape(-1, w_pts)[d["t_of"][i]].astype(float)
    z = np.exp(2j * np.pi * f * ts)
    L = np.array([(k @ np.linalg.solve(zz * np.eye(n) - phi, gam))[0, 0] for zz in z])
    ff = float(des.design.Nu + np.asarray(des.design.K) @ np.asarray(des.design.Nx))
    a_cl, b_r, _, _, c_u, ffv, _, _ = loop_inputs(phi, gam, k, loop.labels, ff,
                                                  np.asarray(des.design.Gamma))
    samples = int(math.ceil(T_END / ts)) + 1
    r_w = base.wheel_radius
    ref = np.asarray(ramp(STEP, base.setpoint_speed, ts, samples)) / r_w
    xt = tilt_start(loop.labels, TILT, base.A, wheel_radius=r_w, imu_height=base.imu_height,
                    gravity=base.gravity)
    xs = np.zeros(n)
    out = np.zeros((samples, 4))  # step gamma, step u, tilt theta, tilt u
    for j in range(samples):
        out[j] = xs[0], c_u @ xs + ffv * ref[j], xt[1], c_u @ xt
        xs = a_cl @ xs + b_r * ref[j]
        xt = a_cl @ xt
    keep = np.linspace(0, samples - 1, p).round().astype(int)
    return poles, L, out[keep], r_w


def _pole_order(z: np.ndarray) -> np.ndarray:
    """Poles by |z|, then imaginary part (rounded: float32 ties)."""
    return np.lexsort((np.round(z.imag, 4), np.round(np.abs(z), 4)))


def test_the_curves_are_the_design_commands_loop(page):
    d = embedded(page)
    n = d["K_gamma"].size
    p = d["step_pos"].size // n
    w_pts = d["mag"].size // n
    n_pole = d["pole_re"].size // n
    checked = 0
    for i in (0, 7, 23):
        poles, L, out, r_w = _oracle(d, i)
        got = (d["pole_re"] + 1j * d["pole_im"]).reshape(n, n_pole)[i]
        got = got[np.isfinite(got)]
        assert got.size == poles.size
        assert_close(got[_pole_order(got)], poles[_pole_order(poles)], rtol=0.0, atol=2e-5)
        mag = d["mag"].reshape(n, w_pts)[i]
        assert_close(mag, 20 * np.log10(np.abs(L)), rtol=0.0, atol=2e-4)
        ph = d["phase"].reshape(n, w_pts)[i].astype(float)
        assert_close(np.exp(1j * np.radians(ph)), L / np.abs(L), rtol=0.0, atol=2e-5)
        assert -360.0 < ph[0] <= 0.0 and np.all(np.abs(np.diff(ph)) < 180.0)  # unwrapped
        if not np.isfinite(d["step_pos"].reshape(n, p)[i]).all():
            assert np.max(np.abs(poles)) >= 1.0  # NaN curves: the loop is unstable
            continue
        checked += 1
        for name, col, scale in (("step_pos", 0, r_w), ("step_u", 1, 1.0),
                                 ("tilt_theta", 2, 180 / math.pi), ("tilt_u", 3, 1.0)):
            want = scale * out[:, col]
            assert_close(d[name].reshape(n, p)[i], want, rtol=2e-5,
                         atol=2e-6 * max(1.0, np.abs(want).max()), what=name)
    assert checked >= 2


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    assert main(["tune", "-o", str(tmp_path / "x.html"), "--r", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("balbot: error: --r: expected values"), err
    assert not (tmp_path / "x.html").exists()
    assert main(["tune", "-o", str(tmp_path / "x.html"), "--r", "1:10:2000"]) == 2
    assert capsys.readouterr().err.startswith("balbot: error: --r: the grid has")
    assert main(["tune", "-o", str(tmp_path / "x.html"), "--order", "1.5"]) == 2
    assert capsys.readouterr().err.startswith("balbot: error: --order: expected integers")
    assert main(["tune", "-o", str(tmp_path / "x.html"), "--csv", str(tmp_path / "x.html")]) == 2
    assert capsys.readouterr().err.startswith("balbot: error: --csv: ")
    assert not (tmp_path / "x.html").exists()


def test_the_csv_rows_are_the_pages_designs(tmp_path, capsys):
    """`--csv` writes the page's sweep: `balbot design --from-sweep FILE --row N` (the line
    the page adds) is the page's design N."""
    out, csv = tmp_path / "t.html", tmp_path / "t.csv"
    assert main(["tune", "-o", str(out), "--csv", str(csv), "--r", "200,2000", "--order", "2",
                 "--fc", "0.2", "--qi", "0.1,1", "--q-gamma", "32.8", "--q-theta",
                 "13131"]) == 0
    d = embedded(out.read_bytes())
    assert page_data(out.read_bytes())["command"]["sweep_file"] == str(csv)
    for i in (1, 2):
        capsys.readouterr()
        assert main(["design", "--from-sweep", str(csv), "--row", str(i), "--json"]) == 0
        j = json.loads(capsys.readouterr().out)
        assert_close([d[k][i] for k in ("K_gamma", "K_theta", "K_gamma_dot", "K_theta_dot")],
                     j["K"], rtol=1e-9, atol=0.0)
        assert (j["weights"]["r"], j["weights"]["qi"]) == (d["r"][i], d["qi"][i])
