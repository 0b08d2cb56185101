"""Arm kinematics with Pinocchio: forward kinematics, Jacobians, damped least-squares IK, Cartesian → joint.

Two arms from example-robot-data are supported: the Franka Panda (fingers reduced away with
``pin.buildReducedModel``; tool frame ``panda_hand_tcp``) and the UR5 (tool frame ``tool0``).  The URDFs are
loaded directly from the data package (``<site-packages>/cmeel.prefix/share``); each model is built once per
process, on first use, by :func:`arm_model`.

Notation
--------
=========  =============================================================================
``q``      joint configuration, shape ``(nq,)``; a joint trajectory is ``(T, nq)``
``oMf``    pose of the tool frame in the world (``pin.SE3``)
``J``      tool-frame Jacobian ``(6, nv)``, rows ``[linear; angular]`` in the LOCAL_WORLD_ALIGNED frame
``e``      task error ``[p(q) − p*, w · log3(R(q) R*ᵀ)]`` (position in m, orientation in rad × weight)
=========  =============================================================================

The IK step is damped least squares (Levenberg–Marquardt),

    Δq = −Jᵀ (J Jᵀ + λ I)⁻¹ e,        q ← integrate(q, Δq),

with joint limits handled by an active set: a joint whose step would leave its bounds is moved exactly onto
the bound, its column is removed and the step is re-solved for the remaining joints.  Along a Cartesian
trajectory every sample is warm-started from the previous solution, and the joint velocity and acceleration
limits become per-sample position bounds

    q_{k-1} + Δt · [max(−v̄, q̇_{k-1} − āΔt), min(v̄, q̇_{k-1} + āΔt)]

so the returned trajectory respects them by construction, and a target it cannot follow shows up as a
tracking error.

An :class:`ArmKinematics` instance owns one ``pin.Data``; it is cheap to create and not meant to be shared
between threads (create one per thread).
"""

from __future__ import annotations

import functools
import sysconfig
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from core.errors import ConfigurationError

__all__ = [
    "ArmKinematics",
    "ArmSpec",
    "IKResult",
    "JointTrajectory",
    "ReachabilityReport",
    "arm_model",
    "robot_data_dir",
]


@dataclass(frozen=True)
class ArmSpec:
    """Static description of a supported arm.

    Attributes
    ----------
    name : str
        ``"panda"`` or ``"ur5"``.
    urdf : str
        Path of the URDF relative to ``example-robot-data/robots``.
    tool_frame : str
        Name of the tool frame.
    home : tuple of float
        A comfortable configuration used as the default IK seed, shape ``(nq,)``.
    acceleration_limit : tuple of float
        Joint acceleration limits in rad/s² (URDFs carry none: the Panda values are Franka's datasheet, the
        UR5 values a conservative choice).
    jerk_limit : tuple of float
        Joint jerk limits in rad/s³ (Franka's datasheet for the Panda; the UR5 publishes none: a conservative
        choice).  The planner checks them on the interpolation the joint controller follows
        (:mod:`robots.joint_spline`).
    locked_joints : tuple of str
        Joints removed with ``buildReducedModel`` (held at ``locked_positions``).
    locked_positions : tuple of float
        Positions of the locked joints.
    """

    name: str
    urdf: str
    tool_frame: str
    home: tuple[float, ...]
    acceleration_limit: tuple[float, ...]
    jerk_limit: tuple[float, ...]
    locked_joints: tuple[str, ...] = ()
    locked_positions: tuple[float, ...] = ()


