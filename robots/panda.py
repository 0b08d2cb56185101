"""Franka Panda in MuJoCo, built with ``MjSpec`` from Pinocchio's kinematic tree, and its joint controllers.

The MuJoCo model is generated from the reduced Pinocchio model of :mod:`robots.kinematics` (fingers locked):
one body per joint with the joint placement, the link inertia (mass, centre of mass, full inertia tensor) and
a hinge about z with the URDF's position limits; the tool-centre point is a site at ``panda_hand_tcp``.  No
damping, armature or friction is added, so the kinematics *and* dynamics agree with Pinocchio (mass matrix
``M(q)`` and bias forces ``h(q, q̇)`` to ~1e-12; tested).  Collision shapes are the spheres and cylinders of
example-robot-data's ``panda_collision.urdf``; they collide with obstacles only.  Actuators are seven torque
motors limited to the URDF effort limits (87 N·m for joints 1–4, 12 N·m for 5–7).

Controllers (robot-specific, so they live here): :class:`JointTrackingController` with
``mode="computed_torque"`` — ``τ = M(q)(q̈_r + K_p e + K_d ė) + h(q, q̇)`` — or ``mode="pd_gravity"`` —
``τ = K_p e + K_d ė + g(q)`` — both evaluated on the *nominal* Pinocchio model, so a mass mismatch in the
plant shows up as tracking error.
"""

from __future__ import annotations

from collections.abc import Iterable

import mujoco
import numpy as np
import pinocchio as pin

from core.errors import ConfigurationError
from robots.base import RobotModel, add_obstacles, normalize_obstacles, robot_geom
from robots.joint_spline import JointSpline
from robots.kinematics import ArmKinematics, arm_model

__all__ = ["PandaModel", "JointTrackingController", "build_panda_spec"]


def _quat_wxyz(R: np.ndarray) -> list[float]:
    x, y, z, w = pin.Quaternion(np.asarray(R)).coeffs()
    return [float(w), float(x), float(y), float(z)]


