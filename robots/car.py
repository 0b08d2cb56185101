"""Car plant: a planar car in MuJoCo with a drive actuator and a steering actuator.

The chassis (a box, 1500 kg) moves on three planar joints (slide x, slide y, hinge yaw θ) whose origin is the
rear-axle centre.  A front-wheel body carries a steering hinge δ.  Actuators:

- ``drive``: a force along the chassis x axis (N), limited to ``m a_max`` (a_max = 4 m/s²);
- ``steer``: a position servo on the steering hinge (limited to ±0.5 rad; critically damped, ~15 ms).

Tyres are modelled as stiff no-slip constraints applied every physics step (explicit, stable for
``c Δt < 2``): at each axle a lateral force ``−c m v_lat`` across the chassis, cancelling the velocity across
the wheel (front wheel turned by δ).  The chassis' centre of mass sits on the rear axle, so the drive force
alone sets ``v̇``; in the stiff limit the motion is the kinematic bicycle of the MPC,

    ẋ = v cos θ,   ẏ = v sin θ,   θ̇ = v tan(δ) / L,   v̇ = a,

with state ``[x, y, θ, v]`` and command ``[a, δ]``; the closed-loop glue converts ``a`` into a drive force
with the *nominal* mass.  Stated limits: speed 15 m/s, acceleration 4 m/s².  Obstacles with 2-D centres sit
on the ground plane; the chassis collision box has ``half_extents`` (default 2.1 × 0.9 × 0.7 m) around a
centre half a wheelbase ahead of the rear axle.
"""

from __future__ import annotations

from collections.abc import Iterable

import mujoco
import numpy as np

from core.errors import ConfigurationError
from robots.base import RobotModel, add_obstacles, normalize_obstacles, robot_geom

__all__ = ["CarModel", "CAR_MASS"]

CAR_MASS = 1500.0