SPECS: dict[str, ArmSpec] = {
    "panda": ArmSpec(
        name="panda",
        urdf="panda_description/urdf/panda.urdf",
        tool_frame="panda_hand_tcp",
        home=(0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398),
        acceleration_limit=(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
        jerk_limit=(7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0),
        locked_joints=("panda_finger_joint1", "panda_finger_joint2"),
        locked_positions=(0.02, 0.02),
    ),
    "ur5": ArmSpec(
        name="ur5",
        urdf="ur_description/urdf/ur5_robot.urdf",
        tool_frame="tool0",
        home=(0.0, -1.570796, 1.570796, -1.570796, -1.570796, 0.0),
        acceleration_limit=(10.0, 10.0, 10.0, 15.0, 15.0, 15.0),
        jerk_limit=(1000.0, 1000.0, 1000.0, 1500.0, 1500.0, 1500.0),
    ),
}


def robot_data_dir() -> Path:
    """The package directory that *contains* ``example-robot-data`` (``<site-packages>/cmeel.prefix/share``).

    Returns
    -------
    pathlib.Path
        Directory to pass as ``package_dirs`` to Pinocchio.

    Raises
    ------
    ConfigurationError
        If example-robot-data is not installed.
    """
    for key in ("purelib", "platlib"):
        candidate = Path(sysconfig.get_paths()[key]) / "cmeel.prefix" / "share"
        if (candidate / "example-robot-data" / "robots").is_dir():
            return candidate
    raise ConfigurationError("example-robot-data is not installed (no cmeel.prefix/share/example-robot-data)")


def _spec(name: str) -> ArmSpec:
    try:
        return SPECS[name.lower()]
    except KeyError:
        raise ConfigurationError(f"unknown arm {name!r}; choose one of {sorted(SPECS)}") from None


@functools.cache
def arm_model(name: str, collision: bool = False) -> tuple[pin.Model, pin.GeometryModel | None]:
    """Build (once per process) the Pinocchio model of an arm.

    Parameters
    ----------
    name : {"panda", "ur5"}
        The arm.
    collision : bool
        Also build the collision geometry (Panda: ``panda_collision.urdf``, spheres and cylinders).

    Returns
    -------
    model : pin.Model
        Kinematic/dynamic model with locked joints reduced away.  Treat as read-only: it is shared.
    geometry : pin.GeometryModel or None
        Collision geometry attached to the reduced model, or None when ``collision`` is False.
    """
    spec = _spec(name)
    share = robot_data_dir()
    urdf = share / "example-robot-data" / "robots" / spec.urdf
    geometry = None
    if collision:
        collision_urdf = urdf.with_name("panda_collision.urdf") if spec.name == "panda" else urdf
        full = pin.buildModelFromUrdf(str(collision_urdf))
        geometry = pin.buildGeomFromUrdf(
            full, str(collision_urdf), pin.GeometryType.COLLISION, package_dirs=[str(share)]
        )
    else:
        full = pin.buildModelFromUrdf(str(urdf))
    if spec.locked_joints:
        q_ref = pin.neutral(full)
        ids = []
        for joint, value in zip(spec.locked_joints, spec.locked_positions, strict=True):
            jid = full.getJointId(joint)
            ids.append(jid)
            q_ref[full.joints[jid].idx_q] = value
        if geometry is not None:
            model, geometry = pin.buildReducedModel(full, geometry, ids, q_ref)
        else:
            model = pin.buildReducedModel(full, ids, q_ref)
    else:
        model = full
    if model.nq != model.nv:
        raise ConfigurationError(f"{name}: only arms with nq == nv are supported ({model.nq}, {model.nv})")
    return model, geometry


@dataclass(frozen=True)
class IKResult:
    """Result of one inverse-kinematics solve.

    Attributes
    ----------
    q : ndarray, shape (nq,)
        Best configuration found (always within the bounds given).
    success : bool
        Position (and orientation, if requested) error below tolerance.
    position_error : float
        ``‖p(q) − p*‖`` in metres.
    orientation_error : float
        ``‖log3(R(q) R*ᵀ)‖`` in radians (0 when no orientation was requested).
    iterations : int
        Iterations used (summed over restarts).
    """

    q: np.ndarray
    success: bool
    position_error: float
    orientation_error: float
    iterations: int


@dataclass(frozen=True)
class ReachabilityReport:
    """Which Cartesian samples an arm can reach, and by how much it misses the others.

    Attributes
    ----------
    reachable : ndarray of bool, shape (T,)
        Sample reachable within ``tolerance`` by some configuration inside the joint limits.
    miss_distance : ndarray, shape (T,)
        Distance (m) between the target and the closest point the arm reached (0 where reachable).
    tolerance : float
        Position tolerance in metres.
    """

    reachable: np.ndarray
    miss_distance: np.ndarray
    tolerance: float

    @property
    def unreachable_indices(self) -> np.ndarray:
        """Indices of the unreachable samples, shape (n_unreachable,)."""
        return np.flatnonzero(~self.reachable)

    @property
    def fraction_reachable(self) -> float:
        """Fraction of samples that are reachable."""
        return float(np.mean(self.reachable)) if self.reachable.size else 1.0

    @property
    def all_reachable(self) -> bool:
        """True when every sample is reachable."""
        return bool(np.all(self.reachable))

    def reasons(self) -> list[str]:
        """Human-readable reasons for infeasibility (empty when all reachable)."""
        idx = self.unreachable_indices
        if idx.size == 0:
            return []
        worst = int(idx[np.argmax(self.miss_distance[idx])])
        return [
            f"{idx.size} of {self.reachable.size} Cartesian samples are out of the arm's reach "
            f"(first at sample {int(idx[0])}; worst misses by {self.miss_distance[worst] * 1000:.1f} mm "
            f"at sample {worst})"
        ]

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "all_reachable": self.all_reachable,
            "fraction_reachable": self.fraction_reachable,
            "unreachable_indices": self.unreachable_indices.tolist(),
            "miss_distance": self.miss_distance[~self.reachable].tolist(),
            "max_miss_distance": float(self.miss_distance.max()) if self.miss_distance.size else 0.0,
            "tolerance": self.tolerance,
        }


