"""Whole-arm collision checking and joint-space OMPL detours for the Panda.

The task-space pipeline of :func:`planning.plan` keeps the *tool point* clear of the obstacles; the links, the
hand and the fingers are only seen here.  Two parts:

**Collision check** (:class:`ArmCollisionChecker`).  The arm is the ``panda_collision`` geometry of
:func:`robots.kinematics.arm_model` (the same shapes :mod:`robots.panda` puts into MuJoCo): every cylinder is
treated as the capsule of the same radius and half-length (it contains the cylinder, and the URDF caps every
cylinder with spheres of its radius, so the union is unchanged), every sphere as a zero-length capsule.  For
a batch of configurations ``Q`` (T, 7) the joint placements come from the Pinocchio model's joint placements
composed with ``Rz(q_j)`` for all configurations at once (:meth:`ArmCollisionChecker.joint_poses`, equal to
``pin.forwardKinematics`` to 1e-12; a single configuration — the OMPL validity check — uses
``pin.forwardKinematics`` itself); the capsule segments ``[a, b]`` of all shapes are then placed with one
``einsum`` and their signed distances to every obstacle computed at once:

- sphere ``(c, r)``: ``‖a + s*(b − a) − c‖ − r − ρ`` with ``s*`` the clamped projection (exact);
- box: ``min_s sd_box(a + s(b − a)) − ρ`` by golden-section search over ``s`` — exact up to 1e-6 of the
  segment length, because the signed distance to a convex set is convex along a segment.

A shape is clear at sample ``k`` when its distance to every obstacle exceeds the **tightened margin**
``clearance + z_{1−ε_k}·√(nᵀΣ_k n)``, ``n`` the unit vector from the obstacle to the shape's closest point:
the chance-constraint margin of the tool's learned covariance ``Σ_k`` in that direction (the same tightening
the planner applies to the tool), applied to every link — the arm executes one realisation of the skill, and
the tool's spread is the spread the demonstrations give us.  ``clearance`` (1 cm in :func:`planning.plan`)
absorbs the joint controller's tracking error.

Motions are re-checked **densely**: between two configurations the joints are interpolated linearly (as the
joint controller does) with sub-steps small enough that no point of the arm moves more than ``resolution``
(bound: ``Σ_j ρ_j |Δq_j|``, ``ρ_j`` the farthest any shape point can be from joint ``j``'s axis), and the
check keeps an extra ``resolution / 2``.

**Joint-space detour** (:func:`refine_arm_trajectory`).  When the IK'd joint trajectory collides, each
colliding window ``[a, b]`` (padded, widened until both ends are valid for the planner) is re-planned with an
OMPL optimising planner (``BITstar`` by default, ``InformedRRTstar`` or ``RRTstar``; never PRM) in joint
space from ``q_a`` to ``q_b``:

- state validity: inside the joint limits and whole-arm collision-free by ``clearance + buffer`` plus the
  directional chance margin ``√(nᵀS̄n)``, with ``S̄ ⪰ z_k²Σ_k`` for every colliding sample of the window
  (:func:`bounding_spread`; a state does not know its time, so the margin is the window's largest, taken
  over the samples being replaced as in the task-space planner);
- motion validity: a Python ``ob.MotionValidator`` that checks the whole straight joint motion in one
  vectorised batch with sub-steps bounded by the lever arms (so the planner's edges are really checked, not
  sampled at OMPL's fixed resolution);
- objective: ``∫ (1 + w_dev·δ(fk(q))) ds`` along the joint path (``ds`` in rad), with ``δ`` the Mahalanobis
  distance of the tool point to the nearest learned-mean sample of the window, so the arm stays close to the
  demonstrated behaviour (``ob.OptimizationObjective`` subclass overriding ``stateCost`` and ``motionCost``,
  trapezoidal rule);
- re-timing: the path is placed on the window's timing (arc-length fractions of the original joint motion,
  blended with uniform ones), pulled back towards the original IK joints wherever that stays valid
  (:func:`_pull_to_original`, so the tool returns to the planned path where no obstacle is in the way), then
  smoothed by a banded least-squares filter (third differences, position and velocity continuity at both
  ends) with decreasing smoothing until the spliced trajectory passes the dense whole-arm check with every
  sample's own directional margin **and** the joint velocity and acceleration limits (backward and second
  finite differences, the convention of :meth:`robots.kinematics.ArmKinematics.cartesian_to_joint`).

In the windows the tool then follows ``fk(joints)``; :func:`planning.scoring.score` re-scores the
plan (risk summary, tool chance constraints, Cartesian limits) on it.  A window that cannot be solved is reported
(``success=False``, naming the obstacle, the arm shape and the time); the colliding joints are returned
unchanged, never replaced by a guess.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from core.errors import ConfigurationError
from planning.joint_limits import check_joint_limits
from planning.limits import limit_violations
from planning.ompl_budget import SolveOutcome, WorkBudget, reseed
from planning.ompl_budget import solve as solve_with_budget
from planning.reference import Box, Sphere
from planning.risk import regularised_precision
from robots.joint_spline import JointSpline

__all__ = [
    "ArmCollisionChecker",
    "ArmPlanResult",
    "CollisionReport",
    "bounding_spread",
    "panda_capsules",
    "refine_arm_trajectory",
    "joint_limit_violations",
]

#: Planners accepted for the joint-space detour (PRM/PRM* hang with a Python objective, see STACK.md).
JOINT_PLANNERS = ("InformedRRTstar", "RRTstar", "BITstar", "RRTConnect")
_GOLDEN = 0.5 * (np.sqrt(5.0) - 1.0)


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

    def __init__(self, obstacles: Sequence[Sphere | Box], *, resolution: float = 0.005) -> None:
        from robots.kinematics import arm_model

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
        rot, trans = self.joint_poses(Q)
        c = self.capsules
        Rg, pg = rot[:, c.joint], trans[:, c.joint]  # (T, G, 3, 3), (T, G, 3)
        a = np.einsum("tgij,gj->tgi", Rg, c.a) + pg
        b = np.einsum("tgij,gj->tgi", Rg, c.b) + pg
        return a, b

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
            if normals:
                nrm[..., self._order[col], :] = p / np.maximum(dist, 1e-12)[..., None]
            col += 1
        for centre, half in self._box:
            dist, s = _segment_box_distance(a, ab, centre, half)
            out[..., self._order[col]] = dist - rad
            if normals:
                nrm[..., self._order[col], :] = _box_normal(a + s[..., None] * ab, centre, half)
            col += 1
        return (out, nrm) if normals else out

    def _tightened(self, a: np.ndarray, b: np.ndarray, spread: np.ndarray | None, radius=None) -> np.ndarray:
        """Distances (T, G, O) minus the directional margin ``√(nᵀ S_t n)`` (``S = z²Σ``, (T, 3, 3) or (3, 3))."""
        if spread is None:
            return self._segment_distances(a, b, radius=radius)
        dist, nrm = self._segment_distances(a, b, normals=True, radius=radius)
        if spread.ndim == 2:
            quad = np.einsum("tgoi,ij,tgoj->tgo", nrm, spread, nrm)
        else:
            quad = np.einsum("tgoi,tij,tgoj->tgo", nrm, spread, nrm)
        return dist - np.sqrt(np.clip(quad, 0.0, None))

    def clearance_one(self, q: np.ndarray, margin: float = 0.0, spread: np.ndarray | None = None) -> float:
        """:meth:`clearance` of a single configuration (nq,) — the fast path of the OMPL validity check.

        Parameters
        ----------
        q : ndarray, shape (nq,)
        margin : float
            Deterministic clearance (m).
        spread : ndarray, shape (3, 3), optional
            ``S = z²Σ``: the margin ``√(nᵀS n)`` in the direction ``n`` from the obstacle to each shape.

        Returns
        -------
        float
            ``min (distance − √(nᵀS n)) − margin``; shapes farther than ``√λ_max(S)`` + 1 mm beyond the margin
            are bounded by ``distance − √λ_max(S)`` (a lower bound: they cannot make a valid state invalid).
        """
        if not self.obstacles:
            return float("inf")
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        oMi = self.data.oMi
        H = np.array([oMi[j].homogeneous for j in range(self.model.njoints)])  # (nj, 4, 4)
        W = (H.reshape(-1, 4) @ self._points_hT)[self._rows, self._cols]  # (2G, 3)
        G = self.capsules.radius.size
        if spread is None:
            return float(self._segment_distances(W[:G], W[G:]).min()) - float(margin)
        spread = np.asarray(spread, dtype=float)
        bound = float(np.sqrt(max(np.linalg.eigvalsh(spread)[-1], 0.0)))
        dist, nrm = self._segment_distances(W[:G], W[G:], normals=True)  # (G, O), (G, O, 3)
        lower = dist - bound
        near = lower <= float(margin) + 1e-3
        if not near.any():
            return float(lower.min()) - float(margin)
        n = nrm[near]
        exact = dist[near] - np.sqrt(np.clip(((n @ spread) * n).sum(axis=1), 0.0, None))
        return float(min(exact.min(), lower[~near].min(initial=np.inf))) - float(margin)

    def clearance(
        self, Q: np.ndarray, margin: float | np.ndarray = 0.0, spread: np.ndarray | None = None
    ) -> np.ndarray:
        """``min over shapes and obstacles of (signed distance − √(nᵀS_k n) − margin)`` per configuration.

        Parameters
        ----------
        Q : ndarray, shape (T, nq) or (nq,)
        margin : float or ndarray, shape (T,)
            Deterministic clearance (m).
        spread : ndarray, shape (T, 3, 3) or (3, 3), optional
            ``S_k = z_k²Σ_k``: the chance-constraint margin ``z_k√(nᵀΣ_k n)`` in the direction ``n`` from the
            obstacle to each shape (none when omitted; one matrix for all configurations when (3, 3)).

        Returns
        -------
        ndarray, shape (T,)
            ``inf`` without obstacles.
        """
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        if not self.obstacles:
            return np.full(Q.shape[0], np.inf)
        a, b = self.segments(Q)
        spread = None if spread is None else np.asarray(spread, dtype=float)
        dist = self._tightened(a, b, spread)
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
            ``S_k = z_k²Σ_k`` (see :meth:`clearance`); a motion uses the larger margin of its two samples.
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
        a, b = self.segments(dense)
        if spread is None:
            tight = dist = self._segment_distances(a, b)  # (n_dense, G, n_obs)
        else:
            S = np.asarray(spread, dtype=float)
            dist, nrm = self._segment_distances(a, b, normals=True)
            quad = np.maximum(
                np.einsum("ngoi,nij,ngoj->ngo", nrm, S[owner], nrm),
                np.einsum("ngoi,nij,ngoj->ngo", nrm, S[prev], nrm),
            )
            tight = dist - np.sqrt(np.clip(quad, 0.0, None))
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


# ----------------------------------------------------------------------------------------------------------
# limits


def _backward_rates(t: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Backward-difference velocities (T−1, nq) and their differences, the accelerations (T−2, nq)."""
    dt = np.diff(t)[:, None]
    v = np.diff(Q, axis=0) / dt
    acc = np.diff(v, axis=0) / (0.5 * (dt[1:] + dt[:-1])) if len(Q) > 2 else np.zeros((0, Q.shape[1]))
    return v, acc


