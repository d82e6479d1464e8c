"""Figures of the views (matplotlib, fixed layouts, deterministic SVG).

Every figure has units on its axes; callers add a one-line caption.  Layouts are fixed
(``subplots_adjust``), not constrained: the constrained-layout solver cost ~0.6 s of
the report and adds nothing for figures of fixed size.  Reproducible SVG: default style,
``svg.hashsalt`` fixed, text as paths, no date in the metadata.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence

import numpy as np

from .. import __version__

__all__ = ["RC", "svg", "new_figure", "render", "fig_filter", "fig_tradeoff", "fig_naive",
           "fig_loop_bode", "fig_nyquist", "fig_sensitivity", "fig_root_locus",
           "fig_compare_steps", "fig_plant_bode", "fig_top_view"]

RC = {
    "svg.hashsalt": "balbot",
    "svg.fonttype": "path",
    "font.size": 10.0,
    "axes.titlesize": 11.0,
    "axes.labelsize": 10.0,
    "legend.fontsize": 8.5,
    "xtick.labelsize": 9.0,
    "ytick.labelsize": 9.0,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "lines.linewidth": 1.5,
    "legend.framealpha": 0.9,
}
_DEG = 180.0 / math.pi
_LAYOUT = {"left": 0.08, "right": 0.97, "bottom": 0.09, "top": 0.91, "wspace": 0.25,
           "hspace": 0.3}


def svg(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": f"balbot {__version__}"})
    return buf.getvalue()


def new_figure(figsize: tuple[float, float], **adjust):
    """A Figure with a fixed layout (``subplots_adjust`` defaults of this module)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    fig.subplots_adjust(**{**_LAYOUT, **adjust})
    return fig


def render(makers: dict[str, Callable[[], object]]) -> dict[str, bytes]:
    """``{name: svg bytes}`` of figure makers, in the module's deterministic style."""
    import matplotlib
    import matplotlib.style

    with matplotlib.style.context("default"), matplotlib.rc_context(RC):
        return {name: svg(make()) for name, make in makers.items()}


def _db(x) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(x))


# --------------------------------------------------------------------------- estimators
def fig_filter(ev, title: str):
    """|H|, |1 - H| and their phases (left), the fc trade-off (right)."""
    fig = new_figure((11.0, 6.0))
    gs = fig.add_gridspec(2, 2)
    ax_m = fig.add_subplot(gs[0, 0])
    ax_p = fig.add_subplot(gs[1, 0], sharex=ax_m)
    r = ev.response
    for resp, label, color in ((r.H, "H (low-pass, accelerometer)", "C0"),
                               (r.HP, "1 - H (high-pass, gyro)", "C1")):
        ax_m.semilogx(r.f, _db(resp), color=color, label=label)
        ax_p.semilogx(r.f, np.degrees(np.angle(resp)), color=color, label=label)
    for ax in (ax_m, ax_p):
        ax.axvline(ev.fc, color="0.4", lw=1.0, ls=":")
    t = ev.table
    ax_m.plot(t.f, _db(t.H), "o", color="C0", ms=4, mfc="none")
    ax_m.plot(t.f, _db(t.HP), "o", color="C1", ms=4, mfc="none")
    ax_m.annotate(f"fc = {ev.fc:g} Hz", xy=(ev.fc, -75.0), xytext=(4, 0),
                  textcoords="offset points", fontsize=8.5, color="0.25")
    ax_m.set_ylim(-80.0, 10.0)
    ax_m.set_ylabel("magnitude [dB]")
    ax_m.set_title(title, fontsize=10)
    ax_m.legend(loc="lower left")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_p.set_xlim(r.f[0], r.f[-1])
    _tradeoff_axes(fig.add_subplot(gs[:, 1]), ev.tradeoff)
    return fig


