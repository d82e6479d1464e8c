"""The logs of ``balbot identify``: the plain CSV read, checked and told apart.

A log is a CSV whose header names its columns ``name [unit]`` (counts have no unit), the
format ``balbot log`` writes (:data:`balbot_cli.firmware.telemetry.CSV_COLUMNS`) and the one
any other firmware can write: ``time [s]``, ``voltage_left [V]``, ``voltage_right [V]``,
``counts_left``, ``counts_right``; ``gyro_x``, ``gyro_y``, ``gyro_z`` [rad/s] and ``acc_x``,
``acc_y``, ``acc_z`` [m/s^2] on the sensor's own axes.  Other columns are ignored.

Every problem is an :class:`~balbot_cli.errors.OptionError` keyed by the log's name
(``run.csv: missing column 'counts_left' ...``), naming the column, the row or the time span.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass

import numpy as np

from ..errors import OptionError

__all__ = ["Log", "parse_log", "EXPERIMENTS", "REQUIRED", "UNITS", "MIN_DURATION", "detect",
           "check_experiment"]

#: the experiments of this slice (``balance`` is not built yet)
EXPERIMENTS = ("wheels-off", "pendulum")
#: the unit each known column must carry ("" for counts)
UNITS = {"time": "s", "voltage_left": "V", "voltage_right": "V", "counts_left": "",
         "counts_right": "", "gyro_x": "rad/s", "gyro_y": "rad/s", "gyro_z": "rad/s",
         "acc_x": "m/s^2", "acc_y": "m/s^2", "acc_z": "m/s^2", "v_bus": "V",
         "wheel_left": "rad", "wheel_right": "rad"}
#: the columns each experiment needs (the pendulum's gyro axis comes from ``[imu] axes``)
REQUIRED = {"wheels-off": ("time", "voltage_left", "voltage_right", "counts_left",
                           "counts_right"),
            "pendulum": ("time",)}
#: the shortest log each experiment accepts [s]
MIN_DURATION = {"wheels-off": 2.0, "pendulum": 3.0}
#: fewest samples a log must have
MIN_SAMPLES = 50
#: a time step this much larger than the median is a gap
GAP_FACTOR = 1.5


@dataclass(frozen=True, eq=False)
class Log:
    """One log: its name (for messages), the columns it has (SI arrays) and its time step."""

    name: str
    columns: dict[str, np.ndarray]
    dt: float

    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]

    @property
    def span(self) -> str:
        t = self.time
        return f"{t[0]:g}-{t[-1]:g} s"


def _header(name: str, cell: str) -> tuple[str, str]:
    cell = cell.strip()
    if "[" in cell:
        col, _, rest = cell.partition("[")
        if not rest.endswith("]"):
            raise OptionError(name, f"header {cell!r}: expected 'name [unit]'")
        return col.strip(), rest[:-1].strip()
    return cell, ""


def parse_log(name: str, text: str, needed: tuple[str, ...] = ("time",)) -> Log:
    """The columns ``needed`` (and every other known one that is filled) of a CSV log.

    Raises
    ------
    OptionError
        Keyed by ``name``: a missing column, a column in the wrong unit, an empty or
        non-numeric cell, time not increasing, a gap, a non-uniform time step.
    """
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise OptionError(name, "empty file: expected a CSV log with a header row"
                          " ('time [s]', ...)") from None
    index: dict[str, int] = {}
    for i, cell in enumerate(header):
        col, unit = _header(name, cell)
        if col in UNITS:
            if unit != UNITS[col]:
                want = f"[{UNITS[col]}]" if UNITS[col] else "no unit"
                got = f"[{unit}]" if unit else "no unit"
                raise OptionError(name, f"column {col!r} given in {got}, expected {want}"
                                  " (convert the log to SI units)")
            index[col] = i
    for col in needed:
        if col not in index:
            unit = f" [{UNITS[col]}]" if UNITS[col] else ""
            raise OptionError(name, f"missing column '{col}{unit}' (the header has: "
                              + ", ".join(h.strip() for h in header) + ")")
    rows = [r for r in reader if any(c.strip() for c in r)]
    if len(rows) < MIN_SAMPLES:
        raise OptionError(name, f"{len(rows)} samples: too short, a log needs at least"
                          f" {MIN_SAMPLES}")
    columns: dict[str, np.ndarray] = {}
    for col, i in index.items():
        cells = [r[i].strip() if i < len(r) else "" for r in rows]
        if col not in needed and not all(cells):
            continue  # an optional column left empty (e.g. v_bus not measured)
        values = np.empty(len(cells))
        for k, c in enumerate(cells):
            try:
                values[k] = float(c)
            except ValueError:
                raise OptionError(name, f"column '{col}', data row {k + 1}: "
                                  + (f"{c!r} is not a number" if c else "empty cell")) from None
            if not math.isfinite(values[k]):
                raise OptionError(name, f"column '{col}', data row {k + 1}: {c!r} is not"
                                  " finite")
        columns[col] = values
    t = columns["time"]
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        k = int(bad[0])
        raise OptionError(name, f"time does not increase at data row {k + 2}"
                          f" ({t[k]:g} s then {t[k + 1]:g} s)")
    dt = float(np.median(steps))
    gaps = np.flatnonzero(steps > GAP_FACTOR * dt)
    if gaps.size:
        k = int(gaps[0])
        raise OptionError(name, f"gap in time from {t[k]:g} s to {t[k + 1]:g} s (the time"
                          f" step is {dt:g} s): identify needs an unbroken log; cut it there")
    uneven = np.flatnonzero(np.abs(steps - dt) > 0.05 * dt)
    if uneven.size:
        k = int(uneven[0])
        raise OptionError(name, f"uneven time step from {t[k]:g} s to {t[k + 1]:g} s"
                          f" ({steps[k]:g} s, the median is {dt:g} s)")
    return Log(name=name, columns=columns, dt=dt)


def detect(log: Log) -> str:
    """The experiment a log points to: ``wheels-off`` when it has voltages and counts and a
    voltage moves, ``pendulum`` when it has a gyroscope and the motors are off."""
    c = log.columns
    volts = [c[k] for k in ("voltage_left", "voltage_right") if k in c]
    moving = any(float(np.max(np.abs(v))) > 0.05 for v in volts)
    if moving and set(c) & {"counts_left", "counts_right"}:
        return "wheels-off"
    if set(c) & {"gyro_x", "gyro_y", "gyro_z"}:
        return "pendulum"
    raise OptionError(log.name, "cannot tell the experiment from the columns (neither"
                      " voltages and counts nor a gyroscope): give --experiment")


def check_experiment(log: Log, experiment: str) -> None:
    """Refuse a log that lacks the columns of ``experiment`` or does not look like it."""
    c = log.columns
    for col in REQUIRED[experiment]:
        if col not in c:
            unit = f" [{UNITS[col]}]" if UNITS[col] else ""
            raise OptionError(log.name, f"missing column '{col}{unit}' (the {experiment}"
                              " experiment needs it)")
    span = log.time[-1] - log.time[0]
    if span < MIN_DURATION[experiment]:
        raise OptionError(log.name, f"too short: {span:g} s of data ({log.span}), the"
                          f" {experiment} experiment needs at least"
                          f" {MIN_DURATION[experiment]:g} s")
    if experiment == "wheels-off":
        for side in ("left", "right"):
            v = c[f"voltage_{side}"]
            if float(np.max(np.abs(v))) < 0.05:
                raise OptionError(log.name, f"voltage_{side} stays at zero over {log.span}:"
                                  " not a wheels-off run (a pendulum swing? give"
                                  " --experiment pendulum)")
            n = c[f"counts_{side}"]
            if float(np.ptp(n)) < 20:
                raise OptionError(log.name, f"counts_{side} hardly move over {log.span}"
                                  f" ({np.ptp(n):g} counts): the wheel did not turn (motor or"
                                  " encoder not connected?)")
    else:
        for side in ("left", "right"):
            vv = c.get(f"voltage_{side}")
            if vv is None:
                continue
            v = vv
            if float(np.max(np.abs(v))) > 0.05:
                k = int(np.flatnonzero(np.abs(v) > 0.05)[0])
                raise OptionError(log.name, f"voltage_{side} is {v[k]:g} V at"
                                  f" {log.time[k]:g} s: a pendulum swing runs with the motors"
                                  " off (a wheels-off run? give --experiment wheels-off)")
