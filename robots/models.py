"""Robot plants by name: :func:`make_robot` (``"uav"``, ``"car"``, ``"panda"``).

The plant interface :class:`RobotModel` and the obstacle helpers live in :mod:`robots.base` (re-exported here);
the plants import only that module, and this one imports the plants: the imports point one way.
"""

from __future__ import annotations

from collections.abc import Iterable

from core.errors import ConfigurationError
from robots.base import (
    OBSTACLE_BIT,
    ROBOT_BIT,
    ObstacleShape,
    RobotModel,
    add_obstacles,
    normalize_obstacles,
    robot_geom,
)
from robots.car import CarModel
from robots.panda import PandaModel
from robots.uav import UAVModel

__all__ = [
    "ObstacleShape",
    "RobotModel",
    "normalize_obstacles",
    "add_obstacles",
    "robot_geom",
    "make_robot",
    "ROBOT_BIT",
    "OBSTACLE_BIT",
]


def make_robot(
    name: str, *, obstacles: Iterable | None = None, mass_scale: float = 1.0, actuator_limits: bool = True
) -> RobotModel:
    """Build a plant by name.

    Parameters
    ----------
    name : {"uav", "car", "panda"}
    obstacles : iterable, optional
        Spheres and boxes (see :func:`normalize_obstacles`).
    mass_scale : float
        Model mismatch: every body's mass and inertia is multiplied by this factor (controllers keep using
        :attr:`RobotModel.nominal_mass` / the nominal Pinocchio model).
    actuator_limits : bool
        Clip commands to the actuator limits (saturation is counted either way).

    Returns
    -------
    RobotModel
    """
    classes = {"uav": UAVModel, "car": CarModel, "panda": PandaModel}
    key = str(name).lower()
    if key not in classes:
        raise ConfigurationError(f"unknown robot {name!r}; choose one of {sorted(classes)}")
    return classes[key](obstacles=obstacles, mass_scale=mass_scale, actuator_limits=actuator_limits)