def _tradeoff_axes(ax, to) -> None:
    ok = np.isfinite(to.total)
    f = to.fc
    ax.loglog(f[ok], to.noise[ok] * _DEG, color="C0", label="rms error from sensor noise")
    if np.any(to.bias_err[ok] > 0):
        ax.loglog(f[ok], to.bias_err[ok] * _DEG, color="C1",
                  label=f"steady error from a {to.bias * _DEG:g} deg/s gyro bias")
    else:
        d = np.where(np.isfinite(to.drift_err), to.drift_err, np.nan)
        if np.any(d[ok] > 0):
            ax.loglog(f[ok], d[ok] * _DEG, color="C1",
                      label=f"steady error from a {to.drift * _DEG:g} deg/s² gyro drift")
    ax.loglog(f[ok], to.total[ok] * _DEG, "k--", lw=1.2, label="total (noise ⊕ bias)")
    i, b = to.i_chosen, to.i_best
    ax.plot([f[i]], [to.total[i] * _DEG], "o", color="C3", ms=8, mfc="none", mew=2,
            label=f"chosen fc = {f[i]:.3g} Hz")
    ax.plot([f[b]], [to.total[b] * _DEG], "s", color="C2", ms=7, mfc="none", mew=2,
            label=f"least total at {f[b]:.3g} Hz")
    ax.set_xlabel("crossover fc [Hz]")
    ax.set_ylabel("tilt-estimate error [deg]")
    ax.set_title(f"Crossover trade-off, order {to.order} {to.method}", fontsize=10)
    ax.legend(loc="upper center", fontsize=8)


def fig_tradeoff(to):
    fig = new_figure((8.0, 5.0), left=0.11)
    _tradeoff_axes(fig.subplots(), to)
    return fig


def fig_naive(ev):
    """Accelerometer-only tilt in the lab scenarios (left); gyro-only error over time."""
    fig = new_figure((11.0, 4.8), wspace=0.28, top=0.88)
    ax_a, ax_g = fig.subplots(1, 2)
    for i, a in enumerate(ev.accel_only):
        ax_a.plot(a.t, (a.theta_acc - a.theta) * _DEG, color=f"C{i}", lw=1.8 - 0.5 * i,
                  label=f"{a.title} (max {a.max_abs * _DEG:.2g} deg)")
    ax_a.set_xlabel("time [s]")
    ax_a.set_ylabel("θ_a − θ [deg]")
    ax_a.set_title("Accelerometer only: acceleration contamination", fontsize=10)
    ax_a.legend(loc="upper right", fontsize=8)
    if ev.accel_only:
        ax_a.set_xlim(0.0, min(6.0, float(ev.accel_only[0].t[-1])))
    g = ev.gyro_only
    t = np.linspace(0.0, 60.0, 241)
    ax_g.plot(t, g.bias_error(t) * _DEG, "C1", label=f"bias {g.bias * _DEG:g} deg/s: b·t")
    ax_g.plot(t, 3 * g.noise_std(t) * _DEG, "C0", label="3 σ of the noise random walk")
    ax_g.set_xlabel("time [s]")
    ax_g.set_ylabel("θ_g − θ [deg]")
    ax_g.set_title("Gyro only: integrated bias and noise", fontsize=10)
    ax_g.legend(loc="upper left", fontsize=8)
    fig.suptitle("The handout's naive tilt estimators", fontsize=11)
    return fig


