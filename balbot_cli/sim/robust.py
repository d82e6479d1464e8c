"""Will the controller hold on the robot as built?  Monte Carlo over ``[tolerance]``.

The nominal design (controller and estimator fixed, as flashed) runs against ``N`` robots
sampled from the parameter file's ``[tolerance]`` table (:mod:`balbot_cli.robot.tolerance`;
lab-grade defaults when it is absent).  For each sampled robot:

1. the **true plant** is rebuilt from the perturbed parameters, bodies -> plant: part
   masses scale their shape inertias, the composite body's mass, CoM height ``l`` and
   pitch inertia ``I_b`` follow from the parallel-axis theorem exactly as
   :func:`balbot_cli.robot.bodies.composite` computes them, then :class:`PlantParams`
   (:func:`plants_from_samples`; a test checks it against
   :func:`balbot_cli.robot.plant.plant_params` of the perturbed parameter file);
2. the **nonlinear closed loop** runs in the vectorized engine
   (:func:`balbot_cli.sim.batch.run_batch`): sensors with noise and quantization, the
   IMU tilted by the sampled pitch offset, the sampled gyro bias, the H-bridge on the
   sampled battery voltage (the firmware still assumes the nominal one), saturation;
3. a **linear check** (:func:`linear_check`): the implemented loop of
   :mod:`balbot_cli.design.loop` (plant + estimator + integrator, nominal controller) on the
   perturbed plant, with the battery's gain ``V_bus / V_nominal`` in the input; its
   spectral radius and its gain interval (:func:`gain_intervals`).

Scenarios (sizes from the one catalogue, :mod:`balbot_cli.design.scenarios`): ``tilt`` (start at
rest tilted 5 deg), ``step`` (0.1 m position step from upright), ``disturbance`` (1 V input
disturbance from 1 s, from upright); ``all`` runs the three.  The vectorized engine runs
the plain control law with the firmware's position ramp (``[setpoints] speed``,
:func:`balbot_cli.design.scenarios.ramp_at`), so the step is ramped as the flashed robot ramps it.
A run *fell* (|theta| > 45 deg), is
*unstable* (:func:`balbot_cli.sim.simulate.run_verdict`: fell, limit cycle or sustained
saturation) or *settled* (the settling condition of :class:`~balbot_cli.sim.simulate.SimSummary`
holds to the end).

Latency: the robot's ``[timing]`` latency (or ``--latency``) is in both the linear check
(the exact delayed ZOH of each sampled plant, :func:`implemented_loops`) and the nonlinear
runs (:class:`~balbot_cli.sim.simulate.SimOptions` ``latency``).  The nominal design's
ready/fragile/unstable verdict (:func:`balbot_cli.design.stages.build_verdict`, with that
latency) heads the answer, with its failed floors.

Chunks: :func:`prepare` builds a picklable :class:`Setup`; :func:`run_chunk` runs the
runs ``start..stop-1`` of it (run ``i`` depends only on the seed and ``i``, never on the
chunk); :func:`combine` merges chunks into a :class:`RobustResult`.  ``run_robust`` does
the three, in one process or, with a ``mapper``, on a Dask cluster
(:func:`balbot_cli.analysis.distributed.dask_mapper`; ``balbot robust --scheduler``).

"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from ..chunks import chunk_ranges, map_chunks
from ..design.scenarios import DISTURBANCE, DISTURBANCE_AT, STEP, T_END, TILT
from ..errors import OptionError, ParameterError
from ..robot.bodies import robot_bodies
from ..robot.plant import PlantParams, motor_model, plant_params
from ..robot.sensors import imu_lever
from ..robot.tolerance import (
    Parameter,
    Samples,
    Tolerance,
    parameters,
    run_streams,
    sample,
)
from .batch import BatchPlant, BatchSensors, chunk_runs, noise_array, pitch_mounting, run_batch
from .simulate import SimOptions, sensor_model

if TYPE_CHECKING:
    from pathlib import Path

    from ..design.loop import Verdict
    from ..design.lqr import Design
    from ..design.stages import DesignOptions
    from ..estimate.filters import ComplementaryFilter
    from ..estimate.stage import FilterOptions
    from ..firmware.controller import ControllerConfig
    from ..robot.params import ParamsFile, Robot

__all__ = ["SCENARIOS", "Scenario", "Setup", "Chunk", "ScenarioStats", "LinearStats",
           "RobustResult", "scenario_options", "prepare", "run_chunk", "run_chunks", "engine_batch",
           "combine", "run_robust",
           "plants_from_samples", "linear_check", "implemented_loops", "delayed_gammas",
           "gain_intervals", "TILT", "STEP", "DISTURBANCE", "DISTURBANCE_AT", "T_END", "MAX_RUNS",
           "MAX_RUNS_UNASKED", "check_options"]

Scenario = Literal["tilt", "step", "disturbance"]
SCENARIOS: tuple[str, ...] = ("tilt", "step", "disturbance")
# Default scenario sizes, the catalogue's (balbot_cli.design.scenarios; the names stay importable
# from here): initial tilt TILT [rad], position step STEP [m], input disturbance
# DISTURBANCE [V] from DISTURBANCE_AT [s], each run T_END [s].
MAX_RUNS = 10_000_000
#: More runs than this need an explicit confirmation (``--yes``), as large sweeps do.
MAX_RUNS_UNASKED = 100_000
#: Largest accepted ``--seed`` and run index (``--first`` + ``--runs`` - 1).
MAX_SEED = 2**32 - 1
MAX_RUN_INDEX = 10**15
#: Largest accepted |--setpoint| [m] (as ``simulate``) and |--disturbance| [V].
MAX_SETPOINT = 1000.0
MAX_DISTURBANCE = 100.0


def check_options(*, runs: int, first: int = 0, seed: int = 0, setpoint: float = STEP,
                  disturbance: float = DISTURBANCE, allow_large: bool = True) -> None:
    """The numeric options of a batch, every one whatever the scenario that uses it (so
    ``--setpoint nan`` is refused with ``--scenario tilt`` too).

    Raises
    ------
    OptionError
        Naming the option and its accepted range.
    """
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= MAX_RUNS:
        raise OptionError("--runs", f"expected a whole number of runs from 1 to {MAX_RUNS},"
                          f" got {runs!r}")
    if isinstance(first, bool) or not isinstance(first, int) or first < 0:
        raise OptionError("--first", f"expected a run index >= 0, got {first!r}")
    if first + runs - 1 > MAX_RUN_INDEX:
        raise OptionError("--first", f"expected a run index I >= 0 with I + N - 1 <= 1e15"
                          f" (N = --runs), got {first}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise OptionError("--seed", f"expected an integer 0 <= seed <= {MAX_SEED}, got {seed!r}")
    for option, v, limit, what in (("--setpoint", setpoint, MAX_SETPOINT, "|setpoint| <= 1000 m"),
                                   ("--disturbance", disturbance, MAX_DISTURBANCE,
                                    "|disturbance| <= 100 V")):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not abs(v) <= limit:
            raise OptionError(option, f"expected a finite number with {what}, got {v!r}")
    if runs > MAX_RUNS_UNASKED and not allow_large:
        raise OptionError("--runs", f"expected at most {MAX_RUNS_UNASKED:,} runs without --yes,"
                          f" got {runs:,}; give --yes to run them anyway")
PERCENTILES = (5, 50, 95)
METRICS = (("settling_time", "s"), ("overshoot", "%"), ("peak_voltage", "V"),
           ("max_tilt", "rad"))


def scenario_options(name: str, *, t_end: float = T_END, theta0: float = TILT,
                     setpoint: float = STEP, disturbance: float = DISTURBANCE,
                     latency: float | None = None,
                     setpoint_rate: float = math.inf) -> SimOptions:
    """The :class:`SimOptions` of scenario ``name``, with the duty landing ``latency`` [s]
    after each sampling instant (``None``: the simulator's default) and the step ramped at
    ``setpoint_rate`` [m/s] as the firmware ramps it (``[setpoints] speed``)."""
    if name == "tilt":
        return SimOptions(theta0=theta0, t_end=t_end, latency=latency)
    if name == "step":
        return SimOptions(theta0=0.0, setpoint=setpoint, t_end=t_end, latency=latency,
                          setpoint_rate=setpoint_rate)
    if name == "disturbance":
        return SimOptions(theta0=0.0, disturbance=disturbance, disturbance_at=DISTURBANCE_AT,
                          t_end=t_end, latency=latency)
    raise OptionError("--scenario", f"I don't know the scenario {name!r}; I know: tilt, step,"
                      " disturbance, all")


# --------------------------------------------------------------------------- plants
def plants_from_samples(robot: Robot, samples: Samples) -> list[PlantParams]:
    """The true plant of each sampled robot, bodies -> plant.

    Each run's parameter file is the nominal one with the sampled values put in (part
    masses and CoM heights, the wheel's rolling radius, the motor's model constants, the
    frictions), then :func:`balbot_cli.robot.bodies.robot_bodies` and
    :func:`balbot_cli.robot.plant.plant_params` build its plant, exactly as for the nominal file
    (so zero spreads give the nominal plant bit for bit).  A part's mass scales its shape
    inertia (box, cylinder; explicit moments stay); mirrored twins share the draw.

    Raises
    ------
    ParameterError
        When sampled masses of parts off the body z axis move the CoM off it (the planar
        model needs it on z).
    """
    from ..robot.params import MotorConstantsSpec

    col = {p.name: samples.values[:, k] for k, p in enumerate(samples.parameters)}
    nominal = motor_model(robot.motor)
    out = []
    for j in range(samples.runs.size):
        def v(name: str, j: int = j) -> float:
            return float(col[name][j])

        body = [p.model_copy(update={"mass": v(f"mass[{p.name}]"),
                                     "com": [p.com[0], p.com[1], v(f"com_height[{p.name}]")]})
                for p in robot.body]
        wheel = robot.wheel.model_copy(update={"mass": v(f"mass[{robot.wheel.name}]"),
                                               "radius": v("wheel_radius")})
        rc = robot.rotor.com
        rotor = robot.rotor if f"mass[{robot.rotor.name}]" not in col else \
            robot.rotor.model_copy(update={
                "mass": v(f"mass[{robot.rotor.name}]"),
                "com": [rc[0], rc[1], v(f"com_height[{robot.rotor.name}]")]})
        constants = MotorConstantsSpec(
            resistance=v("resistance"), torque_constant=v("torque_constant"),
            back_emf_constant=v("back_emf_constant"), friction=nominal.B_m)
        motor = robot.motor.model_copy(update={"datasheet": None, "constants": constants})
        friction = robot.friction.model_copy(update={"gearbox": v("gearbox_friction"),
                                                     "wheel": v("wheel_friction")})
        true = robot.model_copy(update={"body": body, "wheel": wheel, "rotor": rotor,
                                        "motor": motor, "friction": friction})
        try:
            out.append(plant_params(true, robot_bodies(true)))
        except ParameterError as exc:
            raise ParameterError(
                f"tolerance: run {int(samples.runs[j])}: {exc}; sampled masses of parts off"
                " the body z axis moved the CoM off it: give those parts"
                " [tolerance.part.<name>] mass = 0", key="tolerance") from None
    return out


# --------------------------------------------------------------------------- linear check
def _linear_ab(plants: list[PlantParams], scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched A (m, 4, 4), B (m, 4, 1) of :func:`balbot_cli.robot.plant.linear_model`, with the
    input scaled by ``scale`` (the battery's V_bus / V_nominal)."""
    m = len(plants)
    f = {k: np.array([getattr(p, k) for p in plants]) for k in
         ("m_b", "l", "I_b", "m_w", "I_w", "r", "m_rot", "I_rot", "z_rot", "N", "B", "B_w", "g",
          "J_ref")}
    mlz = np.array([p.mlz for p in plants])
    k_u = np.array([p.k_u for p in plants]) * scale
    b_emf = np.array([p.b_emf for p in plants])
    N, r = f["N"], f["r"]
    jr = f["J_ref"]  # reflected inertia: on the wheel's angle relative to the body
    m11 = 2 * f["I_w"] + 2 * N ** 2 * f["I_rot"] + 2 * jr \
        + (f["m_b"] + 2 * f["m_w"] + 2 * f["m_rot"]) * r ** 2
    m12 = 2 * N * (1 - N) * f["I_rot"] - 2 * jr + mlz * r
    m22 = f["I_b"] + 2 * (1 - N) ** 2 * f["I_rot"] + 2 * jr + f["m_b"] * f["l"] ** 2 \
        + 2 * f["m_rot"] * f["z_rot"] ** 2
    det = m11 * m22 - m12 * m12
    mi = np.empty((m, 2, 2))
    mi[:, 0, 0], mi[:, 0, 1], mi[:, 1, 0], mi[:, 1, 1] = m22 / det, -m12 / det, -m12 / det, \
        m11 / det
    fv = np.empty((m, 2, 2))
    bb = 2 * f["B"] + b_emf
    fv[:, 0, 0], fv[:, 0, 1] = 2 * (f["B"] + f["B_w"]) + b_emf, -bb
    fv[:, 1, 0], fv[:, 1, 1] = -bb, bb
    gm = np.zeros((m, 2, 2))
    gm[:, 1, 1] = -mlz * f["g"]
    a = np.zeros((m, 4, 4))
    a[:, 0, 2] = a[:, 1, 3] = 1.0
    a[:, 2:, :2] = -mi @ gm
    a[:, 2:, 2:] = -mi @ fv
    b = np.zeros((m, 4, 1))
    b[:, 2:, 0] = np.einsum("mij,mj->mi", mi, np.stack([k_u, -k_u], axis=1))
    return a, b


