"""Request (``*Create``/``*Request``) and response (``*Public``) schemas of the HTTP API, with declared limits.

Every number a client sends must be finite: pydantic would accept ``NaN`` (and the string ``"nan"``) as a float, so
float fields use :data:`Finite` (``allow_inf_nan=False``).  ``null`` inside demonstration positions and channels
marks a missing sample, as in the JSON files ``core.demos.load_demonstrations`` reads.  The limits below are hard
caps on what one request may ask for; bodies are also capped in bytes (``CADENCE_MAX_BODY_BYTES`` → 413).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

MAX_DEMONSTRATIONS = 50
MAX_SAMPLES = 20_000
MAX_TOTAL_SAMPLES = 200_000
MAX_DIMS = 12
MAX_CHANNELS = 8
MAX_CHANNEL_WIDTH = 16
MAX_VIA_POINTS = 32
MAX_OBSTACLES = 64
MAX_TRAJECTORY_SAMPLES = 20_000
MAX_PHASES = 12
MAX_SIMULATED_SECONDS = 120.0

Finite = Annotated[float, Field(allow_inf_nan=False)]
PositiveFinite = Annotated[float, Field(allow_inf_nan=False, gt=0)]
NonNegativeFinite = Annotated[float, Field(allow_inf_nan=False, ge=0)]
Vector = Annotated[list[Finite], Field(min_length=1, max_length=MAX_DIMS)]
Row = Annotated[list[Finite | None], Field(min_length=1, max_length=MAX_DIMS)]
ChannelRow = Annotated[list[Finite | None], Field(min_length=1, max_length=MAX_CHANNEL_WIDTH)]
QuaternionRow = Annotated[list[Finite | None], Field(min_length=4, max_length=4)]
Quaternion = Annotated[
    list[Finite], Field(min_length=4, max_length=4, description="a rotation as a quaternion [x, y, z, w]")
]
MIN_QUATERNION_NORM = 1e-9  # the smallest norm accepted as a rotation (core.rotations.MIN_NORM)
Robot = Literal["uav", "car", "panda", "none"]
Identifier = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# ================================================================================================= errors


class FieldError(BaseModel):
    field: str = Field(description="dotted path of the offending field, e.g. body.demonstrations.0.positions")
    message: str


class ErrorPublic(BaseModel):
    """Every 4xx answer: a message saying what to change, plus per-field errors or planner reasons."""

    detail: str
    errors: list[FieldError] | None = None
    reasons: list[str] | None = None


# ================================================================================================= skills


def _quaternion_norm(row: Sequence[float]) -> float:
    return math.sqrt(sum(v * v for v in row))


def check_quaternion_rows(rows: Sequence[Sequence[float | None]], n: int) -> None:
    """One quaternion per position row; each either four nulls (a gap) or four numbers of non-zero norm."""
    if len(rows) != n:
        raise ValueError(f"{len(rows)} orientations for {n} position rows; give one quaternion [x, y, z, w] per row")
    for i, row in enumerate(rows):
        missing = sum(v is None for v in row)
        if missing == 4:
            continue
        if missing:
            raise ValueError(f"orientations[{i}] is partly null; a missing sample is a row of four nulls")
        norm = _quaternion_norm(row)  # type: ignore[arg-type]
        if norm < MIN_QUATERNION_NORM:
            raise ValueError(f"orientations[{i}] = {list(row)} has norm {norm:.3g}, which is not a rotation")


def check_quaternion(q: Sequence[float], what: str) -> None:
    """A quaternion of non-zero norm."""
    norm = _quaternion_norm(q)
    if norm < MIN_QUATERNION_NORM:
        raise ValueError(f"{what} = {list(q)} has norm {norm:.3g}, which is not a rotation; give [x, y, z, w]")


class DemonstrationCreate(_Strict):
    positions: Annotated[list[Row], Field(min_length=2, max_length=MAX_SAMPLES)] = Field(
        description="(T, d) positions, time-major; null marks a missing sample"
    )
    timestamps: Annotated[list[Finite], Field(min_length=2, max_length=MAX_SAMPLES)] | None = Field(
        default=None, description="per-sample times in seconds, strictly increasing (else dt is used)"
    )
    dt: PositiveFinite | None = Field(default=None, le=10.0, description="this demonstration's sample period (s)")
    channels: (
        Annotated[dict[str, Annotated[list[ChannelRow], Field(max_length=MAX_SAMPLES)]], Field(max_length=MAX_CHANNELS)]
        | None
    ) = Field(default=None, description="extra named channels, (T, k) each, same sampling as positions")
    orientations: Annotated[list[QuaternionRow], Field(min_length=2, max_length=MAX_SAMPLES)] | None = Field(
        default=None,
        description="(T, 4) tool orientations as quaternions [x, y, z, w], one per position row (any norm but 0: "
        "they are normalised; q and -q are the same rotation); a row of four nulls marks a missing sample",
    )
    name: Annotated[str, Field(max_length=100)] | None = None

    @field_validator("orientations")
    @classmethod
    def _rotations(cls, rows: list[list[float | None]] | None, info: ValidationInfo) -> list[list[float | None]] | None:
        positions = info.data.get("positions")
        if rows is not None and positions is not None:
            check_quaternion_rows(rows, len(positions))
        return rows

    @model_validator(mode="after")
    def _consistent(self) -> DemonstrationCreate:
        n = len(self.positions)
        d = len(self.positions[0])
        for i, row in enumerate(self.positions):
            if len(row) != d:
                raise ValueError(
                    f"positions[{i}] has {len(row)} values but positions[0] has {d}; every row needs d = {d} values"
                )
        if self.timestamps is not None:
            if self.dt is not None:
                raise ValueError("give dt or timestamps for a demonstration, not both")
            if len(self.timestamps) != n:
                raise ValueError(f"{len(self.timestamps)} timestamps for {n} position rows; give one per row")
            for k in range(1, n):
                if self.timestamps[k] <= self.timestamps[k - 1]:
                    raise ValueError(
                        f"timestamps must be strictly increasing; timestamps[{k}] = {self.timestamps[k]} follows "
                        f"timestamps[{k - 1}] = {self.timestamps[k - 1]}"
                    )
        valid = sum(1 for row in self.positions if all(v is not None for v in row))
        if valid < 2:
            raise ValueError("positions need at least 2 rows without null values")
        for key, rows in (self.channels or {}).items():
            if not key or len(key) > 64:
                raise ValueError("channel names must be 1 to 64 characters")
            if len(rows) != n:
                raise ValueError(f"channel {key!r} has {len(rows)} rows but positions have {n}")
            width = len(rows[0])
            if any(len(r) != width for r in rows):
                raise ValueError(f"channel {key!r}: every row needs the same number of values ({width})")
        return self


class SkillConfig(_Strict):
    n_phases: Literal["auto"] | Annotated[int, Field(ge=2, le=MAX_PHASES)] = Field(
        default="auto", description='number of phases N, or "auto" to select N* by AE + BIC'
    )
    primitive: Literal["promp", "gmr", "dmp"] = "promp"
    learn_weights: bool = Field(
        default=False,
        description="calibrate the saliency weights with CMA-ES (off by default: with the default observations "
        "they act only on the keyframe candidates and CMA-ES returns the equal weights)",
    )
    refine_onsets: bool = Field(
        default=False,
        description="move dwell/move boundaries onto the movement's onset or end (core.onsets; helps on "
        "demonstrations with pauses between moves)",
    )
    robot: Robot = Field(default="none", description="default robot for trajectories and simulations")
    seed: int = Field(default=0, ge=0, le=2**31 - 1)


class SkillCreate(_Strict):
    name: Annotated[str, Field(min_length=1, max_length=100)]
    dt: PositiveFinite | None = Field(
        default=None, le=10.0, description="sample period for demonstrations without their own dt or timestamps"
    )
    demonstrations: Annotated[list[DemonstrationCreate], Field(min_length=2, max_length=MAX_DEMONSTRATIONS)]
    config: SkillConfig = Field(default_factory=SkillConfig)

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        json_schema_extra={
            "examples": [
                {
                    "name": "reach",
                    "dt": 0.1,
                    "demonstrations": [
                        {
                            "positions": [
                                [0.0, 0.0],
                                [0.1, 0.0],
                                [0.3, 0.1],
                                [0.6, 0.3],
                                [0.8, 0.6],
                                [0.9, 0.9],
                                [1.0, 1.0],
                                [1.0, 1.0],
                            ]
                        },
                        {
                            "positions": [
                                [0.0, 0.1],
                                [0.1, 0.1],
                                [0.2, 0.2],
                                [0.5, 0.3],
                                [0.8, 0.5],
                                [0.9, 0.8],
                                [1.0, 1.0],
                                [1.0, 1.0],
                            ]
                        },
                    ],
                    "config": {"n_phases": 2, "primitive": "promp", "learn_weights": False, "seed": 0},
                }
            ]
        },
    )

    @model_validator(mode="after")
    def _consistent(self) -> SkillCreate:
        dims = {len(d.positions[0]) for d in self.demonstrations}
        if len(dims) > 1:
            detail = ", ".join(f"[{i}]: d={len(d.positions[0])}" for i, d in enumerate(self.demonstrations))
            raise ValueError(f"demonstrations must all have the same dimension ({detail})")
        with_q = [d.orientations is not None for d in self.demonstrations]
        if any(with_q) and not all(with_q):
            missing = ", ".join(f"[{i}]" for i, has in enumerate(with_q) if not has)
            raise ValueError(
                f"either every demonstration carries orientations or none does; missing in demonstrations {missing}"
            )
        for i, demo in enumerate(self.demonstrations):
            if demo.dt is None and demo.timestamps is None and self.dt is None:
                raise ValueError(
                    f"demonstrations[{i}] has neither dt nor timestamps; give a top-level dt or per-demo timing"
                )
        total = sum(len(d.positions) for d in self.demonstrations)
        if total > MAX_TOTAL_SAMPLES:
            raise ValueError(f"{total} samples in total; at most {MAX_TOTAL_SAMPLES} per skill")
        # Every demonstration is resampled to one common period (the median of their sample periods): bound the
        # resampled lengths too, or a few irregular timestamps could ask for billions of samples.
        spans, periods = [], []
        for d in self.demonstrations:
            if d.timestamps is not None:
                periods.append(statistics.median(b - a for a, b in zip(d.timestamps, d.timestamps[1:])))
                spans.append(d.timestamps[-1] - d.timestamps[0])
            else:
                period = d.dt if d.dt is not None else float(self.dt or 1.0)
                periods.append(period)
                spans.append(period * (len(d.positions) - 1))
        common = statistics.median(periods)
        for i, span in enumerate(spans):
            n = span / common + 1
            if n > 2 * MAX_SAMPLES:
                raise ValueError(
                    f"demonstrations[{i}] lasts {span:.6g} s, which is {int(n)} samples at the common period "
                    f"{common:.6g} s (the median of the demonstrations' periods); at most {2 * MAX_SAMPLES}: "
                    "give the demonstrations similar sample periods"
                )
        return self

    @property
    def total_samples(self) -> int:
        return sum(len(d.positions) for d in self.demonstrations)


class SkillCreated(BaseModel):
    skill_id: str
    status: str
    job_id: str
    job_url: str
    skill_url: str


class ProgressPublic(BaseModel):
    model_config = ConfigDict(extra="allow")

    stage: str = Field(description="queued, starting, loading, the training stage reported by learn_skill, done")
    em_iteration: int | None = None
    cma_generation: int | None = None
    updated_at: float | None = None


class DurationPublic(BaseModel):
    model_config = ConfigDict(extra="allow")

    phase: int
    family: str | None = None
    params: Any = None
    mean_s: float | None = None
    std_s: float | None = None


class BoundaryPublic(BaseModel):
    demonstration: int
    name: str
    samples: list[int] = Field(description="first sample of phases 2..N on the common time grid")
    seconds: list[float]


class SelectionPublic(BaseModel):
    n_values: list[int] | None = None
    ae: list[float | None] | None = None
    bic: list[float | None] | None = None
    ae_norm: list[float | None] | None = None
    bic_norm: list[float | None] | None = None
    j: list[float | None] | None = None
    best: int | None = None


class SkillPublic(BaseModel):
    id: str
    skill_id: str
    name: str
    status: Literal["queued", "training", "ready", "failed"]
    reason: str | None = Field(default=None, description="why it failed, or a note such as taken over by a worker")
    requeued: int = Field(default=0, description="how often training was released or taken over by another worker")
    created_at: float
    updated_at: float
    config: SkillConfig
    n_demonstrations: int
    n_dims: int
    has_orientation: bool | None = Field(
        default=None,
        description="learned with orientations (trajectories then carry them, goal_orientation is accepted); "
        "known once the skill is ready",
    )
    job_id: str | None = None
    progress: ProgressPublic | None = None
    n_phases: int | None = None
    dt: float | None = None
    primitive: str | None = None
    durations: list[DurationPublic] | None = None
    boundaries: list[BoundaryPublic] | None = None
    weights: dict[str, float] | None = None
    selection: SelectionPublic | None = None
    view_url: str | None = Field(default=None, description="the skill viewer (HTML), when the skill is ready")


class SkillList(BaseModel):
    items: list[SkillPublic]
    total: int = Field(description="skills of this API key")
    limit: int
    next_cursor: str | None = Field(default=None, description="pass as ?cursor= for the next page")
    next: str | None = Field(default=None, description="URL of the next page")


class AttemptPublic(BaseModel):
    attempt: int
    worker: str
    claimed_at: float
    heartbeat_at: float
    ended_at: float | None
    outcome: str | None = Field(description="done, failed, released, lease expired; null while running")


class JobPublic(BaseModel):
    id: str
    skill_id: str
    kind: str
    status: Literal["queued", "running", "done", "failed"]
    attempt: int
    requeued: int
    progress: ProgressPublic
    error: str | None
    created_at: float
    started_at: float | None
    finished_at: float | None
    lease_owner: str | None = Field(default=None, description="the worker holding the job while it runs")
    lease_expires_at: float | None = None
    attempts: list[AttemptPublic] = Field(default_factory=list, description="who trained it, when, and how it ended")


# ================================================================================================= trajectories


AxisLimit = PositiveFinite | Annotated[list[PositiveFinite], Field(min_length=1, max_length=MAX_DIMS)]


class LimitsIn(_Strict):
    velocity: AxisLimit | None = Field(default=None, description="m/s, one value or one per axis")
    acceleration: AxisLimit | None = None
    jerk: AxisLimit | None = None


AngularLimit = PositiveFinite | Annotated[list[PositiveFinite], Field(min_length=3, max_length=3)]


class OrientationLimitsIn(_Strict):
    """Angular limits per world axis (x, y, z): one value for all three or three values."""

    velocity: AngularLimit | None = Field(default=None, description="rad/s")
    acceleration: AngularLimit | None = Field(default=None, description="rad/s²")
    jerk: AngularLimit | None = Field(default=None, description="rad/s³")


class SphereIn(_Strict):
    type: Literal["sphere"] = "sphere"
    center: Vector
    radius: PositiveFinite


class BoxIn(_Strict):
    type: Literal["box"] = "box"
    center: Vector
    half_extents: Annotated[list[PositiveFinite], Field(min_length=1, max_length=MAX_DIMS)]

    @model_validator(mode="after")
    def _same_length(self) -> BoxIn:
        if len(self.center) != len(self.half_extents):
            raise ValueError(f"half_extents needs {len(self.center)} values, like center")
        return self


Obstacle = Annotated[SphereIn | BoxIn, Field(discriminator="type")]


class ViaPointIn(_Strict):
    position: Vector
    phase: Annotated[int, Field(ge=0, le=MAX_PHASES - 1)] | None = Field(default=None, description="0-based phase")
    fraction: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] | None = Field(
        default=None, description="in-phase fraction s in [0, 1]"
    )
    t: Annotated[float, Field(ge=0.0, le=3600.0, allow_inf_nan=False)] | None = Field(
        default=None, description="time in seconds from the start"
    )

    @model_validator(mode="after")
    def _when(self) -> ViaPointIn:
        by_phase = self.phase is not None or self.fraction is not None
        if by_phase and self.t is not None:
            raise ValueError("give either phase and fraction, or t, not both")
        if by_phase and (self.phase is None or self.fraction is None):
            raise ValueError("a via-point placed in semantic time needs both phase and fraction")
        if not by_phase and self.t is None:
            raise ValueError("a via-point needs phase and fraction, or t")
        return self


class TrajectoryRequest(_Strict):
    start: Vector | None = None
    goal: Vector | None = None
    goal_orientation: Quaternion | None = Field(
        default=None,
        description="orientation at the end, a quaternion [x, y, z, w] (normalised; q and -q are the same "
        "rotation); needs a skill learned from demonstrations with orientations",
    )
    via_points: Annotated[list[ViaPointIn], Field(max_length=MAX_VIA_POINTS)] = Field(default_factory=list)
    duration_scale: Annotated[float, Field(ge=0.1, le=10.0, allow_inf_nan=False)] = 1.0
    limits: LimitsIn | None = None
    orientation_limits: OrientationLimitsIn | None = Field(
        default=None, description="angular limits of the tool (skills with orientation), checked on the plan"
    )
    orientation_tolerance: Annotated[float, Field(gt=0.0, le=180.0, allow_inf_nan=False)] = Field(
        default=5.0, description="degrees the Panda's tool orientation may deviate from the planned one"
    )
    obstacles: Annotated[list[Obstacle], Field(max_length=MAX_OBSTACLES)] = Field(default_factory=list)
    risk: Annotated[float, Field(gt=0.0, lt=0.5, allow_inf_nan=False)] = Field(
        default=0.05, description="risk level ε: admitted probability of violating a constraint"
    )
    dt: Annotated[float, Field(ge=0.001, le=1.0, allow_inf_nan=False)] | None = None
    robot: Robot | None = Field(default=None, description="defaults to the skill's configured robot")
    planning_time: Annotated[float, Field(gt=0.0, le=5.0, allow_inf_nan=False)] = Field(
        default=1.0,
        description="work budget (nominal s, turned into planner iterations: planning.ompl_budget.iterations_for) "
        "shared by the tool-space detour searches; not timed, so the plan does not depend on machine load",
    )
    seed: int = Field(
        default=0, ge=0, le=2**31 - 1, description="seed of the planner's random steps: same request, same plan"
    )

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        json_schema_extra={
            "examples": [
                {
                    "goal": [1.0, 1.2],
                    "via_points": [{"phase": 0, "fraction": 1.0, "position": [0.5, 0.4]}],
                    "limits": {"velocity": 2.0, "acceleration": 5.0},
                    "obstacles": [{"type": "sphere", "center": [0.6, 0.6], "radius": 0.1}],
                    "risk": 0.05,
                }
            ]
        },
    )

    @field_validator("goal_orientation")
    @classmethod
    def _rotation(cls, q: list[float] | None) -> list[float] | None:
        if q is not None:
            check_quaternion(q, "goal_orientation")
        return q

    def dims_used(self) -> dict[str, int]:
        """Field name → dimension it was given with (for checking against the skill's d)."""
        out: dict[str, int] = {}
        if self.start is not None:
            out["start"] = len(self.start)
        if self.goal is not None:
            out["goal"] = len(self.goal)
        for i, v in enumerate(self.via_points):
            out[f"via_points.{i}.position"] = len(v.position)
        for i, o in enumerate(self.obstacles):
            out[f"obstacles.{i}.center"] = len(o.center)
        if self.limits is not None:
            for name in ("velocity", "acceleration", "jerk"):
                value = getattr(self.limits, name)
                if isinstance(value, list):
                    out[f"limits.{name}"] = len(value)
        return out


class RiskSummaryPublic(BaseModel):
    model_config = ConfigDict(extra="allow")


class TrajectoryPublic(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: str
    skill_id: str
    created_at: float
    t: list[float]
    position: list[list[float | None]]
    velocity: list[list[float | None]]
    acceleration: list[list[float | None]]
    std: list[list[float | None]]
    phase: list[int]
    joints: list[list[float | None]] | None = None
    joint_velocities: list[list[float | None]] | None = None
    orientations: list[list[float]] | None = Field(
        default=None,
        description="(T, 4) planned tool orientation per sample, quaternions [x, y, z, w] (skills with one; "
        "what the Panda follows and the simulation tracks)",
    )
    angular_velocity: list[list[float]] | None = Field(
        default=None, description="(T, 3) world-frame angular velocity per sample, rad/s (skills with orientation)"
    )
    angular_std_deg: list[list[float]] | None = Field(
        default=None, description="(T, 3) learned standard deviation about each body axis, degrees"
    )
    risk: dict[str, Any] | None = None
    feasible: bool
    reasons: list[str]
    robot: str | None = None


# ================================================================================================= risk


class PhaseEnvelopePublic(BaseModel):
    phase: int
    t_start: float
    t_end: float
    n_samples: int
    mean_std: list[float | None]
    max_std: list[float | None]
    lower: list[float | None] = Field(description="smallest lower bound over the phase, per axis")
    upper: list[float | None] = Field(description="largest upper bound over the phase, per axis")


class RiskEnvelopePublic(BaseModel):
    skill_id: str
    confidence: float
    t: list[float]
    mean: list[list[float | None]]
    std: list[list[float | None]]
    lower: list[list[float | None]]
    upper: list[list[float | None]]
    phase: list[int]
    covariance: list[list[list[float | None]]] | None = None
    joint_radius: float | None = Field(
        default=None, description="r of the joint region (x − mean)ᵀ covariance⁻¹ (x − mean) ≤ r² at `confidence` "
        "(the skill's calibrated radius; the band lower/upper is per axis)"
    )
    phases: list[PhaseEnvelopePublic]


class RiskScoreRequest(_Strict):
    position: Annotated[list[Vector], Field(min_length=2, max_length=MAX_TRAJECTORY_SAMPLES)]
    t: Annotated[list[Finite], Field(min_length=2, max_length=MAX_TRAJECTORY_SAMPLES)] | None = Field(
        default=None, description="sample times; default: the skill's mean timing stretched to the length"
    )
    confidence: Annotated[float, Field(gt=0.0, lt=1.0, allow_inf_nan=False)] = 0.95
    risk: Annotated[float, Field(gt=0.0, lt=0.5, allow_inf_nan=False)] = 0.05
    limits: LimitsIn | None = None
    obstacles: Annotated[list[Obstacle], Field(max_length=MAX_OBSTACLES)] = Field(default_factory=list)
    velocity: Annotated[list[Vector], Field(min_length=2, max_length=MAX_TRAJECTORY_SAMPLES)] | None = Field(
        default=None, description="per sample (default: finite differences of the positions)"
    )
    acceleration: Annotated[list[Vector], Field(min_length=2, max_length=MAX_TRAJECTORY_SAMPLES)] | None = Field(
        default=None, description="per sample (default: finite differences of the velocities)"
    )
    trajectory_request: TrajectoryRequest | None = Field(
        default=None,
        description="the request the trajectory answers (start, goal, via-points, duration, robot, risk, limits, "
        "obstacles): it is then scored exactly as POST /trajectories checks its answer; leave risk, limits and "
        "obstacles above at their defaults",
    )

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        json_schema_extra={
            "examples": [
                {
                    "position": [[0.0, 0.0], [0.4, 0.3], [0.8, 0.1], [1.0, 0.0]],
                    "t": [0.0, 0.6, 1.2, 1.8],
                    "confidence": 0.95,
                    "limits": {"velocity": 2.0},
                    "obstacles": [{"type": "sphere", "center": [0.5, 0.5], "radius": 0.1}],
                }
            ]
        },
    )

    @model_validator(mode="after")
    def _consistent(self) -> RiskScoreRequest:
        d = len(self.position[0])
        for i, row in enumerate(self.position):
            if len(row) != d:
                raise ValueError(f"position[{i}] has {len(row)} values but position[0] has {d}")
        if self.t is not None:
            if len(self.t) != len(self.position):
                raise ValueError(f"{len(self.t)} times for {len(self.position)} positions; give one per row")
            if any(b <= a for a, b in zip(self.t, self.t[1:])):
                raise ValueError("t must be strictly increasing")
        for name in ("velocity", "acceleration"):
            rows = getattr(self, name)
            if rows is not None and (len(rows) != len(self.position) or any(len(r) != d for r in rows)):
                raise ValueError(f"{name} must have one row of {d} values per position")
        if self.trajectory_request is not None and (self.limits is not None or self.obstacles or self.risk != 0.05):
            raise ValueError("give risk, limits and obstacles either at the top level or in trajectory_request")
        return self


class ConstraintViolationPublic(BaseModel):
    model_config = ConfigDict(extra="allow")

    constraint: str
    count: int
    first_t: float | None = None
    max_probability: float | None = None


class RiskScorePublic(BaseModel):
    skill_id: str
    confidence: float
    mahalanobis: list[float | None]
    max_mahalanobis: float | None
    mean_mahalanobis: float | None
    probability_outside: list[float | None]
    max_probability_outside: float | None
    fraction_outside_envelope: float
    violations: list[ConstraintViolationPublic]
    acceptable: bool = Field(
        description="no check violated — the same checks, and so the same verdict, as POST /trajectories' "
        "feasible for that trajectory (leaving the envelope is reported, not a violation)"
    )


# ================================================================================================= simulations


class PushIn(_Strict):
    time: Annotated[float, Field(ge=0.0, le=3600.0, allow_inf_nan=False)] = Field(description="when (s)")
    force: Annotated[
        list[Annotated[float, Field(ge=-500.0, le=500.0, allow_inf_nan=False)]], Field(min_length=3, max_length=3)
    ] = Field(description="N, world axes")
    duration: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 0.2


class DisturbancesIn(_Strict):
    """What the simulated world does to the robot (robots.simulation.SimulationOptions)."""

    position_noise: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = Field(
        default=0.0, description="std of position sensor noise (m or rad)"
    )
    velocity_noise: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = Field(
        default=0.0, description="std of rate sensor noise (m/s or rad/s)"
    )
    push: PushIn | None = Field(default=None, description="an external push on the robot")
    mass_scale: Annotated[float, Field(ge=0.2, le=5.0, allow_inf_nan=False)] = Field(
        default=1.0, description="model mismatch: the plant's masses are multiplied by this"
    )
    seed: int = Field(default=0, ge=0, le=2**31 - 1)


class SimulationRequest(_Strict):
    trajectory_id: Identifier | None = None
    trajectory_request: TrajectoryRequest | None = None
    robot: Literal["uav", "car", "panda"] | None = Field(
        default=None, description="defaults to the trajectory's robot, then the skill's"
    )
    disturbances: DisturbancesIn = Field(default_factory=DisturbancesIn)

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        json_schema_extra={
            "examples": [
                {
                    "trajectory_id": "0123456789abcdef0123456789abcdef",
                    "robot": "uav",
                    "disturbances": {"position_noise": 0.005, "mass_scale": 1.1, "seed": 1},
                }
            ]
        },
    )

    @model_validator(mode="after")
    def _one_source(self) -> SimulationRequest:
        if (self.trajectory_id is None) == (self.trajectory_request is None):
            raise ValueError("give exactly one of trajectory_id and trajectory_request")
        return self


class SimulationReportPublic(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: str
    skill_id: str
    trajectory_id: str | None
    robot: str
    collisions: int
    tracking_rmse: float | None
    max_deviation: float | None
    inside_envelope: float | None
    limit_violations: Any
    goal_reached: bool
    success: bool


# ================================================================================================= health


class HealthPublic(BaseModel):
    status: Literal["ok"]


class ReadyPublic(BaseModel):
    status: Literal["ready", "not ready"]
    database: bool
    training_workers: bool | None = Field(description="null when this process runs no worker (API replica)")
    compute_workers: bool
    schema_version: int | None = None
