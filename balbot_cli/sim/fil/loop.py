"""The closed loop: the flashed firmware on simavr's ATmega32U4 against balbot's plant.

Per run of the chip (a *chunk*, at most ``chunk`` long, cut at every IMU output instant and,
once released, at every sample instant ``t0 + k Ts``):

1. before the chunk: the IMU's output registers hold the chip's latest sample, taken at its
   output data rate (as the firmware configured the emulated chip,
   :mod:`balbot_cli.sim.fil.chips`) from the plant ``[imu] filter_delay`` earlier
   (interpolated), through balbot's sensor model (:func:`balbot_cli.sim.simulate.measure`:
   specific force at the IMU, the mounting), plus the yaw rate in the body axes
   ``psi_dot (-sin theta, 0, cos theta)``, plus white noise of the file's density over
   its bandwidth (seeded), coded at the configured sensitivity; the encoders are told the
   count each wheel reaches at the chunk's end (``floor(N cpr / 2 pi (gamma -+ (w/2r) psi
   - theta))``, extrapolated linearly from the chunk's start), in Pololu's sense (positive
   forward: the harness's phase table); the battery divider's pin gets
   ``v_battery / [battery] divider``;
2. the chip runs to the chunk's end (cycle-accurate: the tick, the I2C transfers, the
   control step, the PWM registers);
3. the plant integrates over the chunk (RK4, the pitch model of
   :class:`balbot_cli.sim.simulate.PlantDynamics` with ``u = (u_l + u_r) / 2``; the yaw model
   ``J psi'' = -b psi' + k (u_r - u_l) / 2`` exactly) with each wheel's voltage the chunk's
   average duty fraction (sampled once per PWM period, the direction pin giving the sign:
   Pololu's Balboa32U4Motors, direction HIGH = reverse) times the battery voltage.

The robot is held (the plant frozen at the scenario's start: tilted by ``theta0`` at rest)
from power-up through the firmware's start-up, gyro calibration and arming, and released at
the sampling instant of the step in which the firmware starts balancing (``balbot_life``
becomes BALANCING; the tick's cycle is the harness's, the short stretch from that tick to the
moment it is seen is integrated again from the tick with the voltages it had).  Time 0 of
the result is that instant, and its samples are at ``k Ts`` after it, as
:func:`balbot_cli.sim.simulate.simulate` starts armed at ``t = 0``.

Library code: returns a :class:`FilRun` or raises; prints nothing.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ...errors import BalbotError
from ...firmware.telemetry import LIFE_STATES
from .board import F_CPU, Board
from .chips import chip_model

__all__ = ["LIFE", "FilScenario", "FilRun", "FilError", "closed_loop", "ADC_CHANNEL"]

#: balbot_life values of the sketch (Balance.ino, BALBOT_LIFE_*)
LIFE = LIFE_STATES
BALANCING = LIFE.index("balancing")
#: ADC channel of each Arduino analog pin on the 32U4 (the Leonardo variant's
#: analog_pin_to_channel_PGM table)
ADC_CHANNEL = {"A0": 7, "A1": 6, "A2": 5, "A3": 4, "A4": 1, "A5": 0, "A6": 8, "A7": 10,
               "A8": 11, "A9": 12, "A10": 13, "A11": 9}
FALL = math.radians(45.0)
#: the longest chip run while the robot is held [s]: the plant does not move, only the
#: IMU's output instants and the events need a cut
HELD_CHUNK = 1e-3


class FilError(BalbotError):
    """The firmware did not do what the loop needs (never balanced, crashed)."""


@dataclass(frozen=True)
class FilScenario:
    """One run.  ``theta0`` [rad]: the tilt the robot is held at and released from;
    ``t_end`` [s] after the release; ``boot_limit`` [s]: chip time allowed to reach
    BALANCING; ``v_battery`` [V] (None: the file's nominal); ``chunk`` [s]: the longest chip
    run between plant updates; ``release``: False keeps the robot held throughout
    (life-cycle tests); ``gyro_bias`` [rad/s] on the pitch axis.

    The IMU noise: ``seed`` draws white noise of the file's density at the chip's output
    rate (the robot as it is).  ``common`` (n, 6) standard normals instead give the noise
    *read at* sample ``k`` after the release (accelerometer x, y, z, gyro x, y, z in the
    sensor's axes, times the file's per-sample rms): the same numbers balbot's simulator
    draws for its sample ``k`` (:func:`~balbot_cli.sim.simulate.simulate`'s ``noise``), so
    that a comparison shows the firmware and not two noise realizations; the chip's outputs
    that no sample reads, and all of them before the release, then carry a dither of
    ``dither`` LSB rms (a real chip is never quieter, and the firmware refuses a reading
    that repeats ``BALBOT_STUCK_SAMPLES`` times)."""

    theta0: float = 0.0
    t_end: float = 3.0
    boot_limit: float = 6.0
    v_battery: float | None = None
    seed: int = 0
    common: np.ndarray | None = None
    dither: float = 0.3
    chunk: float = 500e-6
    release: bool = True
    gyro_bias: float = 0.0


@dataclass(frozen=True, eq=False)
class FilRun:
    """A firmware-in-the-loop run.

    ``t`` (n,) [s] after the release at ``k Ts``; ``theta`` [rad], ``position`` [m]
    (``r gamma``), ``psi`` [rad], ``u_l``, ``u_r`` [V] (the chunk before each sample);
    ``fell``; ``released_at`` [s] of chip time (None: never released); ``life``: the
    sketch's state changes ``(chip time [s], state name)``; ``imu_writes``: ``(register,
    value, chip time [s])`` the firmware wrote to the IMU; ``uart``: every byte USART1 sent;
    ``resets``; ``twi_transfers``, ``twi_cycles`` (the bus busy with the IMU, START to STOP);
    ``watched``: the last value of each watched RAM symbol."""

    t: np.ndarray
    theta: np.ndarray
    position: np.ndarray
    psi: np.ndarray
    u_l: np.ndarray
    u_r: np.ndarray
    fell: bool
    released_at: float | None
    life: tuple[tuple[float, str], ...]
    imu_writes: tuple[tuple[int, int, float], ...]
    uart: bytes
    resets: int
    twi_transfers: int
    watched: dict[str, int] = field(default_factory=dict)
    chip_time: float = 0.0
    twi_cycles: int = 0


def _yaw_step(a: float, b: float, psi: float, psi_dot: float, u: float, h: float
              ) -> tuple[float, float]:
    """Exact ``psi'' = a psi' + b u`` over ``h`` with ``u`` held."""
    if a == 0.0:
        return psi + h * psi_dot + 0.5 * b * u * h * h, psi_dot + b * u * h
    e = math.exp(a * h)
    f = (e - 1.0) / a
    return (psi + f * psi_dot + b * u * (f - h) / a, e * psi_dot + b * u * f)


class _Plant:
    """Pitch (RK4) and yaw (exact) of the robot, with a short history for the filter
    delay."""

    def __init__(self, dyn, yaw_ab: tuple[float, float], x0, psi0: float, keep: float):
        self.dyn = dyn
        self.ya, self.yb = yaw_ab
        self.x = tuple(float(v) for v in x0)
        self.psi, self.psi_dot = float(psi0), 0.0
        self.hist: deque = deque()
        self.keep = keep
        #: while held: ``profile(t) -> (theta, theta_dot)``, the hands moving the robot
        self.profile = None

    def record(self, t: float, u: float, held: bool = False) -> None:
        """The state at ``t`` with its accelerations under ``u`` (none while held)."""
        gdd, tdd = (0.0, 0.0) if held else self.dyn.accel(self.x[1], self.x[2], self.x[3], u,
                                                          self.x[0])
        self.hist.append((t, self.x, gdd, tdd, self.psi, self.psi_dot))
        while len(self.hist) > 2 and self.hist[1][0] < t - self.keep:
            self.hist.popleft()

    def at(self, t: float):
        """(x, gamma_ddot, theta_ddot, psi, psi_dot) at ``t`` (linear interpolation)."""
        h = self.hist
        if t <= h[0][0]:
            return h[0][1:]
        for i in range(len(h) - 1, 0, -1):
            t0, t1 = h[i - 1][0], h[i][0]
            if t0 <= t <= t1:
                w = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
                a, b = h[i - 1], h[i]
                x = tuple(p + w * (q - p) for p, q in zip(a[1], b[1], strict=True))
                return (x, *(p + w * (q - p) for p, q in zip(a[2:], b[2:], strict=True)))
        return h[-1][1:]

    def advance(self, u_l: float, u_r: float, h: float) -> None:
        if h <= 0:
            return
        u = 0.5 * (u_l + u_r)
        n = max(1, int(math.ceil(h / 125e-6)))
        self.x = self.dyn.rk4(self.x, u, h / n, n)
        self.psi, self.psi_dot = _yaw_step(self.ya, self.yb, self.psi, self.psi_dot,
                                           0.5 * (u_r - u_l), h)


def closed_loop(board: Board, *, robot, plant, yaw_model, sensors, chip: str, ts: float,
                symbols: dict[str, tuple[int, int]], scenario: FilScenario = FilScenario(),
                commands: tuple[tuple[float, bytes], ...] = (), events=(),
                watch: tuple[str, ...] = ()) -> FilRun:
    """Run ``scenario`` on ``board`` (a started :class:`~.board.Board` on the sketch's image)
    with the robot ``robot`` / ``plant`` / ``yaw_model`` and the sensor model ``sensors``
    (:func:`balbot_cli.sim.simulate.sensor_model`); ``ts`` [s] is the sketch's sample
    period, ``symbols`` its ELF's RAM symbols (:func:`balbot_cli.firmware.build.symbols`:
    ``balbot_life`` at least).  ``commands``: ``(chip time [s], bytes)`` into the sketch's
    serial port; ``events``: ``(chip time [s], callable(board, plant))`` that act on the
    board (:meth:`~.board.Board.imu_present`, :meth:`~.board.Board.drive_pin`,
    :meth:`~.board.Board.set_adc`) or, while the robot is held, set ``plant.profile``;
    ``watch``: more RAM symbols to report in :attr:`FilRun.watched`.  With
    ``scenario.release`` False the robot stays held until ``scenario.boot_limit``.  Module
    docstring for the model."""
    from ...robot.sensors import to_sensor
    from ..simulate import PlantDynamics, measure

    if "balbot_life" not in symbols:
        raise FilError("the sketch has no balbot_life symbol: not a balbot Balance.ino build")
    names = [s for s in ("balbot_life", "overruns", "step_cycles", *watch) if s in symbols]
    addrs: list[int] = []
    slots: dict[str, tuple[int, int]] = {}
    for sym in names:
        a, size = symbols[sym]
        slots[sym] = (len(addrs), size)
        addrs.extend(a + i for i in range(size))
    board.watch(addrs)

    def watched(rep) -> dict[str, int]:
        return {n: int.from_bytes(bytes(rep.watched[i:i + s]), "little")
                for n, (i, s) in slots.items()}

    model = chip_model(chip)
    board.set_registers(0x00, bytes(128))
    for reg, val in model.reset_registers().items():
        board.set_registers(reg, bytes([val]))
    battery = robot.battery
    v_bat = float(battery.voltage if scenario.v_battery is None else scenario.v_battery)
    sense = getattr(battery, "sense", None)
    divider = getattr(battery, "divider", None)
    adc = ADC_CHANNEL.get(str(sense)) if sense is not None else None
    if adc is not None and divider:
        board.set_adc(adc, 1000.0 * v_bat / float(divider))
    imu = robot.imu
    delay = float(imu.filter_delay or 0.0)
    dyn = PlantDynamics(plant)
    ya = float(yaw_model.A[1, 1]) if yaw_model is not None else 0.0
    yb = float(yaw_model.B[1, 0]) if yaw_model is not None else 0.0
    x0 = (0.0, float(scenario.theta0), 0.0, 0.0)
    pl = _Plant(dyn, (ya, yb), x0, 0.0, keep=delay + 0.05)
    rng = np.random.default_rng(scenario.seed)
    a_sig, g_sig = sensors.acc_sigma, sensors.gyro_sigma
    common = None if scenario.common is None else np.asarray(scenario.common, dtype=float)
    k_cnt, d_turn = sensors.counts_per_rad, sensors.track / (2.0 * sensors.r)

    def counts(x, psi):
        g, th = x[0], x[1]
        return (math.floor(k_cnt * ((g - d_turn * psi) - th)),
                math.floor(k_cnt * ((g + d_turn * psi) - th)))

    t = 0.0  # chip time [s]
    cycle = 0
    held = True
    released_at: float | None = None
    next_odr: float | None = None
    life = [(0.0, LIFE[0])]
    last_life = 0
    writes: list[tuple[int, int, float]] = []
    uart = bytearray()
    rows: list[tuple[float, ...]] = []
    recent: deque = deque(maxlen=64)  # (t0, t1, u_l, u_r) of the last chunks
    next_sample: float | None = None
    fell = False
    u_l = u_r = 0.0
    pending_events = sorted(events, key=lambda e: e[0])
    pending_cmds = sorted(commands, key=lambda c: c[0])
    rep = None
    pl.record(0.0, 0.0, True)
    limit = scenario.boot_limit
    while True:
        if held and t >= limit:
            break
        if released_at is not None and t >= released_at + scenario.t_end - 1e-12:
            break
        while pending_events and pending_events[0][0] <= t:
            pending_events.pop(0)[1](board, pl)
        if held and pl.profile is not None:
            th_h, thd_h = pl.profile(t)
            pl.x = (pl.x[0], float(th_h), 0.0, float(thd_h))
        while pending_cmds and pending_cmds[0][0] <= t + 1e-12:
            board.send_uart(pending_cmds.pop(0)[1])
        # the chunk's end: the next IMU output or sample instant, at most `chunk` ahead
        end = t + (scenario.chunk if not held else max(scenario.chunk, HELD_CHUNK))
        if next_odr is not None and next_odr < end:
            end = next_odr
        if next_sample is not None and next_sample < end:
            end = next_sample
        end_cycle = max(cycle + 1, int(round(end * F_CPU)))
        end = end_cycle / F_CPU
        xe = pl.x
        if not held:
            xd = pl.x
            xe = (xd[0] + (end - t) * xd[2], xd[1] + (end - t) * xd[3], xd[2], xd[3])
        board.set_encoders(*counts(xe, pl.psi + (0.0 if held else (end - t) * pl.psi_dot)))
        rep = board.run_until(end_cycle)
        writes.extend((r, v, c / F_CPU) for r, v, c in rep.imu_writes)
        uart += rep.uart
        was_ready = model.ready
        for r, v, _ in rep.imu_writes:
            model.write(r, v)
        if model.ready and (not was_ready or next_odr is None):
            next_odr = end + 1.0 / model.rate
        elif not model.ready:
            next_odr = None
        if rep.state in ("crashed", "done"):
            raise FilError(f"the firmware stopped in simavr ({rep.state}) at"
                           f" {end:.4f} s")
        duty_l, duty_r = rep.duty_left, rep.duty_right
        u_l, u_r = duty_l * v_bat, duty_r * v_bat
        if not held:
            pl.advance(u_l, u_r, end - t)
        recent.append((t, end, u_l, u_r))
        t, cycle = end, end_cycle
        pl.record(t, 0.5 * (u_l + u_r), held)
        w = watched(rep)
        state = w.get("balbot_life", 0)
        if state != last_life:
            life.append((t, LIFE[state] if state < len(LIFE) else str(state)))
            last_life = state
        if held and scenario.release and state == BALANCING:
            # released at the tick of the step that armed: integrate again from there
            t_k = rep.last_tick / F_CPU
            held = False
            released_at = t_k
            pl.x, pl.psi, pl.psi_dot = x0, 0.0, 0.0
            for c0, c1, ul, ur in recent:
                if c1 > t_k:
                    pl.advance(ul, ur, c1 - max(c0, t_k))
            next_sample = t_k
            while next_sample <= t + 1e-12:
                rows.append((next_sample - t_k, *pl.x, pl.psi, u_l, u_r))
                next_sample += ts
        elif (next_sample is not None and released_at is not None
              and abs(t - next_sample) * F_CPU < 0.5):
            rows.append((t - released_at, *pl.x, pl.psi, u_l, u_r))
            next_sample += ts
        if next_odr is not None and t >= next_odr - 0.5 / F_CPU:
            if model.ready:
                x, gdd, tdd, psi, psi_dot = pl.at(t - delay)
                m = measure(sensors, x, gdd, tdd, t, None, psi=psi)
                th = x[1]
                gyro_b = (-math.sin(th) * psi_dot, x[3] + scenario.gyro_bias,
                          math.cos(th) * psi_dot)
                gyro = to_sensor(sensors.mounting, gyro_b)
                acc = m.acc
                z: np.ndarray
                if common is None:
                    z = rng.standard_normal(6)
                    sa, sg = a_sig, g_sig
                else:
                    # the sample that reads this output: the first tick after it
                    k = -1 if released_at is None else math.ceil((t - released_at) / ts
                                                                 - 1e-9)
                    if released_at is not None and 0 <= k < len(common) and (
                            k > 0 or t <= released_at):
                        z, sa, sg = common[k], a_sig, g_sig
                    else:
                        z = rng.standard_normal(6)
                        sa, sg = scenario.dither * model.acc_lsb, scenario.dither * model.gyro_lsb
                acc = tuple(a + sa * e for a, e in zip(acc, z[:3], strict=True))
                gyro = tuple(g + sg * e for g, e in zip(gyro, z[3:], strict=True))
                board.set_registers(model.data_reg, model.block(acc, gyro))
                next_odr += 1.0 / model.rate
        if not held and abs(pl.x[1]) > FALL:
            fell = True
            break
    arr = np.array(rows, dtype=float).reshape(-1, 8)
    w = watched(rep) if rep is not None else {}
    return FilRun(t=arr[:, 0], theta=arr[:, 2], position=plant.r * arr[:, 1], psi=arr[:, 5],
                  u_l=arr[:, 6], u_r=arr[:, 7], fell=fell, released_at=released_at,
                  life=tuple(life), imu_writes=tuple(writes), uart=bytes(uart),
                  resets=rep.resets if rep else 0,
                  twi_transfers=rep.twi_transfers if rep else 0, watched=w, chip_time=t,
                  twi_cycles=rep.twi_cycles if rep else 0)