def _zoh(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of each ``(A, B)`` through the block-matrix exponential (as
    :func:`balbot_cli.design.discretize.zoh`), batched: scaling and squaring with a degree-18
    Taylor polynomial of ``M / 2^s``, ``||M / 2^s||_1 <= 1/2`` (truncation below 1e-19
    relative; a test compares with ``discretize.zoh``)."""
    big = np.zeros((a.shape[0], 5, 5))
    big[:, :4, :4] = a * ts
    big[:, :4, 4:] = b * ts
    # each run its own number of squarings (so a run's result does not depend on the
    # other runs of its chunk); runs with the same number go through together
    norm = np.abs(big).sum(axis=1).max(axis=1)
    with np.errstate(divide="ignore"):
        sq = np.where(norm > 0.5, np.ceil(np.log2(norm / 0.5)), 0.0).astype(int)
    out = np.empty_like(big)
    for q in np.unique(sq).tolist():
        sel = sq == q
        x = big[sel] / 2.0 ** q
        e = np.broadcast_to(np.eye(5), x.shape).copy()
        term = e.copy()
        for k in range(1, 19):
            term = term @ x / k
            e = e + term
        for _ in range(q):
            e = e @ e
        out[sel] = e
    return out[:, :4, :4], out[:, :4, 4:]


def delayed_gammas(A: np.ndarray, B: np.ndarray, ts: float, latency: float
                   ) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`balbot_cli.design.discretize.zoh_delayed` of ``m`` plants at once:
    ``(Gamma0 (m, 4, 1), Gamma1 (m, 4, 1), d)`` with ``latency = d Ts + delta``: ``Gamma0``
    the ZOH input matrix over ``Ts - delta``, ``Gamma1 = Phi(Ts - delta) Gamma(delta)``
    (batched :func:`_zoh`);
    ``delta = 0``: ``Gamma0`` the plain ZOH ``Gamma``, ``Gamma1 = 0``."""
    from ..design.discretize import split_latency

    d, delta = split_latency(latency, ts)
    if delta == 0.0:
        _, g0 = _zoh(A, B, ts)
        return g0, np.zeros_like(g0), d
    phi_late, g0 = _zoh(A, B, ts - delta)
    _, g_early = _zoh(A, B, delta)
    return g0, phi_late @ g_early, d


def implemented_loops(design: Design, tilt: ComplementaryFilter, velocity_window: int, *,
                      A: np.ndarray, B: np.ndarray, Phi: np.ndarray, Gamma: np.ndarray,
                      imu_height: float, gravity: float, wheel_radius: np.ndarray,
                      latency: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`balbot_cli.design.loop.implemented_loop` for ``m`` plants at once (same equations,
    same state order): ``(Phi_L (m, s, s), Gamma_L (m, s, 1), K_L (m, 1, s))``.

    ``design`` gives the controller (``K``, ``Ki``, ``Ts``); ``A``, ``B`` (m, 4, 4/1) the
    true plants' continuous models, ``Phi``, ``Gamma`` their exact ZOH.  ``latency`` [s]:
    the duty lands that long after the sampling instant; each plant's split ZOH
    (:func:`delayed_gammas`) goes into :func:`balbot_cli.design.loop.delay_loop`, which adds the
    ``d`` whole samples as a delay line (``s + d`` states).  One sensor missing
    (``tilt.sensors``): its contribution is zero, as in ``implemented_loop``.
    """
    sensors = getattr(tilt, "sensors", "both")
    ts = float(design.Ts)
    d = np.asarray(tilt.hp_incr_num, dtype=float)
    a = np.asarray(tilt.lp_den, dtype=float)
    n, nw = len(a) - 1, int(velocity_window)
    integral = design.Ki is not None
    size = 6 + n + 2 * nw + (1 if integral else 0)
    i_u, i_ta, i_s = 4, 5, 6
    i_hg, i_ht, i_xi = 6 + n, 6 + n + nw, 6 + n + 2 * nw
    m = A.shape[0]
    acc_rows, acc_u = A[:, 2:, :], B[:, 2:, 0]          # (m, 2, 4), (m, 2)
    k_x, ki = np.asarray(design.K, float), (float(design.Ki) if integral else 0.0)
    r = np.asarray(wheel_radius, dtype=float)[:, None]  # (m, 1)
    # evaluate on the unit vectors (J = size) plus the zero state (the input column)
    xi = np.broadcast_to(np.vstack([np.eye(size), np.zeros((1, size))]),
                         (m, size + 1, size))
    u = np.zeros((m, size + 1))
    u[:, -1] = 1.0
    x = xi[..., :4]
    if sensors != "gyro":
        acc = (np.einsum("mij,mJj->mJi", acc_rows, x)
               + acc_u[:, None, :] * xi[..., i_u:i_u + 1])
        theta_acc = x[..., 1] - (r * acc[..., 0] + imu_height * acc[..., 1]) / gravity
    else:  # no accelerometer: its tilt is the set-point, 0 here
        theta_acc = np.zeros(x.shape[:-1])
    gyro_incr = ts * x[..., 3] if sensors != "accel" else 0.0  # no gyroscope: no rate
    v = gyro_incr - (theta_acc - xi[..., i_ta])
    s = xi[..., i_s:i_s + n]
    c = d[0] * v + s[..., 0]
    theta_hat = theta_acc + c
    gamma_hat = (x[..., 0] - x[..., 1]) + theta_hat
    rate_g = (gamma_hat - xi[..., i_hg + nw - 1]) / (nw * ts)
    rate_t = (theta_hat - xi[..., i_ht + nw - 1]) / (nw * ts)
    ctrl = -(k_x[0] * gamma_hat + k_x[1] * theta_hat + k_x[2] * rate_g + k_x[3] * rate_t)
    if integral:
        ctrl = ctrl - ki * xi[..., i_xi]
    out = np.zeros((m, size + 1, size))
    out[..., :4] = np.einsum("mij,mJj->mJi", Phi, x) + Gamma[:, None, :, 0] * u[..., None]
    out[..., i_u] = u
    out[..., i_ta] = theta_acc
    for i in range(n):
        out[..., i_s + i] = d[i + 1] * v - a[i + 1] * c + (s[..., i + 1] if i + 1 < n else 0.0)
    out[..., i_hg] = gamma_hat
    out[..., i_hg + 1:i_hg + nw] = xi[..., i_hg:i_hg + nw - 1]
    out[..., i_ht] = theta_hat
    out[..., i_ht + 1:i_ht + nw] = xi[..., i_ht:i_ht + nw - 1]
    if integral:
        out[..., i_xi] = xi[..., i_xi] + gamma_hat
    phi_l = np.swapaxes(out[:, :size, :], 1, 2)
    gamma_l = out[:, size, :, None]
    k_l = -ctrl[:, None, :size]
    if latency:
        from ..design.loop import delay_loop

        g0, g1, whole = delayed_gammas(A, B, ts, float(latency))
        phi_l, gamma_l, k_l = delay_loop(phi_l, gamma_l, k_l, g0, g1, whole)
    return phi_l, gamma_l, k_l


def _charpoly(mats: np.ndarray, roots: np.ndarray | None = None) -> np.ndarray:
    """Monic characteristic polynomials (m, s+1), descending powers, from the eigenvalues."""
    if roots is None:
        roots = np.linalg.eigvals(mats)
    m, s = roots.shape
    c = np.zeros((m, s + 1), dtype=complex)
    c[:, 0] = 1.0
    for i in range(s):
        c[:, 1:i + 2] = c[:, 1:i + 2] - roots[:, i:i + 1] * c[:, 0:i + 1]
    return c.real


def _polyval_unit(c: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Real polynomials ``c`` (m, s+1), descending powers, at ``z = e^{jw}``: real and
    imaginary parts (m, W), summed term by term with the powers ``z^k`` (well conditioned
    on |z| = 1; elementwise, so a run's values do not depend on the other runs, as a
    matrix product's blocking would make them)."""
    deg = c.shape[1] - 1
    ang = np.outer(np.arange(deg, -1, -1), w)
    cos, sin = np.cos(ang), np.sin(ang)
    re = np.zeros((c.shape[0], w.size))
    im = np.zeros((c.shape[0], w.size))
    for i in range(deg + 1):
        ci = c[:, i:i + 1]
        re += ci * cos[i]
        im += ci * sin[i]
    return re, im


#: Frequency grid of :func:`gain_intervals` [rad/sample]: geometric near 0, linear to pi.
_GRID = np.unique(np.concatenate([[0.0], np.geomspace(1e-4, np.pi, 300),
                                  np.linspace(0.0, np.pi, 201)]))


def gain_intervals(phi: np.ndarray, gamma: np.ndarray, k: np.ndarray, *,
                   closed_roots: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Gain interval ``(g_min, g_max)`` containing 1 of each loop ``u = -k K x`` (batched).

    As in :func:`balbot_cli.design.lqr.loop_margins`: the loop is rank one, so the closed
    loop's characteristic polynomial is ``a(z) + k b(z)`` with ``a = det(zI - Phi)`` and
    ``a + b = det(zI - Phi + Gamma K)``; a root crosses the unit circle where
    ``k = -a/b`` is real and positive.  Those points are located on the fixed grid
    :data:`_GRID` (sign changes of ``Im k``, plus ``z = 1`` and ``z = -1``) and linearly
    interpolated (about 1e-4 relative; a test compares with ``loop_margins``).
    Meaningful only for loops stable at ``k = 1``.  ``closed_roots``: the eigenvalues of
    ``Phi - Gamma K`` when already known.
    """
    a = _charpoly(phi)
    b = _charpoly(phi - gamma @ k, closed_roots) - a
    ar, ai = _polyval_unit(a, _GRID)
    br, bi = _polyval_unit(b, _GRID)
    m = phi.shape[0]
    with np.errstate(all="ignore"):
        # k = -a/b = -a conj(b) / |b|^2; Im k has the sign of -(ai br - ar bi)
        im_num = -(ai * br - ar * bi)
        pos = im_num > 0
        rows, cols = np.nonzero(pos[:, :-1] != pos[:, 1:])
        den0 = br[rows, cols] ** 2 + bi[rows, cols] ** 2
        den1 = br[rows, cols + 1] ** 2 + bi[rows, cols + 1] ** 2
        re0 = -(ar[rows, cols] * br[rows, cols] + ai[rows, cols] * bi[rows, cols]) / den0
        re1 = -(ar[rows, cols + 1] * br[rows, cols + 1]
                + ai[rows, cols + 1] * bi[rows, cols + 1]) / den1
        im0, im1 = im_num[rows, cols] / den0, im_num[rows, cols + 1] / den1
        cand = re0 + im0 / (im0 - im1) * (re1 - re0)
        ends = -(ar[:, [0, -1]] * br[:, [0, -1]] + ai[:, [0, -1]] * bi[:, [0, -1]]) \
            / (br[:, [0, -1]] ** 2 + bi[:, [0, -1]] ** 2)
    rows = np.concatenate([rows, np.repeat(np.arange(m), 2)])
    cand = np.concatenate([cand, ends.ravel()])
    ok = np.isfinite(cand) & (cand > 0)
    rows, cand = rows[ok], cand[ok]
    below = np.full(m, 0.0)
    above = np.full(m, np.inf)
    lo = cand < 1.0
    np.maximum.at(below, rows[lo], cand[lo])
    np.minimum.at(above, rows[~lo], cand[~lo])
    return below, above


@dataclass(frozen=True, eq=False)
class LinearStats:
    """Linear check per run: ``spectral_radius`` of the implemented closed loop,
    ``stable`` (< 1), gain interval ``gain_min``/``gain_max`` (NaN when unstable)."""

    spectral_radius: np.ndarray
    stable: np.ndarray
    gain_min: np.ndarray
    gain_max: np.ndarray


def linear_check(design: Design, tilt: ComplementaryFilter, velocity_window: int,
                 plants: list[PlantParams], *, bus_scale: np.ndarray, imu_height: float,
                 margins: bool = True, latency: float = 0.0) -> LinearStats:
    """The implemented loop of the nominal controller on each perturbed plant (batched),
    with the duty landing ``latency`` [s] after the sampling instant."""
    a, b = _linear_ab(plants, np.asarray(bus_scale, dtype=float))
    phi, gam = _zoh(a, b, float(design.Ts))
    r = np.array([p.r for p in plants])
    pl, gl, kl = implemented_loops(design, tilt, velocity_window, A=a, B=b, Phi=phi,
                                   Gamma=gam, imu_height=imu_height, gravity=plants[0].g,
                                   wheel_radius=r, latency=latency)
    with np.errstate(all="ignore"):
        roots = np.linalg.eigvals(pl - gl @ kl)
        rho = np.max(np.abs(roots), axis=1)
    stable = rho < 1.0
    gmin = np.full(len(plants), np.nan)
    gmax = np.full(len(plants), np.nan)
    if margins and stable.any():
        lo, hi = gain_intervals(pl[stable], gl[stable], kl[stable],
                                closed_roots=roots[stable])
        gmin[stable], gmax[stable] = lo, hi
    return LinearStats(spectral_radius=rho, stable=stable, gain_min=gmin, gain_max=gmax)


# --------------------------------------------------------------------------- chunks
@dataclass(frozen=True, eq=False)
class Setup:
    """Everything a chunk needs (picklable): the nominal controller and design, the robot,
    the sampled parameters' definitions, the scenarios and the seed."""

    cfg: ControllerConfig
    design: Design
    tilt: ComplementaryFilter
    velocity_window: int
    robot: Robot
    parameters: tuple[Parameter, ...]
    scenarios: tuple[tuple[str, SimOptions], ...]
    seed: int
    source: str
    tolerance_given: bool
    latency: float = 0.0
    nominal: Verdict | None = None  # the nominal design's verdict (with the latency)
    imu_lever: float | None = None  # the nominal IMU lever at the trim (None: its height)


@dataclass(frozen=True, eq=False)
class Chunk:
    """Per-run results of runs ``runs``: sampled ``values`` (m, P), per scenario the
    arrays of :data:`_RUN_FIELDS`, and the linear check."""

    runs: np.ndarray
    values: np.ndarray
    scenarios: dict[str, dict[str, np.ndarray]]
    linear: LinearStats


_RUN_FIELDS = ("fell", "stable", "settled", "settling_time", "overshoot", "peak_voltage",
               "max_tilt")


def prepare(params: ParamsFile, design_opts: DesignOptions | None = None, *,
            filter_opts: FilterOptions | None = None, design_file: Path | None = None,
            scenario: str = "tilt", seed: int = 0, t_end: float = T_END,
            theta0: float = TILT, setpoint: float = STEP,
            disturbance: float = DISTURBANCE, tolerance: Tolerance | None = None,
            latency: float | None = None) -> Setup:
    """The nominal design and controller of ``params``, its verdict, and the scenario(s) to
    run; ``latency`` [s] (``--latency``; ``None``: the robot's ``[timing]``) goes into the
    linear check and the nonlinear runs."""
    from ..design.designfile import resolve_controller
    from ..design.stages import build_verdict, loop_latency
    from ..firmware.config import controller_config

    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise OptionError("--seed", f"expected an integer 0 <= seed <= {MAX_SEED}, got {seed!r}")
    check_options(runs=1, setpoint=setpoint, disturbance=disturbance)
    names = SCENARIOS if scenario == "all" else (scenario,)
    if any(nm not in SCENARIOS for nm in names):
        scenario_options(names[0])  # the one-line --scenario error
    dr, filt = resolve_controller(params, design_opts, design_file, filter_opts)
    lat = loop_latency(dr, latency)
    scen = tuple((nm, scenario_options(nm, t_end=t_end, theta0=theta0, setpoint=setpoint,
                                       disturbance=disturbance, latency=lat,
                                       setpoint_rate=params.robot.setpoints.speed))
                 for nm in names)
    nominal = build_verdict(dr, filt, latency=lat)
    cfg = controller_config(dr, filt)
    robot = params.robot
    tol = tolerance if tolerance is not None else (robot.tolerance or Tolerance())
    pars = parameters(robot, tol, nominal_motor=motor_model(robot.motor))
    return Setup(cfg=cfg, design=dr.design, tilt=filt.tilt, velocity_window=filt.velocity.N,
                 robot=robot, parameters=pars, scenarios=scen, seed=seed, source=params.source,
                 tolerance_given=tolerance is not None or robot.tolerance is not None,
                 latency=lat, nominal=nominal,
                 imu_lever=imu_lever(robot.imu.position, dr.model.plant.theta_trim))


def run_chunk(setup: Setup, start: int, stop: int) -> Chunk:
    """Runs ``start .. stop-1`` of the batch (each from its own random streams)."""
    runs = np.arange(int(start), int(stop))
    smp = sample(setup.parameters, setup.seed, runs)
    robot = setup.robot
    plants = plants_from_samples(robot, smp)
    bp = BatchPlant.from_params(plants)
    nominal_sm = sensor_model(robot, plants[0])
    sens = BatchSensors(model=nominal_sm,
                        mounting=pitch_mounting(robot.imu.mounting, smp.column("imu_pitch")),
                        r=bp.r, gyro_bias=smp.column("gyro_bias"))
    v_bus = smp.column("battery")
    scen: dict[str, dict[str, np.ndarray]] = {}
    for name, opts in setup.scenarios:
        ts = float(setup.cfg.Ts)
        n = int(math.floor(opts.t_end / ts + 1e-9)) + 1
        noise = noise_array([run_streams(setup.seed, int(i))[1] for i in runs], n)
        # opts.latency None: the robot's (SimOptions' convention; the engine has no robot)
        res = run_batch(setup.cfg, bp, sens, opts, v_bus=v_bus, noise=noise,
                        latency=float(robot.latency))
        sums = res.summaries()
        fields = {k: np.empty(runs.size, dtype=bool if k in ("fell", "stable", "settled")
                              else float) for k in _RUN_FIELDS}
        for j, s in enumerate(sums):
            fields["fell"][j] = s.fell
            fields["stable"][j] = s.stable
            fields["settled"][j] = s.settling_time is not None
            fields["settling_time"][j] = math.nan if s.settling_time is None else s.settling_time
            fields["peak_voltage"][j] = s.peak_voltage
            fields["max_tilt"][j] = s.max_abs_theta
            fields["overshoot"][j] = _overshoot(name, opts, s, res, j)
        scen[name] = fields
    lin = linear_check(setup.design, setup.tilt, setup.velocity_window, plants,
                       bus_scale=v_bus / _nominal_bus(setup.cfg),
                       imu_height=float(robot.imu.position[2] if setup.imu_lever is None
                                        else setup.imu_lever), latency=setup.latency)
    return Chunk(runs=runs, values=smp.values, scenarios=scen, linear=lin)


def _nominal_bus(cfg: ControllerConfig) -> float:
    return float(cfg.v_max if cfg.v_bus is None else cfg.v_bus)


def _overshoot(name: str, opts: SimOptions, s, res, j: int) -> float:
    """Step: position overshoot [%]; tilt: swing through upright relative to the initial
    tilt [%]; disturbance: not defined (NaN).  NaN for a run that fell."""
    if s.fell:
        return math.nan
    if name == "step":
        return math.nan if s.step is None else float(s.step.overshoot)
    if name == "tilt" and opts.theta0 != 0.0:
        _, x = res.run(j)
        return max(0.0, float(np.max(-math.copysign(1.0, opts.theta0) * x[:, 1]))
                   / abs(opts.theta0)) * 100.0
    return math.nan


# --------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class ScenarioStats:
    """Fractions and percentiles of one scenario over all runs."""

    name: str
    options: SimOptions
    fell: float
    unstable: float
    settled: float
    percentiles: dict[str, tuple[float, float, float] | None]
    per_run: dict[str, np.ndarray]


@dataclass(frozen=True, eq=False)
class RobustResult:
    """The Monte Carlo answer (SI units); see :func:`render_robust`."""

    runs: int
    first: int
    seed: int
    source: str
    tolerance_given: bool
    parameters: tuple[Parameter, ...]
    run_index: np.ndarray
    values: np.ndarray
    scenarios: tuple[ScenarioStats, ...]
    linear: LinearStats
    linear_unstable: float
    margin_percentiles: dict[str, tuple[float, float, float] | None]
    failed: np.ndarray
    worst: int
    influence: tuple[tuple[str, float], ...]
    latency: float = 0.0
    nominal: Verdict | None = None  # the nominal design's verdict (Setup.nominal)


def _pct(v: np.ndarray) -> tuple[float, float, float] | None:
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return tuple(float(x) for x in np.percentile(v, PERCENTILES))  # type: ignore[return-value]


def combine(setup: Setup, chunks: list[Chunk]) -> RobustResult:
    """Merge chunks (in any order) into one result, sorted by run index."""
    if not chunks:
        raise OptionError("--runs", "expected at least 1 run")
    runs = np.concatenate([c.runs for c in chunks])
    order = np.argsort(runs, kind="stable")
    runs = runs[order]
    values = np.concatenate([c.values for c in chunks])[order]
    stats = []
    failed = np.zeros(runs.size, dtype=bool)
    badness = np.zeros(runs.size)
    for name, opts in setup.scenarios:
        per = {k: np.concatenate([c.scenarios[name][k] for c in chunks])[order]
               for k in _RUN_FIELDS}
        up = ~per["fell"]
        pct = {"settling_time": _pct(per["settling_time"][per["settled"]]),
               "overshoot": _pct(per["overshoot"][up]),
               "peak_voltage": _pct(per["peak_voltage"][up]),
               "max_tilt": _pct(per["max_tilt"][up])}
        stats.append(ScenarioStats(name=name, options=opts, fell=float(per["fell"].mean()),
                                   unstable=float((~per["stable"]).mean()),
                                   settled=float(per["settled"].mean()), percentiles=pct,
                                   per_run=per))
        failed |= ~per["stable"]
        badness = np.maximum(badness, 2.0 * per["fell"] + (~per["stable"])
                             + np.minimum(np.nan_to_num(per["max_tilt"], nan=math.pi), math.pi)
                             / math.pi * 0.5)
    lin = LinearStats(*(np.concatenate([getattr(c.linear, f) for c in chunks])[order]
                        for f in ("spectral_radius", "stable", "gain_min", "gain_max")))
    badness = badness + 0.25 * np.minimum(lin.spectral_radius, 2.0)
    worst = int(np.argmax(badness))
    margins = {"gain_min": _pct(lin.gain_min), "gain_max": _pct(lin.gain_max),
               "spectral_radius": _pct(lin.spectral_radius)}
    return RobustResult(
        runs=int(runs.size), first=int(runs[0]), seed=setup.seed, source=setup.source,
        tolerance_given=setup.tolerance_given, parameters=setup.parameters, run_index=runs,
        values=values, scenarios=tuple(stats), linear=lin,
        linear_unstable=float((~lin.stable).mean()), margin_percentiles=margins,
        failed=failed, worst=worst, influence=_influence(setup.parameters, values, failed,
                                                         lin.spectral_radius),
        latency=setup.latency, nominal=setup.nominal)


def _influence(pars: tuple[Parameter, ...], values: np.ndarray, failed: np.ndarray,
               radius: np.ndarray) -> tuple[tuple[str, float], ...]:
    """|correlation| of each parameter with failure (with the linear spectral radius when
    every run passed or every run failed), largest first; spread-free parameters last."""
    target = failed.astype(float) if 0 < failed.sum() < failed.size else radius
    out = []
    for k, p in enumerate(pars):
        v = values[:, k]
        if v.size < 2 or np.std(v) == 0 or np.std(target) == 0 or not np.all(np.isfinite(target)):
            out.append((p.name, 0.0))
            continue
        out.append((p.name, abs(float(np.corrcoef(v, target)[0, 1]))))
    return tuple(sorted(out, key=lambda t: -t[1]))


def engine_batch(setup: Setup) -> int:
    """Runs per engine batch of ``setup``: :func:`balbot_cli.sim.batch.chunk_runs` of its
    longest scenario (the memory a batch holds is bounded by
    :data:`~balbot_cli.sim.batch.MEMORY_BUDGET`)."""
    longest = max(o.t_end for _, o in setup.scenarios)
    return chunk_runs(int(math.floor(longest / float(setup.cfg.Ts) + 1e-9)) + 1)


def run_chunks(setup: Setup, start: int, stop: int) -> list[Chunk]:
    """Runs ``start .. stop-1`` in engine batches (:func:`engine_batch`) of
    :func:`run_chunk`: a chunk of any size holds one batch's state at a time (plus its
    per-run results, a few hundred bytes per run)."""
    size = engine_batch(setup)
    return [run_chunk(setup, a, min(a + size, int(stop))) for a in range(int(start), int(stop),
                                                                      size)]


def run_robust(params: ParamsFile, design_opts: DesignOptions | None = None, *, runs: int,
               first: int = 0, chunk: int | None = None, progress=None, mapper=None,
               **kwargs) -> RobustResult:
    """:func:`prepare`, then :func:`run_chunks` over ``first .. first+runs-1`` in chunks of
    ``chunk`` runs (default one engine batch, :func:`engine_batch`, or with a ``mapper``
    its ``chunk_size(runs, batch)``; ``progress(done)`` as each finishes), then
    :func:`combine`.

    ``mapper(fn, shared, ranges, done)`` runs ``fn(shared, start, stop)`` for every range
    elsewhere and returns the results in the order of the ranges, calling
    ``done(start, stop)`` as each finishes
    (:func:`balbot_cli.analysis.distributed.dask_mapper`: a Dask cluster).  Run ``i``
    depends on the seed and ``i`` alone, so the result is the same bit for bit whatever
    ``chunk`` and ``mapper``.
    """
    from ..design.sweep import check_chunk

    check_options(runs=runs, first=first, seed=kwargs.get("seed", 0))
    if chunk is not None:
        check_chunk(chunk)
    setup = prepare(params, design_opts, **kwargs)
    batch = engine_batch(setup)
    size = chunk if chunk is not None else (
        batch if mapper is None else mapper.chunk_size(runs, batch))
    parts = map_chunks(run_chunks, setup, chunk_ranges(first, first + runs, size), mapper,
                       progress)
    return combine(setup, [c for part in parts for c in part])


# --------------------------------------------------------------------------- rendering
def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v) + 0.0


