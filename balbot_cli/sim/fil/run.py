"""``balbot verify --engine simavr``: the exported sketch, built for the board, balancing
balbot's robot in simavr, scenario by scenario, against :func:`~balbot_cli.sim.simulate.simulate`.

The pipeline: the design and its estimator (:func:`balbot_cli.design.designfile.resolve_controller`)
-> the ``--layout arduino`` export (the same files ``balbot export-controller`` writes) ->
the Arduino IDE's build for a 32U4 (:mod:`balbot_cli.firmware.build`: core archive, LTO, the
Intel HEX) -> the flash image on the harness (:mod:`.board`) -> :func:`.loop.closed_loop`.
The firmware's serial port is USART1 in this build (``-DBALBOT_SERIAL=Serial1``: simavr has no
USB host), the only difference from the image a user flashes; its telemetry is decoded
(:func:`balbot_cli.firmware.telemetry.decode_stream`) for the step cycles and overruns.

Scenarios: ``tilt`` (held at ``theta0``, released), ``step`` (held upright; the position
command ``x_cmd = setpoint`` sent over the serial port before arming, ramped by the firmware
from arming on), ``turn`` (the heading command ``psi_cmd = turn``, the same way).  balbot's
side: :func:`~balbot_cli.sim.simulate.simulate` with the exported firmware's configuration
(started armed, the same set-point, heading command and latency), its sensor noise from its
own seed.  Compared: rms and max of ``theta``, position ``r gamma`` and ``psi`` over the
common samples.

Working files (the export, the builds, the harness) go to a temporary folder that is removed
afterwards, or to ``workdir``.  Library code: returns a :class:`FilVerifyResult` or raises.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...design.scenarios import STEP, TILT, TURN
from ...errors import OptionError
from ..verify import Agreement, Trajectory
from .loop import FilRun, FilScenario

__all__ = ["SCENARIOS", "FilOptions", "FilScenarioResult", "FilVerifyResult", "sensor_delay",
           "toolchain_missing", "build_firmware_image", "run_fil_verify"]

SCENARIOS = ("tilt", "step", "turn")
#: chip time before arming at which a scenario's command is sent [s] (the firmware is
#: calibrating then: the command waits in in.x_cmd / in.psi_cmd until it arms)
COMMAND_AT = 0.1


@dataclass(frozen=True)
class FilOptions:
    """What ``balbot verify --engine simavr`` runs (SI units): ``scenarios`` (a subset of
    :data:`SCENARIOS`), ``theta0`` [rad] of tilt, ``setpoint`` [m] of step, ``turn`` [rad]
    of turn, ``t_end`` [s] after the release, ``seed`` of the IMU noise (both sides),
    ``latency`` [s] of balbot's side (None: the robot's ``[timing]``; the firmware has its
    own), ``v_battery`` [V] (None: the file's)."""

    scenarios: tuple[str, ...] = SCENARIOS
    theta0: float = TILT
    setpoint: float = STEP
    turn: float = TURN
    t_end: float = 5.0
    seed: int = 0
    latency: float | None = None
    v_battery: float | None = None

    def __post_init__(self) -> None:
        from ..verify import VerifyOptions

        # the checks the MuJoCo engine makes of the same options (scenario names, sizes,
        # t_end, latency), then the firmware's own bound on the tilt it arms at
        VerifyOptions(scenarios=self.scenarios, setpoint=self.setpoint, turn=self.turn,
                      t_end=self.t_end, latency=self.latency)
        if not (math.isfinite(self.theta0) and abs(self.theta0) < math.radians(5.7)):
            raise OptionError("--theta0", "expected |theta0| < 5.7 deg with --engine simavr"
                              " (the firmware arms only within 0.1 rad of upright), got"
                              f" {math.degrees(self.theta0):g} deg")


@dataclass(frozen=True, eq=False)
class FilScenarioResult:
    """One scenario: the firmware's run, balbot's, and how far apart they are.
    ``cycles_max``: the largest step time the firmware reported (tick to duties, CPU
    cycles at 16 MHz; None without telemetry); ``overruns``: late steps."""

    name: str
    description: str
    fil: FilRun
    balbot: Trajectory
    agreement: Agreement
    cycles_max: int | None = None
    overruns: int = 0
    frames: int = 0


@dataclass(frozen=True, eq=False)
class FilVerifyResult:
    robot: str
    params_sha256: str
    options: FilOptions
    scenarios: tuple[FilScenarioResult, ...]
    chip: str
    image_sha256: str
    flash: int
    ram: int
    latency: float
    ts: float
    extra: dict = field(default_factory=dict)


def sensor_delay(robot, latency: float, ts: float) -> float:
    """How old the IMU's reading is at the sampling instant [s]: its mean data age
    ``0.5 / [imu] output_rate`` and its ``filter_delay`` (the rest of ``latency``, the bus and
    the controller, comes after the instant, as on the chip; the encoders are read at it),
    capped at ``latency`` and one sample period."""
    imu = robot.imu
    age = 0.5 / float(imu.output_rate) if imu.output_rate else 0.0
    d = age + float(imu.filter_delay or 0.0)
    return max(0.0, min(d, latency, ts))


def toolchain_missing() -> list[str]:
    """What ``--engine simavr`` needs and this machine lacks."""
    from ...firmware.build import missing
    from .board import harness_missing

    return missing() + harness_missing()


def build_firmware_image(files: dict[str, str], work: Path, *, defines: tuple[str, ...] = ()):
    """``files`` (an ``--layout arduino`` export, ``{relative path: text}``) written under
    ``work`` and built: the :class:`~balbot_cli.firmware.build.Firmware`."""
    from ...firmware.build import build_core, build_sketch

    lib = work / "lib"
    for name, text in files.items():
        p = lib / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    core = work / "core" / "core.a"
    if not core.is_file():
        core = build_core(work / "core")
    return build_sketch(lib, work / "build", core, defines=defines)


def _trajectory(res, plant) -> Trajectory:
    psi = res.psi if res.psi is not None else np.zeros_like(res.t)
    ud = res.u_delta_applied if res.u_delta_applied is not None else np.zeros_like(res.t)
    u = res.u_applied
    return Trajectory(t=res.t, theta=res.x[:, 1], position=plant.r * res.x[:, 0], psi=psi,
                      u_l=u - ud, u_r=u + ud, fell=res.summary.fell)


def _telemetry(uart: bytes) -> tuple[int | None, int, int]:
    """(largest step cycles, last overrun count, sample frames) from the sketch's frames."""
    from ...firmware.telemetry import SampleFrame, decode_stream

    frames, _ = decode_stream(uart)
    samples = [f for f in frames if isinstance(f, SampleFrame)]
    if not samples:
        return None, 0, 0
    return max(f.cycles for f in samples), samples[-1].overruns, len(samples)


def _agreement(run: FilRun, bb: Trajectory) -> Agreement:
    """:func:`balbot_cli.sim.verify.agreement`, infinite when the firmware never balanced."""
    from ..verify import agreement

    if run.t.size == 0:
        inf = math.inf
        return Agreement(theta_rms=inf, theta_max=inf, position_rms=inf, position_max=inf,
                         psi_rms=inf, psi_max=inf, samples=0)
    fil = Trajectory(t=run.t, theta=run.theta, position=run.position, psi=run.psi,
                     u_l=run.u_l, u_r=run.u_r, fell=run.fell)
    return agreement(fil, bb)


def run_fil_verify(params, design_opts=None, filter_opts=None, opts: FilOptions = FilOptions(),
                   *, design_file=None, workdir: Path | None = None, progress=None,
                   edit=None) -> FilVerifyResult:
    """Parameter file -> the sketch as flashed -> each scenario in simavr and in balbot.

    ``edit(files) -> files`` changes the export before it is built (the mutation tests: a
    flipped encoder sign must show here)."""
    from ...design.designfile import resolve_controller
    from ...design.stages import loop_latency
    from ...firmware.build import symbols
    from ...firmware.bundle import export_bundle
    from ...firmware.config import controller_config
    from ...firmware.layout import layout_files
    from ...firmware.telemetry import command_frame
    from ...firmware.vectors import test_vectors, vectors_json
    from ...robot.yaw import yaw_model
    from ..simulate import SimOptions, sensor_model, simulate
    from ..verify import as_exported
    from .board import Board, build_harness
    from .loop import closed_loop

    missing = toolchain_missing()
    if missing:
        raise OptionError("--engine", "simavr needs " + ", ".join(missing)
                          + " (as root: make toolchains)")
    robot = params.robot
    if getattr(robot.imu, "chip", None) is None:
        raise OptionError("--engine", "simavr needs [imu] chip in the parameter file"
                          " (lsm6ds33, lsm6dso or mpu6050)")
    dr, filt = resolve_controller(params, design_opts, design_file, filter_opts)
    latency = loop_latency(dr, opts.latency)
    cfg = as_exported(dr, controller_config(dr, filt))
    bundle = export_bundle(dr, filt, latency=latency)
    files = layout_files(bundle, vectors_json(test_vectors(dr, filt, bundle)), "arduino")
    if edit is not None:
        files = edit(dict(files))
    model = dr.model
    plant = model.plant
    ym = yaw_model(robot, model.bodies, plant)
    sensors = sensor_model(robot, plant)
    ts = float(cfg.Ts)
    imu_delay = sensor_delay(robot, latency, ts)
    with tempfile.TemporaryDirectory(prefix="balbot-fil-") as tmp:
        work = Path(workdir) if workdir is not None else Path(tmp)
        fw = build_firmware_image(files, work, defines=("-DBALBOT_SERIAL=Serial1",))
        syms = symbols(fw.elf)
        exe = build_harness(work / "harness")
        results = []
        for i, name in enumerate(opts.scenarios):
            if progress is not None:
                progress(i, len(opts.scenarios), name)
            theta0 = opts.theta0 if name == "tilt" else 0.0
            x_cmd = opts.setpoint if name == "step" else 0.0
            psi_cmd = opts.turn if name == "turn" else 0.0
            cmds = ((COMMAND_AT, command_frame(x_cmd=x_cmd, psi_cmd=psi_cmd)),) \
                if (x_cmd or psi_cmd) else ()
            n_samples = int(math.floor(opts.t_end / ts + 1e-9)) + 1
            common = np.random.Generator(np.random.PCG64(opts.seed)).standard_normal(
                (n_samples, 6))
            common[0] = 0.0  # the arming sample reads the held robot (dithered)
            scen = FilScenario(theta0=theta0, t_end=opts.t_end, seed=opts.seed,
                               v_battery=opts.v_battery, common=common)
            with Board(exe, fw.image, int(robot.imu.address), work / f"run-{name}") as board:
                run = closed_loop(board, robot=robot, plant=plant, yaw_model=ym,
                                  sensors=sensors, chip=str(robot.imu.chip), ts=ts,
                                  symbols=syms, scenario=scen, commands=cmds)
            sim = simulate(cfg, plant, robot, SimOptions(
                theta0=theta0, setpoint=x_cmd, yaw_setpoint=psi_cmd, t_end=opts.t_end,
                seed=opts.seed, latency=latency - imu_delay, imu_delay=imu_delay, held=True),
                noise=common)
            bb = _trajectory(sim, plant)
            desc = {"tilt": f"recover from a {math.degrees(opts.theta0):g} deg tilt",
                    "step": f"position step of {opts.setpoint:g} m (x_cmd over the serial"
                            " port)",
                    "turn": f"turn by {math.degrees(opts.turn):g} deg (psi_cmd over the"
                            " serial port)"}[name]
            cyc, over, frames = _telemetry(run.uart)
            results.append(FilScenarioResult(
                name=name, description=desc, fil=run, balbot=bb,
                agreement=_agreement(run, bb), cycles_max=cyc, overruns=over, frames=frames))
    return FilVerifyResult(robot=robot.name, params_sha256=params.sha256, options=opts,
                           scenarios=tuple(results), chip=str(robot.imu.chip),
                           image_sha256=fw.sha256, flash=fw.flash, ram=fw.ram,
                           latency=latency, ts=ts)
