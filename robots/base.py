"""The plant interface and what every MuJoCo robot model shares: obstacles, collision bookkeeping.

(The three plants — :mod:`robots.uav`, :mod:`robots.car`, :mod:`robots.panda` — build on this module;
:mod:`robots.models` chooses one by name.  Nothing here imports a plant, so there is no import cycle.)

A *plant* (:class:`RobotModel`) wraps one ``mujoco.MjModel`` / ``MjData`` pair and exposes what the
closed-loop simulator needs, independent of the robot:

- ``state()`` — the vector handed to the controller (UAV ``[p(3), v(3)]``, car ``[x, y, θ, v]``,
  Panda ``[q(7), q̇(7)]``);
- ``apply(command)`` — physical actuator commands (UAV thrust force (3,) in N, car ``[drive force N, steering
  angle rad]``, Panda joint torques (7,) in N·m), clipped to the actuator limits;
- ``task_position()`` — the point compared with the reference position (UAV position, car ``(x, y)``,
  Panda tool-centre point);
- ``rates()`` — the velocities whose limits are checked (UAV per-axis velocity, car speed, Panda joint
  velocities), with ``velocity_limit`` and ``acceleration_limit`` of the same shape;
- ``collision_count()`` — contacts between the robot and the obstacles.

Obstacles are given as spheres (``center``, ``radius``) or boxes (``center``, ``half_extents``): any object
with those attributes (e.g. ``planning.Sphere`` / ``planning.Box``) or a mapping with those keys.  In 2-D
domains (the car) a 2-D centre is placed on the ground plane.  Robot geoms collide only with obstacle geoms
(``contype``/``conaffinity`` bits), so every MuJoCo contact is a robot–obstacle collision.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import mujoco
import numpy as np

from core.errors import ConfigurationError

__all__ = [
    "ObstacleShape",
    "RobotModel",
    "normalize_obstacles",
    "add_obstacles",
    "robot_geom",
    "ROBOT_BIT",
    "OBSTACLE_BIT",
]

ROBOT_BIT = 1
OBSTACLE_BIT = 2


@dataclass(frozen=True)
class ObstacleShape:
    """An obstacle as placed in a MuJoCo scene.

    Attributes
    ----------
    kind : {"sphere", "box"}
    center : ndarray, shape (3,)
    size : ndarray, shape (1,) for spheres (radius) or (3,) for boxes (half extents)
    """

    kind: str
    center: np.ndarray
    size: np.ndarray


def _get(obj, key):
    if isinstance(obj, Mapping):
        return obj.get(key)
    return getattr(obj, key, None)


def _vector3(value, name: str, ground_z: float) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size == 2:
        v = np.array([v[0], v[1], ground_z])
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ConfigurationError(f"obstacle {name} must have 2 or 3 finite numbers, got {value!r}")
    return v


def normalize_obstacles(
    obstacles: Iterable | None, *, ground_z: float = 0.0, planar_height: float = 1.0
) -> list[ObstacleShape]:
    """Turn sphere/box descriptions into :class:`ObstacleShape` objects.

    Parameters
    ----------
    obstacles : iterable
        Objects or mappings with ``center`` and ``radius`` (sphere) or ``center`` and ``half_extents`` (box).
    ground_z : float
        z used for 2-D centres.
    planar_height : float
        Half height given to boxes with 2-D half extents (a sphere with a 2-D centre is centred at
        ``ground_z``).

    Returns
    -------
    list of ObstacleShape

    Raises
    ------
    ConfigurationError
        On an obstacle that is neither a sphere nor a box, or with non-positive sizes.
    """
    shapes: list[ObstacleShape] = []
    for i, obs in enumerate(obstacles or ()):
        center = _get(obs, "center")
        if center is None:
            raise ConfigurationError(f"obstacle {i} has no center")
        radius = _get(obs, "radius")
        half = _get(obs, "half_extents")
        c = _vector3(center, f"{i} center", ground_z)
        if radius is not None:
            r = float(radius)
            if not np.isfinite(r) or r <= 0:
                raise ConfigurationError(f"obstacle {i}: radius must be positive, got {radius!r}")
            shapes.append(ObstacleShape("sphere", c, np.array([r])))
        elif half is not None:
            h = np.asarray(half, dtype=float).reshape(-1)
            if h.size == 2:
                h = np.array([h[0], h[1], planar_height])
            if h.shape != (3,) or not np.all(np.isfinite(h)) or np.any(h <= 0):
                raise ConfigurationError(f"obstacle {i}: half_extents must be 2 or 3 positive numbers")
            shapes.append(ObstacleShape("box", c, h))
        else:
            raise ConfigurationError(f"obstacle {i} is neither a sphere (radius) nor a box (half_extents)")
    return shapes


def add_obstacles(spec: mujoco.MjSpec, shapes: list[ObstacleShape]) -> list[str]:
    """Add static obstacle geoms to ``spec.worldbody``; returns their names."""
    names = []
    for i, shape in enumerate(shapes):
        name = f"obstacle_{i}"
        geom = spec.worldbody.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_SPHERE if shape.kind == "sphere" else mujoco.mjtGeom.mjGEOM_BOX,
            pos=shape.center.tolist(),
            size=(shape.size.tolist() + [0.0, 0.0])[:3] if shape.kind == "sphere" else shape.size.tolist(),
            rgba=[0.8, 0.2, 0.2, 0.6],
        )
        geom.contype = OBSTACLE_BIT
        geom.conaffinity = ROBOT_BIT
        names.append(name)
    return names


def robot_geom(geom) -> None:
    """Mark a geom as part of the robot (collides with obstacles only)."""
    geom.contype = ROBOT_BIT
    geom.conaffinity = OBSTACLE_BIT


class RobotModel:
    """Base class of the MuJoCo plants.  Subclasses build ``self.model`` and define the robot-specific parts.

    Attributes
    ----------
    name : str
    model : mujoco.MjModel
    data : mujoco.MjData
    task_dim : int
        Dimension of :meth:`task_position`.
    command_low, command_high : ndarray, shape (m,)
        Actuator limits of the physical command.
    velocity_limit, acceleration_limit : ndarray
        Limits for the quantities returned by :meth:`rates`.
    nominal_mass : float
        Mass (kg) the controller should assume (the model's mass before any mismatch scaling).
    default_control_rate : float
        Control rate (Hz) used when the options do not set one.
    goal_tolerance : float
        Default distance (m) within which the goal counts as reached.
    push_body : str
        Body on which push disturbances act.
    """

    name = "robot"
    task_dim = 3
    default_control_rate = 50.0
    goal_tolerance = 0.05
    push_body = ""

    def __init__(self, model: mujoco.MjModel, mass_scale: float = 1.0, actuator_limits: bool = True) -> None:
        if not (0.1 <= mass_scale <= 10.0):
            raise ConfigurationError(f"mass_scale must lie in [0.1, 10], got {mass_scale}")
        self.nominal_mass = float(np.sum(model.body_mass))
        if mass_scale != 1.0:
            model.body_mass[:] *= mass_scale
            model.body_inertia[:] *= mass_scale
        self.mass_scale = float(mass_scale)
        self.actuator_limits = bool(actuator_limits)
        self.model = model
        self.data = mujoco.MjData(model)
        if mass_scale != 1.0:
            mujoco.mj_setConst(model, self.data)  # recompute the constants derived from the masses
        self._push_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.push_body)
        if self._push_id < 0:
            raise ConfigurationError(f"{self.name}: push body {self.push_body!r} not found")
        self.command_low = np.full(model.nu, -np.inf)
        self.command_high = np.full(model.nu, np.inf)
        self.n_obstacles = int(np.sum(model.geom_contype == OBSTACLE_BIT))
        self._has_hook = type(self).before_step is not RobotModel.before_step

    # -- interface ---------------------------------------------------------------------------------------
    @property
    def timestep(self) -> float:
        """Physics time step (s)."""
        return float(self.model.opt.timestep)

    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return float(self.data.time)

    def reset(
        self, position: np.ndarray, velocity: np.ndarray | None = None, joints: np.ndarray | None = None
    ) -> None:
        """Place the robot at the reference's first sample, at rest unless a velocity is given."""
        raise NotImplementedError

    def state(self) -> np.ndarray:
        """Controller state vector."""
        raise NotImplementedError

    def task_position(self) -> np.ndarray:
        """Point compared with the reference position, shape (task_dim,)."""
        raise NotImplementedError

    def task_orientation(self) -> np.ndarray | None:
        """Orientation compared with a reference orientation, a quaternion ``[x, y, z, w]``; None (the default)
        for a robot judged on its position alone."""
        return None

    def rates(self) -> np.ndarray:
        """Velocities whose limits are checked (same shape as ``velocity_limit``)."""
        raise NotImplementedError

    def joints(self) -> np.ndarray | None:
        """Joint positions for arms, None otherwise."""
        return None

    def clip_command(self, command: np.ndarray) -> tuple[np.ndarray, bool]:
        """Clip a command to the actuator limits; returns the clipped command and whether it saturated."""
        command = np.asarray(command, dtype=float).reshape(-1)
        if command.shape != (self.model.nu,):
            raise ConfigurationError(
                f"{self.name}: command must have shape ({self.model.nu},): {command.shape}"
            )
        if not np.all(np.isfinite(command)):
            raise ConfigurationError(f"{self.name}: controller returned a non-finite command")
        clipped = np.clip(command, self.command_low, self.command_high)
        saturated = bool(np.any(np.abs(clipped - command) > self._saturation_tolerance()))
        return (clipped if self.actuator_limits else command), saturated

    def _saturation_tolerance(self) -> np.ndarray:
        """Excess over a limit that counts as saturation: 1e-4 of the actuator range (solver round-off)."""
        span = np.where(
            np.isfinite(self.command_high - self.command_low), self.command_high - self.command_low, 1.0
        )
        return 1e-4 * span

    def apply(self, command: np.ndarray) -> bool:
        """Write an actuator command (held until the next call); returns True when it saturated."""
        applied, saturated = self.clip_command(command)
        self.data.ctrl[:] = applied
        return saturated

    def before_step(self) -> None:
        """Hook run before every physics step (e.g. tyre forces)."""

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps (in one C call when there is no per-step hook)."""
        if not self._has_hook:
            mujoco.mj_step(self.model, self.data, nstep=n)
            return
        for _ in range(n):
            self.before_step()
            mujoco.mj_step(self.model, self.data)

    def push(self, force: np.ndarray | None) -> None:
        """Apply (or with None remove) an external force (3,) in N on :attr:`push_body`, in world axes."""
        self.data.xfrc_applied[self._push_id, :3] = 0.0 if force is None else np.asarray(force, dtype=float)

    def collision_count(self) -> int:
        """Number of active robot–obstacle contacts."""
        return int(self.data.ncon)
