"""Closed-loop execution of a reference trajectory on a MuJoCo plant, and the report that judges it.

``simulate(model, reference, controller, options)`` runs any :class:`Controller` (``reset()``,
``control(t, state) -> command``) at a fixed control rate on a :class:`robots.models.RobotModel`; the physics
runs at the model's time step in between (zero-order hold on the command).  It never imports a planner: the
caller builds the controller (the MPC glue is ``planning.closed_loop``).

What is measured, on samples at the control rate:

- deviation ``e_k = ‖x_k − r(t_k)‖`` of the task point from the reference position (car: rear axle (x, y),
  Panda: tool-centre point); ``tracking_rmse`` and ``max_deviation`` over the reference's time span;
- ``inside_envelope``: fraction of those samples with ``|x_k,i − r_i(t_k)| ≤ max(k σ_i(t_k), floor)`` on
  every axis (``k = envelope_sigma`` = 2 by default, ``floor = envelope_floor``);
- ``limit_violations``: samples where a rate exceeds its limit (UAV per-axis velocity, car speed, Panda joint
  velocities; accelerations by finite differences of those rates between control samples) and control
  steps where the actuator command saturated (``"torque"``: thrust / drive force / steering / joint torque);
- ``collisions``: number of contact *events* (a robot–obstacle contact starting), checked every physics step,
  with ``first_collision_time`` and the time spent in contact;
- ``goal_reached``: final task point within ``goal_tolerance`` of the reference's last position;
- ``success = goal_reached ∧ no collision ∧ no limit violation ∧ inside_envelope ≥ min_inside_envelope ∧ the
  controller never failed``; ``reasons`` says what went wrong.

With a push (``push_force`` during ``push_duration`` from ``push_time``, on the model's push body) the report
gives ``push_deviation`` (largest deviation from the push on) and ``recovery_time`` (from the push start until
the deviation is back below ``max(1.5 × pre-push maximum, goal_tolerance)``; None if it never is).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from core.errors import CadenceError, ConfigurationError
from robots.models import RobotModel, make_robot

__all__ = [
    "Controller",
    "Reference",
    "SimulationOptions",
    "SimulationReport",
    "simulate",
    "plot_report",
    "render_frame",
]

log = logging.getLogger(__name__)


@runtime_checkable
class Controller(Protocol):
    """What the simulator runs: ``reset()`` once, then ``control(t, state) -> command`` at each step."""

    def reset(self) -> None:
        """Forget any internal state."""

    def control(self, t: float, state: np.ndarray) -> np.ndarray:
        """Command (physical units of the plant) for the measured ``state`` at time ``t``."""


@dataclass(frozen=True)
class Reference:
    """Reference to execute (any object with ``t``, ``position``, ``velocity``, ``std``, ``joints`` works).

    Attributes
    ----------
    t : ndarray, shape (T,)
    position : ndarray, shape (T, d)
    velocity : ndarray, shape (T, d)
    std : ndarray, shape (T, d)
        Per-axis standard deviation of the learned distribution (the 2σ envelope).
    joints : ndarray, shape (T, nq) or None
    joint_velocities : ndarray, shape (T, nq) or None
    obstacles : tuple
        Obstacles carried by the trajectory (spheres/boxes).
    orientations : ndarray, shape (T, 4) or None
        Tool orientation ``[x, y, z, w]`` per sample (normalised): a robot that reports its task orientation
        (the Panda) is then judged on it too.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    std: np.ndarray
    joints: np.ndarray | None = None
    joint_velocities: np.ndarray | None = None
    obstacles: tuple = ()
    orientations: np.ndarray | None = None

    @classmethod
    def from_any(cls, obj) -> Reference:
        """Validate and copy a reference from a :class:`Reference`, an ExecutableTrajectory or a mapping."""
        if isinstance(obj, Reference):
            return obj

        def get(name):
            return obj.get(name) if isinstance(obj, dict) else getattr(obj, name, None)

        t = np.asarray(get("t"), dtype=float).reshape(-1)
        position = np.asarray(get("position"), dtype=float)
        if position.ndim != 2 or position.shape[0] != t.size or t.size < 2:
            raise ConfigurationError(
                f"reference needs t (T,) and position (T, d) with T ≥ 2; got {t.shape}, {position.shape}"
            )
        if np.any(np.diff(t) <= 0) or not np.all(np.isfinite(position)):
            raise ConfigurationError("reference times must increase strictly and positions be finite")
        velocity = get("velocity")
        velocity = np.gradient(position, t, axis=0) if velocity is None else np.asarray(velocity, dtype=float)
        std = get("std")
        std = np.zeros_like(position) if std is None else np.asarray(std, dtype=float)
        if velocity.shape != position.shape or std.shape != position.shape:
            raise ConfigurationError("reference velocity and std must have the shape of position")
        joints = get("joints")
        joints = None if joints is None else np.asarray(joints, dtype=float)
        if joints is not None and (joints.ndim != 2 or joints.shape[0] != t.size):
            raise ConfigurationError(f"reference joints must have shape (T, nq), got {joints.shape}")
        qd = get("joint_velocities")
        qd = None if qd is None else np.asarray(qd, dtype=float)
        obstacles = tuple(get("obstacles") or ())
        quats = get("orientations")
        if quats is not None:
            quats = np.array(quats, dtype=float)
            if quats.shape != (t.size, 4) or not np.all(np.isfinite(quats)):
                raise ConfigurationError(f"reference orientations must be finite with shape ({t.size}, 4)")
            norms = np.linalg.norm(quats, axis=1)
            if np.any(norms < 1e-9):
                raise ConfigurationError(f"reference orientations[{int(np.argmin(norms))}] has norm 0")
            quats = quats / norms[:, None]
        return cls(
            t=t.copy(),
            position=position.copy(),
            velocity=velocity.copy(),
            std=std.copy(),
            joints=None if joints is None else joints.copy(),
            joint_velocities=None if qd is None else qd.copy(),
            obstacles=obstacles,
            orientations=quats,
        )

    def sample_orientation(self, t: np.ndarray) -> np.ndarray | None:
        """Slerp of :attr:`orientations` at ``t`` (held at the ends), shape (n, 4); None without orientations."""
        if self.orientations is None:
            return None
        from scipy.spatial.transform import Rotation, Slerp

        tq = np.clip(np.asarray(t, dtype=float), self.t[0], self.t[-1])
        return Slerp(self.t, Rotation.from_quat(self.orientations))(tq).as_quat()

    @property
    def duration(self) -> float:
        """``t[-1] − t[0]`` (s)."""
        return float(self.t[-1] - self.t[0])

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position and std at times ``t`` (n,), held at the ends: two arrays (n, d)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        pos = np.column_stack(
            [np.interp(t, self.t, self.position[:, j]) for j in range(self.position.shape[1])]
        )
        std = np.column_stack([np.interp(t, self.t, self.std[:, j]) for j in range(self.std.shape[1])])
        return pos, std

    def initial_heading(self, min_distance: float = 0.05) -> float:
        """Direction of travel at the start (planar references): velocity, else the first displacement."""
        v = self.velocity[0, :2]
        if np.linalg.norm(v) > 1e-6:
            return float(np.arctan2(v[1], v[0]))
        d = np.linalg.norm(self.position[:, :2] - self.position[0, :2], axis=1)
        k = np.flatnonzero(d > min_distance)
        if k.size == 0:
            return 0.0
        step = self.position[k[0], :2] - self.position[0, :2]
        return float(np.arctan2(step[1], step[0]))


