"""From a plan request to a reference distribution: validation, obstacles, the Skill's conditioned output.

The heavy lifting — per-phase conditioned primitives for start, goal and via-points, phase durations scaled,
phases stitched C¹, covariances carried along — is :meth:`core.skill.Skill.generate`.  This module validates
the request first (dimensions, finite numbers, via-point phase/``s``/time ranges, obstacle shapes, risk level)
so a bad request fails with a message that says what to change, then wraps the Skill's output as a
:class:`Reference` (symmetrised covariances).  :func:`reference_from_arrays` builds the same object from plain
arrays (synthetic references, tests).

Obstacles (:class:`Sphere`, :class:`Box`) live here because they are part of the request; each can give its
signed distance and its chance-constrained linearisation (:mod:`planning.risk`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from core.errors import ConfigurationError, InfeasibleRequestError
from planning.limits import Limits
from planning.risk import box_halfspaces, sphere_halfspaces, z_quantile

__all__ = [
    "Sphere",
    "Box",
    "PlanRequest",
    "PlannableSkill",
    "Reference",
    "ROBOTS",
    "validate_request",
    "build_reference",
    "reference_from_arrays",
    "obstacle_from_dict",
]

ROBOTS = (None, "uav", "car", "panda")


def _vector(value, name: str, n: int | None = None) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float).reshape(-1) if value is not None else np.zeros(0)
    if arr.size == 0 or (n is not None and arr.size != n):
        raise ConfigurationError(
            f"{name} must have {n if n is not None else 'at least one'} entries, got {arr.size}"
        )
    if not np.all(np.isfinite(arr)):
        raise ConfigurationError(f"{name} must be finite, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class Sphere:
    """Spherical obstacle ``{x: ‖x − c‖ < r}`` (a circle in 2-D).

    Parameters
    ----------
    center : sequence of float, shape (d,)
    radius : float
        Positive.
    """

    center: tuple[float, ...]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vector(self.center, "Sphere.center"))
        r = float(self.radius)
        if not (np.isfinite(r) and r > 0):
            raise ConfigurationError(f"Sphere.radius must be positive and finite, got {self.radius!r}")
        object.__setattr__(self, "radius", r)

    @property
    def n_dims(self) -> int:
        return len(self.center)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point (T, d) to the surface, negative inside; shape (T,)."""
        return np.linalg.norm(np.atleast_2d(points) - np.asarray(self.center), axis=1) - self.radius

    def halfspaces(self, points, covariance, risk, clearance: float = 0.0):
        """Tightened half-spaces ``nᵀx ≥ h`` linearised at ``points`` (see ``risk.sphere_halfspaces``)."""
        return sphere_halfspaces(
            points, covariance, np.asarray(self.center), self.radius, risk, clearance=clearance
        )

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box ``(lower, upper)``."""
        c = np.asarray(self.center)
        return c - self.radius, c + self.radius

    def to_dict(self) -> dict:
        return {"type": "sphere", "center": list(self.center), "radius": self.radius}


@dataclass(frozen=True)
class Box:
    """Axis-aligned box obstacle ``{x: |x − c| < h}`` (component-wise).

    Parameters
    ----------
    center : sequence of float, shape (d,)
    half_extents : sequence of float, shape (d,)
        Positive half side lengths.
    """

    center: tuple[float, ...]
    half_extents: tuple[float, ...]

    def __post_init__(self) -> None:
        c = _vector(self.center, "Box.center")
        h = _vector(self.half_extents, "Box.half_extents", len(c))
        if min(h) <= 0:
            raise ConfigurationError(f"Box.half_extents must be positive, got {list(h)}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "half_extents", h)

    @property
    def n_dims(self) -> int:
        return len(self.center)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance to the box surface (negative inside); shape (T,)."""
        rel = np.abs(np.atleast_2d(points) - np.asarray(self.center)) - np.asarray(self.half_extents)
        outside = np.linalg.norm(np.clip(rel, 0.0, None), axis=1)
        inside = np.minimum(rel.max(axis=1), 0.0)
        return outside + inside

    def halfspaces(self, points, covariance, risk, clearance: float = 0.0):
        """Tightened supporting half-spaces at ``points``; see :func:`planning.risk.box_halfspaces`."""
        return box_halfspaces(
            points,
            covariance,
            np.asarray(self.center),
            np.asarray(self.half_extents),
            risk,
            clearance=clearance,
        )

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c, h = np.asarray(self.center), np.asarray(self.half_extents)
        return c - h, c + h

    def to_dict(self) -> dict:
        return {"type": "box", "center": list(self.center), "half_extents": list(self.half_extents)}


