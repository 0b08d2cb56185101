"""UAV plant: a thrust-limited rigid point mass in MuJoCo.

The vehicle is a 1.0 kg body on three slide joints (x, y, z) with gravity, light linear drag and one force
actuator per axis.  The command is the thrust force ``f`` (3,) in world axes; like a multirotor it can only
push upwards and its magnitude is limited,

    0 ≤ f_z ≤ f_max,    ‖f‖ ≤ f_max,    f_max = 2.5 m g ≈ 24.5 N (thrust-to-weight 2.5),

with priority to the vertical component when clipping.  Its collision shape is a sphere of radius
``body_radius`` (0.1 m by default: a small quadrotor).  The planning model is the double integrator
``p̈ = u``; the closed-loop glue maps ``u`` to ``f = m̂ (u + g e_z)`` with the *nominal* mass ``m̂``.

Stated limits: speed 5 m/s per axis, acceleration 12 m/s² per axis (the thrust allows ~22 m/s² horizontally).
"""

from __future__ import annotations

from collections.abc import Iterable

import mujoco
import numpy as np

from core.errors import ConfigurationError
from robots.base import RobotModel, add_obstacles, normalize_obstacles, robot_geom

__all__ = ["UAVModel", "UAV_MASS", "GRAVITY"]

UAV_MASS = 1.0
GRAVITY = 9.81


#: radius (m) of the default quadrotor's collision sphere (the planner keeps it as extra clearance)
BODY_RADIUS = 0.1


class UAVModel(RobotModel):
    """Thrust-limited point-mass UAV.

    Parameters
    ----------
    obstacles : iterable, optional
        Spheres/boxes placed in the scene.
    mass_scale : float
        Actual mass = ``mass_scale × 1.0 kg`` (model mismatch; :attr:`nominal_mass` stays 1.0 kg).
    actuator_limits : bool
        Clip the thrust to its limits.
    body_radius : float
        Radius (m) of the collision sphere.
    drag : float
        Linear drag coefficient (N·s/m) on each axis.
    timestep : float
        Physics step (s).
    """

    name = "uav"
    task_dim = 3
    default_control_rate = 50.0
    goal_tolerance = 0.1
    push_body = "uav"
    thrust_to_weight = 2.5

    def __init__(
        self,
        obstacles: Iterable | None = None,
        mass_scale: float = 1.0,
        actuator_limits: bool = True,
        *,
        body_radius: float = BODY_RADIUS,
        drag: float = 0.05,
        timestep: float = 0.002,
    ) -> None:
        if body_radius <= 0 or drag < 0 or timestep <= 0:
            raise ConfigurationError("body_radius and timestep must be positive and drag non-negative")
        self.body_radius = float(body_radius)
        spec = mujoco.MjSpec()
        spec.modelname = "uav"
        spec.option.timestep = timestep
        spec.option.gravity = [0.0, 0.0, -GRAVITY]
        body = spec.worldbody.add_body(name="uav", pos=[0.0, 0.0, 0.0])
        for axis, name in zip(np.eye(3), "xyz", strict=True):
            body.add_joint(
                name=f"p{name}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis.tolist(), damping=drag
            )
        geom = body.add_geom(
            name="uav_body",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[body_radius, 0, 0],
            mass=UAV_MASS,
            rgba=[0.2, 0.4, 0.9, 1.0],
        )
        robot_geom(geom)
        for name in "xyz":
            act = spec.add_actuator(name=f"f{name}", target=f"p{name}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.set_to_motor()
        add_obstacles(spec, normalize_obstacles(obstacles))
        super().__init__(spec.compile(), mass_scale=mass_scale, actuator_limits=actuator_limits)
        self.nominal_mass = UAV_MASS
        self.max_thrust = self.thrust_to_weight * UAV_MASS * GRAVITY
        self.command_low = np.array([-self.max_thrust, -self.max_thrust, 0.0])
        self.command_high = np.full(3, self.max_thrust)
        self.velocity_limit = np.full(3, 5.0)
        self.acceleration_limit = np.full(3, 12.0)

    def clip_command(self, command: np.ndarray) -> tuple[np.ndarray, bool]:
        """Clip to ``0 ≤ f_z ≤ f_max`` and ``‖f‖ ≤ f_max`` (vertical first); returns (force, saturated)."""
        f, _ = super().clip_command(command)  # shape/finiteness checks and the per-axis box
        raw = np.asarray(command, dtype=float).reshape(-1)
        fz = float(np.clip(raw[2], 0.0, self.max_thrust))
        horizontal = raw[:2]
        h_max = np.sqrt(max(self.max_thrust**2 - fz**2, 0.0))
        h_norm = float(np.linalg.norm(horizontal))
        if h_norm > h_max:
            horizontal = horizontal * (h_max / h_norm)
        clipped = np.array([horizontal[0], horizontal[1], fz])
        saturated = bool(np.any(np.abs(clipped - raw) > self._saturation_tolerance()))
        return (clipped if self.actuator_limits else raw), saturated

    def reset(
        self, position: np.ndarray, velocity: np.ndarray | None = None, joints: np.ndarray | None = None
    ) -> None:
        """Start at ``position`` (3,) with ``velocity`` (3,) (default at rest)."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = np.asarray(position, dtype=float).reshape(-1)[:3]
        if velocity is not None:
            self.data.qvel[:] = np.asarray(velocity, dtype=float).reshape(-1)[:3]
        mujoco.mj_forward(self.model, self.data)

    def state(self) -> np.ndarray:
        """``[p(3), v(3)]``."""
        return np.concatenate([self.data.qpos, self.data.qvel])

    def task_position(self) -> np.ndarray:
        """Position (3,)."""
        return self.data.qpos.copy()

    def rates(self) -> np.ndarray:
        """Per-axis velocity (3,)."""
        return self.data.qvel.copy()
