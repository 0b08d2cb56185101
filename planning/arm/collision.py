"""The Panda's whole-arm collision check: capsules, batched forward kinematics, dense trajectory checks.

The arm is the ``panda_collision`` geometry of :func:`robots.kinematics.arm_model` (the same shapes
:mod:`robots.panda` puts into MuJoCo): every cylinder is treated as the capsule of the same radius and half-length
(it contains the cylinder, and the URDF caps every cylinder with spheres of its radius, so the union is
unchanged), every sphere as a zero-length capsule.  For a batch of configurations ``Q`` (T, 7) the joint
placements come from the Pinocchio model's joint placements composed with ``Rz(q_j)`` for all configurations at
once (:meth:`ArmCollisionChecker.joint_poses`, equal to ``pin.forwardKinematics`` to 1e-12; a single
configuration — the OMPL validity check — uses ``pin.forwardKinematics`` itself); the capsule segments ``[a, b]``
of all shapes are then placed (one matmul per joint) and their signed distances to every obstacle computed at once:

- sphere ``(c, r)``: ``‖a + s*(b − a) − c‖ − r − ρ`` with ``s*`` the clamped projection (exact);
- box: ``min_s sd_box(a + s(b − a)) − ρ`` by golden-section search over ``s`` — exact up to 1e-6 of the
  segment length, because the signed distance to a convex set is convex along a segment.

A shape is clear at sample ``k`` when its distance to every obstacle exceeds the **tightened margin** ``clearance +
z_{1−ε_k}·√(nᵀA Σ_k Aᵀn)``, ``n`` the unit vector from the obstacle to the shape's closest point and ``Σ_k`` the
tool's learned covariance. The arm executes one realisation of the skill: a tool deviation ``δx`` moves a point
``p`` of link ``i`` by ``A δx``, ``A = J_p(q) J_tool(q)⁺`` — the IK following the tool, its damped least-squares
steps (:meth:`ArmCollisionChecker.deviation_maps`; with the full pose the orientation is held and only the position
deviates: the arm stage has no orientation covariance to spread). So the point's covariance is ``A Σ_k Aᵀ``: zero on
the fixed base, ``Σ_k`` itself at the tool point, in general growing along the chain; link 1 (a capsule on its own
axis) only turns about itself, and with the orientation held the hand and link 7 translate with the tool (``A = I``:
they keep the tool's whole margin, in their own direction to the obstacle). Per capsule the margin is a **bound over
its axis**: ``A`` is affine along the segment, the margin ``‖Σ_k^½ Aᵀn‖`` convex, so the larger of the two ends'
margins covers every point of it — whichever point comes closest, also between the checked configurations of a
motion — at the cost of twice the single closest point's. (Until this rule, every link was tightened by the tool's
own margin ``z√(nᵀΣ_k n)``: the base as much as the hand.) Every check — the batched ones, the dense ones and the
OMPL validity test of a single configuration — goes through one function (``_tightened_at``, its loops in
:mod:`planning.arm.margin_kernels`). ``clearance`` (1 cm in :func:`planning.plan`) absorbs the joint controller's
tracking error.

Motions are re-checked **densely**: between two configurations the joints are interpolated linearly (as the
joint controller does) with sub-steps small enough that no point of the arm moves more than ``resolution``
(bound: ``Σ_j ρ_j |Δq_j|``, ``ρ_j`` the farthest any shape point can be from joint ``j``'s axis), and the
check keeps an extra ``resolution / 2``.  :func:`tool_point_clearance` is the clearance the task-space planner
gives the tool point so that the hand can keep the arm's.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from core.errors import ConfigurationError
from planning.arm import margin_kernels
from planning.reference import Box, Sphere
from robots.kinematics import ArmKinematics

__all__ = [
    "ArmCollisionChecker",
    "Capsules",
    "CollisionReport",
    "bounding_spread",
    "hand_tip_extent",
    "panda_capsules",
    "tool_point_clearance",
]

_GOLDEN = 0.5 * (np.sqrt(5.0) - 1.0)

#: λ of the damped least-squares IK step and its metres per radian on the orientation rows: the defaults of
#: :meth:`robots.kinematics.ArmKinematics.ik`, which the trajectory IK (``cartesian_to_joint``) uses
IK_DAMPING = float(inspect.signature(ArmKinematics.ik).parameters["damping"].default)
IK_ORIENTATION_WEIGHT = float(inspect.signature(ArmKinematics.ik).parameters["orientation_weight"].default)

#: damped steps of the IK's response to a tool deviation in :meth:`ArmCollisionChecker.deviation_maps`: the IK
#: iterates until it converges, and on the linearised task ``n`` steps leave ``(λ/(σ²+λ))ⁿ`` of a deviation along a
#: singular direction σ of ``J`` unfollowed (3 steps: < 1e-6 for σ > 0.05, while the gain stays bounded near a
#: singularity, ``≤ n/(2√λ)``)
IK_STEPS = 3


@dataclass(frozen=True)
class Capsules:
    """The arm's collision shapes as capsules in their parent joint frames.

    Attributes
    ----------
    names : tuple of str, length G
    joint : ndarray of int, shape (G,)
        Parent joint of each shape (0 = the fixed base).
    a, b : ndarray, shape (G, 3)
        Segment end points in the parent joint frame (equal for spheres).
    radius : ndarray, shape (G,)
    lever : ndarray, shape (nq,)
        ``ρ_j``: an upper bound on the distance from joint ``j``'s axis of any point of any shape moved by it.
    """

    names: tuple[str, ...]
    joint: np.ndarray
    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    lever: np.ndarray


@functools.cache
def panda_capsules() -> Capsules:
    """Capsules of ``panda_collision.urdf`` (cylinders → capsules, spheres → zero-length capsules).

    Returns
    -------
    Capsules
    """
    from robots.kinematics import arm_model

    model, geometry = arm_model("panda", collision=True)
    if geometry is None:
        raise ConfigurationError("the panda collision geometry could not be built")
    names, joint, a, b, radius = [], [], [], [], []
    for obj in geometry.geometryObjects:
        shape = obj.geometry
        kind = type(shape).__name__
        p = np.asarray(obj.placement.translation, dtype=float)
        R = np.asarray(obj.placement.rotation, dtype=float)
        if kind == "Sphere":
            half = 0.0
        elif kind in ("Cylinder", "Capsule"):
            half = float(shape.halfLength)
        else:
            raise ConfigurationError(f"unsupported collision shape {kind} in {obj.name}")
        names.append(obj.name)
        joint.append(int(obj.parentJoint))
        a.append(p - half * R[:, 2])
        b.append(p + half * R[:, 2])
        radius.append(float(shape.radius))
    joint_arr, a_arr, b_arr, r_arr = np.array(joint), np.array(a), np.array(b), np.array(radius)
    # ρ_j: farthest shape point from joint j's origin = (joint-to-joint distances down the chain) + shape extent
    nq = model.nq
    lever = np.zeros(nq)
    for j in range(1, model.njoints):
        best = 0.0
        for g in range(len(names)):
            k = joint_arr[g]
            if k < j:
                continue
            chain, m = 0.0, int(k)
            while m > j:  # the panda is a serial chain: parents[m] = m − 1
                chain += float(np.linalg.norm(model.jointPlacements[m].translation))
                m = int(model.parents[m])
            extent = max(np.linalg.norm(a_arr[g]), np.linalg.norm(b_arr[g])) + r_arr[g]
            best = max(best, chain + extent)
        lever[model.joints[j].idx_q] = best
    return Capsules(tuple(names), joint_arr, a_arr, b_arr, r_arr, lever)


@dataclass(frozen=True)
class CollisionReport:
    """Whole-arm clearance of a joint trajectory (dense check).

    Attributes
    ----------
    clearance : ndarray, shape (T,)
        Per sample, the smallest ``signed distance − margin`` over shapes and obstacles on the motion from
        the previous sample to this one (for sample 0: the configuration itself); negative = collision.
    distance : ndarray, shape (T,)
        The same without the margin (the geometric distance, m).
    obstacle : ndarray of int, shape (T,)
        Obstacle of the worst shape at each sample.
    shape : ndarray of int, shape (T,)
        Index (into :attr:`Capsules.names`) of the worst shape.
    n_checked : int
        Configurations checked (samples plus interpolated sub-steps).
    """

    clearance: np.ndarray
    distance: np.ndarray
    obstacle: np.ndarray
    shape: np.ndarray
    n_checked: int

    @property
    def collision_free(self) -> bool:
        """True when every sample and every interpolated motion keeps its margin."""
        return bool(np.all(self.clearance >= 0.0))

    @property
    def min_clearance(self) -> float:
        """Smallest clearance (m) over the trajectory (``inf`` without obstacles)."""
        return float(self.clearance.min()) if self.clearance.size else float("inf")


class ArmCollisionChecker:
    """Vectorised whole-arm collision check of Panda configurations against spheres and boxes.

    Parameters
    ----------
    obstacles : sequence of Sphere or Box
        3-D obstacles in the robot's base frame.
    resolution : float
        Largest displacement (m) of any arm point between two checked configurations of a motion.
    """

    def __init__(
        self, obstacles: Sequence[Sphere | Box], *, resolution: float = 0.005, holds_orientation: bool = False
    ) -> None:
        from robots.kinematics import SPECS, arm_model

        self.obstacles = tuple(obstacles)
        for i, ob in enumerate(self.obstacles):
            if not isinstance(ob, Sphere | Box) or ob.n_dims != 3:
                raise ConfigurationError(f"obstacle {i} must be a 3-D Sphere or Box, got {ob!r}")
        if not (np.isfinite(resolution) and resolution > 0):
            raise ConfigurationError(f"resolution must be positive, got {resolution!r}")
        self.resolution = float(resolution)
        self.model, _ = arm_model("panda", collision=True)
        self.data = self.model.createData()
        self.capsules = panda_capsules()
        self.nq = self.model.nq
        for j in range(1, self.model.njoints):
            kind = self.model.joints[j].shortname()
            if kind != "JointModelRZ" or self.model.joints[j].idx_q != j - 1:
                raise ConfigurationError(f"the batched FK assumes a serial chain of RZ joints; joint {j} is {kind}")
        self._parents = [int(p) for p in self.model.parents]
        self._placement_R = [np.asarray(M.rotation, dtype=float) for M in self.model.jointPlacements]
        self._placement_p = [np.asarray(M.translation, dtype=float) for M in self.model.jointPlacements]
        self._point_joint = np.concatenate([self.capsules.joint, self.capsules.joint])
        pts = np.concatenate([self.capsules.a, self.capsules.b])
        self._points_hT = np.vstack([pts.T, np.ones(len(pts))])  # (4, 2G)
        # row 4j + i of the stacked homogeneous transforms times point g gives coordinate i of g in the world
        self._rows = 4 * self._point_joint[:, None] + np.arange(3)[None, :]
        self._cols = np.repeat(np.arange(len(pts))[:, None], 3, axis=1)
        # the capsule ends grouped by their joint (placed with one matmul per joint) and the shapes that move
        self._by_joint = [(j, np.flatnonzero(self._point_joint == j), pts[self._point_joint == j])
                          for j in range(self.model.njoints) if np.any(self._point_joint == j)]  # fmt: skip
        frame = SPECS["panda"].tool_frame
        if not self.model.existFrame(frame):
            raise ConfigurationError(f"the panda tool frame {frame!r} is missing from the collision model")
        tool = self.model.frames[self.model.getFrameId(frame)]
        self.holds_orientation = bool(holds_orientation)
        self._tool_joint = int(tool.parentJoint)
        self._tool_p = np.asarray(tool.placement.translation, dtype=float)
        self._sph = [(np.asarray(o.center), o.radius) for o in self.obstacles if isinstance(o, Sphere)]
        self._box = [(np.asarray(o.center), np.asarray(o.half_extents)) for o in self.obstacles if isinstance(o, Box)]
        self._order = [i for i, o in enumerate(self.obstacles) if isinstance(o, Sphere)] + [
            i for i, o in enumerate(self.obstacles) if isinstance(o, Box)
        ]

    # ------------------------------------------------------------------ geometry
    def joint_poses(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint placements ``oMi`` for a batch of configurations (the Panda is a serial chain of RZ joints).

        ``oMi_j = oMi_{j−1} · jointPlacement_j · Rz(q_j)`` evaluated for all configurations at once — the
        same numbers as ``pin.forwardKinematics`` (tested), without a Python loop over configurations.

        Parameters
        ----------
        Q : ndarray, shape (T, nq)

        Returns
        -------
        rotation : ndarray, shape (T, njoints, 3, 3)
        translation : ndarray, shape (T, njoints, 3)
        """
        n = Q.shape[0]
        nj = self.model.njoints
        rot = np.empty((n, nj, 3, 3))
        trans = np.empty((n, nj, 3))
        rot[:, 0] = np.eye(3)
        trans[:, 0] = 0.0
        c, s = np.cos(Q), np.sin(Q)
        for j in range(1, nj):
            parent = self._parents[j]
            R0 = rot[:, parent] @ self._placement_R[j]  # (T, 3, 3)
            trans[:, j] = rot[:, parent] @ self._placement_p[j] + trans[:, parent]
            cj, sj = c[:, j - 1, None], s[:, j - 1, None]
            # R0 · Rz(q): columns x' = c·x + s·y, y' = −s·x + c·y, z' = z
            rot[:, j, :, 0] = cj * R0[:, :, 0] + sj * R0[:, :, 1]
            rot[:, j, :, 1] = cj * R0[:, :, 1] - sj * R0[:, :, 0]
            rot[:, j, :, 2] = R0[:, :, 2]
        return rot, trans

    def segments(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World capsule segments of every shape for each configuration.

        Parameters
        ----------
        Q : ndarray, shape (T, nq) or (nq,)

        Returns
        -------
        a, b : ndarray, shape (T, G, 3)
        """
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        if Q.shape[1] != self.nq:
            raise ConfigurationError(f"configurations must have shape (T, {self.nq}), got {Q.shape}")
        return self._place(*self.joint_poses(Q))

    def distances(self, Q: np.ndarray) -> np.ndarray:
        """Signed distance of every shape to every obstacle.

        Parameters
        ----------
        Q : ndarray, shape (T, nq) or (nq,)

        Returns
        -------
        ndarray, shape (T, G, n_obstacles)
            Negative = penetration (m).
        """
        a, b = self.segments(Q)
        return self._segment_distances(a, b)

    def _segment_distances(self, a: np.ndarray, b: np.ndarray, normals: bool = False, radius=None):
        """Signed distances (..., G, n_obstacles) of capsules with world segments ``a``, ``b`` (..., G, 3).

        With ``normals=True`` also the unit vectors (..., G, n_obstacles, 3) from each obstacle towards the
        closest point of each capsule axis (the direction in which the chance-constraint margin is measured).
        """
        rad = self.capsules.radius if radius is None else radius
        out = np.empty(a.shape[:-1] + (len(self.obstacles),))
        nrm = np.empty(out.shape + (3,)) if normals else None
        ab = b - a
        ab2 = (ab * ab).sum(axis=-1)
        seg = ab2 > 0
        safe = np.where(seg, ab2, 1.0)
        col = 0
        for centre, r in self._sph:
            s = np.clip(((centre - a) * ab).sum(axis=-1) / safe, 0.0, 1.0) * seg
            p = a + s[..., None] * ab - centre
            dist = np.sqrt((p * p).sum(axis=-1))
            out[..., self._order[col]] = dist - r - rad
            if nrm is not None:
                nrm[..., self._order[col], :] = p / np.maximum(dist, 1e-12)[..., None]
            col += 1
        for centre, half in self._box:
            dist, s = _segment_box_distance(a, ab, centre, half)
            out[..., self._order[col]] = dist - rad
            if nrm is not None:
                nrm[..., self._order[col], :] = _box_normal(a + s[..., None] * ab, centre, half)
            col += 1
        return (out, nrm) if normals else out

    # ------------------------------------------------------------------ chance margins
    def deviation_maps(self, rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """How each body moves per unit tool deviation: a point ``p`` of joint ``i``'s body moves by ``A δx``,
        ``A = V_i − [p]_× W_i`` (3, 3), when the tool moves by ``δx`` (3,) and the IK follows it.

        The IK's response is its damped least-squares steps ``δq ← δq + J_λ(δx − Jδq)``, ``J_λ = Jᵀ(J Jᵀ + λI)⁻¹``
        (λ and the orientation weight ``w`` of :meth:`robots.kinematics.ArmKinematics.ik`; :data:`IK_STEPS` of
        them from ``δq = 0``, which is ``J⁺δx`` to < 1e-6 away from singularities): ``J`` is the tool point's
        linear Jacobian (3 × nq), or with :attr:`holds_orientation` the pose task ``[J_lin; w J_ang]`` (6 × nq)
        with the orientation held (``δθ = 0``: the columns of ``J⁺`` for the position rows).  For RZ joints with
        world axes ``z_j`` through ``o_j``, a point of body ``i`` moves by ``Σ_{j≤i} z_j × (p − o_j) δq_j``,
        i.e. ``ω_i × p + v_i`` with ``ω_i = W_i δx``, ``v_i = V_i δx``, ``W_i = Σ_{j≤i} z_j g_jᵀ`` and
        ``V_i = Σ_{j≤i} (o_j × z_j) g_jᵀ`` (``g_jᵀ`` row ``j`` of the gain ``∂δq/∂δx``): cumulative sums down the
        chain, zero for the fixed base.  Computed per configuration by
        :func:`planning.arm.margin_kernels.deviation_maps`
        (the steps in closed form, ``g = Jᵀ Σ_{k≤n} λ^{k−1} M^{−k} E``, ``M = JJᵀ + λI``).

        Parameters
        ----------
        rot, trans : ndarray, shape (T, njoints, 3, 3) and (T, njoints, 3)
            Joint placements (:meth:`joint_poses`).

        Returns
        -------
        V, W : ndarray, shape (T, njoints, 3, 3)
        """
        rot, trans = np.ascontiguousarray(rot), np.ascontiguousarray(trans)
        return margin_kernels.deviation_maps(rot, trans, self._tool_joint, self._tool_p, self.holds_orientation,
                                             IK_DAMPING, IK_ORIENTATION_WEIGHT, IK_STEPS)  # fmt: skip

    def _tightened_at(
        self, rot, trans, spreads: Sequence[np.ndarray] | None, ends=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances (T, G, O) minus each capsule's chance margin (the rule of the module docstring), and
        the distances themselves — the one function behind every check (``spreads``: each (3, 3) or (T, 3, 3); a
        shape keeps the largest margin they give it; ``ends``: the capsule ends ``a``, ``b`` if already placed)."""
        a, b = self._place(rot, trans) if ends is None else ends
        if spreads is None:
            dist = self._segment_distances(a, b)
            return dist, dist
        dist, nrm = self._segment_distances(a, b, normals=True)
        V, W = self.deviation_maps(rot, trans)
        T = dist.shape[0]
        mats, index = [], []
        for S in spreads:
            S = np.asarray(S, dtype=float)
            first = sum(len(m) for m in mats)
            if S.ndim == 2:
                mats.append(S[None])
                index.append(np.full(T, first))
            else:
                mats.append(S)
                index.append(first + np.arange(T))
        mats_all, index_all = np.ascontiguousarray(np.concatenate(mats)), np.ascontiguousarray(np.stack(index, axis=1))
        quad = margin_kernels.shape_quads(
            V, W, self.capsules.joint, np.ascontiguousarray(nrm), a, b, mats_all, index_all
        )
        return dist - np.sqrt(quad), dist

    def _place(self, rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World capsule ends ``a``, ``b`` (T, G, 3) from the joint placements (one matmul per joint)."""
        G = self.capsules.radius.size
        ends = np.empty((rot.shape[0], 2 * G, 3))
        for j, idx, local in self._by_joint:
            ends[:, idx] = local @ np.swapaxes(rot[:, j], 1, 2) + trans[:, j, None]
        return ends[:, :G], ends[:, G:]

    def _poses(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        if Q.ndim != 2 or Q.shape[1] != self.nq:
            raise ConfigurationError(f"configurations must have shape (T, {self.nq}), got {Q.shape}")
        return self.joint_poses(Q)

    def tightened(self, Q: np.ndarray, spread: np.ndarray | None = None) -> np.ndarray:
        """Signed distance minus the chance margin of every shape to every obstacle.

        Parameters
        ----------
        Q : ndarray, shape (T, nq) or (nq,)
        spread : ndarray, shape (T, 3, 3) or (3, 3), optional
            ``S_k = z_k²Σ_k`` of the tool (none when omitted).

        Returns
        -------
        ndarray, shape (T, G, n_obstacles)
            ``distance − z√(nᵀA Σ_k Aᵀn)`` (m), ``A`` bounded over each capsule (module docstring).
        """
        rot, trans = self._poses(Q)
        return self._tightened_at(rot, trans, None if spread is None else [np.asarray(spread, dtype=float)])[0]

    def clearance_one(self, q: np.ndarray, margin: float = 0.0, spread: np.ndarray | None = None) -> float:
        """:meth:`clearance` of a single configuration (nq,) — the OMPL validity check.

        Parameters
        ----------
        q : ndarray, shape (nq,)
        margin : float
            Deterministic clearance (m).
        spread : ndarray, shape (3, 3), optional
            ``S = z²Σ`` of the tool: each shape's margin ``√(nᵀA S Aᵀn)`` (the same rule as :meth:`clearance`).

        Returns
        -------
        float
            ``min (distance − √(nᵀA S Aᵀn)) − margin``.
        """
        if not self.obstacles:
            return float("inf")
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        oMi = self.data.oMi
        H = np.array([oMi[j].homogeneous for j in range(self.model.njoints)])  # (nj, 4, 4)
        P = (H.reshape(-1, 4) @ self._points_hT)[self._rows, self._cols]  # (2G, 3): all ends with one matmul
        G = self.capsules.radius.size
        spreads = None if spread is None else [np.asarray(spread, dtype=float)]
        tight = self._tightened_at(H[None, :, :3, :3], H[None, :, :3, 3], spreads, ends=(P[None, :G], P[None, G:]))[0]
        return float(tight.min()) - float(margin)

    def clearance(
        self, Q: np.ndarray, margin: float | np.ndarray = 0.0, spread: np.ndarray | None = None
    ) -> np.ndarray:
        """``min over shapes and obstacles of (signed distance − √(nᵀA S_k Aᵀn) − margin)`` per configuration.

        Parameters
        ----------
        Q : ndarray, shape (T, nq) or (nq,)
        margin : float or ndarray, shape (T,)
            Deterministic clearance (m).
        spread : ndarray, shape (T, 3, 3) or (3, 3), optional
            ``S_k = z_k²Σ_k`` of the tool: the chance-constraint margin ``z_k√(nᵀA Σ_k Aᵀn)`` of each shape in the
            direction ``n`` from the obstacle to it, ``A`` the shape's motion per unit tool deviation
            (:meth:`deviation_maps`; none when omitted; one matrix for all configurations when (3, 3)).

        Returns
        -------
        ndarray, shape (T,)
            ``inf`` without obstacles.
        """
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        if not self.obstacles:
            return np.full(Q.shape[0], np.inf)
        dist = self.tightened(Q, spread)
        return dist.min(axis=(1, 2)) - np.broadcast_to(np.asarray(margin, dtype=float), Q.shape[:1])

    def substeps(self, Q: np.ndarray) -> np.ndarray:
        """Number of linear sub-steps for each motion ``Q[k−1] → Q[k]`` (``Σ_j ρ_j|Δq_j| ≤ resolution``).

        Parameters
        ----------
        Q : ndarray, shape (T, nq)

        Returns
        -------
        ndarray of int, shape (T − 1,)
        """
        sweep = np.abs(np.diff(Q, axis=0)) @ self.capsules.lever
        return np.maximum(1, np.ceil(sweep / self.resolution)).astype(int)

    def check_trajectory(
        self,
        Q: np.ndarray,
        margin: float | np.ndarray = 0.0,
        spread: np.ndarray | None = None,
        t: np.ndarray | None = None,
    ) -> CollisionReport:
        """Dense check of a joint trajectory (linear interpolation between samples, or with ``t`` the spline the
        joint controller follows, :class:`robots.joint_spline.JointSpline`, at rest at both ends).

        Parameters
        ----------
        Q : ndarray, shape (T, nq)
        margin : float or ndarray, shape (T,)
            Deterministic clearance per sample; a motion ``k−1 → k`` uses ``max(m_{k−1}, m_k)``.  The check
            keeps an extra ``resolution / 2`` (the most a point can move to the nearest checked configuration).
        spread : ndarray, shape (T, 3, 3), optional
            ``S_k = z_k²Σ_k`` (see :meth:`clearance`); a configuration of the motion ``k−1 → k`` keeps the larger
            of the margins ``S_{k−1}`` and ``S_k`` give its shapes there.
        t : ndarray, shape (T,), optional
            Knot times: check the spline between the knots (one more sub-step per motion than the linear
            sweep needs) instead of the straight joint-space segments.

        Returns
        -------
        CollisionReport
        """
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        T = Q.shape[0]
        m = np.broadcast_to(np.asarray(margin, dtype=float), (T,)).copy()
        if not self.obstacles:
            inf = np.full(T, np.inf)
            zeros = np.zeros(T, dtype=int)
            return CollisionReport(inf, inf.copy(), zeros, zeros.copy(), 0)
        n = self.substeps(Q) if T > 1 else np.zeros(0, dtype=int)
        if t is not None and T > 1:
            n = n + 1
        owner = np.concatenate([[0], np.repeat(np.arange(1, T), n)])  # sample each configuration belongs to
        frac = np.concatenate([[1.0]] + [np.arange(1, k + 1) / k for k in n])
        prev = np.concatenate([[0], np.repeat(np.arange(0, T - 1), n)])
        if t is not None and T > 1:
            from robots.joint_spline import JointSpline

            tk = np.asarray(t, dtype=float)
            dense = JointSpline(tk, Q).evaluate(tk[prev] + frac * (tk[owner] - tk[prev]))[0]
        else:
            dense = Q[prev] + frac[:, None] * (Q[owner] - Q[prev])
        need = np.maximum(m[owner], m[prev]) + 0.5 * self.resolution
        rot, trans = self.joint_poses(dense)
        if spread is None:
            tight, dist = self._tightened_at(rot, trans, None)  # (n_dense, G, n_obs)
        else:
            S = np.asarray(spread, dtype=float)
            tight, dist = self._tightened_at(rot, trans, [S[owner], S[prev]])
        flat = tight.reshape(tight.shape[0], -1)
        worst = flat.argmin(axis=1)
        slack = flat[np.arange(flat.shape[0]), worst] - need
        dmin = dist.reshape(dist.shape[0], -1).min(axis=1)
        clearance = np.full(T, np.inf)
        distance = np.full(T, np.inf)
        np.minimum.at(clearance, owner, slack)
        np.minimum.at(distance, owner, dmin)
        # worst shape/obstacle per sample
        order = np.lexsort((slack, owner))
        first = np.concatenate([[True], owner[order][1:] != owner[order][:-1]])
        pick = order[first]
        n_obs = dist.shape[2]
        shape = np.zeros(T, dtype=int)
        obst = np.zeros(T, dtype=int)
        shape[owner[pick]] = worst[pick] // n_obs
        obst[owner[pick]] = worst[pick] % n_obs
        return CollisionReport(clearance, distance, obst, shape, int(dense.shape[0]))


def bounding_spread(spreads: np.ndarray) -> np.ndarray:
    """One matrix ``S̄ ⪰ S_k`` for every ``k``: ``S̄ = c·M`` with ``M`` the mean and ``c = max_k λ_max(M^{-½}S_kM^{-½})``.

    ``nᵀS̄n ≥ max_k nᵀS_kn`` for every direction ``n`` (rigorous), and tight when the ``S_k`` share a shape —
    the window-wide, time-free margin a state of the joint-space planner must keep.

    Parameters
    ----------
    spreads : ndarray, shape (K, 3, 3)
        Symmetric positive semi-definite.

    Returns
    -------
    ndarray, shape (3, 3)
    """
    spreads = np.asarray(spreads, dtype=float)
    if spreads.shape[0] == 0:
        return np.zeros((3, 3))
    M = spreads.mean(axis=0) + 1e-12 * np.eye(3)
    w, V = np.linalg.eigh(M)
    inv_sqrt = (V / np.sqrt(w)) @ V.T
    c = float(np.linalg.eigvalsh(inv_sqrt @ spreads @ inv_sqrt)[:, -1].max())
    return max(c, 0.0) * M * (1.0 + 1e-9)


def _segment_box_distance(
    a: np.ndarray, ab: np.ndarray, centre: np.ndarray, half: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``min_{s∈[0,1]} sd_box(a + s·ab)`` by golden-section search (convex in ``s``) and the minimiser ``s``.

    Shapes: ``a``, ``ab`` (..., 3) → distance and ``s`` (...,).
    """

    def sd(s):
        rel = np.abs(a + s[..., None] * ab - centre) - half
        return np.linalg.norm(np.clip(rel, 0.0, None), axis=-1) + np.minimum(rel.max(axis=-1), 0.0)

    lo = np.zeros(a.shape[:-1])
    hi = np.ones(a.shape[:-1])
    x1 = hi - _GOLDEN * (hi - lo)
    x2 = lo + _GOLDEN * (hi - lo)
    f1, f2 = sd(x1), sd(x2)
    for _ in range(30):
        left = f1 <= f2
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        x2n = np.where(left, x1, lo + _GOLDEN * (hi - lo))
        x1n = np.where(left, hi - _GOLDEN * (hi - lo), x2)
        fx = sd(np.where(left, x1n, x2n))
        f2 = np.where(left, f1, fx)
        f1 = np.where(left, fx, f2)
        x1, x2 = x1n, x2n
    cand_s = np.stack([np.zeros_like(lo), np.ones_like(lo), x1, x2])
    cand_f = np.stack([sd(cand_s[0]), sd(cand_s[1]), f1, f2])
    k = cand_f.argmin(axis=0)
    return np.take_along_axis(cand_f, k[None], 0)[0], np.take_along_axis(cand_s, k[None], 0)[0]


def _box_normal(x: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Unit gradient of the box's signed distance at points ``x`` (..., 3)."""
    d = x - centre
    rel = np.abs(d) - half
    out = np.clip(rel, 0.0, None) * np.sign(d)
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    inside = np.zeros_like(d)
    axis = rel.argmax(axis=-1)
    np.put_along_axis(inside, axis[..., None], np.take_along_axis(np.sign(d) + (d == 0), axis[..., None], -1), -1)
    return np.where(norm > 1e-12, out / np.maximum(norm, 1e-12), inside)


@functools.cache
def hand_tip_extent(n_directions: int = 4096) -> float:
    """How far the shapes fixed to the hand reach beyond the tool point, in the most favourable direction.

    ``min_n max_{p ∈ hand shapes} (p − p_tcp)·n`` over unit directions ``n`` (a Fibonacci sphere of
    ``n_directions``; the support function of the capsules fixed to the last joint — link 7, hand, fingers):
    whatever the hand's orientation, some shape is at least this much closer to an obstacle than the tool
    point is (for the Panda: the fingertips, ~1.5 cm beyond the TCP along the approach axis).

    Returns
    -------
    float
        Metres.
    """
    from robots.kinematics import ArmKinematics

    arm = ArmKinematics.panda()
    checker = ArmCollisionChecker(())
    q = arm.home
    a, b = checker.segments(q[None])
    tcp = arm.tool_position(q)
    last = checker.capsules.joint == checker.capsules.joint.max()
    i = np.arange(n_directions) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / n_directions)
    azim = np.pi * (1.0 + 5.0**0.5) * i
    n = np.column_stack([np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)])
    ra, rb = a[0, last] - tcp, b[0, last] - tcp
    support = np.maximum(ra @ n.T, rb @ n.T) + checker.capsules.radius[last][:, None]  # (G_hand, n_dir)
    return float(support.max(axis=0).min())


def tool_point_clearance(arm_clearance: float, resolution: float = 0.005) -> float:
    """Clearance (m) the *tool point* keeps in task space so that the whole arm can keep ``arm_clearance``.

    ``arm_clearance + hand_tip_extent() + resolution``: the hand's shapes reach :func:`hand_tip_extent` beyond
    the tool point even when it points its fingertips at the obstacle, and the dense whole-arm check keeps
    another ``resolution / 2`` (plus as much again for the null-space posture to settle).  Only a necessary
    condition — the whole-arm check in :func:`refine_arm_trajectory` has the last word.
    """
    return float(arm_clearance) + hand_tip_extent() + float(resolution)