def build_panda_spec(obstacles: Iterable | None = None, timestep: float = 0.001) -> mujoco.MjSpec:
    """MjSpec of the Panda (7 hinges, capsule-like collision shapes, torque motors) plus obstacles.

    Parameters
    ----------
    obstacles : iterable, optional
        Spheres/boxes in the world frame (the robot base is at the origin).
    timestep : float
        Physics step (s).

    Returns
    -------
    mujoco.MjSpec
    """
    model, _ = arm_model("panda")
    collision_model, geometry = arm_model("panda", collision=True)
    if geometry is None or collision_model.njoints != model.njoints:
        raise ConfigurationError("panda collision model does not match the kinematic model")
    spec = mujoco.MjSpec()
    spec.modelname = "panda"
    spec.compiler.degree = False
    spec.option.timestep = timestep
    spec.option.gravity = [0.0, 0.0, -9.81]
    bodies = {0: spec.worldbody}
    for j in range(1, model.njoints):
        placement = model.jointPlacements[j]
        inertia = model.inertias[j]
        parent = bodies[model.parents[j]]
        body = parent.add_body(
            name=model.names[j].replace("joint", "link"),
            pos=placement.translation.tolist(),
            quat=_quat_wxyz(placement.rotation),
        )
        body.explicitinertial = True
        body.mass = float(inertia.mass)
        body.ipos = np.asarray(inertia.lever).tolist()
        I = np.asarray(inertia.inertia)
        body.fullinertia = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
        idx = model.joints[j].idx_q
        body.add_joint(
            name=model.names[j],
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[float(model.lowerPositionLimit[idx]), float(model.upperPositionLimit[idx])],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        )
        bodies[j] = body
    tcp = model.frames[model.getFrameId("panda_hand_tcp")]
    bodies[tcp.parentJoint].add_site(
        name="tcp", pos=tcp.placement.translation.tolist(), quat=_quat_wxyz(tcp.placement.rotation)
    )
    for obj in geometry.geometryObjects:
        shape = obj.geometry
        kind = type(shape).__name__
        if kind == "Sphere":
            gtype, size = mujoco.mjtGeom.mjGEOM_SPHERE, [shape.radius, 0.0, 0.0]
        elif kind == "Cylinder":
            gtype, size = mujoco.mjtGeom.mjGEOM_CYLINDER, [shape.radius, shape.halfLength, 0.0]
        else:
            raise ConfigurationError(f"unsupported collision shape {kind} in {obj.name}")
        geom = bodies[obj.parentJoint].add_geom(
            name=obj.name,
            type=gtype,
            size=size,
            pos=obj.placement.translation.tolist(),
            quat=_quat_wxyz(obj.placement.rotation),
            rgba=[0.9, 0.9, 0.95, 1.0],
            mass=0.0,
        )
        robot_geom(geom)
    for j in range(1, model.njoints):
        act = spec.add_actuator(name=f"tau{j}", target=model.names[j], trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        limit = float(model.effortLimit[model.joints[j].idx_v])
        act.ctrlrange = [-limit, limit]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    add_obstacles(spec, normalize_obstacles(obstacles))
    return spec


class PandaModel(RobotModel):
    """MuJoCo Panda plant (state ``[q(7), q̇(7)]``, command joint torques (7,)).

    Parameters
    ----------
    obstacles : iterable, optional
        Spheres/boxes in the world frame.
    mass_scale : float
        Model mismatch factor on all link masses and inertias.
    actuator_limits : bool
        Clip torques to the effort limits.
    timestep : float
        Physics step (s).
    """

    name = "panda"
    task_dim = 3
    default_control_rate = 200.0
    goal_tolerance = 0.01
    push_body = "panda_link7"

    def __init__(
        self,
        obstacles: Iterable | None = None,
        mass_scale: float = 1.0,
        actuator_limits: bool = True,
        *,
        timestep: float = 0.001,
    ) -> None:
        super().__init__(
            build_panda_spec(obstacles, timestep).compile(),
            mass_scale=mass_scale,
            actuator_limits=actuator_limits,
        )
        self.kinematics = ArmKinematics.panda()
        self.command_low = -self.kinematics.effort_limit.copy()
        self.command_high = self.kinematics.effort_limit.copy()
        self.velocity_limit = self.kinematics.velocity_limit.copy()
        self.acceleration_limit = self.kinematics.acceleration_limit.copy()
        self._tcp = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        # With all links scaled, the model mass matters only as a mismatch indicator.
        self.nominal_mass = float(
            sum(self.kinematics.model.inertias[j].mass for j in range(1, self.kinematics.model.njoints))
        )

    def reset(
        self, position: np.ndarray, velocity: np.ndarray | None = None, joints: np.ndarray | None = None
    ) -> None:
        """Start at ``joints`` (7,) when given, else at an IK solution of the tool ``position`` (3,); at rest.

        Raises
        ------
        ConfigurationError
            If no joints are given and the position is out of reach.
        """
        mujoco.mj_resetData(self.model, self.data)
        if joints is None:
            res = self.kinematics.ik(np.asarray(position, dtype=float)[:3])
            if not res.success:
                raise ConfigurationError(
                    f"panda start position is out of reach (misses by {res.position_error * 1000:.1f} mm)"
                )
            joints = res.q
        self.data.qpos[:] = np.asarray(joints, dtype=float).reshape(-1)[:7]
        mujoco.mj_forward(self.model, self.data)

    def state(self) -> np.ndarray:
        """``[q(7), q̇(7)]``."""
        return np.concatenate([self.data.qpos, self.data.qvel])

    def task_position(self) -> np.ndarray:
        """Tool-centre point in the world (3,)."""
        return self.data.site_xpos[self._tcp].copy()

    def task_orientation(self) -> np.ndarray:
        """Orientation of the tool-centre frame in the world, quaternion ``[x, y, z, w]``."""
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, self.data.site_xmat[self._tcp])  # w x y z
        return np.array([q[1], q[2], q[3], q[0]])

    def rates(self) -> np.ndarray:
        """Joint velocities (7,)."""
        return self.data.qvel.copy()

    def joints(self) -> np.ndarray:
        """Joint positions (7,)."""
        return self.data.qpos.copy()

    def mass_matrix(self) -> np.ndarray:
        """MuJoCo joint-space mass matrix at the current state, shape (7, 7)."""
        M = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, self.data, M)
        return M


