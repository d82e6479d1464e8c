"""The reference scenarios, defined once: every command that runs a scenario uses these.

``simulate`` (its defaults and ``--scenario``), ``report``, ``robust``, ``compare``,
``verify``, ``sweep`` and the ready-to-flash verdict (:mod:`balbot_cli.readiness`) take
their sizes from here, so one robot gets one set of numbers on one page.

=================  =======================================================================
name               what
=================  =======================================================================
``tilt``           recovery from 5 deg at rest, upright set-point
``step``           0.1 m position step from upright, ramped at ``[setpoints] speed``
``disturbance``    1 V added to the motor voltage from 1 s on, upright, no step
``turn``           90 deg turn in place (heading ramped at ``[setpoints] yaw_rate``)
=================  =======================================================================

Each runs ``T_END`` = 10 s.  The set-point ramps are the firmware's
(:class:`balbot_cli.controller.FirmwareConfig`, numbers from ``[setpoints]``): a position
command is followed at ``speed`` (the set-point moves ``speed * Ts`` per sample, the first
move at the command's own sample), a heading command at ``yaw_rate``.

Imports nothing heavy (the CLI's help reads the names).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Scenario", "REFERENCE", "SCENARIO_NAMES", "TILT", "STEP", "DISTURBANCE",
           "DISTURBANCE_AT", "TURN", "T_END", "scenario", "ramp"]

#: Initial tilt of the tilt recovery [rad].
TILT = math.radians(5.0)
#: Position step [m].
STEP = 0.1
#: Voltage disturbance [V] ...
DISTURBANCE = 1.0
#: ... from this time on [s].
DISTURBANCE_AT = 1.0
#: Heading step of the turn [rad].
TURN = math.radians(90.0)
#: Length of every reference scenario [s].
T_END = 10.0


@dataclass(frozen=True)
class Scenario:
    """One reference scenario (SI): initial tilt, commands and disturbance."""

    name: str
    title: str
    theta0: float = 0.0
    setpoint: float = 0.0
    disturbance: float = 0.0
    disturbance_at: float = 0.0
    yaw_setpoint: float = 0.0
    t_end: float = T_END


REFERENCE: tuple[Scenario, ...] = (
    Scenario("tilt", "5 deg tilt recovery", theta0=TILT),
    Scenario("step", "0.1 m position step (ramped)", setpoint=STEP),
    Scenario("disturbance", "1 V voltage disturbance from 1 s", disturbance=DISTURBANCE,
             disturbance_at=DISTURBANCE_AT),
    Scenario("turn", "90 deg turn in place (ramped)", yaw_setpoint=TURN),
)
SCENARIO_NAMES: tuple[str, ...] = tuple(s.name for s in REFERENCE)


def scenario(name: str) -> Scenario:
    """The reference scenario ``name`` (``KeyError`` naming the known ones otherwise)."""
    for s in REFERENCE:
        if s.name == name:
            return s
    raise KeyError(f"I don't know the scenario {name!r}; I know: {', '.join(SCENARIO_NAMES)}")


def ramp(target: float, rate: float, ts: float, samples: int) -> list[float]:
    """The firmware's ramped set-point for a command ``target`` given at sample 0:
    ``r[k] = sign(target) min(|target|, (k + 1) rate ts)`` (``rate`` infinite: a step)."""
    if not math.isfinite(rate):
        return [float(target)] * samples
    step = rate * ts
    mag = abs(float(target))
    sign = math.copysign(1.0, target)
    return [sign * min(mag, (k + 1) * step) for k in range(samples)]