# --------------------------------------------------------------------------- loops
def fig_loop_bode(loops: Sequence, title: str = "Loop broken at the plant input"):
    fig = new_figure((10.0, 6.4), left=0.09, hspace=0.12)
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    for i, lr in enumerate(loops):
        c = f"C{i}"
        ax_m.semilogx(lr.f, _db(lr.L), color=c, label=lr.label)
        ax_p.semilogx(lr.f, np.degrees(np.unwrap(np.angle(lr.L))), color=c, label=lr.label)
        m = lr.margins
        if m is not None and m.phase_crossover_hz is not None:
            ax_m.axvline(m.phase_crossover_hz, color=c, lw=0.9, ls=":")
            gm_lo = 20 * math.log10(m.gain_min) if m.gain_min > 0 else -math.inf
            gm_hi = 20 * math.log10(m.gain_max) if math.isfinite(m.gain_max) else math.inf
            ax_m.annotate(f"PM {m.phase_deg:.1f}°, GM ({gm_lo:.1f}, {gm_hi:.1f}) dB"
                          f" at {m.phase_crossover_hz:.3g} Hz",
                          xy=(m.phase_crossover_hz, 0.0), xytext=(-5, 12 + 14 * i),
                          textcoords="offset points", fontsize=8, color=c, ha="right")
    ax_m.axhline(0.0, color="0.3", lw=0.8)
    ax_m.set_ylabel("|L| [dB]")
    ax_m.set_ylim(-60.0, 60.0)
    ax_m.set_title(title, fontsize=10.5)
    ax_m.legend(loc="lower left")
    ax_p.set_ylabel("phase of L [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_p.set_xlim(loops[0].f[0], loops[0].f[-1])
    return fig


def fig_nyquist(loops: Sequence):
    fig = new_figure((7.5, 7.0), left=0.12, bottom=0.09)
    ax = fig.subplots()
    circle = np.exp(1j * np.linspace(0.0, 2.0 * math.pi, 361))
    ax.plot(circle.real, circle.imag, color="0.5", lw=0.9, ls="--", label="unit circle")
    ax.plot([-1.0], [0.0], "+", color="k", ms=12, mew=2.0, label="critical point −1")
    for i, lr in enumerate(loops):
        c = f"C{i}"
        L = lr.L[np.abs(lr.L) < 50.0]
        ax.plot(L.real, L.imag, color=c, label=f"L, {lr.label}")
        ax.plot(L.real, -L.imag, color=c, lw=0.8, ls=":")
        alpha = lr.margins.disk_alpha if lr.margins is not None else math.nan
        if math.isfinite(alpha) and alpha < 2.0:
            k = 2.0 / alpha  # |L - 1| = k |L + 1|: the disk the curve must stay out of
            centre, radius = -(k * k + 1) / (k * k - 1), 2 * k / (k * k - 1)
            disk = centre + radius * circle
            ax.fill(disk.real, disk.imag, color=c, alpha=0.12, lw=0)
            ax.plot(disk.real, disk.imag, color=c, lw=0.8,
                    label=f"disk margin α = {alpha:.3f} (excluded disk)")
    ax.set_xlim(-4.0, 2.0)
    ax.set_ylim(-3.0, 3.0)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("Re L [-]")
    ax.set_ylabel("Im L [-]")
    ax.set_title("Nyquist of L (solid: 0 to Nyquist, dotted: mirror)", fontsize=10.5)
    ax.legend(loc="upper left", fontsize=8)
    return fig


def fig_sensitivity(loops: Sequence):
    fig = new_figure((10.0, 5.0), left=0.09)
    ax = fig.subplots()
    for i, lr in enumerate(loops):
        c = f"C{i}"
        ax.semilogx(lr.f, _db(lr.S), color=c, label=f"|S|, {lr.label}")
        ax.semilogx(lr.f, _db(lr.T), color=c, ls="--", label=f"|T|, {lr.label}")
        ax.plot([lr.f_peak_S], [20 * math.log10(lr.peak_S)], "v", color=c, ms=7)
        ax.annotate(f"{lr.peak_S:.3g} at {lr.f_peak_S:.3g} Hz",
                    xy=(lr.f_peak_S, 20 * math.log10(lr.peak_S)), xytext=(-8, 8),
                    textcoords="offset points", fontsize=8, color=c, ha="right")
        ax.plot([lr.f_peak_T], [20 * math.log10(lr.peak_T)], "^", color=c, ms=7)
        ax.annotate(f"{lr.peak_T:.3g} at {lr.f_peak_T:.3g} Hz",
                    xy=(lr.f_peak_T, 20 * math.log10(lr.peak_T)), xytext=(6, 6),
                    textcoords="offset points", fontsize=8, color=c)
    ax.axhline(0.0, color="0.3", lw=0.8)
    ax.set_ylim(-50.0, 15.0)
    ax.set_xlim(loops[0].f[0], loops[0].f[-1])
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("magnitude [dB]")
    ax.set_title("Sensitivity S = 1/(1+L) and complementary sensitivity T = L/(1+L)"
                 " at the plant input", fontsize=10.5)
    ax.legend(loc="lower right", fontsize=8)
    return fig


def fig_root_locus(rl):
    from matplotlib.colors import LogNorm

    fig = new_figure((11.0, 5.4), wspace=0.22, right=0.9)
    ax_full, ax_zoom = fig.subplots(1, 2)
    circle = np.exp(1j * np.linspace(0.0, 2.0 * math.pi, 721))
    norm = LogNorm(vmin=float(rl.r[0]), vmax=float(rl.r[-1]))
    rr = np.repeat(rl.r, rl.poles.shape[1])
    pts = rl.poles.ravel()
    sc = None
    for ax in (ax_full, ax_zoom):
        ax.plot(circle.real, circle.imag, color="k", lw=1.0)
        sc = ax.scatter(pts.real, pts.imag, c=rr, norm=norm, cmap="viridis", s=10)
        ax.plot(rl.open_loop.real, rl.open_loop.imag, "x", color="C3", ms=9, mew=2,
                label="open loop (Φ)")
        ax.plot(rl.poles_chosen.real, rl.poles_chosen.imag, "o", color="C3", ms=9, mfc="none",
                mew=2, label=f"chosen R = {rl.r_chosen:.3g}")
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("Re z")
        ax.set_ylabel("Im z")
    ax_full.set_xlim(-1.1, 1.1)
    ax_full.set_ylim(-1.1, 1.1)
    ax_full.set_title("z-plane", fontsize=10)
    near = np.concatenate([pts, rl.open_loop])
    near = near[np.abs(near - 1.0) < 0.5]
    span = max(float(np.max(np.abs(near - 1.0))) if near.size else 0.05, 0.01) * 1.2
    ax_zoom.set_xlim(1.0 - span, 1.0 + span)
    ax_zoom.set_ylim(-span, span)
    ax_zoom.set_title("zoom near z = 1", fontsize=10)
    ax_zoom.legend(loc="lower left", fontsize=8)
    cax = fig.add_axes((0.92, 0.15, 0.015, 0.7))
    fig.colorbar(sc, cax=cax, label="R [1/V²]")
    fig.suptitle(f"Closed-loop poles as R varies over {rl.r[0]:.3g} … {rl.r[-1]:.3g} 1/V²"
                 " (Q fixed): the symmetric root locus", fontsize=10.5)
    return fig


def fig_plant_bode(ptf):
    """Bode magnitude of u -> gamma and u -> theta with the zeros and poles marked."""
    fig = new_figure((10.0, 5.0), left=0.09)
    ax = fig.subplots()
    w = np.geomspace(0.01, 1000.0, 800)
    for i, t in enumerate(ptf.tfs):
        ax.semilogx(w, _db(t.at(1j * w)), color=f"C{i}",
                    label=f"{t.output}/{ptf.model.input_name} [{t.output_unit}/"
                          f"{ptf.model.input_unit}]")
        for z in t.zeros:
            if z != 0:
                ax.axvline(abs(z), color=f"C{i}", lw=0.9, ls="--" if z.real > 0 else ":")
    for lim in ptf.limits():
        z = lim["rhp_zero"]
        ax.annotate(f"RHP zero {lim['output']}: +{z:.3g} rad/s", xy=(z, 0.0), xytext=(5, 40),
                    textcoords="offset points", fontsize=8.5, color="C0")
    ax.set_xlabel("frequency ω [rad/s]")
    ax.set_ylabel("magnitude [dB]")
    ax.set_title("Plant transfer functions (dashed: RHP zero, dotted: LHP zeros)",
                 fontsize=10.5)
    ax.legend(loc="lower left")
    return fig


def fig_compare_steps(entries: Sequence[tuple[str, object]]):
    """Position and tilt of several designs in the same scenario (nonlinear runs)."""
    fig = new_figure((10.0, 6.4), left=0.09, hspace=0.12)
    ax_x, ax_t = fig.subplots(2, 1, sharex=True)
    for i, (label, res) in enumerate(entries):
        ax_x.plot(res.t, res.wheel_radius * res.x[:, 0], color=f"C{i}", label=label)
        ax_t.plot(res.t, res.x[:, 1] * _DEG, color=f"C{i}", label=label)
    if entries:
        ax_x.axhline(float(entries[0][1].reference[-1]) * entries[0][1].wheel_radius,
                     color="0.5", lw=0.9, ls=":", label="set-point")
        ax_t.set_xlim(0.0, float(entries[0][1].t[-1]))
    ax_x.set_ylabel("position r·γ [m]")
    ax_x.set_title("Position step, nonlinear simulation", fontsize=10.5)
    ax_x.legend(loc="lower right")
    ax_t.set_ylabel("tilt θ [deg]")
    ax_t.set_xlabel("time [s]")
    return fig


def fig_top_view(entries: Sequence[tuple[str, object]]):
    """Top view of runs: ``entries`` are ``(title, SimResult)``.

    Left: the x-y path of each run (``SimResult.position``, x along the initial heading,
    y to the left), equal axes, start and end marked, an arrow along the final heading.
    Right: the heading ``psi`` [deg] of the runs that turn, with their set-points dotted.
    """
    fig = new_figure((11.0, 4.8), left=0.07, right=0.98, top=0.88, bottom=0.12, wspace=0.22)
    ax_xy, ax_psi = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.25, 1.0]})
    for i, (title, res) in enumerate(entries):
        c = f"C{i % 10}"
        pos = np.zeros((res.t.size, 2)) if res.position is None else res.position
        psi = np.zeros(res.t.size) if res.psi is None else res.psi
        ax_xy.plot(pos[:, 0], pos[:, 1], color=c, label=title)
        ax_xy.plot(pos[-1, 0], pos[-1, 1], "o", color=c, ms=4)
        turns = res.options.yaw_active
        if turns:
            ax_psi.plot(res.t, psi * _DEG, color=c, label=title)
            ax_psi.axhline(res.psi_ref * _DEG, color=c, ls=":", lw=1.0)
        x_e, y_e, p_e = float(pos[-1, 0]), float(pos[-1, 1]), float(psi[-1])
        ax_xy.annotate("", xy=(x_e + 0.02 * math.cos(p_e), y_e + 0.02 * math.sin(p_e)),
                       xytext=(x_e, y_e), arrowprops={"arrowstyle": "->", "color": c})
    ax_xy.plot(0.0, 0.0, "k+", ms=9, label="start")
    lo = np.min([np.min(e[1].position, axis=0) for e in entries if e[1].position is not None]
                + [np.zeros(2)], axis=0)
    hi = np.max([np.max(e[1].position, axis=0) for e in entries if e[1].position is not None]
                + [np.zeros(2)], axis=0)
    pad = 0.03 + 0.1 * float(np.max(hi - lo))
    ax_xy.set_xlim(float(lo[0]) - pad, float(hi[0]) + pad)
    ax_xy.set_ylim(float(lo[1]) - pad, float(hi[1]) + 4.0 * pad)  # room for the legend
    ax_xy.set_aspect("equal", adjustable="box")
    ax_xy.set_xlabel("x [m] (initial heading)")
    ax_xy.set_ylabel("y [m] (to the left)")
    ax_xy.set_title("Path of the axle midpoint (o: end, arrow: final heading)")
    ax_xy.legend(loc="upper left", fontsize=7.5)
    ax_psi.set_xlabel("time [s]")
    ax_psi.set_ylabel("heading ψ [deg]")
    ax_psi.set_title("Heading of the turning scenarios (dotted: set-point)")
    if ax_psi.lines:
        ax_psi.legend(loc="lower right")
    else:
        ax_psi.text(0.5, 0.5, "no turning scenario", transform=ax_psi.transAxes, ha="center")
    fig.suptitle("Top view: planar approximation x' = r γ' cos ψ, y' = r γ' sin ψ")
    return fig