class JointTrackingController:
    """Joint-space tracking of a joint reference on the nominal Pinocchio Panda.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Reference times (s).
    q_ref : ndarray, shape (T, 7)
        Joint positions.
    qd_ref : ndarray, shape (T, 7), optional
        Joint velocities; only the first and last rows are used, as the end conditions of the C² cubic spline
        through ``q_ref`` that the controller follows (:class:`robots.joint_spline.JointSpline`; default: at
        rest at both ends).  Its interior velocities follow from the knots.
    mode : {"computed_torque", "pd_gravity"}
        Control law (see the module docstring).
    kp, kd : float or ndarray (7,)
        Gains (computed torque: 1/s² and 1/s, default 400 and 40; PD: N·m/rad and N·m·s/rad, default
        ``400 m_i`` and ``40 m_i`` with the effective joint inertia ``m_i = 1/(M⁻¹)_ii`` at home).
    torque_limit : ndarray (7,), optional
        Clip the output (default: the URDF effort limits).
    """

    def __init__(
        self,
        t: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray | None = None,
        *,
        mode: str = "computed_torque",
        kp=None,
        kd=None,
        torque_limit: np.ndarray | None = None,
    ) -> None:
        if mode not in ("computed_torque", "pd_gravity"):
            raise ConfigurationError(f"mode must be 'computed_torque' or 'pd_gravity', got {mode!r}")
        self.kinematics = ArmKinematics.panda()
        self.model = self.kinematics.model
        self.data = self.model.createData()
        self.t = np.asarray(t, dtype=float).reshape(-1).copy()
        self.q_ref = np.asarray(q_ref, dtype=float).copy()
        if self.q_ref.shape != (len(self.t), self.model.nq) or len(self.t) < 2:
            raise ConfigurationError(f"q_ref must have shape ({len(self.t)}, {self.model.nq}) with T ≥ 2")
        if np.any(np.diff(self.t) <= 0):
            raise ConfigurationError("reference times must be strictly increasing")
        if qd_ref is None:
            ends = np.zeros((2, self.model.nv))
        else:
            qd = np.asarray(qd_ref, dtype=float)
            if qd.shape != self.q_ref.shape:
                raise ConfigurationError(f"qd_ref must have shape {self.q_ref.shape}, got {qd.shape}")
            ends = qd[[0, -1]]
        # the continuous-time reference: the C² spline through the knots (what the planner checks the limits on)
        self.spline = JointSpline(self.t, self.q_ref, ends[0], ends[1])
        self.mode = mode
        if mode == "computed_torque":
            kp = 400.0 if kp is None else kp
            kd = 2.0 * np.sqrt(kp) if kd is None else kd
        else:
            # Decoupled second-order joints at ω = 20 rad/s, ζ = 1, using the effective inertia at home
            # (wrist inertias are ~0.01 kg m²: fixed gains large enough for the shoulder would be
            # unstable there at a 200 Hz control rate).
            M = pin.crba(self.model, self.data, self.kinematics.home)
            M = np.triu(M) + np.triu(M, 1).T
            # Effective inertia of each joint with the others free: 1 / (M⁻¹)_ii.
            inertia = 1.0 / np.diag(np.linalg.solve(M, np.eye(self.model.nv)))
            kp = 400.0 * inertia if kp is None else kp
            kd = 40.0 * inertia if kd is None else kd
        self.kp = np.broadcast_to(np.asarray(kp, dtype=float), (self.model.nv,)).copy()
        self.kd = np.broadcast_to(np.asarray(kd, dtype=float), (self.model.nv,)).copy()
        self.torque_limit = self.kinematics.effort_limit if torque_limit is None else np.asarray(torque_limit)

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_r, q̇_r, q̈_r)`` of the C² spline through the knots at time t (held at the last knot, at rest,
        after the end; at the first before the start)."""
        if t >= self.t[-1]:
            return self.q_ref[-1], np.zeros(self.model.nv), np.zeros(self.model.nv)
        q, qd, qdd = self.spline.evaluate(max(float(t), float(self.t[0])))
        return np.asarray(q), np.asarray(qd), np.asarray(qdd)

    def control(self, t: float, state: np.ndarray) -> np.ndarray:
        """Joint torques (7,) for the state ``[q, q̇]`` (14,)."""
        nq = self.model.nq
        q, qd = state[:nq], state[nq:]
        q_r, qd_r, qdd_r = self.reference(t)
        e, ed = q_r - q, qd_r - qd
        if self.mode == "computed_torque":
            # M(q) a + h(q, q̇) in one recursive Newton–Euler pass.
            tau = pin.rnea(self.model, self.data, q, qd, qdd_r + self.kp * e + self.kd * ed)
        else:
            tau = self.kp * e + self.kd * ed + pin.computeGeneralizedGravity(self.model, self.data, q)
        return np.clip(tau, -self.torque_limit, self.torque_limit)