def joint_limit_violations(
    t: np.ndarray, Q: np.ndarray, velocity_limit: np.ndarray, acceleration_limit: np.ndarray, tol: float = 1e-6
) -> tuple[float, float]:
    """Worst relative excess of the joint velocity and acceleration limits, by finite differences.

    Parameters
    ----------
    t : ndarray, shape (T,)
    Q : ndarray, shape (T, nq)
    velocity_limit, acceleration_limit : ndarray, shape (nq,)
    tol : float
        Relative tolerance.

    Returns
    -------
    velocity_excess, acceleration_excess : float
        ``max |v|/v̄ − 1`` and ``max |a|/ā − 1`` (≤ ``tol`` means within the limits).
    """
    v, acc = _backward_rates(np.asarray(t, float), np.asarray(Q, float))
    ve = float((np.abs(v) / velocity_limit).max() - 1.0) if v.size else -1.0
    ae = float((np.abs(acc) / acceleration_limit).max() - 1.0) if acc.size else -1.0
    return ve, ae


def _joint_velocities(t: np.ndarray, Q: np.ndarray, initial_velocity: np.ndarray) -> np.ndarray:
    """Central velocities as the mean of adjacent backward differences (``cartesian_to_joint``'s rule)."""
    vel = np.zeros_like(Q)
    if len(Q) < 2:
        return vel
    back = np.diff(Q, axis=0) / np.diff(t)[:, None]
    vel[0] = 0.5 * (initial_velocity + back[0])
    vel[1:-1] = 0.5 * (back[:-1] + back[1:])
    vel[-1] = 0.5 * back[-1]
    return vel


# ----------------------------------------------------------------------------------------------------------
# joint-space detour


@dataclass(frozen=True)
class ArmPlanResult:
    """Outcome of :func:`refine_arm_trajectory`.

    Attributes
    ----------
    success : bool
        The returned joint trajectory is whole-arm collision-free (dense check, tightened margins) and within
        the joint position, velocity and acceleration limits.
    changed : bool
        A joint-space detour replaced part of the trajectory.
    joints, joint_velocities : ndarray, shape (T, nq)
    position, velocity, acceleration : ndarray, shape (T, 3)
        Tool trajectory: inside the detour windows ``fk(joints)`` and its finite differences, elsewhere the
        input unchanged.
    windows : list of (int, int)
        Re-planned sample windows (inclusive).
    detour_paths : list of ndarray (n_i, nq)
        OMPL joint paths (densified).
    report : CollisionReport
        Dense check of the returned joints.
    reasons : list of str
        Why not :attr:`success` (empty when successful).
    diagnostics : dict
        Timings (``time_arm_check``, ``time_arm_ompl``), statuses, clearances.
    """

    success: bool
    changed: bool
    joints: np.ndarray
    joint_velocities: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    windows: list[tuple[int, int]]
    detour_paths: list[np.ndarray]
    report: CollisionReport
    reasons: list[str] = field(default_factory=list)
    diagnostics: dict = field(default_factory=dict)


def _windows(bad: np.ndarray, ok_end, pad: int) -> list[list[int]]:
    """Runs of ``bad`` samples, padded and widened until ``ok_end(k, window)`` holds at both ends."""
    T = bad.size
    idx = np.flatnonzero(bad)
    runs: list[list[int]] = []
    for i in idx:
        if runs and i <= runs[-1][1] + 2 * pad + 1:
            runs[-1][1] = int(i)
        else:
            runs.append([int(i), int(i)])
    wins = [[max(0, a - pad), min(T - 1, b + pad)] for a, b in runs]
    while True:
        for w in wins:
            while w[0] > 0 and not ok_end(w[0], w):
                w[0] -= 1
            while w[1] < T - 1 and not ok_end(w[1], w):
                w[1] += 1
        merged: list[list[int]] = []
        for w in wins:
            if merged and w[0] <= merged[-1][1] + 1:
                merged[-1][1] = max(merged[-1][1], w[1])
            else:
                merged.append(w)
        if len(merged) == len(wins):
            return merged
        wins = merged


