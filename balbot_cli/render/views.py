"""Text, LaTeX and JSON of the views in :mod:`balbot_cli.analysis.views` (deterministic, no I/O).

The equation lines of :func:`render_eom` are valid sympy/Python expressions after the
``=`` (``cos(theta)``, ``theta_dot**2``), so a reader can paste them, and the tests parse
them against a symbolic Lagrangian derivation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..analysis.views import (
    EomTerms,
    FilterResponse,
    LoopResponse,
    PlantTransferFunctions,
    TradeOff,
    TransferFunction,
)
from .text import heading, matrix, num, table

__all__ = ["render_eom", "eom_to_dict", "eom_latex", "render_tfs", "tfs_to_dict",
           "limit_sentences", "render_filter_table", "render_tradeoff", "tradeoff_to_dict",
           "render_naive", "render_loop_peaks", "fmt_poly", "fmt_root", "tf_at",
           "render_input_model"]

_DEG = 180.0 / math.pi


def _g(x: float, fmt: str = ".6g") -> str:
    return num(float(x), fmt)


def _signed(x: float, fmt: str = ".6g") -> str:
    text = _g(abs(x), fmt)
    return f"- {text}" if x < 0 else f"+ {text}"


# --------------------------------------------------------------------------- EoM
def render_eom(e: EomTerms) -> str:
    """The nonlinear equations with symbols and numbers (SI), one term per line."""
    fv = e.Fv
    lines = [
        "M(q) q'' + C(q, q') q' + Fv q' + g(q) = tau,  q = [gamma, theta] [rad]",
        "",
        ("M11 = 2 I_w + 2 N^2 I_rot + (m_b + 2 m_w + 2 m_rot) r^2        [kg*m^2]" if not e.J_ref
         else "M11 = 2 I_w + 2 N^2 I_rot + 2 J_ref + (m_b + 2 m_w + 2 m_rot) r^2  [kg*m^2]"),
        f"    = {_g(e.M11)}",
        ("M12 = M21 = 2 N (1 - N) I_rot + (m_b l + 2 m_rot z_rot) r cos(theta)" if not e.J_ref
         else "M12 = M21 = 2 N (1 - N) I_rot - 2 J_ref + (m_b l + 2 m_rot z_rot) r cos(theta)"),
        f"    = {_g(e.m12_const)} {_signed(e.m12_cos)}*cos(theta)",
        ("M22 = I_b + 2 (1 - N)^2 I_rot + m_b l^2 + 2 m_rot z_rot^2" if not e.J_ref
         else "M22 = I_b + 2 (1 - N)^2 I_rot + 2 J_ref + m_b l^2 + 2 m_rot z_rot^2"
         f"  (J_ref = {_g(e.J_ref)} kg*m^2)"),
        f"    = {_g(e.M22)}",
        "C12 = -(m_b l + 2 m_rot z_rot) r sin(theta) theta_dot  (C11 = C21 = C22 = 0)",
        "  so C(q, q') q' = [C12 theta_dot, 0]                          [N*m]",
        f"    C12*theta_dot = {_g(-e.coriolis)}*sin(theta)*theta_dot**2",
        "g(q) = [0, -(m_b l + 2 m_rot z_rot) g sin(theta)]              [N*m]",
        f"    g2 = {_g(-e.gravity)}*sin(theta)",
        "Fv = [[2 (B + B_w), -2 B], [-2 B, 2 B]]                        [N*m*s/rad]",
        f"    = [[{_g(fv[0][0])}, {_g(fv[0][1])}], [{_g(fv[1][0])}, {_g(fv[1][1])}]]",
        "tau = [2 tau_m, -2 tau_m]  (tau_m: torque of one motor on its wheel, reaction on the"
        " body)",
        "tau_m = (N k_t / R_a) u_a - (N^2 k_t k_e / R_a) (gamma_dot - theta_dot)   [N*m]",
        f"      = {_g(e.k_u1)}*u_a - {_g(e.b_emf1)}*(gamma_dot - theta_dot)",
    ]
    return "\n".join(lines)


def eom_to_dict(e: EomTerms) -> dict:
    return {"M11": e.M11, "M12_const": e.m12_const, "M12_cos": e.m12_cos, "M22": e.M22,
            "C12_coefficient": -e.coriolis, "g2_coefficient": -e.gravity,
            "Fv": [list(r) for r in e.Fv], "motor_torque_per_volt": e.k_u1,
            "motor_back_emf_damping": e.b_emf1,
            "form": "M11 gamma'' + (M12_const + M12_cos cos theta) theta'' + C12_coefficient"
                    " sin(theta) theta_dot^2 + (Fv q')_1 = 2 tau_m; (M12) gamma'' + M22 theta''"
                    " + (Fv q')_2 + g2_coefficient sin(theta) = -2 tau_m"}


def eom_latex(e: EomTerms) -> list[str]:
    """The equations as LaTeX lines (for the report), with numbers."""
    fv = e.Fv
    return [
        r"M(q)\ddot q + C(q,\dot q)\dot q + F_v \dot q + g(q) = \tau,\quad q = [\gamma,"
        r" \vartheta]^T",
        rf"M(q) = \begin{{bmatrix}} {_g(e.M11, '.4g')} & {_g(e.m12_const, '.4g')}"
        rf" {_signed(e.m12_cos, '.4g')}\cos\vartheta \\ \cdot & {_g(e.M22, '.4g')}"
        r" \end{bmatrix}\ \mathrm{kg\,m^2}",
        rf"C(q,\dot q)\dot q = \begin{{bmatrix}} {_g(-e.coriolis, '.4g')}\sin\vartheta\,"
        r"\dot\vartheta^2 \\ 0 \end{bmatrix},\quad"
        rf" g(q) = \begin{{bmatrix}} 0 \\ {_g(-e.gravity, '.4g')}\sin\vartheta \end{{bmatrix}}"
        r"\ \mathrm{N\,m}",
        rf"F_v = \begin{{bmatrix}} {_g(fv[0][0], '.4g')} & {_g(fv[0][1], '.4g')} \\"
        rf" {_g(fv[1][0], '.4g')} & {_g(fv[1][1], '.4g')} \end{{bmatrix}}"
        r"\ \mathrm{N\,m\,s/rad}",
        rf"\tau = \begin{{bmatrix}} 2\tau_m \\ -2\tau_m \end{{bmatrix}},\quad \tau_m ="
        rf" {_g(e.k_u1, '.4g')}\,u_a - {_g(e.b_emf1, '.4g')}\,(\dot\gamma - \dot\vartheta)"
        r"\ \mathrm{N\,m}",
    ]


# --------------------------------------------------------------------------- transfer functions
def fmt_root(z: complex, fmt: str = ".6g") -> str:
    if z.imag == 0:
        return _g(z.real, fmt) if z.real <= 0 else "+" + _g(z.real, fmt)
    return f"{_g(z.real, fmt)} {'+' if z.imag > 0 else '-'} {_g(abs(z.imag), fmt)}j"


def _factor(z: complex) -> str:
    if z == 0:
        return "s"
    if z.imag == 0:
        return f"(s {'-' if z.real > 0 else '+'} {_g(abs(z.real), '.5g')})"
    return f"(s - ({fmt_root(z, '.5g')}))"


def fmt_poly(gain: float, roots: Sequence[complex]) -> str:
    """``gain (s - z1)(s - z2)...`` with real factors written as ``(s + 9.16)``."""
    factors = " ".join(_factor(complex(z)) for z in roots)
    if not factors:
        return _g(gain, ".5g")
    return f"{_g(gain, '.5g')} {factors}" if gain != 1.0 else factors


def _kind(z: complex) -> str:
    if z.real > 0:
        return "RHP"
    if z.real == 0:
        return "at 0"
    return "LHP"


def render_tfs(ptf: PlantTransferFunctions) -> str:
    m = ptf.model
    rows = []
    for t in ptf.tfs:
        for what, roots in (("zero", t.zeros), ("pole", t.poles)):
            for z in roots:
                rows.append([f"{m.input_name} -> {t.output}", what, fmt_root(z),
                             _g(abs(z) / (2 * math.pi), ".4g"), _kind(z)])
    what = ("u_a, the armature voltage of both motors" if m.kind == "voltage" else
            "u = 2 tau, the torque of both motors on their wheels")
    lines = [f"input {what} [{m.input_unit}]; outputs in rad; s in rad/s", ""]
    for t in ptf.tfs:
        lines.append(f"{t.output}(s) / {m.input_name}(s) = {fmt_poly(float(t.num[0]), t.zeros)}")
        lines.append(" " * (len(t.output) + len(m.input_name) + 11)
                     + f"/ {fmt_poly(1.0, t.poles)}   [{t.output_unit}/{m.input_unit}]")
    lines += ["", table(["transfer function", "", "s [rad/s]", "|s| [Hz]", "half-plane"], rows,
                        align="llrrl")]
    for t in ptf.tfs:
        if np.any(t.zeros == 0) and np.any(t.poles == 0):
            lines += ["", f"{m.input_name} -> {t.output}: the zero at s = 0 cancels the pole at"
                      " s = 0 (the wheel-angle integrator), which this output does not see."]
    limits = limit_sentences(ptf)
    if limits:
        lines += ["", *limits]
    return "\n".join(lines)


def render_input_model(ptf: PlantTransferFunctions) -> str:
    m = ptf.model
    return (f"x = [gamma, theta, gamma_dot, theta_dot], u = 2 tau [{m.input_unit}];"
            " A_tau = [[0, I], [-M^-1 G, -M^-1 Fv]], B_tau = [0; M^-1 [1, -1]^T]\n"
            + matrix("A", m.A) + "\n" + matrix("B", m.B))


def limit_sentences(ptf: PlantTransferFunctions) -> list[str]:
    """What the right-half-plane zeros imply, one paragraph per zero (wrapped)."""
    import textwrap

    out = []
    name = ptf.model.input_name
    for lim in ptf.limits():
        z = lim["rhp_zero"]
        text = (f"RHP zero: {name} -> {lim['output']} has a zero at s = +{_g(z, '.4g')} rad/s"
                f" ({_g(z / (2 * math.pi), '.3g')} Hz). Inverse response: to roll forward"
                " the robot first rolls back (the body must tip forward first). A loop closed"
                f" on {lim['output']} alone can reach a bandwidth of at most about z/2 ="
                f" {_g(z / 2, '.3g')} rad/s ({_g(z / 4 / math.pi, '.3g')} Hz)")
        if lim["rhp_pole"] is not None:
            p = lim["rhp_pole"]
            text += (f", while the unstable pole p = +{_g(p, '.4g')} rad/s needs at least about"
                     f" 2p = {_g(2 * p, '.3g')} rad/s: with that output alone every controller"
                     f" has peak |S| and |T| >= |z + p|/|z - p| = {_g(lim['peak_bound'], '.3g')}"
                     " (Skogestad & Postlethwaite, sec. 5.9). Feeding back the tilt (state"
                     " feedback) is what makes the robot controllable in practice; the"
                     " position response keeps the inverse response and its speed stays"
                     f" below about z = {_g(z, '.3g')} rad/s.")
        else:
            text += "."
        out.append("\n".join(textwrap.wrap(text, 88)))
    return out


def _roots_list(z: np.ndarray) -> list[list[float]]:
    return [[float(v.real) + 0.0, float(v.imag) + 0.0] for v in np.asarray(z, complex)]


def tfs_to_dict(ptf: PlantTransferFunctions) -> dict:
    m = ptf.model
    return {
        "input": m.kind, "input_name": m.input_name, "input_unit": m.input_unit,
        "A": (np.asarray(m.A) + 0.0).tolist(), "B": (np.asarray(m.B) + 0.0).tolist(),
        "transfer_functions": [
            {"output": t.output, "output_unit": t.output_unit,
             "num": (np.asarray(t.num) + 0.0).tolist(), "den": (np.asarray(t.den) + 0.0).tolist(),
             "zeros": _roots_list(t.zeros), "poles": _roots_list(t.poles),
             "rhp_zeros": _roots_list(t.rhp_zeros), "rhp_poles": _roots_list(t.rhp_poles)}
            for t in ptf.tfs],
        "rhp_limits": ptf.limits(),
    }


def tf_at(t: TransferFunction, w: np.ndarray) -> np.ndarray:
    return t.at(1j * np.asarray(w, dtype=float))


# --------------------------------------------------------------------------- filter
def render_filter_table(fr: FilterResponse) -> str:
    rows = []
    for f, h, hp in zip(fr.f, fr.H, fr.HP, strict=True):
        rows.append([_g(f, ".4g"), _g(20 * math.log10(abs(h)), ".2f"),
                     _g(math.degrees(np.angle(h)), ".2f"),
                     _g(20 * math.log10(abs(hp)), ".2f") if abs(hp) > 0 else "-inf",
                     _g(math.degrees(np.angle(hp)), ".2f"), _g(abs(h + hp), ".6f")])
    return table(["f [Hz]", "|H| [dB]", "arg H [deg]", "|1-H| [dB]", "arg(1-H) [deg]",
                  "|H + (1-H)|"], rows)


def render_naive(accel, gyro) -> str:
    rows = [[a.title, _g(a.max_abs * _DEG, ".3g"), _g(a.rms * _DEG, ".3g")] for a in accel]
    if accel:
        out = ["Accelerometer only, theta_a = atan2(-f_x, f_z) (noise-free, physical specific"
               " force)\nin the lab scenarios, run with the file's design and estimator:",
               table(["scenario", "max |theta_a - theta| [deg]", "rms [deg]"], rows,
                     align="lrr")]
    else:
        out = ["Accelerometer only: not shown (the file's design defaults give no controller"
               " to run the lab scenarios with)."]
    g_rows = [[_g(t, "g"), _g(gyro.bias_error(t) * _DEG, ".3g"),
               _g(gyro.noise_std(t) * _DEG, ".3g")] for t in gyro.times]
    out += ["", f"Gyro only, theta_g = integral of y_g (bias {_g(gyro.bias * _DEG, 'g')} deg/s,"
            f" white noise {_g(gyro.sigma * _DEG, '.3g')} deg/s rms per sample):",
            table(["after [s]", "error from the bias [deg]", "noise std [deg]"], g_rows)]
    return "\n".join(out)


def render_tradeoff(to: TradeOff, *, every: int = 6) -> str:
    idx = sorted({*range(0, to.fc.size, every), to.i_chosen, to.i_best, to.fc.size - 1})
    rows = []
    for i in idx:
        mark = ("chosen" if i == to.i_chosen else "") + (
            (", " if i == to.i_chosen else "") + "least total" if i == to.i_best else "")
        rows.append([_g(to.fc[i], ".4g"), _g(to.noise_acc[i] * _DEG, ".3g"),
                     _g(to.noise_gyro[i] * _DEG, ".3g"), _g(to.noise[i] * _DEG, ".3g"),
                     _g(to.bias_err[i] * _DEG, ".3g"),
                     "grows" if math.isinf(to.drift_err[i]) else _g(to.drift_err[i] * _DEG, ".3g"),
                     _g(to.total[i] * _DEG, ".3g"), mark])
    head = (f"order {to.order} {to.method}, Ts = {_g(to.Ts, 'g')} s; noise per sample:"
            f" accelerometer tilt {_g(to.sigma_theta_acc * _DEG, '.3g')} deg, gyro"
            f" {_g(to.sigma_gyro * _DEG, '.3g')} deg/s; gyro bias {_g(to.bias * _DEG, 'g')}"
            f" deg/s, drift {_g(to.drift * _DEG, 'g')} deg/s^2")
    return head + "\n" + table(
        ["fc [Hz]", "rms acc [deg]", "rms gyro [deg]", "rms noise [deg]", "bias error [deg]",
         "drift error [deg]", "total [deg]", ""], rows, align="rrrrrrrl")


def tradeoff_to_dict(to: TradeOff) -> dict:
    def lst(a):
        return [None if not math.isfinite(v) else float(v) for v in np.asarray(a, float)]

    return {"order": to.order, "method": to.method, "Ts": to.Ts,
            "sigma_theta_acc": to.sigma_theta_acc, "sigma_gyro": to.sigma_gyro,
            "gyro_bias": to.bias, "gyro_drift": to.drift,
            "fc": lst(to.fc), "noise_rms_acc": lst(to.noise_acc),
            "noise_rms_gyro": lst(to.noise_gyro), "noise_rms": lst(to.noise),
            "bias_error": lst(to.bias_err), "drift_error": lst(to.drift_err),
            "total": lst(to.total), "fc_chosen": float(to.fc[to.i_chosen]),
            "fc_least_total": float(to.fc[to.i_best])}


# --------------------------------------------------------------------------- loops
def render_loop_peaks(loops: Sequence[LoopResponse]) -> str:
    rows = [[lr.label, _g(lr.peak_S, ".4g"), _g(20 * math.log10(lr.peak_S), ".2f"),
             _g(lr.f_peak_S, ".4g"), _g(lr.peak_T, ".4g"), _g(20 * math.log10(lr.peak_T), ".2f"),
             _g(lr.f_peak_T, ".4g")] for lr in loops]
    return heading("Sensitivity peaks (loop broken at the plant input)") + "\n" + table(
        ["loop", "peak |S|", "[dB]", "at [Hz]", "peak |T|", "[dB]", "at [Hz]"], rows,
        align="lrrrrrr")


def peaks_to_dict(lr: LoopResponse) -> dict:
    return {"peak_S": lr.peak_S, "f_peak_S": lr.f_peak_S, "peak_T": lr.peak_T,
            "f_peak_T": lr.f_peak_T}