Obstacle = Sphere | Box


def obstacle_from_dict(payload: Mapping[str, Any]) -> Obstacle:
    """Obstacle from ``{"type": "sphere", "center", "radius"}`` or ``{"type": "box", ...}`` (half_extents)."""
    kind = str(payload.get("type", "sphere" if "radius" in payload else "box")).lower()
    if kind == "sphere":
        return Sphere(payload["center"], payload["radius"])
    if kind == "box":
        return Box(payload["center"], payload["half_extents"])
    raise ConfigurationError(f"obstacle type must be 'sphere' or 'box', got {kind!r}")


@dataclass(frozen=True)
class PlanRequest:
    """What the caller wants from a Skill.

    Parameters
    ----------
    start, goal : sequence of float, shape (d,), optional
        New start / goal positions (the Skill's learned ones when None).
    via_points : sequence of dict
        ``{"phase": k, "s": f, "position": [...]}`` (``0 ≤ k < N``, ``0 ≤ f ≤ 1``) or
        ``{"t": seconds, "position": [...]}`` (``0 ≤ t ≤`` the scaled duration).
    duration_scale : float
        Multiplies every phase duration (> 0).
    limits : Limits, optional
        Velocity/acceleration/jerk limits per axis; ``None`` for none.
    obstacles : sequence of Sphere or Box
    risk : float
        Admitted violation probability ``ε`` per constraint and sample, in (0, 0.5).
    dt : float, optional
        Output sample period (the Skill's when None).
    robot : {None, "uav", "car", "panda"}
        ``"panda"`` adds joint trajectories via ``robots.kinematics``; ``"car"`` requires d = 2.
    planning_time : float
        Work (s, nominal) of the tool-space OMPL detour searches, in (0, 60]: the blocked windows share it, each
        search getting ``planning_time · NOMINAL_ITERATION_RATE / windows`` planner iterations, at most
        ``PlanOptions.ompl_max_iterations`` (:func:`planning.ompl_budget.iterations_for`; 10 000 iterations per
        second, which a 2-vCPU Intel Xeon runs in 0.4–0.8 s).  It is not timed: the plan does not depend on the
        machine's load, and a busy machine takes longer for the same plan.  Each search has a wall-clock safety
        cap far above that (:data:`planning.ompl_budget.DETOUR_TIME_CAP`; ``ompl_time_capped`` in the
        diagnostics when hit).  The Panda's joint-space searches, posture optimisation and joint-limit repair
        have their own work budgets and safety caps and ignore it (:func:`planning.arm.refine_arm_trajectory`).
    seed : int
        Seed of every random step (OMPL's samplers): the plan is a function of (skill, request, seed).
    rest_at_ends : bool
        Condition the Skill's reference on zero velocity at the start and at the goal, as :func:`plan` starts
        and ends at rest (and the demonstrations do), so the learned mean and band the plan is measured against
        are consistent with it.  Applied for ProMP skills (exact Eq 25 conditioning); other primitives cannot
        condition velocities and keep their unconditioned end velocities.
    goal_orientation : sequence of 4 float, optional
        Tool orientation at the goal, a quaternion ``[x, y, z, w]`` (normalised; q and −q are one rotation);
        needs a skill learned with orientations.  The plan's orientation is the skill's, conditioned on it
        (:mod:`planning.orientation`); the Panda follows the full pose.
    orientation_limits : Limits, optional
        Angular velocity / acceleration / jerk limits of the tool (rad/s, rad/s², rad/s³ per world axis),
        checked on the plan's orientation; ``None`` for none.
    orientation_tolerance : float
        Degrees the Panda's tool orientation (``fk(joints)``) may deviate from the planned one anywhere along
        the plan (the joint-space detours around obstacles move the tool freely); beyond it the plan is
        infeasible, naming the time and the angle.
    ground : float or None
        Height (m) of the ground plane ``z = ground`` that a ``robot="uav"`` plan keeps its position above
        (other robots ignore it; ``None``: no ground).  A hard, deterministic bound — not tightened by the
        covariance, so a flight may take off from and land on the ground.  The floor of the plan is
        ``min(ground, z_start, z_goal)`` (a recorded take-off sits at z ≈ 0 with millimetres of noise either
        side; the plan never goes deeper than its own ends): the optimiser keeps its knots above it, the OMPL
        detours search above it, and the plan is infeasible (with the time and the depth) when an output sample
        goes below it; a start or goal more than :data:`GROUND_TOLERANCE` below the ground is rejected.
    """

    start: Sequence[float] | None = None
    goal: Sequence[float] | None = None
    via_points: Sequence[Mapping[str, Any]] = ()
    duration_scale: float = 1.0
    limits: Limits | None = None
    obstacles: Sequence[Obstacle] = ()
    risk: float = 0.05
    dt: float | None = None
    robot: str | None = None
    planning_time: float = 1.0
    seed: int = 0
    rest_at_ends: bool = True
    ground: float | None = 0.0
    goal_orientation: Sequence[float] | None = None
    orientation_limits: Limits | None = None
    orientation_tolerance: float = 5.0

    def ground_height(self, n_dims: int) -> float | None:
        """The ground this request's plan keeps above: ``ground`` for a 3-D UAV request, else ``None``."""
        return None if self.robot != "uav" or n_dims != 3 or self.ground is None else float(self.ground)


