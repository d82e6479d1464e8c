"""Closed-loop verification in MuJoCo: balbot's controller on an independent 3D physics engine.

The robot of the parameter file becomes the 3D MuJoCo model of
:func:`balbot_cli.sim.mjcf.robot_mjcf` (``planar=False``: free chassis, wheels in frictional
point contact with the floor, rotors geared to the wheels, DC motors as actuators, IMU
site).  Per sample ``k`` (``t_k = k Ts``), as :func:`balbot_cli.sim.simulate.simulate` does:

1. ``mj_forward`` with the voltages held from the previous sample; MuJoCo's
   ``accelerometer`` and ``gyro`` at the IMU site (the sensor's own axes, from
   ``[imu] axes``) and the wheel joints' angles relative to the body (encoders,
   ``N cpr / 2 pi`` counts per rad; ``floor`` and the IMU quantized to its bits unless
   ``ideal_sensors``; no noise either way); a sensor the robot does not have (``[imu]``
   without ``[imu.accelerometer]`` or ``[imu.gyroscope]``) reads 0, as in balbot's
   simulator, and the controller does not read it.
2. :meth:`balbot_cli.firmware.controller.Controller.step`, the specification the C controller is
   tested against, with the exported firmware's configuration (:func:`as_exported`:
   arming, checks, limits, set-point ramps), started armed at ``k = 0`` with the
   estimator reset to the first accelerometer tilt (without an accelerometer: to the tilt
   set-point), as balbot's simulator starts it.
3. Left and right voltages (PWM-quantized ``duty V_bus / (2^bits - 1)``) computed at
   ``t_k`` take effect at ``t_k + latency`` (the robot's ``[timing]`` latency or
   ``--latency``, ``latency = d Ts + delta``, ``0 <= delta < Ts``) and are held until the
   next command lands: over ``[t_k, t_{k+1})`` the wheels get the command of sample
   ``k - d - 1`` until ``t_k + delta`` and that of sample ``k - d`` after it (none yet:
   0 V), as in :func:`balbot_cli.design.discretize.zoh_delayed`.  The interval is ``Ts /
   timestep`` MuJoCo steps; the step that contains ``t_k + delta`` is cut in two at it
   (``model.opt.timestep`` set to the two parts for those two steps), so the duty lands
   exactly at ``t_k + latency``, not at the nearest step (a switch within ``1e-9 Ts`` of a
   step boundary is taken at the boundary).  Balbot's rolling friction is applied as a
   torque on each wheel before each step (:func:`balbot_cli.sim.mjcf.rolling_friction`).

Scenarios (sizes from :mod:`balbot_cli.design.scenarios`): ``tilt`` (start at ``theta0`` at rest),
``step`` (position set-point step from upright, ramped by the firmware at ``[setpoints]
speed``), ``turn`` (heading step: the controller's ``psi_ref`` is fixed
at 0, so the turn is an initial heading error in the encoders, ``-turn``; the robot then
turns by ``+turn``).

balbot's side: :func:`balbot_cli.sim.simulate.simulate` (the planar nonlinear model, with
ideal sensors when the MuJoCo run has them, and the same latency), and for the heading the
decoupled linear yaw loop :func:`balbot_cli.robot.yaw.yaw_step` (balbot's simulator has no yaw;
the yaw loop there has no latency).  Compared: rms and
max differences of ``theta``, of the position (MuJoCo: the axle midpoint's displacement
along the initial heading; balbot: ``r gamma``) and of ``psi`` (MuJoCo: the chassis'
heading).

Linearization: central differences (``h = 1e-6``) of MuJoCo's exact rolling accelerations
(:func:`balbot_cli.sim.mjcf.rolling_qacc`: hard gear and no-slip constraints, so neither the
contact's softness nor the integrator enter) against balbot's ``A, B`` of the pitch
subsystem and the yaw model's.

``mujoco`` is imported inside the functions that run it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..design.scenarios import STEP, T_END, TILT, TURN
from ..errors import OptionError

__all__ = ["SCENARIOS", "VerifyOptions", "Trajectory", "Agreement", "LinearizationCheck",
           "ScenarioResult", "VerifyResult", "mujoco_closed_loop", "balbot_closed_loop",
           "switch_steps", "as_exported", "agreement", "linearization_check", "run_verify"]

SCENARIOS = ("tilt", "step", "turn")
#: Odometry gaps above these flag slipping wheels in the output (contact creep stays below).
SLIP_POSITION = 1e-3
SLIP_HEADING = math.radians(0.5)
FALL_ANGLE = math.radians(45.0)


@dataclass(frozen=True)
class VerifyOptions:
    """What ``balbot verify`` runs (SI units).

    ``scenarios``: a subset of :data:`SCENARIOS`; ``theta0`` [rad] initial tilt of
    ``tilt``; ``setpoint`` [m] of ``step``; ``turn`` [rad] heading step of ``turn``
    (defaults: the catalogue's, :mod:`balbot_cli.design.scenarios`); ``t_end`` [s] per scenario;
    ``timestep`` [s] and ``integrator`` of MuJoCo; ``ideal_sensors``: no quantization of
    IMU and encoders (both engines); ``latency`` [s]: from the sampling instant to the new
    duty taking effect (both engines; ``None``: the robot's ``[timing]``).
    """

    scenarios: tuple[str, ...] = SCENARIOS
    theta0: float = TILT
    setpoint: float = STEP
    turn: float = TURN
    t_end: float = T_END
    timestep: float = 1e-3
    integrator: str = "RK4"
    ideal_sensors: bool = True
    latency: float | None = None

    def __post_init__(self) -> None:
        bad = [s for s in self.scenarios if s not in SCENARIOS]
        if bad:
            raise OptionError("--scenario", f"I don't know the scenario {bad[0]!r}; I know:"
                              f" {', '.join(SCENARIOS)}")
        if not self.scenarios:
            raise OptionError("--scenario", f"expected at least one of {', '.join(SCENARIOS)}")
        if not (math.isfinite(self.theta0) and abs(self.theta0) < math.radians(30)):
            raise OptionError("--theta0", f"expected |theta0| < 30 deg, got"
                              f" {math.degrees(self.theta0):g} deg")
        if not (math.isfinite(self.setpoint) and abs(self.setpoint) <= 5.0):
            raise OptionError("--setpoint", f"expected |setpoint| <= 5 m, got {self.setpoint:g}")
        if not (math.isfinite(self.turn) and abs(self.turn) <= math.pi):
            raise OptionError("--turn", f"expected |turn| <= 180 deg, got"
                              f" {math.degrees(self.turn):g} deg")
        if not (math.isfinite(self.t_end) and 0 < self.t_end <= 60):
            raise OptionError("--t-end", f"expected 0 < t_end <= 60 s, got {self.t_end:g}")
        h = self.timestep
        if isinstance(h, bool) or not isinstance(h, int | float) \
                or not MIN_TIMESTEP <= h <= MAX_TIMESTEP:
            raise OptionError("--timestep", f"expected 1e-6 s <= timestep <= 0.01 s, got {h!r}")
        steps = self.t_end / h
        if steps > MAX_STEPS:
            raise OptionError("--timestep", f"expected at most {MAX_STEPS:,} MuJoCo steps per"
                              f" scenario (t_end / timestep), got {steps:,.0f}: give a longer"
                              " --timestep or a shorter --t-end")
        if self.latency is not None and (
                isinstance(self.latency, bool) or not isinstance(self.latency, int | float)
                or not (math.isfinite(self.latency) and self.latency >= 0)):
            raise OptionError("--latency", f"expected a time >= 0 (\"3.4 ms\"), got"
                              f" {self.latency!r}")


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One closed-loop run: ``t``, ``theta`` [rad], ``position`` [m], ``psi`` [rad], the
    held voltages ``u_l``, ``u_r`` [V] (all (n,); with a latency ``d Ts + delta``: the
    voltages over ``[t_k + delta, t_{k+1})``, the commands of sample ``k - d``);
    ``fell``: |theta| > 45 deg;
    ``slip_position`` [m], ``slip_heading`` [rad]: the largest gap between the wheels'
    odometry (``r (theta + mean wheel angle)``, ``(r/w) (right - left)``) and the true
    motion (MuJoCo: wheels slipping on the floor; 0 for balbot, which assumes rolling)."""

    t: np.ndarray
    theta: np.ndarray
    position: np.ndarray
    psi: np.ndarray
    u_l: np.ndarray
    u_r: np.ndarray
    fell: bool = False
    slip_position: float = 0.0
    slip_heading: float = 0.0


@dataclass(frozen=True)
class Agreement:
    """rms and max of |MuJoCo - balbot| over the common samples, per signal."""

    theta_rms: float
    theta_max: float
    position_rms: float
    position_max: float
    psi_rms: float
    psi_max: float
    samples: int


@dataclass(frozen=True, eq=False)
class LinearizationCheck:
    """MuJoCo's and balbot's continuous ``A, B``: pitch (4x4, 4x1, ``u_a`` on both motors)
    and yaw (2x2, 2x1, ``u_Delta``); relative difference = max |diff| / max |balbot|."""

    A_mujoco: np.ndarray
    B_mujoco: np.ndarray
    A_balbot: np.ndarray
    B_balbot: np.ndarray
    A_yaw_mujoco: np.ndarray
    B_yaw_mujoco: np.ndarray
    A_yaw_balbot: np.ndarray
    B_yaw_balbot: np.ndarray

    @staticmethod
    def _rel(a, b) -> float:
        return float(np.abs(a - b).max() / np.abs(b).max())

    @property
    def rel_A(self) -> float:
        return self._rel(self.A_mujoco, self.A_balbot)

    @property
    def rel_B(self) -> float:
        return self._rel(self.B_mujoco, self.B_balbot)

    @property
    def rel_A_yaw(self) -> float:
        return self._rel(self.A_yaw_mujoco, self.A_yaw_balbot)

    @property
    def rel_B_yaw(self) -> float:
        return self._rel(self.B_yaw_mujoco, self.B_yaw_balbot)


@dataclass(frozen=True, eq=False)
class ScenarioResult:
    name: str
    description: str
    mujoco: Trajectory
    balbot: Trajectory
    agreement: Agreement


@dataclass(frozen=True, eq=False)
class VerifyResult:
    robot: str
    params_sha256: str
    options: VerifyOptions
    scenarios: tuple[ScenarioResult, ...]
    linearization: LinearizationCheck
    yaw: object  # balbot_cli.robot.yaw.YawDesign
    interaction: object  # balbot_cli.robot.yaw.Interaction
    contact: object = field(default=None)  # balbot_cli.sim.mjcf.ContactModel
    latency: float = 0.0  # [s], both engines
    ramp_speed: float = math.inf  # the step's set-point ramp [m/s]
    estimator: str = "complementary"  # or "kalman" (ControllerConfig.kalman), both engines


# --------------------------------------------------------------------------- MuJoCo
def _unwrap_add(prev: float, new: float) -> float:
    """``new`` shifted by a multiple of 2 pi to lie within pi of ``prev``."""
    return new + 2 * math.pi * round((prev - new) / (2 * math.pi))


#: Accepted MuJoCo time steps [s] and steps per scenario (``t_end / timestep``): nothing
#: runs unbounded (``--timestep 1e-300`` would never end).
MIN_TIMESTEP = 1e-6
MAX_TIMESTEP = 0.01
MAX_STEPS = 1_000_000


def switch_steps(ts: float, timestep: float, latency: float
                 ) -> tuple[int, tuple[float, ...], int]:
    """How one sample interval is stepped with the latency: ``(d, steps, at)``.

    ``latency = d Ts + delta``; ``steps``: the MuJoCo step lengths [s] of ``[t_k, t_{k+1})``
    (they sum to ``Ts``), with a boundary exactly at ``delta``: ``Ts / timestep`` steps, the
    one containing ``delta`` cut in two; ``at``: the number of steps before ``delta``, where
    the new command is applied.  A ``delta`` within ``1e-9 Ts`` of a step boundary is that
    boundary (no sliver step).

    Raises
    ------
    OptionError
        ``--timestep`` when it does not divide ``Ts``; ``--latency`` when out of range.
    """
    from ..design.discretize import split_latency
    from ..errors import InputError

    if not (math.isfinite(timestep) and MIN_TIMESTEP <= timestep <= MAX_TIMESTEP):
        raise OptionError("--timestep", f"expected 1e-6 s <= timestep <= 0.01 s, got"
                          f" {timestep!r}")
    sub = int(round(ts / timestep))
    if sub < 1 or abs(sub * timestep - ts) > 1e-9 * ts:
        raise OptionError("--timestep", f"expected a divisor of the sample time {ts:g} s,"
                          f" got {timestep:g} s")
    try:
        d, delta = split_latency(latency, ts)
    except InputError as exc:
        raise OptionError("--latency", str(exc).removeprefix("latency: ")) from None
    h = ts / sub
    j = delta / h  # delta < Ts (1 - 1e-9): j < sub (1 - 1e-9)
    near = round(j)
    if abs(j - near) <= 1e-9 * sub:  # on a step boundary
        return d, (h,) * sub, near
    whole = math.floor(j)
    first = delta - whole * h
    return d, (h,) * whole + (first, h - first) + (h,) * (sub - whole - 1), whole + 1


def mujoco_closed_loop(cfg, robot, bodies, plant, *, theta0: float = 0.0, setpoint: float = 0.0,
                       heading_error: float = 0.0, t_end: float = 5.0, timestep: float = 1e-3,
                       integrator: str = "RK4", ideal_sensors: bool = True,
                       contact=None, latency: float = 0.0) -> Trajectory:
    """The controller ``cfg`` on the 3D MuJoCo model (module docstring), the duty computed
    at ``t_k`` taking effect at ``t_k + latency`` [s]."""
    import mujoco

    from ..estimate.filters import Measurements
    from ..firmware.controller import MODE_ARMED, Controller
    from . import mjcf
    from .simulate import quantize

    ts = float(cfg.Ts)
    whole, steps, at = switch_steps(ts, timestep, latency)
    cut = len(steps) != int(round(ts / timestep))  # a step split at the switch
    model, data = mjcf.compile_model(mjcf.robot_mjcf(robot, bodies, plant, planar=False,
                                                     timestep=timestep, integrator=integrator,
                                                     contact=contact))
    smap = mjcf.spatial_map(model, plant)
    z0 = mjcf.rest_height(model, data, smap)
    mjcf.set_spatial_state(model, data, smap, theta=theta0 + plant.theta_trim,
                           encoder_psi=heading_error,
                           height=z0)
    ctrl = Controller(cfg)
    acc_s, gyro_s = data.sensor("accelerometer"), data.sensor("gyro")
    enc = [data.sensor(f"encoder_{s}") for s in mjcf.SIDES]
    imu = robot.imu
    from .simulate import sensor_model

    sm = sensor_model(robot, plant)  # the chip's sensitivities when [imu] chip names one
    a_lsb, g_lsb = sm.acc_lsb, sm.gyro_lsb
    cpr = plant.N * robot.encoder.counts_per_rev / (2.0 * math.pi)
    volt_per_duty = 1.0 / cfg.duty_per_volt
    n = int(math.floor(t_end / ts + 1e-9)) + 1
    out = np.full((n, 5), np.nan)
    x0 = np.array(data.qpos[:2])
    psi_prev = 0.0
    fell = False
    slip_pos = slip_psi = 0.0
    commands: list[tuple[float, float]] = []  # (u_l, u_r) of samples 0..k
    data.ctrl[:] = (0.0, 0.0)                 # no command has landed yet
    for k in range(n):
        mjcf.rolling_friction(model, data, smap)
        mujoco.mj_forward(model, data)
        acc = np.array(acc_s.data)
        gyro = np.array(gyro_s.data)
        counts = [e.data[0] * cpr for e in enc]
        if not ideal_sensors:
            if imu.accelerometer is not None:
                acc = [quantize(v, a_lsb, imu.accelerometer.bits) for v in acc]
            if imu.gyroscope is not None:
                gyro = [quantize(v, g_lsb, imu.gyroscope.bits) for v in gyro]
            counts = [math.floor(c) for c in counts]
        # a sensor the robot does not have reads 0, as in balbot's simulator (the
        # controller does not read it; MuJoCo's site still carries both)
        if imu.accelerometer is None:
            acc = [0.0, 0.0, 0.0]
        if imu.gyroscope is None:
            gyro = [0.0, 0.0, 0.0]
        meas = Measurements(counts[0], counts[1], tuple(float(v) for v in acc),
                            tuple(float(v) for v in gyro))
        if k == 0:
            ctrl.reset(ctrl.estimator.accel_tilt(meas))
            ctrl.mode = MODE_ARMED  # armed from the start, as balbot's simulator
        o = ctrl.step(meas, setpoint)
        u_l, u_r = o.duty_l * volt_per_duty, o.duty_r * volt_per_duty
        psi, theta = mjcf.heading_tilt(data)
        psi = _unwrap_add(psi_prev, psi)
        psi_prev = psi
        pos = float(data.qpos[0] - x0[0])  # along the initial heading (world x)
        wl, wr = (float(data.qpos[j]) for j in smap.wheel_q)
        odo = plant.r * (theta + 0.5 * (wl + wr))
        odo_psi = plant.r / plant.w * (wr - wl) - heading_error
        if heading_error == 0.0:  # straight runs: the odometry is the path length
            slip_pos = max(slip_pos, abs(odo - pos))
        slip_psi = max(slip_psi, abs(odo_psi - psi))
        commands.append((u_l, u_r))
        landing = commands[k - whole] if k >= whole else None  # lands at t_k + delta
        out[k] = (theta - plant.theta_trim, pos, psi, *(landing or (0.0, 0.0)))
        if not np.isfinite(theta) or abs(theta - plant.theta_trim) > FALL_ANGLE:
            fell = True
            out = out[:k + 1]
            break
        for i, h in enumerate(steps):
            if i == at and landing is not None:
                data.ctrl[:] = landing
            if cut:
                model.opt.timestep = h
            mjcf.rolling_friction(model, data, smap)
            mujoco.mj_step(model, data)
        if cut:
            model.opt.timestep = timestep
    m = out.shape[0]
    return Trajectory(t=np.arange(m) * ts, theta=out[:, 0], position=out[:, 1], psi=out[:, 2],
                      u_l=out[:, 3], u_r=out[:, 4], fell=fell, slip_position=slip_pos,
                      slip_heading=slip_psi)


def balbot_closed_loop(cfg, robot, plant, yaw_design, *, theta0: float = 0.0,
                       setpoint: float = 0.0, heading_error: float = 0.0, t_end: float = 5.0,
                       ideal_sensors: bool = True, latency: float = 0.0) -> Trajectory:
    """balbot's planar :func:`~balbot_cli.sim.simulate.simulate` for theta and position (the
    duty landing ``latency`` [s] after each sampling instant), and the decoupled linear yaw
    loop (:func:`~balbot_cli.robot.yaw.yaw_step`, without latency) for psi."""
    from ..robot.yaw import yaw_step
    from .simulate import SimOptions, simulate

    res = simulate(cfg, plant, robot, SimOptions(theta0=theta0, setpoint=setpoint,
                                                 t_end=t_end, ideal_sensors=ideal_sensors,
                                                 latency=float(latency)))
    n = res.t.size
    ys = yaw_step(yaw_design.model, yaw_design.gains, float(cfg.Ts), psi0=heading_error,
                  t_end=t_end, v_max=float(cfg.v_max))
    psi = ys.psi[:n] - heading_error
    u = res.u_applied
    return Trajectory(t=res.t, theta=res.x[:, 1], position=plant.r * res.x[:, 0], psi=psi,
                      u_l=u - ys.u[:n], u_r=u + ys.u[:n], fell=res.summary.fell)


def agreement(a: Trajectory, b: Trajectory) -> Agreement:
    """rms and max differences over the samples both runs have."""
    n = min(a.t.size, b.t.size)

    def pair(x, y):
        d = np.abs(np.asarray(x[:n]) - np.asarray(y[:n]))
        return float(np.sqrt(np.mean(d * d))), float(np.max(d))

    th = pair(a.theta, b.theta)
    po = pair(a.position, b.position)
    ps = pair(a.psi, b.psi)
    return Agreement(theta_rms=th[0], theta_max=th[1], position_rms=po[0], position_max=po[1],
                     psi_rms=ps[0], psi_max=ps[1], samples=n)


# --------------------------------------------------------------------------- linearization
def linearization_check(robot, bodies, plant, linear, yaw_model, *, h: float = 1e-6,
                        contact=None) -> LinearizationCheck:
    """Central differences of MuJoCo's exact rolling accelerations at the upright
    equilibrium, in balbot's coordinates (module docstring)."""
    import mujoco

    from . import mjcf

    model, data = mjcf.compile_model(mjcf.robot_mjcf(robot, bodies, plant, planar=False,
                                                     contact=contact))
    smap = mjcf.spatial_map(model, plant)

    def acc(u=(0.0, 0.0), **state):
        state["theta"] = state.get("theta", 0.0) + plant.theta_trim  # about the trim
        mjcf.set_spatial_state(model, data, smap, u=u, **state)
        mujoco.mj_forward(model, data)  # positions and velocities for the friction torque
        mjcf.rolling_friction(model, data, smap)
        mujoco.mj_forward(model, data)
        qa = mjcf.rolling_qacc(model, data, smap)
        return np.array([qa[0] / smap.r, qa[4], qa[5]])  # gamma'', theta'', psi''

    def diff(**kw):
        plus = dict(kw)
        minus = {k: (tuple(-x for x in v) if k == "u" else -v) for k, v in kw.items()}
        return (acc(**plus) - acc(**minus)) / (2 * h)

    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    for j, name in enumerate(("gamma", "theta", "gamma_dot", "theta_dot")):
        a[2:, j] = diff(**{name: h})[:2]
    b = np.zeros((4, 1))
    b[2:, 0] = diff(u=(h, h))[:2]
    ay = np.array([[0.0, 1.0], [0.0, 0.0]])
    ay[1, 0] = diff(psi=h)[2]
    ay[1, 1] = diff(psi_dot=h)[2]
    by = np.array([[0.0], [diff(u=(-h, h))[2]]])
    return LinearizationCheck(A_mujoco=a, B_mujoco=b, A_balbot=np.asarray(linear.A),
                              B_balbot=np.asarray(linear.B), A_yaw_mujoco=ay, B_yaw_mujoco=by,
                              A_yaw_balbot=yaw_model.A, B_yaw_balbot=yaw_model.B)


# --------------------------------------------------------------------------- glue
def as_exported(design_result, cfg):
    """``cfg`` with the exported firmware's configuration
    (:func:`balbot_cli.firmware.config.firmware_config`: arming, sensor checks, command limits,
    the ``[setpoints]`` ramps): the controller ``balbot simulate`` runs by default, started
    armed (so the step scenario's set-point is ramped as on the robot,
    :mod:`balbot_cli.design.scenarios`)."""
    import dataclasses

    from ..firmware.config import firmware_config

    return dataclasses.replace(cfg, firmware=firmware_config(design_result, cfg))


def run_verify(params, design_opts=None, filter_opts=None, opts: VerifyOptions = VerifyOptions(),
               *, design_file=None, contact=None) -> VerifyResult:
    """Parameter file -> controller -> each scenario in MuJoCo and in balbot, compared."""
    from ..design.designfile import resolve_controller
    from ..design.stages import loop_latency
    from ..firmware.config import controller_config
    from ..robot.yaw import interaction, yaw_design, yaw_model
    from .mjcf import calibrated_contact

    dr, filt = resolve_controller(params, design_opts, design_file, filter_opts)
    latency = loop_latency(dr, opts.latency)
    cfg = as_exported(dr, controller_config(dr, filt))
    model = dr.model
    robot, bodies, plant = params.robot, model.bodies, model.plant
    switch_steps(float(cfg.Ts), opts.timestep, latency)  # --timestep before any work
    contact = calibrated_contact(robot, bodies, plant, contact)
    ym = yaw_model(robot, bodies, plant)
    yd = yaw_design(robot, ym, ts=dr.design.Ts)
    speed = float(cfg.firmware.ramp_speed)
    runs = {
        "tilt": (f"recover from a {math.degrees(opts.theta0):g} deg tilt",
                 {"theta0": opts.theta0}),
        "step": (f"position step of {opts.setpoint:g} m (ramped at {speed:g} m/s)",
                 {"setpoint": opts.setpoint}),
        "turn": (f"turn by {math.degrees(opts.turn):g} deg in place",
                 {"heading_error": -opts.turn}),
    }
    results = []
    for name in opts.scenarios:
        desc, kw = runs[name]
        mj = mujoco_closed_loop(cfg, robot, bodies, plant, t_end=opts.t_end,
                                timestep=opts.timestep, integrator=opts.integrator,
                                ideal_sensors=opts.ideal_sensors, contact=contact,
                                latency=latency, **kw)
        bb = balbot_closed_loop(cfg, robot, plant, yd, t_end=opts.t_end,
                                ideal_sensors=opts.ideal_sensors, latency=latency, **kw)
        results.append(ScenarioResult(name=name, description=desc, mujoco=mj, balbot=bb,
                                      agreement=agreement(mj, bb)))
    lin = linearization_check(robot, bodies, plant, model.linear, ym, contact=contact)
    tilt = balbot_closed_loop(cfg, robot, plant, yd, theta0=opts.theta0, t_end=opts.t_end,
                              ideal_sensors=opts.ideal_sensors, latency=latency)
    balance_peak = float(np.max(np.abs(0.5 * (tilt.u_l + tilt.u_r))))
    mass = model.bodies.body.mass + 2.0 * (model.bodies.wheel.mass + model.bodies.rotor.mass)
    inter = interaction(yd, heading_step=opts.turn, balance_peak=balance_peak,
                        v_bus=float(cfg.v_max), t_end=opts.t_end, mass=mass,
                        gravity=plant.g, friction=contact.friction)
    return VerifyResult(robot=robot.name, params_sha256=params.sha256, options=opts,
                        scenarios=tuple(results), linearization=lin, yaw=yd, interaction=inter,
                        contact=contact, latency=latency, ramp_speed=speed,
                        estimator="complementary" if cfg.kalman is None else "kalman")


# --------------------------------------------------------------------------- rendering
def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