def _third_differences(n_free: int) -> np.ndarray:
    """Third-difference operator on ``n_free`` free samples with two fixed samples at each end, (n+1, n+4)."""
    n_ext = n_free + 4
    D = np.zeros((n_ext - 3, n_ext))
    for i in range(n_ext - 3):
        D[i, i : i + 4] = (-1.0, 3.0, -3.0, 1.0)
    return D


def _smooth_window(Q_ext_fixed: np.ndarray, target: np.ndarray, lam: float) -> np.ndarray:
    """Smooth the free samples of a window.

    Parameters
    ----------
    Q_ext_fixed : ndarray, shape (4, nq)
        ``q_{a−1}, q_a, q_b, q_{b+1}`` (kept: position and velocity continuity at both ends).
    target : ndarray, shape (n, nq)
        The re-timed detour at the free samples ``a+1 … b−1``.
    lam : float
        Weight of the tracking term (``inf``: no smoothing).

    Returns
    -------
    ndarray, shape (n, nq)
    """
    n = target.shape[0]
    if not np.isfinite(lam) or n == 0:
        return target.copy()
    D = _third_differences(n)
    free = np.arange(2, n + 2)
    fixed = np.array([0, 1, n + 2, n + 3])
    Df, Dx = D[:, free], D[:, fixed]
    A = Df.T @ Df + lam * np.eye(n)
    rhs = lam * target - Df.T @ (Dx @ Q_ext_fixed)
    return np.linalg.solve(A, rhs)