@dataclass(frozen=True)
class SimulationOptions:
    """Options of :func:`simulate`.

    Attributes
    ----------
    control_rate : float or None
        Controller calls per second (default: the model's, UAV 50 Hz, car 20 Hz, Panda 200 Hz).
    settle_time : float
        Time simulated after the reference ends (the reference is held at its last sample).
    position_noise, velocity_noise : float
        Standard deviations of Gaussian sensor noise added to the controller's state (position-like components
        in m or rad, rate components in m/s or rad/s).
    actuator_limits : bool
        Clip commands to the actuator limits (saturation is counted either way).
    push_time, push_force, push_duration : float or None, (3,) or None, float
        External push on the model's push body.
    mass_scale : float
        Model mismatch: the plant's masses and inertias are multiplied by it (the controller is not told).
    seed : int
        Seed of the sensor noise.
    goal_orientation_tolerance : float
        Degrees the final tool orientation may differ from the reference's last one (robots that report their
        task orientation, with a reference carrying orientations).
    goal_tolerance : float or None
        Goal distance (m); default the model's (UAV 0.1, car 0.5, Panda 0.01).
    envelope_sigma, envelope_floor : float
        Envelope half-width ``max(envelope_sigma σ, envelope_floor)`` per axis.
    min_inside_envelope : float
        Fraction of samples inside the envelope required for success.
    velocity_limit, acceleration_limit : float, ndarray or None
        Override the model's stated rate limits.
    """

    control_rate: float | None = None
    settle_time: float = 1.0
    position_noise: float = 0.0
    velocity_noise: float = 0.0
    actuator_limits: bool = True
    push_time: float | None = None
    push_force: tuple[float, float, float] | None = None
    push_duration: float = 0.2
    mass_scale: float = 1.0
    seed: int = 0
    goal_tolerance: float | None = None
    goal_orientation_tolerance: float = 2.0
    envelope_sigma: float = 2.0
    envelope_floor: float = 0.0
    min_inside_envelope: float = 0.9
    velocity_limit: float | tuple | None = None
    acceleration_limit: float | tuple | None = None

    def __post_init__(self) -> None:
        if self.control_rate is not None and not (self.control_rate > 0 and math.isfinite(self.control_rate)):
            raise ConfigurationError(f"control_rate must be positive, got {self.control_rate}")
        for name in (
            "settle_time",
            "position_noise",
            "velocity_noise",
            "push_duration",
            "envelope_sigma",
            "envelope_floor",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"{name} must be a non-negative finite number, got {value}")
        if (self.push_time is None) != (self.push_force is None):
            raise ConfigurationError("push_time and push_force must be given together")
        if self.push_force is not None and np.asarray(self.push_force, dtype=float).shape != (3,):
            raise ConfigurationError("push_force must have 3 components (N, world axes)")
        if not 0.0 <= self.min_inside_envelope <= 1.0:
            raise ConfigurationError("min_inside_envelope must lie in [0, 1]")