class CarModel(RobotModel):
    """Planar car consistent with the kinematic bicycle.

    Parameters
    ----------
    obstacles : iterable, optional
        Spheres/boxes (2-D or 3-D centres).
    mass_scale : float
        Model mismatch factor on the masses (nominal 1500 kg).
    actuator_limits : bool
        Clip commands to the actuator limits.
    wheelbase : float
        L (m).
    half_extents : sequence of 3 floats
        Collision box of the chassis (m).
    max_steer : float
        Steering limit (rad).
    max_accel : float
        Drive acceleration limit at nominal mass (m/s²).
    timestep : float
        Physics step (s).
    """

    name = "car"
    task_dim = 2
    default_control_rate = 20.0
    goal_tolerance = 0.5
    push_body = "car"

    def __init__(
        self,
        obstacles: Iterable | None = None,
        mass_scale: float = 1.0,
        actuator_limits: bool = True,
        *,
        wheelbase: float = 2.7,
        half_extents=(2.1, 0.9, 0.7),
        max_steer: float = 0.5,
        max_accel: float = 4.0,
        timestep: float = 0.002,
    ) -> None:
        if wheelbase <= 0 or max_steer <= 0 or max_accel <= 0 or timestep <= 0:
            raise ConfigurationError("wheelbase, max_steer, max_accel and timestep must be positive")
        self.wheelbase = float(wheelbase)
        self.max_steer = float(max_steer)
        self.max_accel = float(max_accel)
        self.lateral_gain = 300.0  # 1/s: no-slip stiffness (c Δt = 0.6 < 2: stable explicit damping)
        half = np.asarray(half_extents, dtype=float)
        spec = mujoco.MjSpec()
        spec.modelname = "car"
        spec.compiler.degree = False
        spec.option.timestep = timestep
        spec.option.gravity = [0.0, 0.0, -9.81]
        car = spec.worldbody.add_body(name="car", pos=[0.0, 0.0, 0.0])
        # Centre of mass on the rear axle: the rear-axle point then obeys m a = F exactly (see module notes).
        chassis_mass = CAR_MASS - 5.0
        car.explicitinertial = True
        car.mass = chassis_mass
        car.ipos = [0.0, 0.0, 0.0]
        izz = chassis_mass * ((2 * half[0]) ** 2 + (2 * half[1]) ** 2) / 12.0
        car.inertia = [0.5 * izz, izz, izz]
        car.add_joint(name="x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
        car.add_joint(name="y", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0])
        car.add_joint(name="yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
        geom = car.add_geom(
            name="chassis",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=half.tolist(),
            pos=[0.5 * wheelbase, 0.0, half[2]],
            rgba=[0.9, 0.7, 0.1, 1],
        )
        robot_geom(geom)
        car.add_site(name="rear_axle", pos=[0.0, 0.0, 0.0])
        wheel = car.add_body(name="front_wheel", pos=[wheelbase, 0.0, 0.0])
        wheel.add_joint(
            name="steer",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[-max_steer, max_steer],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        )
        # The wheel is kept out of collisions (contype 0): the chassis box covers it.
        wheel.add_geom(
            name="wheel",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.35, 0.1, 0.35],
            pos=[0, 0, 0.35],
            mass=5.0,
            contype=0,
            conaffinity=0,
            rgba=[0.1, 0.1, 0.1, 1],
        )
        drive = spec.add_actuator(name="drive", target="rear_axle", trntype=mujoco.mjtTrn.mjTRN_SITE)
        drive.set_to_motor()
        drive.gear = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        steer = spec.add_actuator(name="steer", target="steer", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        steer.set_to_position(kp=1000.0, dampratio=1.0)
        add_obstacles(spec, normalize_obstacles(obstacles, ground_z=0.5, planar_height=1.0))
        super().__init__(spec.compile(), mass_scale=mass_scale, actuator_limits=actuator_limits)
        self.nominal_mass = CAR_MASS
        self.command_low = np.array([-CAR_MASS * max_accel, -max_steer])
        self.command_high = np.array([CAR_MASS * max_accel, max_steer])
        self.velocity_limit = np.array([15.0])
        self.acceleration_limit = np.array([max_accel])
        self._car_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "car")
        self._mass = float(self.model.body_subtreemass[self._car_id])

    # -- kinematic-bicycle quantities ---------------------------------------------------------------------
    def speed(self) -> float:
        """Longitudinal speed v (m/s) of the rear axle."""
        theta = self.data.qpos[2]
        return float(np.cos(theta) * self.data.qvel[0] + np.sin(theta) * self.data.qvel[1])

    def steering_angle(self) -> float:
        """Actual steering angle δ (rad)."""
        return float(self.data.qpos[3])

    def before_step(self) -> None:
        """No-slip tyres: lateral forces at both axles cancel the velocity across each wheel.

        Rear axle (origin, wheel along θ) and front axle (``L`` ahead, wheel along θ + δ): a damping force
        ``−c m v_lat`` across each wheel, keeping only its component across the chassis.  With the centre of
        mass on the rear axle the longitudinal motion is then exactly ``m v̇ = F_drive`` and, in the stiff
        limit, the yaw rate ``v tan(δ)/L``: the kinematic bicycle.
        """
        theta, delta = self.data.qpos[2], self.data.qpos[3]
        vx, vy, omega = self.data.qvel[0], self.data.qvel[1], self.data.qvel[2]
        c, s = np.cos(theta), np.sin(theta)
        gain = self.lateral_gain * 0.5 * self._mass
        n_r = np.array([-s, c])
        f_r = -gain * (n_r @ [vx, vy]) * n_r
        r_f = self.wheelbase * np.array([c, s])
        v_f = np.array([vx - omega * r_f[1], vy + omega * r_f[0]])
        n_f = np.array([-np.sin(theta + delta), np.cos(theta + delta)])
        # Only the part across the chassis acts (tyre drag along the heading would break v̇ = a).
        f_f = -gain * (n_f @ v_f) * (n_f @ n_r) * n_r
        self.data.qfrc_applied[0] = f_r[0] + f_f[0]
        self.data.qfrc_applied[1] = f_r[1] + f_f[1]
        self.data.qfrc_applied[2] = r_f[0] * f_f[1] - r_f[1] * f_f[0]

    def reset(
        self, position: np.ndarray, velocity: np.ndarray | None = None, joints: np.ndarray | None = None
    ) -> None:
        """Start at ``position`` = (x, y) or (x, y, θ); heading from ``velocity`` when θ is not given."""
        mujoco.mj_resetData(self.model, self.data)
        p = np.asarray(position, dtype=float).reshape(-1)
        theta = float(p[2]) if p.size >= 3 else 0.0
        speed = 0.0
        if velocity is not None:
            v = np.asarray(velocity, dtype=float).reshape(-1)
            if p.size < 3 and np.linalg.norm(v[:2]) > 1e-9:
                theta = float(np.arctan2(v[1], v[0]))
            speed = float(np.cos(theta) * v[0] + np.sin(theta) * v[1])
        self.data.qpos[:3] = [p[0], p[1], theta]
        self.data.qvel[:2] = [speed * np.cos(theta), speed * np.sin(theta)]
        mujoco.mj_forward(self.model, self.data)

    def set_heading(self, theta: float) -> None:
        """Set the heading (used when the reference's initial heading comes from its direction of travel)."""
        v = self.speed()
        self.data.qpos[2] = theta
        self.data.qvel[:2] = [v * np.cos(theta), v * np.sin(theta)]
        mujoco.mj_forward(self.model, self.data)

    def state(self) -> np.ndarray:
        """``[x, y, θ, v]``."""
        return np.array([self.data.qpos[0], self.data.qpos[1], self.data.qpos[2], self.speed()])

    def task_position(self) -> np.ndarray:
        """Rear-axle position (x, y)."""
        return self.data.qpos[:2].copy()

    def rates(self) -> np.ndarray:
        """Speed (1,)."""
        return np.array([self.speed()])
