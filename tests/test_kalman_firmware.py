"""The Kalman filter's C export (``[estimator] kind = "kalman"``): the generated controller
against the Python :class:`~balbot_cli.firmware.controller.Controller` (the specification),
sample by sample on its test vectors, for both presets made Kalman (and a gyro-only, an
accelerometer-only and a trimmed variant of the lab robot, which take the C's other
``#if`` paths); the header's matrices against ``cfg.kalman``; a complementary export without
a trace of the Kalman filter.

The robots are the presets with ``kind = "kalman"`` added to ``[estimator]`` (what
``sed 's/^\\[estimator\\]$/[estimator]\\nkind = "kalman"/'`` makes).  The export goes
through the library (``export_bundle``, ``generate_header``, ``generate_controller``,
``test_vectors``): the CLI's export commands are not exercised here.

**Tolerances** (C in float32 against Python in float64, fed the same float32 inputs).
float32 rounds each product and sum to 2^-24 relative (6e-8); a Kalman step forms about 80
of them, and the filter's error dynamics ``(I - L C) F`` carry an error for
``1 / (1 - |z|)`` samples (slowest ``|z|``: 0.996 lab, 0.994 Balboa: about 250 samples)
while contracting it, so an estimate's error stays a small multiple of
``250 * 6e-8 = 1.5e-5`` of its size (observed: at most 3e-6).  The vectors' fallen
segments drive the linear model far (``|theta|`` ~ 20 rad, ``|gamma_dot|`` ~ 500 rad/s), so
every float tolerance has a relative part ``RTOL = 1e-5`` of the Python value besides an
absolute floor per unit: ``1e-5`` rad on angles (observed at most 6e-7 rad while armed),
``1e-3`` rad/s on rates, as the complementary vectors (``gamma_dot`` takes the encoder
innovation's rounding, an ulp of ``gamma``, 2.4e-7 to 4.8e-7 rad at a few rad, times L's
gamma_dot gain, 6.7 /s on the lab robot, over the filter's memory: observed at most 1.3e-4
rad/s), ``2e-4 V_MAX`` on voltages (the law multiplies the estimate's error by
``|K|``, tens to hundreds of V per rad: observed at most 2.2e-4 V of 11.1 V on the presets,
1.1e-3 V on the trimmed gyro-only robot), ``1e-2`` on the count-unit sums (``x_I``,
``x_yaw``, ``e_psi``, as the complementary vectors).  Duty codes may differ by 1 (a voltage
within that tolerance of a rounding boundary) on at most 5 samples; mode, fault and
saturation are exact.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import need

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import firmware as fw  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PRESETS = {"lab": ROOT / "params" / "lab_robot.toml",
           "balboa": ROOT / "params" / "balboa_32u4.toml"}
RTOL = 1e-5
#: absolute floors per output field (module docstring); voltages are in units of V_MAX
_ATOL = {"theta": 1e-5, "e_gamma": 1e-5, "gamma_dot": 1e-3, "theta_dot": 1e-3,
         "e_psi": 1e-2, "x_I": 1e-2, "x_yaw": 1e-2, "v_lim": 1e-6}
_VOLTS = ("u_l", "u_r", "u_sum", "u_unsat", "u_delta")
_EXACT = ("mode", "fault", "saturated")


def kalman_text(text: str) -> str:
    """``text`` with ``kind = "kalman"`` as the first key of ``[estimator]`` and the
    ``[timing]`` step of the Kalman sketch (``controller_cycles = 21700``, what the board
    measures; the export warns about the complementary filter's 11,000)."""
    assert re.search(r"^\[estimator\]$", text, flags=re.M), "no [estimator] table"
    text = re.sub(r"^controller_cycles = \d+", "controller_cycles = 21700", text, count=1,
                  flags=re.M)
    return re.sub(r"^\[estimator\]$", '[estimator]\nkind = "kalman"', text, count=1,
                  flags=re.M)


def drop_table(text: str, table: str) -> str:
    """``text`` without the TOML table ``[table]`` (its header and its key lines)."""
    pattern = re.compile(r"^\[" + re.escape(table) + r"\][^\n]*\n(?:(?!\[)[^\n]*\n)*", re.M)
    out, n = pattern.subn("", text)
    assert n == 1, table
    return out


def _variant_text(name: str) -> str:
    lab = PRESETS["lab"].read_text("utf-8")
    if name in PRESETS:
        return PRESETS[name].read_text("utf-8")
    if name == "gyro-only":
        return drop_table(lab, "imu.accelerometer")
    if name == "accel-only":
        return drop_table(lab, "imu.gyroscope")
    assert name == "trim"  # the body parts 5 mm forward: it balances at a trim tilt
    for old in ('com = [0, 0, "80 mm"]', 'com = [0, 0, "44 mm"]',
                'com = [0, "52.1 mm", "-7 mm"]'):
        assert old in lab
        lab = lab.replace(old, old.replace("[0,", '["5 mm",'))
    return lab


class Export:
    """One Kalman robot exported to ``folder`` through the library, with its bundle and the
    Python controller configuration the C implements."""

    def __init__(self, folder: Path, bundle, cfg):
        self.folder, self.bundle, self.cfg = folder, bundle, cfg

    @property
    def header(self) -> str:
        return (self.folder / "balbot_gains.h").read_text()


def _export(folder: Path, text: str, *, force: bool = False) -> Export:
    from balbot_cli.design.designfile import resolve_controller
    from balbot_cli.firmware.bundle import export_bundle
    from balbot_cli.firmware.c_source import generate_controller, generate_header
    from balbot_cli.firmware.vectors import (
        firmware_controller_config,
        test_vectors,
        vectors_json,
    )
    from balbot_cli.robot.params import load_params

    path = folder / "robot.toml"
    path.write_text(kalman_text(text), "utf-8")
    params = load_params(path)
    assert params.robot.estimator.kind == "kalman"
    design, filt = resolve_controller(params)
    bundle = export_bundle(design, filt, force=force)
    (folder / "balbot_gains.h").write_text(generate_header(bundle))
    for name, src in generate_controller(bundle).items():
        (folder / name).write_text(src)
    (folder / "test_vectors.json").write_text(vectors_json(test_vectors(design, filt, bundle)))
    return Export(folder, bundle, firmware_controller_config(design, filt, bundle))


@pytest.fixture(scope="module")
def exports(tmp_path_factory) -> dict[str, Export]:
    """The Kalman exports by name, each made on first use (one design each)."""

    class Lazy(dict):
        def __missing__(self, name: str) -> Export:
            # the accelerometer-only Kalman robot is fragile (thin margins): forced
            self[name] = e = _export(tmp_path_factory.mktemp(f"kalman_{name}"),
                                     _variant_text(name), force=name == "accel-only")
            return e

    return Lazy()


def _f32(values) -> np.ndarray:
    return np.asarray(values, dtype=float).astype(np.float32)


def compare(rows: list[dict], vectors: dict, v_max: float) -> None:
    """C outputs against the Python specification, every field, every sample, with the
    tolerances of the module docstring."""
    exp = vectors["samples"]
    assert len(rows) == len(exp)
    for f in fw.OUT_FIELDS:
        c = np.array([float(r[f]) for r in rows])
        p = np.array([float(s["out"][f]) for s in exp])
        if f in _EXACT:
            assert (c == p).all(), (f, np.nonzero(c != p)[0][:10])
        elif f in ("duty_l", "duty_r"):
            assert np.abs(c - p).max() <= 1, f
            assert np.count_nonzero(c != p) <= 5, (f, np.nonzero(c != p)[0][:10])
        else:
            atol = 2e-4 * v_max if f in _VOLTS else _ATOL[f]
            err = np.abs(c - p)
            tol = atol + RTOL * np.abs(p)
            bad = ~(err <= tol)  # NaN fails
            assert not bad.any(), (f, np.nonzero(bad)[0][:10], err[bad][:5], tol[bad][:5])


# --------------------------------------------------------------------------- the bundle
@pytest.mark.parametrize("name", ["lab", "balboa"])
def test_the_bundle_carries_the_filter_the_python_controller_runs(exports, name):
    e = exports[name]
    k, gain = e.bundle.kalman, e.cfg.kalman
    assert k is not None and gain is not None
    m = gain.model
    assert (k.n, k.p, k.whole) == (m.n, len(m.outputs), m.whole)
    assert k.states == m.states and k.outputs == m.outputs
    assert (k.n, k.p) == (7, 4)
    assert k.whole == (0 if name == "lab" else 1)  # 4.6 ms at 10 ms; 5.0 ms at 5 ms


def _header_arrays(text: str) -> dict[str, np.ndarray]:
    """The ``BALBOT_KF_*`` float arrays and scalars of a gains header, as float32."""
    code = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    out = {}
    for m in re.finditer(r"static const float (BALBOT_KF_\w+)\[[^\]]*\] = \{([^}]*)\};", code):
        out[m.group(1)] = _f32([float(v.strip().rstrip("f")) for v in m.group(2).split(",")
                                if v.strip()])
    for m in re.finditer(r"static const float (BALBOT_KF_\w+) = ([-0-9.e+]+)f;", code):
        out[m.group(1)] = _f32([float(m.group(2))])
    return out


def _header_define(text: str, name: str) -> int | None:
    m = re.search(rf"^#define BALBOT_{name} (\d+)\b", text, flags=re.M)
    return None if m is None else int(m.group(1))


@pytest.mark.parametrize("name", ["lab", "balboa", "gyro-only", "trim"])
def test_the_header_matrices_are_the_filters_to_float32_rounding(exports, name):
    """Each array of the header is the float32 rounding of ``cfg.kalman``'s (the decimal
    literals parse to exactly those floats), with the sizes the C's loops use."""
    e = exports[name]
    gain = e.cfg.kalman
    m = gain.model
    arrays = _header_arrays(e.header)
    n, p = m.n, len(m.outputs)
    expected = {
        "BALBOT_KF_PHI": _f32(m.F[:4, :4].ravel()),
        "BALBOT_KF_G0": _f32(m.G0[:4, 0]), "BALBOT_KF_G1": _f32(m.G1[:4, 0]),
        "BALBOT_KF_C": _f32(m.C.ravel()), "BALBOT_KF_DU": _f32(m.D[:, 0]),
        "BALBOT_KF_L": _f32(gain.L.ravel()),
    }
    if "f_x" in m.outputs:
        expected["BALBOT_KF_F_TRIM_X"] = _f32([m.f_trim[0]])
        expected["BALBOT_KF_F_TRIM_Z"] = _f32([m.f_trim[1]])
    assert set(arrays) == set(expected)
    for key, want in expected.items():
        np.testing.assert_array_equal(arrays[key], want, err_msg=key)
    # the rest of F is what the C assumes: 1 on the bias, 0 elsewhere; G is 0 below
    rest = np.array(m.F, dtype=float)
    rest[:4, :4] = 0.0
    bias = m.states.index("gyro_bias") if "gyro_bias" in m.states else None
    if bias is not None:
        assert rest[bias, bias] == 1.0
        rest[bias, bias] = 0.0
    assert not rest.any() and not m.G0[4:].any() and not m.G1[4:].any()
    h = e.header
    assert _header_define(h, "KALMAN") == 1
    assert (_header_define(h, "KF_N"), _header_define(h, "KF_P"), _header_define(h, "KF_D")) \
        == (n, p, m.whole)
    assert _header_define(h, "KF_HAS_BIAS") == (bias is not None)
    assert _header_define(h, "KF_BIAS") == bias
    assert _header_define(h, "KF_NC") == 4 + (bias is not None)
    if "f_z" in m.outputs:  # upright without a trim the f_z gain is 0 and f_z is not read
        j = m.outputs.index("f_z")
        uses = bool(_f32(gain.L[:4 + (bias is not None), j]).any())
        assert _header_define(h, "KF_USE_FZ") == uses
        assert uses == (name == "trim")


def test_a_complementary_export_has_no_trace_of_the_kalman_filter(lab_fw, exports):
    """The complementary robot's header has no Kalman macro, its bundle no filter (so its
    design hash is unchanged); a Kalman header has no complementary-filter macro, so a
    controller source that ran the complementary filter would not compile with it."""
    from balbot_cli.firmware.c_source import generate_header

    _, bundle = lab_fw
    assert bundle.kalman is None
    text = generate_header(bundle)
    assert "BALBOT_KALMAN" not in text and "BALBOT_KF_" not in text
    assert "Kalman" not in text and "kalman" not in text
    assert "#define BALBOT_CF_ORDER" in text and "#define BALBOT_VEL_WINDOW" in text
    kal = exports["lab"].header
    assert "BALBOT_CF_" not in kal and "BALBOT_VEL_" not in kal and "GDOT" not in kal
    assert "Complementary tilt filter" not in kal and "Estimator: steady-state Kalman" in kal
    assert kal.count("#define BALBOT_KALMAN 1 ") == 1


def test_the_golden_complementary_header_is_unchanged(lab_fw):
    """The lab robot's complementary header is byte for byte the golden file (written
    before the Kalman export existed)."""
    from balbot_cli.firmware.c_source import generate_header

    _, bundle = lab_fw
    golden = ROOT / "tests" / "golden" / "lab_robot_gains.h"
    assert generate_header(bundle) == golden.read_text()


# --------------------------------------------------------------------------- the C
@pytest.mark.parametrize("name", ["lab", "balboa", "gyro-only", "accel-only", "trim"])
def test_host_replay_equals_python(exports, name):
    """The compiled C (host gcc, -Werror) against the Python controller's vectors: arming
    with the filter's restart, set-point and yaw commands, saturation, every sensor fault
    (the skipped corrections), a sensor timeout, re-arming and falls."""
    need("gcc")
    e = exports[name]
    vectors = fw.load_vectors(e.folder)
    compare(fw.replay_host(e.folder, vectors), vectors, e.bundle.v_max)


@pytest.mark.parametrize("name", ["lab", "balboa"])
def test_simavr_replay_equals_python(exports, name, tmp_path):
    """The same on the ATmega32U4 (avr-gcc -Os, simavr): avr-libc's float32."""
    need("avr-gcc", "simavr")
    e = exports[name]
    for f in ("balbot_gains.h", "balbot_controller.h", "balbot_controller.c"):
        (tmp_path / f).write_text((e.folder / f).read_text())
    vectors = fw.load_vectors(e.folder)
    rows, cycles = fw.replay_simavr(tmp_path, vectors)
    compare(rows, vectors, e.bundle.v_max)
    assert cycles["armed_samples"] > 100
    # the step the plausibility warning's KALMAN_AVR_CYCLES stands for, with the sketch's
    # own ~3,400 cycles around it (README, "The Kalman filter in C")
    from balbot_cli.robot.params import KALMAN_AVR_CYCLES

    assert 12_000 < cycles["worst"] <= KALMAN_AVR_CYCLES - 3_000, cycles


@pytest.mark.parametrize("name", ["lab", "balboa"])
def test_the_kalman_vectors_cover_every_case(exports, name):
    vectors = fw.load_vectors(exports[name].folder)
    out = [s["out"] for s in vectors["samples"]]
    faults = 0
    for o in out:
        faults |= o["fault"]
    assert {o["mode"] for o in out} == {0, 1, 2}
    assert faults == 1 | 2 | 4 | 8 | 16
    assert any(o["saturated"] for o in out)
    assert any(abs(o["u_delta"]) > 0.1 for o in out)
    assert sum(o["mode"] == 2 for o in out) > 150
    # the rates come from the filter, not a window: nonzero from the first armed sample on
    armed = [o for o in out if o["mode"] == 2]
    assert any(o["gamma_dot"] != 0.0 for o in armed[:3])


@pytest.mark.parametrize("target", ["avr", "arm", "host-c++"])
def test_the_kalman_controller_cross_compiles_clean(exports, tmp_path, target):
    need("avr-gcc", "arm-none-eabi-gcc", "g++")
    src = exports["balboa"].folder
    fw.cross_compile(src, tmp_path, target, avr_flags=("-Wundef",))


def test_no_division_in_the_kalman_step(exports):
    """As the complementary controller: no '/' or '%' once comments and strings are gone,
    and the Kalman code is compiled in (the preprocessor keeps its functions)."""
    need("gcc")
    folder = exports["lab"].folder
    done = fw.run(["gcc", "-E", "-P", "balbot_controller.c"], folder)
    code = done.stdout
    body = code[code.index("balbot_abs_bits"):]
    assert "balbot_kf_correct" in body and "balbot_kf_predict" in body
    assert "s_tilt" not in body and "csum_hist" not in body
    assert "/" not in body and "%" not in body and "double" not in body


def test_the_json_export_carries_the_kalman_filter(exports):
    """``export_dict`` of a Kalman robot: the matrices (rows) and the Kalman equations, valid
    against the export's schema; a complementary robot's has neither."""
    jsonschema = pytest.importorskip("jsonschema")
    import json

    from balbot_cli.firmware.json_export import generate_json, json_schema

    e = exports["balboa"]
    doc = json.loads(generate_json(e.bundle))
    jsonschema.validate(doc, json_schema())
    m, gain = e.cfg.kalman.model, e.cfg.kalman
    kal = doc["kalman"]
    assert kal["states"] == list(m.states) and kal["whole"] == m.whole == 1
    np.testing.assert_array_equal(np.array(kal["Phi"]), m.F[:4, :4])
    np.testing.assert_array_equal(np.array(kal["C"]), m.C)
    np.testing.assert_array_equal(np.array(kal["L"]), gain.L)
    np.testing.assert_array_equal(np.array(kal["D"]), m.D[:, 0])
    assert doc["estimator"]["kind"] == "kalman"
    assert any("s_prior = F s_post" in q for q in doc["estimator"]["equations"])