def _json_float(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class SimulationReport:
    """Outcome of one closed-loop execution (see the module docstring for the definitions).

    Attributes
    ----------
    robot : str
    success : bool
    reasons : list of str
    tracking_rmse, max_deviation : float
        Over the reference span (m).
    inside_envelope : float
        Fraction in [0, 1].
    limit_violations : dict
        ``{"velocity": int, "acceleration": int, "torque": int}``.
    collisions : int
    first_collision_time : float or None
    collision_time : float
        Time (s) spent in contact.
    goal_reached : bool
    goal_error : float
        Final distance to the goal (m).
    push_deviation, recovery_time : float or None
    controller_failures : int
        Controller calls that raised (the run stopped there).
    wall_time, simulated_time, real_time_factor : float
    control_rate : float
    mass_scale : float
    controller_fallbacks : int
        Steps at which the controller's solve failed (e.g. the MPC hit its iteration limit) and it held its
        previous plan instead — counted here, not logged per step.
    t : ndarray, shape (N,)
        Control-sample times.
    position, reference_position, reference_std : ndarray, shape (N, d)
    deviation : ndarray, shape (N,)
    rates : ndarray, shape (N, r)
    commands : ndarray, shape (N, m)
    joints : ndarray, shape (N, nq) or None
    orientation_rmse_deg, max_orientation_deviation_deg, goal_orientation_error_deg : float or None
        With a reference orientation and a robot reporting its task orientation (the Panda): the angle (°)
        between the tool's and the reference's orientation — RMS and maximum over the reference span, and at the
        end (``goal_reached`` then also needs it within ``SimulationOptions.goal_orientation_tolerance``).
    """

    robot: str
    success: bool
    reasons: list[str]
    tracking_rmse: float
    max_deviation: float
    inside_envelope: float
    limit_violations: dict
    collisions: int
    first_collision_time: float | None
    collision_time: float
    goal_reached: bool
    goal_error: float
    push_deviation: float | None
    recovery_time: float | None
    controller_failures: int
    wall_time: float
    simulated_time: float
    real_time_factor: float
    control_rate: float
    mass_scale: float
    t: np.ndarray = field(repr=False)
    position: np.ndarray = field(repr=False)
    reference_position: np.ndarray = field(repr=False)
    reference_std: np.ndarray = field(repr=False)
    deviation: np.ndarray = field(repr=False)
    rates: np.ndarray = field(repr=False)
    commands: np.ndarray = field(repr=False)
    joints: np.ndarray | None = field(default=None, repr=False)
    envelope_sigma: float = 2.0
    controller_fallbacks: int = 0
    orientation_rmse_deg: float | None = None
    max_orientation_deviation_deg: float | None = None
    goal_orientation_error_deg: float | None = None

    @classmethod
    def not_executed(cls, robot: str, reasons: list[str]) -> SimulationReport:
        """A failed report for a trajectory that could not be executed at all (nothing was simulated)."""
        nan = float("nan")
        empty = np.zeros((0, 0))
        return cls(
            robot=robot,
            success=False,
            reasons=list(reasons),
            tracking_rmse=nan,
            max_deviation=nan,
            inside_envelope=0.0,
            limit_violations={"velocity": 0, "acceleration": 0, "torque": 0},
            collisions=0,
            first_collision_time=None,
            collision_time=0.0,
            goal_reached=False,
            goal_error=nan,
            push_deviation=None,
            recovery_time=None,
            controller_failures=0,
            wall_time=0.0,
            simulated_time=0.0,
            real_time_factor=nan,
            control_rate=nan,
            mass_scale=1.0,
            t=np.zeros(0),
            position=empty,
            reference_position=empty,
            reference_std=empty,
            deviation=np.zeros(0),
            rates=empty,
            commands=empty,
        )

    def to_dict(self, include_states: bool = True) -> dict:
        """JSON-ready dictionary (non-finite numbers become None; arrays become lists)."""
        out = {
            "robot": self.robot,
            "success": bool(self.success),
            "reasons": list(self.reasons),
            "tracking_rmse": _json_float(self.tracking_rmse),
            "max_deviation": _json_float(self.max_deviation),
            "inside_envelope": _json_float(self.inside_envelope),
            "envelope_sigma": float(self.envelope_sigma),
            "limit_violations": {k: int(v) for k, v in self.limit_violations.items()},
            "collisions": int(self.collisions),
            "first_collision_time": _json_float(self.first_collision_time),
            "collision_time": _json_float(self.collision_time),
            "goal_reached": bool(self.goal_reached),
            "goal_error": _json_float(self.goal_error),
            "push_deviation": _json_float(self.push_deviation),
            "recovery_time": _json_float(self.recovery_time),
            "controller_failures": int(self.controller_failures),
            "controller_fallbacks": int(self.controller_fallbacks),
            "orientation_rmse_deg": _json_float(self.orientation_rmse_deg),
            "max_orientation_deviation_deg": _json_float(self.max_orientation_deviation_deg),
            "goal_orientation_error_deg": _json_float(self.goal_orientation_error_deg),
            "wall_time": _json_float(self.wall_time),
            "simulated_time": _json_float(self.simulated_time),
            "real_time_factor": _json_float(self.real_time_factor),
            "control_rate": _json_float(self.control_rate),
            "mass_scale": float(self.mass_scale),
        }
        if include_states:

            def arr(a):
                return None if a is None else np.where(np.isfinite(a), a, np.nan).tolist()

            out["states"] = {
                "t": arr(self.t),
                "position": arr(self.position),
                "reference_position": arr(self.reference_position),
                "reference_std": arr(self.reference_std),
                "deviation": arr(self.deviation),
                "rates": arr(self.rates),
                "commands": arr(self.commands),
                "joints": arr(self.joints),
            }
        return out


def _limit(value, default: np.ndarray) -> np.ndarray:
    if value is None:
        return default
    return np.broadcast_to(np.asarray(value, dtype=float), default.shape).copy()


def _noise_scale(model: RobotModel, options: SimulationOptions) -> np.ndarray:
    n = model.state().size
    split = {"uav": 3, "car": 3, "panda": 7}.get(model.name, n // 2)
    scale = np.full(n, options.velocity_noise)
    scale[:split] = options.position_noise
    return scale


def simulate(
    model: RobotModel | str,
    reference,
    controller: Controller,
    options: SimulationOptions | None = None,
    *,
    obstacles=None,
) -> SimulationReport:
    """Execute ``reference`` on ``model`` in closed loop with ``controller``.

    Parameters
    ----------
    model : RobotModel or {"uav", "car", "panda"}
        A plant, or a name (then built with ``obstacles`` — default the reference's — and the options'
        ``mass_scale`` / ``actuator_limits``).
    reference : Reference, ExecutableTrajectory or mapping
        ``t`` (T,), ``position`` (T, d), ``velocity``, ``std`` (T, d), optional ``joints`` (T, nq).
    controller : Controller
        Called at ``options.control_rate`` with the (noisy) plant state; returns the plant command.
    options : SimulationOptions, optional

    Returns
    -------
    SimulationReport

    Raises
    ------
    ConfigurationError
        On inconsistent inputs (dimensions, a prebuilt model whose mismatch differs from the options).
    """
    options = SimulationOptions() if options is None else options
    ref = Reference.from_any(reference)
    if isinstance(model, str):
        model = make_robot(
            model,
            obstacles=ref.obstacles if obstacles is None else obstacles,
            mass_scale=options.mass_scale,
            actuator_limits=options.actuator_limits,
        )
    elif obstacles is not None:
        raise ConfigurationError("obstacles can only be given with a model name (a built model has its own)")
    elif not math.isclose(model.mass_scale, options.mass_scale):
        raise ConfigurationError(
            f"model was built with mass_scale={model.mass_scale}, options ask for "
            f"{options.mass_scale}: build the model from the options or pass its name"
        )
    if ref.position.shape[1] < model.task_dim:
        raise ConfigurationError(f"{model.name} needs a reference with ≥ {model.task_dim} position columns")
    d = model.task_dim
    rate = options.control_rate or model.default_control_rate
    substeps = max(1, int(round(1.0 / (rate * model.timestep))))
    control_dt = substeps * model.timestep
    goal_tol = options.goal_tolerance if options.goal_tolerance is not None else model.goal_tolerance
    vlim = _limit(options.velocity_limit, model.velocity_limit)
    alim = _limit(options.acceleration_limit, model.acceleration_limit)
    rng = np.random.default_rng(options.seed)
    noise = _noise_scale(model, options)

    t0 = float(ref.t[0])
    if model.name == "car":
        model.reset(
            np.array([ref.position[0, 0], ref.position[0, 1], ref.initial_heading()]), ref.velocity[0]
        )
    else:
        model.reset(ref.position[0], ref.velocity[0], None if ref.joints is None else ref.joints[0])
    controller.reset()

    n_steps = int(math.ceil((ref.duration + options.settle_time) / control_dt - 1e-9))
    T = np.empty(n_steps + 1)
    X = np.empty((n_steps + 1, d))
    R = np.empty((n_steps + 1, model.rates().size))
    U = np.full((n_steps + 1, model.data.ctrl.size), np.nan)
    J = None if model.joints() is None else np.empty((n_steps + 1, model.joints().size))
    track_orientation = ref.orientations is not None and model.task_orientation() is not None
    O = np.empty((n_steps + 1, 4)) if track_orientation else None
    saturations = 0
    collisions = 0
    first_collision = None
    in_contact = False
    contact_steps = 0
    reasons: list[str] = []
    failures = 0
    push_force = None if options.push_force is None else np.asarray(options.push_force, dtype=float)
    push_on = False
    wall0 = time.perf_counter()
    k_last = n_steps
    for k in range(n_steps + 1):
        t = t0 + model.time
        T[k] = t
        X[k] = model.task_position()[:d]
        R[k] = model.rates()
        if J is not None:
            J[k] = model.joints()
        if O is not None:
            O[k] = model.task_orientation()
        if k == n_steps:
            break
        state = model.state()
        measured = state + noise * rng.standard_normal(state.size) if noise.any() else state
        try:
            command = np.asarray(controller.control(t, measured), dtype=float)
        except CadenceError as exc:
            failures += 1
            reasons.append(f"controller failed at t={t:.3f} s: {exc}")
            k_last = k
            break
        saturations += model.apply(command)
        U[k] = model.data.ctrl
        push_window = push_force is not None and (
            options.push_time - control_dt <= t <= options.push_time + options.push_duration + control_dt
        )
        if not push_window and model.n_obstacles == 0:
            model.step(substeps)  # nothing to check between physics steps
            continue
        for _ in range(substeps):
            if push_force is not None:
                ts = t0 + model.time
                active = options.push_time <= ts < options.push_time + options.push_duration
                if active != push_on:
                    model.push(push_force if active else None)
                    push_on = active
            model.step()
            contact = model.collision_count() > 0
            if contact:
                contact_steps += 1
                if not in_contact:
                    collisions += 1
                    if first_collision is None:
                        first_collision = t0 + model.time
            in_contact = contact
    wall = time.perf_counter() - wall0
    model.push(None)
    n = k_last + 1
    T, X, R, U = T[:n], X[:n], R[:n], U[:n]
    J = None if J is None else J[:n]
    ref_pos, ref_std = ref.sample(T)
    ref_pos, ref_std = ref_pos[:, :d], ref_std[:, :d]
    dev = np.linalg.norm(X - ref_pos, axis=1)
    span = T <= ref.t[-1] + 1e-9
    half_width = np.maximum(options.envelope_sigma * ref_std, options.envelope_floor)
    inside = np.all(np.abs(X - ref_pos) <= half_width + 1e-12, axis=1)
    inside_fraction = float(np.mean(inside[span])) if span.any() else 0.0
    rmse = float(np.sqrt(np.mean(dev[span] ** 2))) if span.any() else float("nan")
    max_dev = float(np.max(dev[span])) if span.any() else float("nan")
    tol = 1e-6
    v_viol = int(np.sum(np.any(np.abs(R) > vlim * (1 + 1e-3) + tol, axis=1)))
    acc = np.diff(R, axis=0) / control_dt if len(R) > 1 else np.zeros((0, R.shape[1]))
    a_viol = int(np.sum(np.any(np.abs(acc) > alim * (1 + 1e-3) + tol, axis=1)))
    goal_error = float(np.linalg.norm(X[-1] - ref.position[-1, :d]))
    goal_reached = failures == 0 and goal_error <= goal_tol
    o_rmse = o_max = o_goal = None
    if O is not None:
        from scipy.spatial.transform import Rotation

        ref_q = ref.sample_orientation(T)
        O = O[:n]
        ang = np.degrees(np.linalg.norm((Rotation.from_quat(O) * Rotation.from_quat(ref_q).inv()).as_rotvec(), axis=1))
        o_rmse = float(np.sqrt(np.mean(ang[span] ** 2))) if span.any() else float("nan")
        o_max = float(np.max(ang[span])) if span.any() else float("nan")
        final = Rotation.from_quat(O[-1]) * Rotation.from_quat(ref.orientations[-1]).inv()
        o_goal = float(np.degrees(np.linalg.norm(final.as_rotvec())))
        if o_goal > options.goal_orientation_tolerance:
            goal_reached = False
            tol_deg = options.goal_orientation_tolerance
            reasons.append(f"goal orientation missed by {o_goal:.2f}° (tolerance {tol_deg:g}°)")
    push_dev = recovery = None
    if options.push_time is not None:
        after = T >= options.push_time
        if after.any():
            push_dev = float(dev[after].max())
            before = (T < options.push_time) & span
            threshold = max(1.5 * float(dev[before].max()) if before.any() else 0.0, goal_tol)
            end = options.push_time + options.push_duration
            back = np.flatnonzero((T >= end) & (dev <= threshold))
            recovery = float(T[back[0]] - options.push_time) if back.size else None
    if collisions:
        reasons.append(f"{collisions} collision(s), first at t={first_collision:.3f} s")
    if not goal_reached and failures == 0:
        reasons.append(f"goal missed by {goal_error:.3f} m (tolerance {goal_tol:.3f} m)")
    if v_viol:
        reasons.append(f"velocity limit exceeded at {v_viol} samples")
    if a_viol:
        reasons.append(f"acceleration limit exceeded at {a_viol} samples")
    if saturations:
        reasons.append(f"actuators saturated at {saturations} control steps")
    if inside_fraction < options.min_inside_envelope:
        reasons.append(
            f"only {inside_fraction:.1%} of samples inside the {options.envelope_sigma:g}σ envelope "
            f"(need {options.min_inside_envelope:.0%})"
        )
    simulated = float(T[-1] - T[0])
    return SimulationReport(
        robot=model.name,
        success=not reasons,
        reasons=reasons,
        tracking_rmse=rmse,
        max_deviation=max_dev,
        inside_envelope=inside_fraction,
        limit_violations={"velocity": v_viol, "acceleration": a_viol, "torque": int(saturations)},
        collisions=collisions,
        first_collision_time=first_collision,
        collision_time=contact_steps * model.timestep,
        goal_reached=bool(goal_reached),
        goal_error=goal_error,
        push_deviation=push_dev,
        recovery_time=recovery,
        controller_failures=failures,
        wall_time=wall,
        simulated_time=simulated,
        real_time_factor=simulated / wall if wall > 0 else float("inf"),
        control_rate=1.0 / control_dt,
        mass_scale=model.mass_scale,
        t=T,
        position=X,
        reference_position=ref_pos,
        reference_std=ref_std,
        deviation=dev,
        rates=R,
        commands=U,
        joints=J,
        envelope_sigma=options.envelope_sigma,
        orientation_rmse_deg=o_rmse,
        max_orientation_deviation_deg=o_max,
        goal_orientation_error_deg=o_goal,
    )


def plot_report(report: SimulationReport, path: str | Path, *, title: str | None = None) -> Path:
    """Save a PNG: executed task position vs reference with the ±kσ envelope (one panel per axis + deviation).

    Parameters
    ----------
    report : SimulationReport
    path : str or Path
        Output PNG.
    title : str, optional

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = report.position.shape[1]
    k = report.envelope_sigma
    fig, axes = plt.subplots(d + 1, 1, figsize=(8, 2.0 * (d + 1)), sharex=True)
    names = ["x", "y", "z"][:d]
    for i, ax in enumerate(axes[:d]):
        r, s = report.reference_position[:, i], report.reference_std[:, i]
        ax.fill_between(
            report.t, r - k * s, r + k * s, color="tab:blue", alpha=0.2, label=f"±{k:g}σ envelope"
        )
        ax.plot(report.t, r, "--", color="tab:blue", label="reference")
        ax.plot(report.t, report.position[:, i], color="tab:orange", label="executed")
        ax.set_ylabel(f"{names[i]} [m]")
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].plot(report.t, report.deviation * 1000, color="k")
    axes[-1].set_ylabel("deviation [mm]")
    axes[-1].set_xlabel("t [s]")
    status = "success" if report.success else "FAILED: " + "; ".join(report.reasons)[:90]
    fig.suptitle(
        title
        or f"{report.robot}: rmse {report.tracking_rmse * 1000:.1f} mm, "
        f"inside {report.inside_envelope:.0%} — {status}",
        fontsize=9,
    )
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def render_frame(
    model: RobotModel,
    path: str | Path,
    *,
    width: int = 640,
    height: int = 480,
    azimuth: float = 135.0,
    elevation: float = -25.0,
    distance: float | None = None,
) -> Path | None:
    """Render the model's current state offscreen to a PNG (needs ``MUJOCO_GL=egl`` before importing mujoco).

    The camera looks at the model's centre from ``azimuth``/``elevation`` (degrees) at ``distance`` (default
    1.5 × the model's extent).

    Returns
    -------
    Path or None
        The PNG, or None when no offscreen context is available (logged, not raised).
    """
    import mujoco

    try:
        renderer = mujoco.Renderer(model.model, height=height, width=width)
    except Exception as exc:  # no GL context on this machine: rendering is optional
        log.info("offscreen rendering unavailable: %s", exc)
        return None
    try:
        camera = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model.model, camera)
        camera.azimuth, camera.elevation = azimuth, elevation
        camera.distance = 1.5 * float(model.model.stat.extent) if distance is None else distance
        renderer.update_scene(model.data, camera=camera)
        pixels = renderer.render()
    finally:
        renderer.close()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    plt.imsave(path, pixels)
    return path