def _solve_joint_detour(
    checker: ArmCollisionChecker,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    margin: float,
    spread: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tool_reference: np.ndarray,
    tool_covariance: np.ndarray,
    *,
    budget: WorkBudget,
    planner: str,
    deviation_weight: float,
    regularisation: float,
    seed: int,
    motion_resolution: float,
) -> tuple[np.ndarray | None, str, SolveOutcome]:
    """OMPL detour in joint space; returns ``(path (n, nq) or None, status, outcome)``.

    ``RRTConnect`` (bidirectional, no objective) is the fallback when the optimising planners find nothing.
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    from robots.kinematics import ArmKinematics

    nq = checker.nq
    ou.setLogLevel(ou.LOG_ERROR)
    reseed(seed)  # before any OMPL object of this solve is constructed
    space = ob.RealVectorStateSpace(nq)
    bounds = ob.RealVectorBounds(nq)
    for i in range(nq):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    lo_t, hi_t = tuple(lower.tolist()), tuple(upper.tolist())

    def is_valid(state) -> bool:
        x = state[0:nq]
        for i in range(nq):
            if x[i] < lo_t[i] or x[i] > hi_t[i]:
                return False
        return checker.clearance_one(x, margin, spread) > 0.0

    ss.setStateValidityChecker(is_valid)
    si = ss.getSpaceInformation()
    lever = checker.capsules.lever

    class DenseMotionValidator(ob.MotionValidator):
        """Motions checked in one vectorised batch, sub-steps bounded by ``Σ_j ρ_j|Δq_j| ≤ motion_resolution``.

        No arm point is farther than ``motion_resolution / 2`` from a checked configuration's, so with
        ``motion_resolution ≤ 2·buffer`` an accepted motion keeps at least the un-buffered margin.
        """

        def checkMotion(self, s1, s2, *last_valid):  # noqa: N802 (OMPL's name)
            x1, x2 = np.array(s1[0:nq]), np.array(s2[0:nq])
            steps = max(1, int(np.ceil(float(np.abs(x2 - x1) @ lever) / motion_resolution)))
            frac = np.arange(1, steps + 1)[:, None] / steps
            dense = x1 + frac * (x2 - x1)
            if np.any(dense < lower - 1e-12) or np.any(dense > upper + 1e-12):
                return False
            return bool(np.all(checker.clearance(dense, margin, spread) > 0.0))

    validator = DenseMotionValidator(si)
    si.setMotionValidator(validator)

    arm = ArmKinematics.panda()
    model, data, fid = arm.model, arm.model.createData(), arm.frame_id
    precision = regularised_precision(tool_covariance, regularisation)
    chol_t = np.swapaxes(np.linalg.cholesky(precision), 1, 2)  # P_k = L_k L_kᵀ; whiten with L_kᵀ
    white_ref = np.einsum("kij,kj->ki", chol_t, tool_reference)
    w_dev = float(deviation_weight)

    def deviation(q: list[float]) -> float:
        pin.framesForwardKinematics(model, data, np.asarray(q))
        x = np.asarray(data.oMf[fid].translation)
        m2 = ((np.einsum("kij,j->ki", chol_t, x) - white_ref) ** 2).sum(axis=1)
        return float(np.sqrt(m2.min()))

    class JointMahalanobisObjective(ob.OptimizationObjective):
        """``∫ (1 + w_dev δ(fk(q))) ds`` over the joint path (trapezoidal) — stateCost and motionCost."""

        def stateCost(self, state):  # noqa: N802 (OMPL's name)
            return ob.Cost(w_dev * deviation(state[0:nq]))

        def motionCost(self, s1, s2):  # noqa: N802 (OMPL's name)
            x1, x2 = s1[0:nq], s2[0:nq]
            ds = float(np.linalg.norm(np.subtract(x2, x1)))
            return ob.Cost(ds * (1.0 + w_dev * 0.5 * (deviation(x1) + deviation(x2))))

    ss.setOptimizationObjective(JointMahalanobisObjective(si))
    algo = getattr(og, planner)(si)
    if hasattr(algo, "setGoalBias"):
        algo.setGoalBias(0.2)
    ss.setPlanner(algo)
    s_state, g_state = space.allocState(), space.allocState()
    for i in range(nq):
        s_state[i] = float(q_start[i])
        g_state[i] = float(q_goal[i])
    ss.setStartAndGoalStates(s_state, g_state)
    outcome = solve_with_budget(ss, algo, budget)
    if not ss.haveExactSolutionPath():
        return None, outcome.status, outcome
    states = np.array([s[0:nq] for s in ss.getSolutionPath().getStates()], dtype=float)
    return states, outcome.status, outcome


def _retime(path: np.ndarray, original: np.ndarray) -> np.ndarray:
    """Place a joint path on a window's samples by arc-length fractions of the original joint motion.

    Parameters
    ----------
    path : ndarray, shape (n, nq)
    original : ndarray, shape (K, nq)
        The window's original joints (ends equal the path's).

    Returns
    -------
    ndarray, shape (K, nq)
    """
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    oseg = np.linalg.norm(np.diff(original, axis=0), axis=1)
    ocum = np.concatenate([[0.0], np.cumsum(oseg)])
    K = original.shape[0]
    # blend with uniform fractions so a pause of the original does not freeze the (longer) detour
    frac = 0.5 * (ocum / ocum[-1] if ocum[-1] > 1e-9 else np.linspace(0.0, 1.0, K)) + 0.5 * np.linspace(0, 1, K)
    s = frac * cum[-1]
    return np.column_stack([np.interp(s, cum, path[:, i]) for i in range(path.shape[1])])


def refine_arm_trajectory(t: np.ndarray, position: np.ndarray, joints: np.ndarray, obstacles, **kw) -> ArmPlanResult:
    """:func:`plan_arm_trajectory`, then the joint limits made to hold in continuous time.

    The joint controller follows the C² spline through the returned knots (:mod:`robots.joint_spline`); where
    that spline breaks ``JOINT_LIMIT_SCALE`` of a joint velocity/acceleration/jerk limit or leaves the position
    range, the knots are repaired (:func:`planning.joint_limits.repair_joint_limits`, the tool kept within
    0.5 mm) and the spline is checked densely against the obstacles again; what cannot be repaired is a reason
    (the plan is infeasible).  Parameters as :func:`plan_arm_trajectory`.
    """
    res = plan_arm_trajectory(t, position, joints, obstacles, **kw)
    from robots.kinematics import ArmKinematics

    arm = ArmKinematics.panda()
    t = np.asarray(t, dtype=float).reshape(-1)
    checker = ArmCollisionChecker(obstacles, resolution=kw.get("resolution", 0.005))
    m, S = res.diagnostics.pop("_margins")
    return continuous_joint_limits(res, t, arm, checker, m, S, rotations=kw.get("rotations"))


def continuous_joint_limits(res: ArmPlanResult, t, arm, checker, m, S, rotations=None) -> ArmPlanResult:
    """Repair ``res.joints`` so the spline the controller follows keeps the joint limits; check it densely."""
    from planning.joint_limits import JOINT_LIMIT_SCALE, JOINT_VELOCITY_SCALE, repair_joint_limits

    diag = dict(res.diagnostics)
    started = time.perf_counter()
    # an arm plan that already failed is infeasible whatever its limits: checked (reported), not repaired
    fix = repair_joint_limits(t, res.joints, res.position, arm, rotations=rotations, repair=not res.reasons)
    diag["time_arm_joint_limits"] = time.perf_counter() - started
    diag["arm_joint_limit_use_before"] = max(fix.before.velocity, fix.before.acceleration, fix.before.jerk)
    diag["arm_joint_limit_use"] = max(fix.after.velocity, fix.after.acceleration, fix.after.jerk)
    diag["arm_joint_limit_repair"] = fix.status
    reasons = list(res.reasons)
    Q = fix.joints
    if not fix.success and not res.reasons:
        broken = fix.before.reasons(JOINT_LIMIT_SCALE, velocity_scale=JOINT_VELOCITY_SCALE)
        reasons.extend(f"{r}; increase duration_scale" for r in broken)
    report = checker.check_trajectory(Q, m, S, t=t)
    if not report.collision_free and res.success and fix.changed:
        # the repair may move the tool 0.5 mm, and the arm with it, into the margin: once more at 0.2 mm
        tight = repair_joint_limits(t, res.joints, res.position, arm, rotations=rotations, tool_tolerance=2e-4)
        report_tight = checker.check_trajectory(tight.joints, m, S, t=t) if tight.success else report
        diag["arm_joint_limit_repair"] += f"; collided, again at 0.2 mm: {tight.status}"
        if tight.success and report_tight.collision_free:
            fix, Q, report = tight, tight.joints, report_tight
            diag["arm_joint_limit_use"] = max(fix.after.velocity, fix.after.acceleration, fix.after.jerk)
    diag["arm_min_clearance"] = report.min_clearance
    if not report.collision_free and res.success:
        k = int(np.argmin(report.clearance))
        reasons.append(
            f"obstacle {int(report.obstacle[k])} comes within the arm's margin "
            f"({checker.capsules.names[int(report.shape[k])]}) at t = {t[k]:.2f} s on the interpolated joints"
            + (" after the joint-limit repair" if fix.changed else "")
        )
    # the repaired joints put the tool within the repair's 0.5 mm of the planned (scored) tool trajectory, which
    # stays the reference the controller is judged against; a 0.5 mm wiggle re-sampled at 20 Hz would only add
    # finite-difference jerk to the tool's limits check
    diag["arm_joint_limit_tool_shift_mm"] = 1000.0 * fix.tool_error
    P, V, A = res.position, res.velocity, res.acceleration
    return dataclasses.replace(
        res, success=not reasons, changed=res.changed, joints=Q,
        joint_velocities=JointSpline(t, Q).knot_velocities(), position=P, velocity=V, acceleration=A,
        report=report, reasons=reasons, diagnostics=diag,
    )  # fmt: skip


def plan_arm_trajectory(
    t: np.ndarray,
    position: np.ndarray,
    joints: np.ndarray,
    obstacles: Sequence[Sphere | Box],
    *,
    clearance: float = 0.01,
    risk: float | np.ndarray = 0.05,
    reference_mean: np.ndarray | None = None,
    covariance: np.ndarray | None = None,
    velocity: np.ndarray | None = None,
    acceleration: np.ndarray | None = None,
    planning_time: float = 1.0,
    planner: str = "BITstar",
    deviation_weight: float = 1.0,
    regularisation: float = 1e-4,
    buffer: float = 0.01,
    resolution: float = 0.005,
    pad: int = 3,
    seed: int = 0,
    max_iterations: int = 4000,
    stall_iterations: int | None = 300,
    attempts: int = 3,
    tool_limits=None,
    rotations: np.ndarray | None = None,
    posture_time: float = 60.0,
) -> ArmPlanResult:
    """Check a Panda joint trajectory against the obstacles with the whole arm; detour in joint space.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Sample times (s), strictly increasing.
    position : ndarray, shape (T, 3)
        The planned tool trajectory (returned unchanged outside detour windows).
    joints : ndarray, shape (T, 7)
        The IK'd joint trajectory.
    obstacles : sequence of Sphere or Box
    clearance : float
        Deterministic clearance (m) every shape keeps beyond its chance-constraint margin (absorbs the joint
        controller's tracking error).
    risk : float or ndarray, shape (T,)
        ``ε_k``; the margin of a shape at sample ``k`` is ``clearance + z_{1−ε_k}·√(nᵀΣ_k n)``.
    reference_mean : ndarray, shape (T, 3), optional
        Learned mean of the tool on the same time base (default: ``position``) — the OMPL deviation term.
    covariance : ndarray, shape (T, 3, 3), optional
        Learned covariance (default: zero — the deterministic clearance only).
    velocity, acceleration : ndarray, shape (T, 3), optional
        The planned tool velocity/acceleration (default: finite differences of ``position``); replaced by
        finite differences of ``fk(joints)`` around the detour windows.
    planning_time : float
        Wall-clock safety cap (s) of each OMPL search (reported when hit); the work is bounded by
        ``max_iterations`` / ``stall_iterations`` (:class:`planning.ompl_budget.WorkBudget`).
    planner : {"InformedRRTstar", "RRTstar", "BITstar"}
    deviation_weight : float
        ``w_dev`` of the objective (``w_len = 1``).
    regularisation : float
        ``λ`` in ``(Σ + λI)⁻¹``.
    buffer : float
        Extra clearance (m) the planner keeps beyond the margin, so that the smoothing of the re-timed path
        has room; the final check uses the margin alone.
    resolution : float
        Dense-check resolution (m of arm-point motion).
    pad : int
        Samples added to each side of a colliding run before widening.
    seed : int
        OMPL seed (set before every search: the same input gives the same result in any process).
    max_iterations, stall_iterations : int, int or None
        Work budget of one joint-space search (planner iterations; stop once a detour exists and its cost has
        not improved by 2 % for ``stall_iterations``).
    tool_limits : planning.limits.Limits, optional
        Cartesian limits the tool must keep where a joint-space detour moves it (a detour that breaks them is
        smoothed more or planned again, like one that breaks the joint limits).
    attempts : int
        Searches per window (seeds ``seed, seed + 1, …``; the last one with ``RRTConnect``) while the detour
        cannot be re-timed within the joint limits or smoothed clear of the margin.
    rotations : ndarray, shape (T, 3, 3), optional
        Planned tool orientations: the null-space posture keeps them too (a 1-D self-motion instead of 4-D);
        the joint-space detours do not, and the caller checks the orientation of the result.
    posture_time : float
        Wall-clock safety cap (s) of the posture optimisation (:mod:`planning.arm_posture`; its work is bounded
        by its QP rounds).

    Returns
    -------
    ArmPlanResult
    """
    from robots.kinematics import ArmKinematics

    if planner not in JOINT_PLANNERS:
        raise ConfigurationError(
            f"planner must be one of {JOINT_PLANNERS} (PRM/PRM* hang with a Python objective), got {planner!r}"
        )
    t = np.asarray(t, dtype=float).reshape(-1)
    P = np.asarray(position, dtype=float)
    Q = np.asarray(joints, dtype=float)
    T = t.size
    if P.shape != (T, 3) or Q.ndim != 2 or Q.shape[0] != T:
        raise ConfigurationError(f"need t (T,), position (T, 3), joints (T, nq); got {t.shape}, {P.shape}, {Q.shape}")
    from planning.risk import z_quantile

    z = np.broadcast_to(np.asarray(z_quantile(np.asarray(risk, dtype=float)), dtype=float), (T,))
    mean = P if reference_mean is None else np.asarray(reference_mean, dtype=float)
    cov = np.zeros((T, 3, 3)) if covariance is None else np.asarray(covariance, dtype=float)
    V = np.gradient(P, t, axis=0) if velocity is None else np.asarray(velocity, dtype=float)
    A = np.gradient(V, t, axis=0) if acceleration is None else np.asarray(acceleration, dtype=float)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    S = z[:, None, None] ** 2 * cov  # spread z_k²Σ_k: margin √(nᵀS_k n) in direction n
    tool = (P, V, A, tool_limits)
    m = np.full(T, float(clearance))
    arm = ArmKinematics.panda()
    checker = ArmCollisionChecker(obstacles, resolution=resolution)
    diag: dict = {"_margins": (m, S)}  # for refine_arm_trajectory's continuous-time check (popped there)
    t0 = time.perf_counter()
    report = report_ik = checker.check_trajectory(Q, m, S)
    diag["time_arm_check"] = time.perf_counter() - t0
    diag["arm_min_clearance_ik"] = report.min_clearance
    qd0 = np.zeros(Q.shape[1])
    result = functools.partial(
        ArmPlanResult, position=P, velocity=V, acceleration=A, joint_velocities=_joint_velocities(t, Q, qd0)
    )
    if report.collision_free:
        diag["arm_status"] = "IK joint trajectory collision-free"
        return result(True, False, joints=Q, windows=[], detour_paths=[], report=report, diagnostics=diag)

    # 1. null-space posture: the tool stays on its path, the links move away (7 joints, 3 tool coordinates)
    t_ns = time.perf_counter()
    Q_ns = nullspace_clearance_sweep(t, P, Q, checker, m, S, arm, target=buffer + checker.resolution,
                                     rotations=rotations)  # fmt: skip
    report_ns = checker.check_trajectory(Q_ns, m, S)
    diag["time_arm_nullspace"] = time.perf_counter() - t_ns
    diag["arm_min_clearance_nullspace"] = report_ns.min_clearance
    tool_err = float(np.linalg.norm(arm.tool_positions(Q_ns) - P, axis=1).max())
    if rotations is not None:  # an orientation error counts like 1 mm per 0.5°
        rot_err = float(np.degrees(np.max([np.linalg.norm(pin.log3(arm.fk(q).rotation @ Rk.T))
                                           for q, Rk in zip(Q_ns, rotations)])))  # fmt: skip
        diag["arm_nullspace_orientation_error_deg"] = rot_err
        tool_err = max(tool_err, 2e-3 * rot_err)
    diag["arm_nullspace_tool_error"] = tool_err
    ve, ae = joint_limit_violations(t, Q_ns, arm.velocity_limit, arm.acceleration_limit)
    ns_ok_limits = ve <= 1e-6 and ae <= 1e-6 and arm.within_limits(Q_ns)
    diag["arm_nullspace_velocity_excess"], diag["arm_nullspace_acceleration_excess"] = ve, ae
    # the sample-by-sample sweep can leave a jerky self-motion that no knot repair brings within the joint limits
    # on the controller's spline (27x and 126x seen): past 1.5x the posture optimisation (smooth) is tried instead
    spline_use = check_joint_limits(t, Q_ns, arm)
    diag["arm_nullspace_spline_limit_use"] = max(spline_use.velocity, spline_use.acceleration, spline_use.jerk)
    ns_smooth = diag["arm_nullspace_spline_limit_use"] <= 1.5
    if report_ns.collision_free and ns_ok_limits and tool_err <= 1e-3 and ns_smooth:
        diag["arm_status"] = "null-space posture: collision-free with the tool on its path"
        joints_ns = Q_ns
        P_fk = arm.tool_positions(Q_ns)
        return ArmPlanResult(
            success=True, changed=True, joints=joints_ns, joint_velocities=_joint_velocities(t, Q_ns, qd0),
            position=P_fk, velocity=np.gradient(P_fk, t, axis=0) if tool_err > 1e-4 else V,
            acceleration=A if tool_err <= 1e-4 else np.gradient(np.gradient(P_fk, t, axis=0), t, axis=0),
            windows=[], detour_paths=[], report=report_ns, reasons=[], diagnostics=diag,
        )  # fmt: skip
    # 2. posture optimisation: all samples of the colliding stretch at once (sequential QP), tool on its path,
    # from the IK joints (smoother than the sweep's)
    posture = _optimise_posture_stage(t, P, Q, checker, m, S, arm, rotations, buffer, posture_time, seed=seed)
    diag.update(posture.diagnostics)
    if posture.success:
        diag["arm_status"] = "posture optimisation: collision-free with the tool on its path"
        return ArmPlanResult(
            success=True, changed=True, joints=posture.joints,
            joint_velocities=_joint_velocities(t, posture.joints, qd0),
            position=P, velocity=V, acceleration=A, windows=[], detour_paths=[], report=posture.report, reasons=[],
            diagnostics=diag,
        )  # fmt: skip
    used_ns = False
    if posture.usable and posture.report.min_clearance > report.min_clearance:
        Q, report, used_ns = posture.joints, posture.report, True  # 3. the detours start from the better posture
    if ns_ok_limits and ns_smooth and tool_err <= 1e-3 and report_ns.min_clearance > report.min_clearance:
        Q, report, used_ns = Q_ns, report_ns, True

    bad = report.clearance < 0.0
    # a window end must be clear by the window's margin plus the planner's buffer (its own validity test)
    end_margin = float(clearance) + buffer + checker.resolution

    def window_spread(w: list[int]) -> np.ndarray:
        # the margin belongs to the colliding samples the window replaces, not to the whole window (a wide
        # envelope elsewhere would inflate the obstacle until no end is ever clear); the final dense check
        # uses every sample's own margin
        return bounding_spread(S[w[0] : w[1] + 1][bad[w[0] : w[1] + 1]])

    def ok_end(k: int, w: list[int]) -> bool:
        return checker.clearance_one(Q[k], end_margin, window_spread(w)) > 0.0

    windows = _windows(bad, ok_end, pad)
    reasons: list[str] = []
    Q_new = Q.copy()
    paths: list[np.ndarray] = []
    lower, upper = arm.lower.copy(), arm.upper.copy()  # IK configurations may sit exactly on a limit
    t1 = time.perf_counter()
    statuses: list[str] = []
    iterations_used, capped = 0, False
    for a, b in windows:
        first_bad = a + int(np.argmax(bad[a : b + 1]))
        obs_j = int(report.obstacle[first_bad])
        shape_name = checker.capsules.names[int(report.shape[first_bad])]
        where = (
            f"obstacle {obs_j} collides with the arm ({shape_name}) at t = {t[first_bad]:.2f} s "
            f"(distance {report.distance[first_bad]:.3f} m, short of its tightened margin by "
            f"{-report.clearance[first_bad]:.3f} m)"
        )
        touching = np.flatnonzero(report.distance[a : b + 1] < 0.0)
        if touching.size:
            k = a + int(touching[0])
            where += f", in contact from t = {t[k]:.2f} s (penetration {-report.distance[a : b + 1].min():.3f} m)"
        if not (ok_end(a, [a, b]) and ok_end(b, [a, b])):
            reasons.append(f"{where}; no collision-free configuration before/after it to detour from")
            statuses.append("blocked ends")
            continue
        if b - a < 4:
            reasons.append(f"{where}; the colliding window is too short to re-plan")
            statuses.append("window too short")
            continue
        # a detour that cannot be re-timed within the joint limits (or smoothed clear of the margin) is planned
        # again with the next seed; the last attempt is bidirectional (RRTConnect, no objective)
        spliced, failure = None, ""
        for attempt in range(max(1, int(attempts))):
            algo_name = "RRTConnect" if attempt == attempts - 1 and attempts > 1 else planner
            path, status, outcome = _solve_joint_detour(
                checker,
                Q[a],
                Q[b],
                float(clearance) + buffer,
                window_spread([a, b]),
                lower,
                upper,
                mean[a : b + 1],
                cov[a : b + 1],
                budget=WorkBudget(
                    max_iterations=int(max_iterations),
                    stall_iterations=stall_iterations,
                    time_cap=float(planning_time),
                ),
                planner=algo_name,
                deviation_weight=deviation_weight,
                regularisation=regularisation,
                seed=int(seed) + 7919 * attempt + 104729 * len(statuses),
                motion_resolution=max(checker.resolution, 2.0 * buffer),
            )
            statuses.append(status)
            iterations_used += outcome.iterations
            capped = capped or outcome.time_capped
            if path is None:
                failure = (
                    f"{where}; OMPL found no collision-free joint-space detour in {outcome.iterations} iterations "
                    f"({outcome.stopped_by}, {status}); move the obstacle"
                )
                continue
            target = _retime(path, Q[a : b + 1])
            pulled = _pull_to_original(target, Q[a : b + 1], checker, float(clearance) + buffer, S[a : b + 1])
            spliced, why = _fit_window(t, Q_new, a, b, pulled, checker, m, S, arm, tool)
            if spliced is None:  # the pulled path did not survive smoothing: the planner's own path
                spliced, why = _fit_window(t, Q_new, a, b, target, checker, m, S, arm, tool)
            failure = f"{where}; the joint-space detour {why}"
            if spliced is not None:
                break
        if spliced is None:
            reasons.append(failure)
            continue
        Q_new = spliced
        paths.append(path)
    if reasons and report_ns.collision_free and ns_ok_limits and ns_smooth:
        # no joint-space detour, but the posture sweep is collision-free within the joint limits with the tool
        # moved off its path where the bounds did not let it follow: the tool follows fk(joints), scored again
        Q_new, paths, windows, reasons, used_ns = Q_ns.copy(), [], [], [], True
        statuses.append(f"null-space posture instead (tool off its path by up to {1000 * tool_err:.1f} mm)")
    if reasons:
        start = _start_blocked(report_ik, report_ns, posture.report, checker, t)
        if start:
            reasons.insert(0, start)
            diag["arm_start_in_collision"] = True
    diag["time_arm_ompl"] = time.perf_counter() - t1
    diag["arm_ompl_status"] = "; ".join(statuses)
    diag["arm_ompl_iterations"] = iterations_used
    diag["arm_ompl_time_capped"] = capped
    diag["arm_windows"] = str([(float(t[a]), float(t[b])) for a, b in windows])
    changed = bool(paths) or used_ns
    final = checker.check_trajectory(Q_new, m, S) if changed else report
    diag["arm_min_clearance"] = final.min_clearance
    if not final.collision_free and not reasons:
        k = int(np.argmin(final.clearance))
        reasons.append(
            f"obstacle {int(final.obstacle[k])} collides with the arm "
            f"({checker.capsules.names[int(final.shape[k])]}) at t = {t[k]:.2f} s"
        )
    P_new, V_new, A_new = P.copy(), V.copy(), A.copy()
    if changed:
        if used_ns:  # the tool follows fk(joints) wherever the posture sweep moved it measurably
            P_fk = arm.tool_positions(Q_new)
            off = np.linalg.norm(P_fk - P, axis=1) > 1e-4
            P_new[off] = P_fk[off]
        for a, b in windows:
            if np.allclose(Q_new[a : b + 1], Q[a : b + 1]):
                continue
            P_new[a : b + 1] = arm.tool_positions(Q_new[a : b + 1])
        V_fd = np.gradient(P_new, t, axis=0)
        A_fd = np.gradient(V_fd, t, axis=0)
        moved = np.any(np.abs(P_new - P) > 0, axis=1)
        grown = np.convolve(moved.astype(float), np.ones(5), mode="same") > 0
        V_new[grown], A_new[grown] = V_fd[grown], A_fd[grown]
    if reasons:
        diag["arm_status"] = "failed"
    elif paths:
        diag["arm_status"] = "joint-space detour"
    else:
        diag["arm_status"] = "null-space posture, tool following fk(joints)" if used_ns else "ok"
    return ArmPlanResult(
        success=not reasons,
        changed=changed,
        joints=Q_new,
        joint_velocities=_joint_velocities(t, Q_new, qd0),
        position=P_new,
        velocity=V_new,
        acceleration=A_new,
        windows=[(int(a), int(b)) for a, b in windows],
        detour_paths=paths,
        report=final,
        reasons=reasons,
        diagnostics=diag,
    )


def _start_blocked(report_ik, report_ns, report_posture, checker, t) -> str:
    """A reason when the first sample is inside an obstacle's margin for every start posture tried (the IK's, the
    null-space sweep's, which places sample 0 freely, and the posture optimisation's), else ``""``."""
    if not (report_ik.clearance[0] < 0.0 and report_ns.clearance[0] < 0.0 and report_posture.clearance[0] < 0.0):
        return ""
    best = max((report_ik, report_ns, report_posture), key=lambda r: r.clearance[0])
    return (
        f"the start configuration is inside the margin of obstacle {int(best.obstacle[0])} "
        f"({checker.capsules.names[int(best.shape[0])]}, distance {best.distance[0]:.3f} m, short by "
        f"{-best.clearance[0]:.3f} m) in every start posture tried (IK, null-space sweep, posture optimisation) at "
        f"t = {t[0]:.2f} s: the request is infeasible where it starts; move the obstacle or the start"
    )


@dataclass(frozen=True)
class _PostureStage:
    success: bool
    usable: bool
    joints: np.ndarray
    report: CollisionReport
    diagnostics: dict


def _optimise_posture_stage(
    t, P, Q, checker, m, S, arm, rotations, buffer: float, time_cap: float, seed: int = 0, starts: int = 3
) -> _PostureStage:
    """:func:`planning.arm_posture.optimise_posture` on the stretch where the arm is within ``buffer`` of its
    margins (padded by 2 s), checked densely, within the joint position/velocity/acceleration limits (finite
    differences) and with the tool within 1 mm and 0.5° of its planned pose.

    The QP is local: when it stalls from the IK joints ``Q`` it is started again (up to ``starts`` in all) from
    the joints the IK gives from other start postures (IK seeds drawn from ``seed``; the tool followed within
    1 mm); the first collision-free result wins, else the one with the largest clearance."""
    from planning.arm_posture import optimise_posture

    started = time.perf_counter()
    dt = float(np.median(np.diff(t)))
    pad = int(np.ceil(2.0 / dt))
    rng = np.random.default_rng([int(seed), 4099])
    best: _PostureStage | None = None
    tried: list[str] = []
    for attempt in range(max(1, int(starts))):
        if attempt > 0:
            first = arm.ik(P[0], None if rotations is None else rotations[0], q0=rng.uniform(arm.lower, arm.upper),
                           restarts=2, seed=seed + attempt)  # fmt: skip
            if not first.success:
                tried.append("IK seed without a solution")
                continue
            jt = arm.cartesian_to_joint(t, P, rotations=rotations, q0=first.q, seeds=0, seed=seed)
            if not jt.success:
                tried.append("IK seed whose joints cannot follow the tool")
                continue
            Q = jt.q
        close = np.flatnonzero(checker.clearance(Q, m, S) < float(buffer) + checker.resolution)
        if close.size == 0:
            close = np.flatnonzero(checker.check_trajectory(Q, m, S).clearance < 0.0)
        if close.size == 0:
            close = np.array([0, t.size - 1])
        window = (max(0, int(close.min()) - pad), min(t.size - 1, int(close.max()) + pad))
        po = optimise_posture(t, P, Q, checker, m, S, arm, window=window, rotations=rotations,
                              target=float(buffer) + checker.resolution,
                              time_cap=max(1.0, time_cap - (time.perf_counter() - started)))  # fmt: skip
        report = checker.check_trajectory(po.joints, m, S)
        ve, ae = joint_limit_violations(t, po.joints, arm.velocity_limit, arm.acceleration_limit)
        usable = ve <= 1e-6 and ae <= 1e-6 and arm.within_limits(po.joints) and po.tool_error <= 1e-3
        usable = usable and po.orientation_error_deg <= 0.5
        tried.append(f"{po.status} after {po.rounds} rounds")
        cand = _PostureStage(bool(usable and report.collision_free), bool(usable), po.joints, report, {
            "arm_posture_window": (float(t[window[0]]), float(t[window[1]])),
            "arm_min_clearance_posture": report.min_clearance,
            "arm_posture_tool_error": po.tool_error,
            "arm_posture_start": attempt,
        })  # fmt: skip
        if best is None or (cand.usable, cand.report.min_clearance) > (best.usable, best.report.min_clearance):
            best = cand
        if cand.success or time.perf_counter() - started > time_cap:
            break
    assert best is not None  # attempt 0 always runs
    best.diagnostics["arm_posture_status"] = "; ".join(tried)
    best.diagnostics["time_arm_posture"] = time.perf_counter() - started
    return best


def _pull_to_original(
    target: np.ndarray,
    original: np.ndarray,
    checker: ArmCollisionChecker,
    margin: float,
    spread: np.ndarray,
    levels: int = 20,
    width: int = 5,
) -> np.ndarray:
    """Pull the re-timed detour back towards the original (IK) joints wherever that stays valid.

    Sample ``k`` becomes ``target_k + β_k (original_k − target_k)`` with ``β_k`` the largest of ``levels``
    values in [0, 1] for which the configuration keeps the planner's clearance and its own sample's chance
    margin, eroded and averaged over
    ``width`` samples so that neighbours move together (continuity).  Every configuration is re-checked by
    the caller's dense check; this only brings the tool back towards the demonstrated behaviour where the
    planner's path wandered off with no obstacle to avoid.

    Parameters
    ----------
    target, original : ndarray, shape (K, nq)
    checker : ArmCollisionChecker
    margin : float
        Deterministic clearance (m), the planner's (clearance + buffer).
    spread : ndarray, shape (K, 3, 3)
        ``z_k²Σ_k`` of each sample (each re-timed configuration knows its time, unlike a planner state).
    levels, width : int
        Number of ``β`` values tried; half-width (samples) of the erosion and averaging.

    Returns
    -------
    ndarray, shape (K, nq)
    """
    from scipy.ndimage import minimum_filter1d, uniform_filter1d

    K = target.shape[0]
    beta = np.zeros(K)
    done = np.zeros(K, dtype=bool)
    for level in np.linspace(1.0, 0.0, levels + 1)[:-1]:
        cand = target + level * (original - target)
        ok = (checker.clearance(cand, margin, spread) > 0.0) & ~done
        beta[ok] = level
        done |= ok
    beta = minimum_filter1d(beta, size=2 * width + 1, mode="nearest")
    beta = np.minimum(beta, uniform_filter1d(beta, size=2 * width + 1, mode="nearest"))
    beta[0] = beta[-1] = 0.0
    return target + beta[:, None] * (original - target)


def _tool_limit_excess(t, Qc, a, b, tool, arm) -> list[str]:
    """Cartesian limits the tool would break with ``fk(Qc)`` in the window (the way the result is scored)."""
    P, V, A, limits = tool
    T = P.shape[0]
    lo, hi = max(0, a - 6), min(T, b + 7)
    Pn = P[lo:hi].copy()
    Pn[a - lo : b + 1 - lo] = arm.tool_positions(Qc[a : b + 1])
    tl = t[lo:hi]
    Vf = np.gradient(Pn, tl, axis=0)
    Af = np.gradient(Vf, tl, axis=0)
    Vn, An = V[lo:hi].copy(), A[lo:hi].copy()
    grown = slice(max(a - 2 - lo, 0), min(b + 3 - lo, hi - lo))
    Vn[grown], An[grown] = Vf[grown], Af[grown]
    jerk = np.diff(An, axis=0) / np.diff(tl)[:, None]
    return limit_violations(Vn, An, limits, jerk=jerk, tol=1e-3)


def _fit_window(t, Q, a, b, target, checker, m, S, arm, tool=None) -> tuple[np.ndarray | None, str]:
    """Smooth the re-timed detour into ``Q[a:b+1]``; the smoothest version passing collision and limits.

    With ``tool = (P, V, A, limits)`` the tool's Cartesian limits (of ``fk(joints)``, as it is scored) must
    hold too."""
    T = Q.shape[0]
    lo, hi = max(0, a - 2), min(T - 1, b + 2)
    fixed = np.array([Q[max(a - 1, 0)], Q[a], Q[b], Q[min(b + 1, T - 1)]])
    last = "could not be smoothed"
    for lam in (1e-3, 1e-2, 1e-1, 1.0, 10.0, np.inf):
        Qc = Q.copy()
        Qc[a + 1 : b] = _smooth_window(fixed, target[1:-1], lam)
        Qc[a + 1 : b] = np.clip(Qc[a + 1 : b], arm.lower, arm.upper)
        rep = checker.check_trajectory(Qc[lo : hi + 1], m[lo : hi + 1], S[lo : hi + 1])
        if not rep.collision_free:
            last = f"clips the arm's margin after re-timing (clearance {rep.min_clearance:.3f} m)"
            continue
        ve, ae = joint_limit_violations(t[lo : hi + 1], Qc[lo : hi + 1], arm.velocity_limit, arm.acceleration_limit)
        if ve > 1e-6 or ae > 1e-6:
            last = (
                f"exceeds the joint limits on the window's timing (velocity {100 * max(ve, 0):.0f} %, "
                f"acceleration {100 * max(ae, 0):.0f} % over); increase duration_scale"
            )
            continue
        if tool is not None and tool[3] is not None:
            excess = _tool_limit_excess(t, Qc, a, b, tool, arm)
            if excess:
                last = f"moves the tool beyond its limits ({excess[0]})"
                continue
        return Qc, ""
    return None, last


# ----------------------------------------------------------------------------------------------------------
# null-space posture: keep the tool on its path, move the rest of the arm away


def nullspace_clearance_sweep(
    t: np.ndarray,
    position: np.ndarray,
    joints: np.ndarray,
    checker: ArmCollisionChecker,
    margin: np.ndarray,
    spread: np.ndarray,
    arm,
    *,
    target: float = 0.01,
    activation: float = 0.12,
    posture_gain: float = 0.05,
    max_step: float = 0.05,
    ramp: float = 0.3,
    iterations: int = 6,
    rate_scale: float = 0.9,
    acceleration_scale: float = 0.8,
    damping: float = 1e-6,
    rotations: np.ndarray | None = None,
) -> np.ndarray:
    """Re-solve the IK sample by sample with whole-arm clearance as a secondary task in the Jacobian's null space.

    With ``rotations`` (T, 3, 3) the task is the full tool pose (position and the log3 orientation error, 1 m
    per rad, :meth:`robots.kinematics.ArmKinematics._error`): 6 task coordinates, a 1-D self-motion.

    The Panda has 7 joints and the tool position 3 coordinates: a 4-D self-motion moves the links without
    moving the tool.  Sample ``k`` starts from ``q_{k−1} + (Q_k − Q_{k−1})`` (the original increment) and
    takes ``iterations`` steps of

    ``Δq = −J⁺ e + N ∇c · α``,  ``N = I − J⁺J``,  ``J⁺ = Jᵀ(JJᵀ + λI)⁻¹``,

    ``e`` the tool error, ``c(q)`` the whole-arm clearance of sample ``k`` (tightened by its own chance margin
    ``√(nᵀS_k n)`` and ``margin_k``; gradient by forward differences, 1e-5 rad), and ``α`` chosen so that the
    linearised clearance reaches ``target + activation`` (capped at ``max_step`` rad per step) whenever ``c`` is below
    it; above it a weak pull ``posture_gain·N(Q_k − q)`` brings the arm back to the original posture; the task
    step is the bounded damped least-squares step of :mod:`robots.kinematics`, and a few task-only steps end
    each sample (the tool back on its path as far as the bounds allow).  The self-motion step is also capped
    by ``½·min(ā)·(t_end − t_k)·Δt`` so that the arm can come to rest with the tool at the goal.  Every
    step stays inside the joint position limits and the velocity/acceleration bounds of the previous step
    (never faster towards a joint limit than ``v² ≤ ā·distance`` allows to brake — half the deceleration, for
    the discrete steps;
    ``rate_scale`` of the velocity and ``acceleration_scale`` of the acceleration limits — head-room for the
    joint controller's transients in closed loop —, backward differences: the rule of
    :meth:`robots.kinematics.ArmKinematics.cartesian_to_joint`).  Sample 0 is solved without rate bounds (the
    arm is placed there).  The caller checks the result densely; nothing is assumed.

    Parameters
    ----------
    t : ndarray, shape (T,)
    position : ndarray, shape (T, 3)
        Tool positions to keep.
    joints : ndarray, shape (T, nq)
        The original IK solution (the posture to return to).
    checker : ArmCollisionChecker
    margin : ndarray, shape (T,)
        Deterministic clearance per sample (m).
    spread : ndarray, shape (T, 3, 3)
        ``z_k²Σ_k``.
    arm : robots.kinematics.ArmKinematics
    target, activation : float
        Clearance (m, beyond the margins) to reach, and the band above it in which the arm already moves away.
    posture_gain, max_step, ramp, iterations, rate_scale, acceleration_scale, damping : float
        ``max_step``: the self-motion (rad, max-norm) one sample may add; ``ramp``: how fast that budget may grow
        from one sample to the next, in units of ``min(ā)·Δt²``.

    Returns
    -------
    ndarray, shape (T, nq)
    """
    t = np.asarray(t, dtype=float)
    Q = np.asarray(joints, dtype=float)
    T, nq = Q.shape
    vmax = rate_scale * arm.velocity_limit
    amax = acceleration_scale * arm.acceleration_limit
    out = np.empty_like(Q)
    eye = np.eye(nq)
    h = 1e-5
    want = float(target) + float(activation)
    brake = 0.5 * float(amax.min())

    def clearance_and_gradient(q: np.ndarray, k: int) -> tuple[float, np.ndarray]:
        batch = np.vstack([q, q + h * eye])
        c = checker.clearance(batch, margin[k], spread[k])
        return float(c[0]), (c[1:] - c[0]) / h

    c_orig = checker.clearance(Q, margin, spread)
    qd_prev = np.zeros(nq)


    moved = 0.0  # self-motion (max-norm, rad) of the previous sample
    for k in range(T):
        on_original = k == 0 or bool(np.all(out[k - 1] == Q[k - 1]))
        if on_original and c_orig[k] >= want:
            out[k] = Q[k]  # nothing near: the original IK solution, untouched
            if k > 0:
                qd_prev = (out[k] - out[k - 1]) / (t[k] - t[k - 1])
            continue
        if k == 0:
            q = Q[0].copy()
            lo, hi = arm.lower, arm.upper
            n_it = 8 * iterations
        else:
            dt = t[k] - t[k - 1]
            # never faster towards a joint limit than it can brake for at half its deceleration: v² ≤ ā·distance
            v_up = np.minimum(vmax, np.sqrt(amax * np.clip(arm.upper - out[k - 1], 0.0, None)))
            v_down = np.minimum(vmax, np.sqrt(amax * np.clip(out[k - 1] - arm.lower, 0.0, None)))
            lo = np.maximum(arm.lower, out[k - 1] + np.maximum(-v_down, qd_prev - amax * dt) * dt)
            hi = np.minimum(arm.upper, out[k - 1] + np.minimum(v_up, qd_prev + amax * dt) * dt)
            stuck = lo > hi  # that joint cannot brake in time: velocity bounds only, for that joint alone
            if stuck.any():
                lo[stuck] = np.maximum(arm.lower, out[k - 1] - vmax * dt)[stuck]
                hi[stuck] = np.minimum(arm.upper, out[k - 1] + vmax * dt)[stuck]
            q = np.clip(out[k - 1] + (Q[k] - Q[k - 1]), lo, hi)
            n_it = iterations
        # the self-motion must be able to stop by the end (the tool does): its step shrinks with the time left
        dt_k = t[k] - t[k - 1] if k > 0 else 1.0
        cap = max_step if k == 0 else min(max_step, brake * (t[-1] - t[k]) * dt_k)
        # one self-motion budget per sample, growing by at most 0.3·min(ā)·Δt² from the previous sample's: the
        # self-motion accelerates gently and leaves the rest of the acceleration bounds to the tool
        budget = 8.0 * cap if k == 0 else min(cap, moved + ramp * float(amax.min()) * dt_k**2)
        moved_k = 0.0
        for _ in range(n_it):
            e, J, _, _ = arm._error(q, position[k], None if rotations is None else rotations[k], 1.0)
            JJ = J @ J.T + damping * np.eye(J.shape[0])
            Jp = J.T @ np.linalg.solve(JJ, np.eye(J.shape[0]))
            N = eye - Jp @ J
            dq = arm._bounded_step(q, e, J, lo, hi, damping)
            c, g = clearance_and_gradient(q, k)
            if c < want:
                ng = N @ g
                gain = float(g @ ng)
                if gain > 1e-12:
                    alpha = (want - c) / gain
                    step = alpha * ng
                    size = float(np.abs(step).max())
                    room = max(budget - moved_k, 0.0)
                    if size > room:
                        step, size = step * (room / size), room
                    dq, moved_k = dq + step, moved_k + size
            elif c > want + 0.01:
                pull = posture_gain * (N @ (Q[k] - q))
                size = float(np.abs(pull).max())
                room = max(budget - moved_k, 0.0)
                if size > room:
                    pull, size = pull * (room / size), room
                dq, moved_k = dq + pull, moved_k + size
            q = np.clip(q + dq, lo, hi)
        moved = moved_k
        for _ in range(iterations):  # the tool back on its path within the step's bounds
            e, J, err, err_r = arm._error(q, position[k], None if rotations is None else rotations[k], 1.0)
            if err <= 1e-6 and err_r <= 1e-6:
                break
            q = np.clip(q + arm._bounded_step(q, e, J, lo, hi, damping), lo, hi)
        if k > 0 and c_orig[k] >= want and float(np.abs(q - Q[k]).max()) < 1e-6:
            q = Q[k].copy()  # back on the original posture
        out[k] = q
        if k > 0:
            qd_prev = (out[k] - out[k - 1]) / (t[k] - t[k - 1])
    return out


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
