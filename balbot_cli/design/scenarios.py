"""The reference scenarios, defined once: every command that runs a scenario uses these.

``simulate`` (its defaults and ``--scenario``), ``report``, ``robust``, ``compare``,
``verify``, ``sweep`` and the ready-to-flash verdict (:mod:`balbot_cli.design.readiness`) take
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
(:class:`balbot_cli.firmware.controller.FirmwareConfig`, numbers from ``[setpoints]``): a position
command is followed at ``speed`` (the set-point moves ``speed * Ts`` per sample from the
sample the firmware looks at it, :data:`POSITION_SLOT`), a heading command at ``yaw_rate``.

Imports nothing heavy (the CLI's help reads the names).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Scenario", "REFERENCE", "SCENARIO_NAMES", "TILT", "STEP", "DISTURBANCE",
           "DISTURBANCE_AT", "TURN", "T_END", "scenario", "ramp", "ramp_at", "POSITION_SLOT"]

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

    @property
    def key(self) -> str:
        """The report's name for :attr:`name`."""
        return self.name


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


#: The sample at which the firmware takes a position command given before sample 0: it
#: looks at one command per sample, in turn v_cmd, x_cmd, yaw_rate_cmd, psi_cmd
#: (:class:`balbot_cli.firmware.controller.Controller`), so x_cmd at sample 1.
POSITION_SLOT = 1


def ramp_at(k: int, target: float, rate: float, ts: float) -> float:
    """The firmware's ramped position set-point at sample ``k`` for a command ``target``
    given before sample 0: taken at :data:`POSITION_SLOT` and moved ``rate ts`` that sample
    and every one after, ``r[k] = sign(target) min(|target|, (k - POSITION_SLOT + 1) rate
    ts)``, 0 before; ``rate`` infinite: the raw step, ``target`` from sample 0."""
    if not math.isfinite(rate):
        return float(target)
    moves = k - POSITION_SLOT + 1
    if moves <= 0:
        return 0.0
    return math.copysign(min(abs(float(target)), moves * rate * ts), target)


def ramp(target: float, rate: float, ts: float, samples: int) -> list[float]:
    """:func:`ramp_at` for samples ``0 .. samples - 1``."""
    return [ramp_at(k, target, rate, ts) for k in range(samples)]