#: how far (m) a UAV request's start or goal may lie below ``PlanRequest.ground`` (recording noise at take-off
#: and landing) before the request is rejected
GROUND_TOLERANCE = 0.01


def ground_floor(ground: float | None, position: np.ndarray) -> float | None:
    """The height a trajectory ``position`` (T, 3) must keep: ``min(ground, z_0, z_T)`` (None without ground)."""
    if ground is None:
        return None
    return float(min(ground, position[0, 2], position[-1, 2]))


@dataclass(frozen=True)
class Reference:
    """A reference trajectory distribution on a uniform time grid.

    Attributes
    ----------
    t : ndarray, shape (T,)
    mean, velocity, acceleration : ndarray, shape (T, d)
    covariance : ndarray, shape (T, d, d)
        Symmetric.
    phase : ndarray of int, shape (T,)
    dt : float
    phase_times : ndarray, shape (N + 1,)
        Start time of each phase and the end time.
    orientations : ndarray, shape (T, 4), optional
        Tool orientation ``[x, y, z, w]`` (skills learned with orientations).
    angular_velocity : ndarray, shape (T, 3), optional
        World-frame, rad/s.
    """

    t: np.ndarray
    mean: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    covariance: np.ndarray
    phase: np.ndarray
    dt: float
    phase_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    orientations: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None

    @property
    def n_dims(self) -> int:
        return self.mean.shape[1]

    @property
    def std(self) -> np.ndarray:
        """Marginal standard deviations, shape (T, d)."""
        return np.sqrt(np.clip(np.diagonal(self.covariance, axis1=1, axis2=2), 0.0, None))


