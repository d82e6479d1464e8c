"""The robot's model stage: the parameter file in, the composite bodies, the plant
parameters, the linearized model with the DC motor and its open-loop poles out
(:class:`ModelResult`, what ``balbot model`` shows).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ParameterError
from .bodies import RobotBodies, robot_bodies
from .params import ParamsFile
from .plant import LinearModel, PlantParams, linear_model, plant_params

if TYPE_CHECKING:  # heavy or unneeded at import time
    pass


@dataclass(frozen=True, eq=False)
class ModelResult:
    """The model stage's result; ``linear`` is linearized at the trim (``theta_trim``)."""

    params: ParamsFile
    bodies: RobotBodies
    plant: PlantParams
    linear: LinearModel

    @property
    def theta_trim(self) -> float:
        """The trim tilt [rad]: the body's true tilt at the equilibrium, 0 for a robot whose
        centre of mass is on the body z axis (:mod:`balbot_cli.robot.plant`)."""
        return self.plant.theta_trim

    @property
    def trim_specific_force(self) -> tuple[float, float]:
        """``(f_x, f_z)`` [m/s²] a body-axis accelerometer reads at rest at the trim."""
        return self.plant.trim_specific_force


def build_model(params: ParamsFile) -> ModelResult:
    """Composite body, plant constants and linear model of a validated parameter file."""
    try:
        bodies = robot_bodies(params.robot)
        plant = plant_params(params.robot, bodies)
        linear = linear_model(plant)
    except ParameterError as exc:  # model-level checks: name the file like schema errors
        if exc.source is not None:
            raise
        raise ParameterError(f"{params.source}: {exc}", key=exc.key,
                             source=params.source) from None
    return ModelResult(params=params, bodies=bodies, plant=plant, linear=linear)


def poles_list(poles: np.ndarray) -> list[list[float]]:
    """Complex poles as JSON ``[re, im]`` pairs (``-0.0`` normalized to ``0.0``)."""
    return [[float(p.real) + 0.0, float(p.imag) + 0.0] for p in np.asarray(poles, complex)]