@dataclass(frozen=True)
class JointTrajectory:
    """A joint-space trajectory obtained from a Cartesian one.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times (s).
    q, velocity, acceleration : ndarray, shape (T, nq)
        Joint positions, velocities (central differences) and accelerations (second differences).
    tool_position : ndarray, shape (T, 3)
        Forward kinematics of ``q``.
    tracking_error : ndarray, shape (T,)
        ``‖fk(q_k) − target_k‖`` (m).
    reachability : ReachabilityReport
        Static reachability of every target (independent of the velocity/acceleration limits).
    tolerance : float
        Tracking tolerance (m).
    velocity_violations, acceleration_violations : int
        Samples where a joint exceeds its limit (by more than 1e-9 relative).  Velocities never do by
        construction; accelerations only where braking before a joint limit required it.
    """

    t: np.ndarray
    q: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    tool_position: np.ndarray
    tracking_error: np.ndarray
    reachability: ReachabilityReport
    tolerance: float
    velocity_violations: int = 0
    acceleration_violations: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def success(self) -> bool:
        """Every sample tracked within tolerance and no limit violated."""
        return bool(
            np.all(self.tracking_error <= self.tolerance)
            and self.velocity_violations == 0
            and self.acceleration_violations == 0
        )

    @property
    def max_tracking_error(self) -> float:
        """Largest tracking error (m)."""
        return float(self.tracking_error.max()) if self.tracking_error.size else 0.0

    def reasons(self, *, rates: bool = True) -> list[str]:
        """Why the trajectory is not executable as asked (empty when :attr:`success`); ``rates=False`` leaves out
        the joint velocity/acceleration violations and the notes on how the tracking met the limits (for a caller
        that checks the limits on the joints it keeps)."""
        out = list(self.reachability.reasons())
        lagging = np.flatnonzero((self.tracking_error > self.tolerance) & self.reachability.reachable)
        if lagging.size:
            out.append(
                f"{lagging.size} reachable samples could not be followed within "
                f"{self.tolerance * 1000:.1f} mm "
                "under the joint velocity/acceleration limits "
                f"(worst {self.tracking_error[lagging].max() * 1000:.1f} mm)"
            )
        if rates and self.acceleration_violations:
            out.append(f"joint acceleration limit exceeded at {self.acceleration_violations} samples")
        if rates and self.velocity_violations:
            out.append(f"joint velocity limit exceeded at {self.velocity_violations} samples")
        return out + (list(self.notes) if rates else [])