def reference_from_arrays(
    t: np.ndarray,
    mean: np.ndarray,
    covariance: np.ndarray,
    *,
    phase: np.ndarray | None = None,
    velocity: np.ndarray | None = None,
    acceleration: np.ndarray | None = None,
    orientations: np.ndarray | None = None,
) -> Reference:
    """Validate plain arrays and wrap them as a :class:`Reference` (derivatives by finite differences;
    ``orientations`` (T, 4) quaternions ``[x, y, z, w]``, normalised, with their angular velocity)."""
    t = np.array(t, dtype=float)
    mean = np.array(mean, dtype=float)
    cov = np.array(covariance, dtype=float)
    if mean.ndim != 2 or t.shape != (mean.shape[0],) or mean.shape[0] < 2:
        raise ConfigurationError(f"need t (T,) and mean (T, d) with T >= 2; got {t.shape} and {mean.shape}")
    T, d = mean.shape
    if cov.shape != (T, d, d):
        raise ConfigurationError(f"covariance must have shape ({T}, {d}, {d}), got {cov.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise ConfigurationError("reference arrays must be finite")
    steps = np.diff(t)
    if np.any(steps <= 0):
        raise ConfigurationError("reference times must be strictly increasing")
    dt = float(np.median(steps))
    # uniform spacing; the last step may be shorter (a grid that ends exactly at the duration)
    if np.max(np.abs(steps[:-1] - dt)) > 1e-6 * max(1.0, dt) or steps[-1] > dt * (1 + 1e-6):
        raise ConfigurationError(
            "reference times must be uniformly spaced (only the last step may be shorter)"
        )
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    vel = np.gradient(mean, t, axis=0) if velocity is None else np.array(velocity, dtype=float)
    acc = np.gradient(vel, t, axis=0) if acceleration is None else np.array(acceleration, dtype=float)
    if vel.shape != mean.shape or acc.shape != mean.shape:
        raise ConfigurationError("velocity and acceleration must have the shape of mean")
    ph = np.zeros(T, dtype=int) if phase is None else np.asarray(phase, dtype=int).copy()
    if ph.shape != (T,):
        raise ConfigurationError(f"phase must have shape ({T},), got {ph.shape}")
    starts = [0] + list(np.nonzero(np.diff(ph))[0] + 1)
    phase_times = np.append(t[starts], t[-1])
    quats = omega = None
    if orientations is not None:
        from planning.orientation import angular_velocity

        quats = np.array(orientations, dtype=float)
        if quats.shape != (T, 4) or not np.all(np.isfinite(quats)):
            raise ConfigurationError(f"orientations must be finite with shape ({T}, 4), got {quats.shape}")
        norms = np.linalg.norm(quats, axis=1)
        if np.any(norms < 1e-9):
            raise ConfigurationError(f"orientations[{int(np.argmin(norms))}] has norm 0, which is not a rotation")
        quats = quats / norms[:, None]
        omega = angular_velocity(t, quats)
    return Reference(
        t=t,
        mean=mean,
        velocity=vel,
        acceleration=acc,
        covariance=cov,
        phase=ph,
        dt=dt,
        phase_times=phase_times,
        orientations=quats,
        angular_velocity=omega,
    )


class PlannableSkill(Protocol):
    """What planning needs from a skill — :class:`core.skill.Skill` is one; nothing else is probed.

    Attributes
    ----------
    n_dims, n_phases : int
    phase_durations : ndarray, shape (n_phases,)
        Mean duration of each phase (s): the nominal timing timed via-points are checked against.
    primitive : str
        ``"promp"`` skills condition exactly on velocities (Eq 25), so the reference can be conditioned to
        start and end at rest; other primitives keep their end velocities.
    """

    n_dims: int
    n_phases: int
    phase_durations: np.ndarray
    primitive: str

    def generate(
        self,
        *,
        start: np.ndarray | None = ...,
        goal: np.ndarray | None = ...,
        via_points: Sequence[Mapping[str, Any]] = ...,
        duration_scale: float = ...,
        dt: float | None = ...,
        goal_orientation: np.ndarray | None = ...,
    ) -> Any:
        """A trajectory distribution with ``t``, ``mean``, ``velocity``, ``acceleration``, ``covariance``,
        ``phase`` (per sample), and ``orientations`` (None for a skill without orientation)."""
        ...


def validate_request(
    request: PlanRequest, n_dims: int, n_phases: int | None = None, total_duration: float | None = None
) -> None:
    """Check a request against a Skill's dimension and phases; raise with every problem listed.

    Parameters
    ----------
    request : PlanRequest
    n_dims : int
        The Skill's position dimension ``d``.
    n_phases : int, optional
        Number of phases (checks via-point phase indices).
    total_duration : float, optional
        The Skill's nominal duration (s); timed via-points must fall inside it times ``duration_scale``.

    Raises
    ------
    ConfigurationError
        Malformed values (wrong length, non-finite, out-of-range options); ``str`` lists all problems.
    """
    problems: list[str] = []

    def vec(value, name):
        try:
            return np.asarray(_vector(value, name, n_dims))
        except (ConfigurationError, TypeError, ValueError) as exc:
            problems.append(str(exc) if isinstance(exc, ConfigurationError) else f"{name} must be numbers")
            return None

    if request.ground is not None and not (
        isinstance(request.ground, int | float) and not isinstance(request.ground, bool) and np.isfinite(request.ground)
    ):
        problems.append(f"ground must be a finite height in metres or None, got {request.ground!r}")
    if request.goal_orientation is not None:
        from planning.orientation import check_quaternion

        try:
            check_quaternion(request.goal_orientation)
        except ConfigurationError as exc:
            problems.append(str(exc))
    if request.orientation_limits is not None:
        if not isinstance(request.orientation_limits, Limits):
            problems.append("orientation_limits must be a Limits (rad/s, rad/s², rad/s³) or None")
        else:
            try:
                request.orientation_limits.arrays(3)
            except ConfigurationError as exc:
                problems.append(f"orientation_limits: {exc}")
    tol = request.orientation_tolerance
    if not (isinstance(tol, int | float) and np.isfinite(tol) and tol > 0):
        problems.append(f"orientation_tolerance must be a positive number of degrees, got {tol!r}")
    if request.start is not None:
        vec(request.start, "start")
    if request.goal is not None:
        vec(request.goal, "goal")
    scale = request.duration_scale
    if not (isinstance(scale, int | float) and np.isfinite(scale) and scale > 0):
        problems.append(f"duration_scale must be a positive number, got {scale!r}")
        scale = 1.0
    for i, vp in enumerate(request.via_points):
        if not isinstance(vp, Mapping) or "position" not in vp:
            problems.append(f"via_points[{i}] must be a dict with 'position' and either 'phase'+'s' or 't'")
            continue
        vec(vp["position"], f"via_points[{i}].position")
        if "t" in vp:
            tv = vp["t"]
            if not (isinstance(tv, int | float) and np.isfinite(tv) and tv >= 0):
                problems.append(f"via_points[{i}].t must be a non-negative number of seconds, got {tv!r}")
            elif total_duration is not None and tv > total_duration * scale + 1e-9:
                problems.append(
                    f"via_points[{i}].t = {tv} s is after the end of the trajectory "
                    f"({total_duration * scale:.3f} s); use a smaller t or a larger duration_scale"
                )
        elif "phase" in vp:
            k, s = vp["phase"], vp.get("s", 0.5)
            if not isinstance(k, int | np.integer) or k < 0 or (n_phases is not None and k >= n_phases):
                problems.append(f"via_points[{i}].phase must be an integer in [0, {n_phases}), got {k!r}")
            if not (isinstance(s, int | float) and np.isfinite(s) and 0.0 <= s <= 1.0):
                problems.append(f"via_points[{i}].s must lie in [0, 1], got {s!r}")
        else:
            problems.append(f"via_points[{i}] needs 'phase' (with 's') or 't'")
    risk = request.risk
    try:
        z_quantile(np.asarray(risk, dtype=float))
        if np.any(np.asarray(risk, dtype=float) >= 0.5):
            problems.append(f"risk must be below 0.5 (tightening is then positive), got {risk!r}")
    except (ConfigurationError, TypeError, ValueError):
        problems.append(f"risk must lie strictly between 0 and 0.5, got {risk!r}")
    if request.dt is not None and not (
        isinstance(request.dt, int | float) and np.isfinite(request.dt) and 0 < request.dt <= 1.0
    ):
        problems.append(f"dt must be a positive number of seconds (at most 1), got {request.dt!r}")
    if request.robot not in ROBOTS:
        problems.append(f"robot must be one of {ROBOTS}, got {request.robot!r}")
    elif request.robot == "car" and n_dims != 2:
        problems.append(f"robot='car' needs a 2-D skill (x, y), this one has d = {n_dims}")
    elif request.robot in ("uav", "panda") and n_dims != 3:
        problems.append(f"robot={request.robot!r} needs a 3-D skill, this one has d = {n_dims}")
    pt = request.planning_time
    if not (isinstance(pt, int | float) and np.isfinite(pt) and 0 < pt <= 60):
        problems.append(f"planning_time must be in (0, 60] seconds, got {pt!r}")
    if isinstance(request.seed, bool) or not isinstance(request.seed, int | np.integer) or request.seed < 0:
        problems.append(f"seed must be a non-negative integer, got {request.seed!r}")
    for i, ob in enumerate(request.obstacles):
        if not isinstance(ob, Sphere | Box):
            problems.append(f"obstacles[{i}] must be a Sphere or a Box, got {type(ob).__name__}")
        elif ob.n_dims != n_dims:
            problems.append(f"obstacles[{i}] has {ob.n_dims} coordinates but the skill has {n_dims}")
    if request.limits is not None:
        if not isinstance(request.limits, Limits):
            problems.append("limits must be a planning.Limits")
        else:
            try:
                request.limits.arrays(n_dims)
                request.limits.position_bounds(n_dims)
            except ConfigurationError as exc:
                problems.append(str(exc))
    if problems:
        raise ConfigurationError("invalid plan request: " + "; ".join(problems))


def build_reference(skill: PlannableSkill, request: PlanRequest) -> Reference:
    """Validate ``request`` against ``skill`` and return the Skill's conditioned reference.

    Parameters
    ----------
    skill : PlannableSkill
        E.g. a :class:`core.skill.Skill`.
    request : PlanRequest

    Returns
    -------
    Reference

    Raises
    ------
    ConfigurationError
        The request is malformed.
    InfeasibleRequestError
        The Skill cannot be conditioned as asked (its own error, with reasons).
    """
    n_dims = int(skill.n_dims)
    validate_request(request, n_dims, int(skill.n_phases), float(np.sum(skill.phase_durations)))
    via = [dict(vp) for vp in request.via_points]
    for vp in via:
        vp["position"] = [float(v) for v in np.asarray(vp["position"], dtype=float).reshape(-1)]
    if request.rest_at_ends and skill.primitive == "promp":
        n_phases = int(skill.n_phases)
        rest = [0.0] * n_dims
        via = [{"phase": 0, "s": 0.0, "velocity": rest}, *via, {"phase": n_phases - 1, "s": 1.0, "velocity": rest}]
    # goal_orientation only when asked for: a skill without orientation need not take the argument
    goal_q = request.goal_orientation
    extra = {} if goal_q is None else {"goal_orientation": np.asarray(goal_q, dtype=float)}
    try:
        gen = skill.generate(
            start=None if request.start is None else np.asarray(request.start, dtype=float),
            goal=None if request.goal is None else np.asarray(request.goal, dtype=float),
            via_points=via,
            duration_scale=float(request.duration_scale),
            dt=request.dt,
            **extra,
        )
    except InfeasibleRequestError:
        raise
    ref = reference_from_arrays(
        gen.t, gen.mean, gen.covariance, phase=gen.phase, velocity=gen.velocity, acceleration=gen.acceleration,
        orientations=getattr(gen, "orientations", None),
    )  # fmt: skip
    return ref