class ArmKinematics:
    """Forward/inverse kinematics of one arm's tool frame.

    Use the constructors :meth:`panda` and :meth:`ur5`; the Pinocchio model is shared (built once per
    process), the ``pin.Data`` belongs to this instance.

    Parameters
    ----------
    name : {"panda", "ur5"}
        The arm.
    """

    def __init__(self, name: str) -> None:
        self.spec = _spec(name)
        self.name = self.spec.name
        self.model, _ = arm_model(self.name)
        self.data = self.model.createData()
        if not self.model.existFrame(self.spec.tool_frame):
            raise ConfigurationError(f"{self.name}: tool frame {self.spec.tool_frame!r} not found")
        self.tool_frame = self.spec.tool_frame
        self.frame_id = self.model.getFrameId(self.tool_frame)
        self.nq = self.model.nq
        self.nv = self.model.nv
        self.lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self.upper = np.array(self.model.upperPositionLimit, dtype=float)
        self.velocity_limit = np.array(self.model.velocityLimit, dtype=float)
        self.effort_limit = np.array(self.model.effortLimit, dtype=float)
        self.acceleration_limit = np.array(self.spec.acceleration_limit, dtype=float)
        self.jerk_limit = np.array(self.spec.jerk_limit, dtype=float)
        self.home = np.array(self.spec.home, dtype=float)
        self.joint_names = [self.model.names[i] for i in range(1, self.model.njoints)]

    @classmethod
    def panda(cls) -> ArmKinematics:
        """Franka Panda, 7 joints (fingers reduced away), tool frame ``panda_hand_tcp``."""
        return cls("panda")

    @classmethod
    def ur5(cls) -> ArmKinematics:
        """UR5, 6 joints, tool frame ``tool0``."""
        return cls("ur5")

    def __repr__(self) -> str:
        return f"ArmKinematics({self.name!r}, nq={self.nq}, tool_frame={self.tool_frame!r})"

    # ------------------------------------------------------------------ checks
    def _configuration(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.nq,):
            raise ConfigurationError(f"{self.name}: configuration must have shape ({self.nq},): {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ConfigurationError(f"{self.name}: configuration contains non-finite values")
        return q

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        """True when ``q`` (shape ``(nq,)`` or ``(T, nq)``) lies inside the joint position limits."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    # ------------------------------------------------------------------ forward kinematics
    def fk(self, q: np.ndarray) -> pin.SE3:
        """Pose of the tool frame in the world.

        Parameters
        ----------
        q : ndarray, shape (nq,)

        Returns
        -------
        pin.SE3
            ``oMf`` (a copy: ``.translation`` (3,), ``.rotation`` (3, 3)).
        """
        q = self._configuration(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return pin.SE3(self.data.oMf[self.frame_id])

    def tool_position(self, q: np.ndarray) -> np.ndarray:
        """Tool-frame origin in the world, shape (3,)."""
        return self.fk(q).translation.copy()

    def tool_positions(self, q: np.ndarray) -> np.ndarray:
        """Tool positions along a joint trajectory ``q`` (T, nq) → (T, 3)."""
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.nq:
            raise ConfigurationError(
                f"{self.name}: joint trajectory must have shape (T, {self.nq}), got {q.shape}"
            )
        out = np.empty((q.shape[0], 3))
        for k, qk in enumerate(q):
            pin.framesForwardKinematics(self.model, self.data, qk)
            out[k] = self.data.oMf[self.frame_id].translation
        return out

    def jacobian(self, q: np.ndarray, reference: str = "local_world_aligned") -> np.ndarray:
        """Tool-frame Jacobian.

        Parameters
        ----------
        q : ndarray, shape (nq,)
        reference : {"local_world_aligned", "world", "local"}
            Pinocchio reference frame.  With the default, rows 0–2 are d(tool origin)/dq in world axes and
            rows 3–5 the angular velocity in world axes.

        Returns
        -------
        ndarray, shape (6, nv)
        """
        frames = {
            "local_world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
            "world": pin.ReferenceFrame.WORLD,
            "local": pin.ReferenceFrame.LOCAL,
        }
        if reference not in frames:
            raise ConfigurationError(f"reference must be one of {sorted(frames)}, got {reference!r}")
        q = self._configuration(q)
        return np.array(pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, frames[reference]))

    # ------------------------------------------------------------------ inverse kinematics
    def _error(self, q: np.ndarray, target_p: np.ndarray, target_R: np.ndarray | None, w_rot: float):
        """Task error and Jacobian at q: e (3,) or (6,), J (3|6, nv), position and orientation error norms."""
        J = pin.computeFrameJacobian(
            self.model, self.data, q, self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        # computeFrameJacobian runs forwardKinematics; update the frame placement explicitly.
        oMf = pin.updateFramePlacement(self.model, self.data, self.frame_id)
        e_p = oMf.translation - target_p
        if target_R is None:
            return e_p, J[:3], float(np.linalg.norm(e_p)), 0.0
        e_R = pin.log3(oMf.rotation @ target_R.T)
        e = np.concatenate([e_p, w_rot * e_R])
        Jt = np.vstack([J[:3], w_rot * J[3:]])
        return e, Jt, float(np.linalg.norm(e_p)), float(np.linalg.norm(e_R))

    def _solve(self, target_p, target_R, q0, lower, upper, tol, rot_tol, max_iter, damping, w_rot, max_step):
        q = np.clip(q0, lower, upper)
        err_p = err_R = np.inf
        best = (np.inf, q.copy(), np.inf, np.inf)
        it = 0
        previous = np.inf
        for it in range(1, max_iter + 1):
            e, J, err_p, err_R = self._error(q, target_p, target_R, w_rot)
            cost = err_p + (err_R * w_rot if target_R is not None else 0.0)
            if cost < best[0]:
                best = (cost, q.copy(), err_p, err_R)
            if err_p <= tol and err_R <= rot_tol:
                break
            if previous - cost < 1e-9 * max(1.0, cost) and it > 10:
                break  # stalled: the closest reachable point (target out of reach or at a limit)
            previous = cost
            dq = self._bounded_step(q, e, J, lower, upper, damping)
            norm = np.linalg.norm(dq)
            if norm > max_step:
                dq *= max_step / norm
            if norm < 1e-12:
                break
            # Configurations move on the manifold; for the revolute arms here this is q + dq.
            q = np.clip(pin.integrate(self.model, q, dq), lower, upper)
        else:
            e, J, err_p, err_R = self._error(q, target_p, target_R, w_rot)
            cost = err_p + (err_R * w_rot if target_R is not None else 0.0)
            if cost < best[0]:
                best = (cost, q.copy(), err_p, err_R)
        _, q_best, err_p, err_R = best
        return q_best, err_p, err_R, it

    @staticmethod
    def _bounded_step(q, e, J, lower, upper, damping):
        """Damped least-squares step with an active set on the box ``lower ≤ q + Δq ≤ upper``."""
        nv = J.shape[1]
        free = np.ones(nv, dtype=bool)
        dq = np.zeros(nv)
        residual = e.copy()
        for _ in range(nv):
            Jf = J[:, free]
            A = Jf @ Jf.T + damping * np.eye(J.shape[0])
            step = np.zeros(nv)
            step[free] = -Jf.T @ np.linalg.solve(A, residual)
            trial = q + dq + step
            hit = free & ((trial < lower) | (trial > upper))
            if not hit.any():
                return dq + step
            # Joints that would leave the box go exactly onto their bound and leave the free set.
            bound = np.where(trial < lower, lower, upper)
            fix = np.where(hit, bound - (q + dq), 0.0)
            dq = dq + fix
            residual = residual + J @ fix
            free &= ~hit
            if not free.any():
                break
        return dq

    def ik(
        self,
        position: np.ndarray,
        rotation: np.ndarray | None = None,
        q0: np.ndarray | None = None,
        *,
        tol: float = 1e-4,
        rot_tol: float = 1e-3,
        max_iter: int = 200,
        damping: float = 1e-4,
        orientation_weight: float = 0.3,
        max_step: float = 0.5,
        restarts: int = 4,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
        seed: int = 0,
    ) -> IKResult:
        """Damped least-squares IK of the tool frame within the joint limits.

        Parameters
        ----------
        position : ndarray, shape (3,)
            Target tool position (m).
        rotation : ndarray, shape (3, 3), optional
            Target tool orientation; position-only IK when None.
        q0 : ndarray, shape (nq,), optional
            Seed (default: the arm's home configuration).
        tol, rot_tol : float
            Position (m) and orientation (rad) tolerances.
        max_iter : int
            Iterations per attempt.
        damping : float
            λ in ``(J Jᵀ + λ I)``.
        orientation_weight : float
            Metres per radian when orientation is requested.
        max_step : float
            Largest joint step per iteration (rad).
        restarts : int
            Extra attempts from random configurations (seeded) when the first fails.
        lower, upper : ndarray, shape (nq,), optional
            Bounds tighter than the joint limits (intersected with them).
        seed : int
            Seed for the restarts.

        Returns
        -------
        IKResult
        """
        target_p = np.asarray(position, dtype=float).reshape(-1)
        if target_p.shape != (3,) or not np.all(np.isfinite(target_p)):
            raise ConfigurationError(f"IK target position must be 3 finite numbers, got {position!r}")
        target_R = None
        if rotation is not None:
            target_R = np.asarray(rotation, dtype=float)
            if target_R.shape != (3, 3):
                raise ConfigurationError(f"IK target rotation must be (3, 3), got {target_R.shape}")
        lo = self.lower if lower is None else np.maximum(self.lower, lower)
        hi = self.upper if upper is None else np.minimum(self.upper, upper)
        if np.any(lo > hi):
            raise ConfigurationError("IK bounds are empty (lower > upper)")
        seed_q = self.home if q0 is None else self._configuration(q0)
        rng = np.random.default_rng(seed)
        best: tuple[float, np.ndarray, float, float] | None = None
        total = 0
        for attempt in range(restarts + 1):
            start = seed_q if attempt == 0 else rng.uniform(lo, hi)
            q, ep, eR, it = self._solve(
                target_p,
                target_R,
                start,
                lo,
                hi,
                tol,
                rot_tol,
                max_iter,
                damping,
                orientation_weight,
                max_step,
            )
            total += it
            cost = ep + orientation_weight * eR
            if best is None or cost < best[0]:
                best = (cost, q, ep, eR)
            if ep <= tol and eR <= rot_tol:
                break
        assert best is not None  # restarts >= 0 guarantees one attempt
        _, q, ep, eR = best
        ok = ep <= tol and (target_R is None or eR <= rot_tol)
        return IKResult(
            q=q,
            success=bool(ok),
            position_error=ep,
            orientation_error=eR if target_R is not None else 0.0,
            iterations=total,
        )

    # ------------------------------------------------------------------ trajectories
    def reachability(
        self, positions: np.ndarray, *, tolerance: float = 1e-3, q0: np.ndarray | None = None, seed: int = 0
    ) -> ReachabilityReport:
        """Static reachability of Cartesian samples (each solved independently, warm-started and restarted).

        Parameters
        ----------
        positions : ndarray, shape (T, 3)
        tolerance : float
            Distance (m) under which a sample counts as reached.
        q0 : ndarray, shape (nq,), optional
            Seed for the first sample.
        seed : int
            Seed for the IK restarts.

        Returns
        -------
        ReachabilityReport
        """
        P = self._targets(positions)
        reachable = np.zeros(len(P), dtype=bool)
        miss = np.zeros(len(P))
        q = self.home if q0 is None else self._configuration(q0)
        for k, p in enumerate(P):
            res = self.ik(p, q0=q, tol=min(tolerance, 1e-4), restarts=3, seed=seed + k)
            reachable[k] = res.position_error <= tolerance
            miss[k] = 0.0 if reachable[k] else res.position_error
            if reachable[k]:
                q = res.q
        return ReachabilityReport(reachable=reachable, miss_distance=miss, tolerance=tolerance)

    def _targets(self, positions) -> np.ndarray:
        P = np.asarray(positions, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
            raise ConfigurationError(f"Cartesian positions must have shape (T, 3) with T ≥ 1, got {P.shape}")
        if not np.all(np.isfinite(P)):
            raise ConfigurationError("Cartesian positions contain non-finite values")
        return P

    def _track(self, t, P, R, q_first, err_first, vmax, amax, start_at_rest):
        """Follow ``P`` (and ``R``) sample by sample from ``q_first`` under the rate bounds (see
        :meth:`cartesian_to_joint`); ``(Q, errors, initial joint velocity, samples with relaxed bounds)``."""
        n = len(P)
        Q = np.empty((n, self.nq))
        err = np.empty(n)
        Q[0] = q_first
        err[0] = err_first
        qd_prev = np.zeros(self.nq)
        if not start_at_rest and n > 1:
            J = self.jacobian(Q[0])[:3]
            v0 = (P[1] - P[0]) / (t[1] - t[0])
            qd_prev = np.clip(np.linalg.lstsq(J, v0, rcond=None)[0], -vmax, vmax)
        qd_start = qd_prev.copy()
        relaxed = 0
        for k in range(1, n):
            dt = t[k] - t[k - 1]
            lo_rate = np.maximum(-vmax, qd_prev - amax * dt) * dt
            hi_rate = np.minimum(vmax, qd_prev + amax * dt) * dt
            lo = np.maximum(self.lower, Q[k - 1] + lo_rate)
            hi = np.minimum(self.upper, Q[k - 1] + hi_rate)
            if np.any(lo > hi):
                # Braking before a joint limit needs more than the acceleration limit: keep velocity bounds.
                relaxed += 1
                lo = np.maximum(self.lower, Q[k - 1] - vmax * dt)
                hi = np.minimum(self.upper, Q[k - 1] + vmax * dt)
            res = self.ik(
                P[k], None if R is None else R[k], q0=Q[k - 1], lower=lo, upper=hi, restarts=0, max_iter=50
            )
            Q[k] = res.q
            err[k] = res.position_error
            qd_prev = (Q[k] - Q[k - 1]) / dt
        return Q, err, qd_start, relaxed

    def cartesian_to_joint(
        self,
        t: np.ndarray,
        positions: np.ndarray,
        rotations: np.ndarray | None = None,
        *,
        q0: np.ndarray | None = None,
        tolerance: float = 1e-3,
        velocity_scale: float = 1.0,
        acceleration_scale: float = 1.0,
        start_at_rest: bool = True,
        seed: int = 0,
        seeds: int = 4,
    ) -> JointTrajectory:
        """Joint trajectory tracking a Cartesian tool trajectory under joint position/rate limits.

        Every sample is solved by damped least squares warm-started from the previous one (continuity); the
        joint velocity and acceleration limits bound each step (see the module docstring).  The first sample
        is solved from ``q0`` without rate limits.

        Parameters
        ----------
        t : ndarray, shape (T,)
            Strictly increasing sample times (s).
        positions : ndarray, shape (T, 3)
            Tool positions (m).
        rotations : ndarray, shape (T, 3, 3), optional
            Tool orientations; position-only when None.
        q0 : ndarray, shape (nq,), optional
            Seed configuration (default: home).
        tolerance : float
            Tracking tolerance (m) used for the success flag and the reachability report.
        velocity_scale, acceleration_scale : float
            Fractions (0, 1] of the joint velocity / acceleration limits to respect.
        start_at_rest : bool
            When True the arm starts at rest (the first steps are acceleration-limited); otherwise its initial
            joint velocity is the least-squares one matching the first Cartesian step.
        seed : int
            Seed for IK restarts.
        seeds : int
            When the tool cannot be followed within ``tolerance`` somewhere, up to this many other start
            postures (IK of the first sample from configurations drawn from ``seed``) are tracked too and the
            best kept (fewest missed samples, then the smallest miss).

        Returns
        -------
        JointTrajectory
        """
        P = self._targets(positions)
        t = np.asarray(t, dtype=float).reshape(-1)
        if t.shape != (len(P),):
            raise ConfigurationError(f"t must have shape ({len(P)},), got {t.shape}")
        if len(t) > 1 and np.any(np.diff(t) <= 0):
            raise ConfigurationError("t must be strictly increasing")
        R = None
        if rotations is not None:
            R = np.asarray(rotations, dtype=float)
            if R.shape != (len(P), 3, 3):
                raise ConfigurationError(f"rotations must have shape ({len(P)}, 3, 3), got {R.shape}")
        if not (0 < velocity_scale <= 1 and 0 < acceleration_scale <= 1):
            raise ConfigurationError("velocity_scale and acceleration_scale must lie in (0, 1]")
        vmax = self.velocity_limit * velocity_scale
        amax = self.acceleration_limit * acceleration_scale
        n = len(P)
        notes: list[str] = []
        first = self.ik(P[0], None if R is None else R[0], q0=q0, restarts=8, seed=seed)
        Q, err, qd_start, relaxed = self._track(t, P, R, first.q, first.position_error, vmax, amax, start_at_rest)
        if np.any(err > tolerance) and seeds > 0:
            # another start posture may keep the joints away from the limits that stopped this one (several IK
            # seeds, drawn deterministically from ``seed``); the best tracking wins, the first on ties
            rng = np.random.default_rng([int(seed), 7013])
            best = (int(np.sum(err > tolerance)), float(err.max()))
            for _ in range(int(seeds)):
                start = self.ik(P[0], None if R is None else R[0], q0=rng.uniform(self.lower, self.upper), restarts=2,
                                seed=seed)  # fmt: skip
                if not start.success:
                    continue
                cand = self._track(t, P, R, start.q, start.position_error, vmax, amax, start_at_rest)
                score = (int(np.sum(cand[1] > tolerance)), float(cand[1].max()))
                if score < best:
                    best, (Q, err, qd_start, relaxed) = score, cand
                if score[0] == 0:
                    notes.append("tracked from another start posture (IK seed)")
                    break
        if relaxed:
            notes.append(f"acceleration bound relaxed at {relaxed} samples to stay inside joint limits")
        velocity, acceleration = _differentiate(t, Q, qd_start)
        bad = err > tolerance
        if bad.any():
            static = self.reachability(
                P[bad],
                tolerance=tolerance,
                q0=Q[np.flatnonzero(bad)[0] - 1] if np.flatnonzero(bad)[0] > 0 else q0,
                seed=seed,
            )
            reachable = np.ones(n, dtype=bool)
            miss = np.zeros(n)
            reachable[bad] = static.reachable
            miss[bad] = static.miss_distance
            report = ReachabilityReport(reachable=reachable, miss_distance=miss, tolerance=tolerance)
        else:
            report = ReachabilityReport(
                reachable=np.ones(n, dtype=bool), miss_distance=np.zeros(n), tolerance=tolerance
            )
        rel = 1.0 + 1e-6
        v_viol = int(np.sum(np.any(np.abs(velocity) > vmax * rel + 1e-9, axis=1)))
        a_viol = int(np.sum(np.any(np.abs(acceleration) > amax * rel + 1e-9, axis=1)))
        return JointTrajectory(
            t=t.copy(),
            q=Q,
            velocity=velocity,
            acceleration=acceleration,
            tool_position=self.tool_positions(Q),
            tracking_error=err,
            reachability=report,
            tolerance=tolerance,
            velocity_violations=v_viol,
            acceleration_violations=a_viol,
            notes=notes,
        )


def _differentiate(
    t: np.ndarray, Q: np.ndarray, initial_velocity: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities as the mean of adjacent backward differences, accelerations as their differences.

    With backward differences ``v_k = (q_k − q_{k−1})/Δt`` bounded by construction, the central velocity
    (mean of two of them) and the acceleration ``(v_{k+1} − v_k)/Δt`` inherit the bounds.

    Parameters
    ----------
    t : ndarray, shape (T,)
    Q : ndarray, shape (T, nq)
    initial_velocity : ndarray, shape (nq,)
        Joint velocity before the first sample.

    Returns
    -------
    velocity, acceleration : ndarray, shape (T, nq)
    """
    n = len(Q)
    velocity = np.zeros_like(Q)
    acceleration = np.zeros_like(Q)
    if n < 2:
        return velocity, acceleration
    dt = np.diff(t)[:, None]
    back = np.diff(Q, axis=0) / dt  # (T-1, nq): velocity over [t_{k-1}, t_k]
    velocity[0] = 0.5 * (initial_velocity + back[0])
    velocity[1:-1] = 0.5 * (back[:-1] + back[1:])
    velocity[-1] = 0.5 * back[-1]
    acceleration[0] = (back[0] - initial_velocity) / dt[0]
    if n > 2:
        acceleration[1:-1] = (back[1:] - back[:-1]) / (0.5 * (dt[1:] + dt[:-1]))
    acceleration[-1] = acceleration[-2]  # one-sided: the trajectory need not end at rest
    return velocity, acceleration
