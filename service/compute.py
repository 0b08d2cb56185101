"""Planning, risk and simulation requests, run in worker processes.

OMPL holds the GIL for a whole solve and training holds it for minutes, so nothing heavy runs in the server
process: :class:`ComputePool` sends each request to a spawn-context ``ProcessPoolExecutor``.  The task functions
below are module-level (importable by spawned workers) and take and return plain data only:

- a skill is named by ``(database_url, skill_id, version)`` and loaded by :func:`service.tasks.load_skill` (cached
  per worker process), so a request ships a few bytes instead of the skill;
- a task returns :func:`service.tasks.run_guarded`'s ``{"ok": ...}`` or ``{"error": kind, ...}``, which
  :func:`raise_task_error` turns back into the Cadence error in the server process.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import multiprocessing
import threading
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import Any

import numpy as np
import orjson

from core.errors import ConfigurationError
from service.jsonable import to_jsonable
from service.tasks import load_skill, raise_task_error, run_guarded, worker_store

__all__ = [
    "ComputePool",
    "ComputeUnavailable",
    "plan_and_store_task",
    "envelope_task",
    "score_task",
    "simulate_task",
    "raise_task_error",
    "build_plan_request",
    "semantic_coordinates",
    "orientation_along",
    "envelope_for",
    "score_for",
]

log = logging.getLogger(__name__)

class ComputeUnavailable(RuntimeError):
    """A worker process died or did not answer in time (answered with 503)."""


# ------------------------------------------------------------------------------------------------ worker side


def build_plan_request(request: Mapping[str, Any], default_robot: str | None) -> Any:
    """A ``planning.PlanRequest`` from the JSON of a ``TrajectoryRequest``."""
    from planning import Box, Limits, PlanRequest, Sphere

    limits = request.get("limits")
    obstacles = []
    for ob in request.get("obstacles") or ():
        if ob.get("type") == "box":
            obstacles.append(
                Box(center=np.asarray(ob["center"], float), half_extents=np.asarray(ob["half_extents"], float))
            )
        else:
            obstacles.append(Sphere(center=np.asarray(ob["center"], float), radius=float(ob["radius"])))
    via_points = []
    for vp in request.get("via_points") or ():
        if vp.get("t") is not None:
            via_points.append({"t": float(vp["t"]), "position": list(vp["position"])})
        else:
            via_points.append({"phase": int(vp["phase"]), "s": float(vp["fraction"]), "position": list(vp["position"])})
    robot = request.get("robot") or default_robot
    if robot == "none":
        robot = None
    angular = request.get("orientation_limits")
    orientation: dict[str, Any] = {}
    if request.get("goal_orientation") is not None:
        orientation["goal_orientation"] = tuple(float(v) for v in request["goal_orientation"])
    if angular:
        orientation["orientation_limits"] = Limits(
            velocity=angular.get("velocity"), acceleration=angular.get("acceleration"), jerk=angular.get("jerk")
        )
    if request.get("orientation_tolerance") is not None:
        orientation["orientation_tolerance"] = float(request["orientation_tolerance"])
    return PlanRequest(
        **orientation,
        start=None if request.get("start") is None else np.asarray(request["start"], float),
        goal=None if request.get("goal") is None else np.asarray(request["goal"], float),
        via_points=tuple(via_points),
        duration_scale=float(request.get("duration_scale", 1.0)),
        limits=None
        if not limits
        else Limits(velocity=limits.get("velocity"), acceleration=limits.get("acceleration"), jerk=limits.get("jerk")),
        obstacles=tuple(obstacles),
        risk=float(request.get("risk", 0.05)),
        dt=request.get("dt"),
        robot=robot,
        planning_time=float(request.get("planning_time", 1.0)),
        seed=int(request.get("seed", 0)),
    )


def dumps_strict(data: Any) -> str:
    """Compact JSON text of plain data (``orjson``: a 14 kB trajectory in 0.03 ms instead of the standard
    library's 0.5 ms); non-finite floats are written ``null``, and anything that is not plain JSON data (numpy
    values, non-string keys) is first cleaned by :func:`to_jsonable`."""
    try:
        return orjson.dumps(data).decode()
    except TypeError:
        return orjson.dumps(to_jsonable(data)).decode()


def semantic_coordinates(
    skill: Any, t: np.ndarray, phase: np.ndarray, duration_scale: float = 1.0, dt: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(phase, s, durations)`` of the samples of a planned trajectory ``(t, phase)`` on the skill's timeline.

    When the plan kept the reference's time grid (``core.alignment.time_grid`` of the scaled mean durations at
    ``dt``: no retiming), these are that grid's coordinates exactly, so what is generated on them equals
    ``Skill.generate(duration_scale=, dt=)``.  A retimed plan is mapped back piecewise linearly: each phase's first
    sample in the plan is pinned to where the phase starts on the reference timeline, the plan's end to its end;
    ``durations`` are the phases' lengths in the plan's time, so rates derived with them are per plan second.
    """
    from core.alignment import time_grid

    t = np.asarray(t, dtype=float).reshape(-1)
    phase = np.asarray(phase, dtype=np.int64).reshape(-1)
    ref_durations = np.asarray(skill.phase_durations, dtype=float) * float(duration_scale)
    step = float(skill.dt) if dt is None else float(dt)
    grid_t, grid_phase, grid_s = time_grid(ref_durations, step)
    if (
        grid_t.shape == t.shape
        and np.array_equal(grid_phase, phase)
        and np.allclose(grid_t, t, rtol=0.0, atol=1e-9 * max(1.0, float(grid_t[-1])))
    ):
        return grid_phase, grid_s, ref_durations
    if t.size < 2 or np.any(np.diff(t) <= 0):
        raise ConfigurationError("the planned trajectory's times are not strictly increasing")
    offsets = np.concatenate([[0.0], np.cumsum(ref_durations)])
    plan_knots, ref_knots = [], []
    for k in range(ref_durations.size):
        first = np.flatnonzero(phase == k)
        if first.size and (not plan_knots or t[first[0]] > plan_knots[-1]):
            plan_knots.append(float(t[first[0]]))
            ref_knots.append(float(offsets[k]))
    if not plan_knots or plan_knots[0] > t[0]:
        plan_knots.insert(0, float(t[0]))
        ref_knots.insert(0, 0.0)
    plan_knots.append(float(t[-1]))
    ref_knots.append(float(offsets[-1]))
    if plan_knots[-1] <= plan_knots[-2]:  # the last phase starts at the last sample: pin the end instead
        plan_knots.pop(-2)
        ref_knots.pop(-2)
    tau = np.interp(t, plan_knots, ref_knots)
    k_of = np.clip(np.searchsorted(offsets, tau + 1e-12 * offsets[-1], side="right") - 1, 0, ref_durations.size - 1)
    s = np.clip((tau - offsets[k_of]) / ref_durations[k_of], 0.0, 1.0)
    durations = np.diff(np.interp(offsets, ref_knots, plan_knots))
    return k_of.astype(np.int64), s, np.maximum(durations, 1e-9)


def orientation_along(skill: Any, data: Mapping[str, Any], request: Mapping[str, Any]) -> dict[str, Any]:
    """The skill's orientation model along a planned trajectory (``data``: its ``to_dict()``), conditioned on the
    request's ``goal_orientation``: ``orientations`` (T, 4) x y z w, ``angular_velocity`` (T, 3) rad/s in the world
    frame and ``angular_std_deg`` (T, 3) about the body axes — the fields and meaning of ``Skill.generate``'s
    ``GeneratedTrajectory``.  Empty for a skill without orientation.

    The model is ``Skill.orientation`` (``core.primitives.orientation.PhaseOrientationModel``) on the plan's
    semantic coordinates (:func:`semantic_coordinates`).  The served orientation is the planner's own
    (``ExecutableTrajectory.orientations``: this model's, eased to rest at both ends, what the Panda follows);
    this gives the learned σ along the plan, and the orientation itself when a planner returns none.
    """
    model = getattr(skill, "orientation", None)
    if model is None:
        return {}
    phase, s, durations = semantic_coordinates(
        skill,
        np.asarray(data["t"], float),
        np.asarray(data["phase"]),
        float(request.get("duration_scale", 1.0)),
        request.get("dt"),
    )
    goal = request.get("goal_orientation")
    rollout = model.generate(phase, s, durations, goal=None if goal is None else np.asarray(goal, dtype=float))
    cov = np.asarray(rollout.covariance, dtype=float)
    std_deg = np.degrees(np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None)))
    return {
        "orientations": np.asarray(rollout.quaternions, dtype=float).tolist(),
        "angular_velocity": np.asarray(rollout.angular_velocity, dtype=float).tolist(),
        "angular_std_deg": std_deg.tolist(),
    }


def _plan(ref: Mapping[str, Any], request: Mapping[str, Any], default_robot: str | None) -> dict[str, Any]:
    from planning import plan

    skill = load_skill(ref)
    trajectory = plan(skill, build_plan_request(request, default_robot))
    data = trajectory.to_dict()
    if trajectory.feasible and getattr(skill, "orientation", None) is not None:
        along = orientation_along(skill, data, request)
        planned = getattr(trajectory, "orientations", None)
        if planned is not None:  # the planner's orientation (what the Panda follows), with the learned σ along it
            along["orientations"] = np.asarray(planned, dtype=float).tolist()
            rate = getattr(trajectory, "angular_velocity", None)
            along["angular_velocity"] = None if rate is None else np.asarray(rate, dtype=float).tolist()
        data.update(along)
    # The JSON text is made here, once: the server stores it and answers with it without re-encoding.
    return {
        "json": dumps_strict(data),
        "feasible": bool(trajectory.feasible),
        "reasons": [str(r) for r in trajectory.reasons],
    }


def _plan_and_store(ref: Mapping[str, Any], request: Mapping[str, Any], default_robot: str | None) -> dict[str, Any]:
    out = _plan(ref, request, default_robot)
    if out["feasible"]:
        out["id"], out["created_at"] = worker_store(str(ref["database_url"])).save_trajectory(
            str(ref["skill_id"]), request, out["json"]
        )
    return out


def plan_and_store_task(
    ref: Mapping[str, Any], request: Mapping[str, Any], default_robot: str | None
) -> dict[str, Any]:
    """Plan an executable trajectory for a stored skill and store it if feasible.

    Returns ``{"json": text, "feasible": bool, "reasons": [...]}``, plus ``id`` and ``created_at`` when stored.

    Storing here rather than in the server keeps the insert (and its thread-pool hop) off the server's event loop;
    the row is committed before the answer is sent, so the trajectory can be read back as soon as the client has
    its id.  An infeasible plan is not stored (the server answers 422 with its reasons).
    """
    return run_guarded(_plan_and_store, ref, request, default_robot)


def _phase_summaries(t: np.ndarray, phase: np.ndarray, std: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> list:
    out = []
    for k in np.unique(phase):
        sel = phase == k
        out.append(
            {
                "phase": int(k),
                "t_start": float(t[sel][0]),
                "t_end": float(t[sel][-1]),
                "n_samples": int(sel.sum()),
                "mean_std": std[sel].mean(axis=0),
                "max_std": std[sel].max(axis=0),
                "lower": lower[sel].min(axis=0),
                "upper": upper[sel].max(axis=0),
            }
        )
    return out


def envelope_for(skill: Any, query: Mapping[str, Any]) -> dict[str, Any]:
    """Envelope of ``skill`` as JSON data; ``query`` has confidence, dt, t_start, t_end, include_covariance."""
    from planning import risk

    confidence = float(query.get("confidence", 0.95))
    generated = skill.generate(dt=query.get("dt"))
    t = np.asarray(generated.t, float)
    env = risk.envelope(generated.mean, generated.covariance, confidence, t=t, phase=generated.phase,
                        joint_radius=skill.joint_radius(confidence))
    phase = np.asarray(generated.phase, int)
    sel = np.ones(t.shape[0], dtype=bool)
    if query.get("t_start") is not None:
        sel &= t >= float(query["t_start"]) - 1e-12
    if query.get("t_end") is not None:
        sel &= t <= float(query["t_end"]) + 1e-12
    if not sel.any():
        raise ConfigurationError(
            f"the time window [{query.get('t_start')}, {query.get('t_end')}] holds no sample; the skill lasts "
            f"{float(t[-1]):.3f} s"
        )
    out = {
        "confidence": confidence,
        "t": t[sel],
        "mean": env.mean[sel],
        "std": env.std[sel],
        "lower": env.lower[sel],
        "upper": env.upper[sel],
        "phase": phase[sel],
        "covariance": env.covariance[sel] if query.get("include_covariance") else None,
        "joint_radius": env.k_ellipsoidal,
        "phases": _phase_summaries(t[sel], phase[sel], env.std[sel], env.lower[sel], env.upper[sel]),
    }
    return to_jsonable(out)


def _envelope(ref: Mapping[str, Any], query: Mapping[str, Any]) -> dict[str, Any]:
    return envelope_for(load_skill(ref), query)


def envelope_task(ref: Mapping[str, Any], query: Mapping[str, Any]) -> dict[str, Any]:
    """The skill's k-σ envelope per sample and per phase."""
    return run_guarded(_envelope, ref, query)


def score_for(skill: Any, body: Mapping[str, Any]) -> dict[str, Any]:
    """Score a trajectory (``body``: a ``RiskScoreRequest``) against ``skill`` with planning's one scoring function.

    :func:`planning.scoring.score` is what ``plan()`` checks its own answer with: given the same trajectory and
    the request it answers (``trajectory_request``), ``acceptable`` here equals ``feasible`` there.  Without a
    ``trajectory_request`` the trajectory is scored against the learned (unconditioned) reference with the
    top-level ``risk``, ``limits`` and ``obstacles``.
    """
    from scipy.special import ndtri

    from planning.reference import build_reference
    from planning.scoring import score

    position = np.asarray(body["position"], float)
    T, d = position.shape
    if d != int(skill.n_dims):
        raise ConfigurationError(f"position has {d} columns but the skill has {skill.n_dims} dimensions")
    request_json = body.get("trajectory_request") or {
        "risk": body.get("risk", 0.05),
        "limits": body.get("limits"),
        "obstacles": body.get("obstacles") or [],
    }
    request = build_plan_request(request_json, None)
    if not body.get("trajectory_request"):  # the learned reference itself, as GET /risk's envelope shows it
        request = dataclasses.replace(request, rest_at_ends=False)
    ref = build_reference(skill, request)
    t = np.asarray(body["t"], float) if body.get("t") is not None else np.linspace(ref.t[0], ref.t[-1], T)
    confidence = float(body.get("confidence", 0.95))
    rates = [None if body.get(k) is None else np.asarray(body[k], float) for k in ("velocity", "acceleration")]
    scored = score(ref, request, t, position, rates[0], rates[1], envelope_k=float(ndtri(0.5 + 0.5 * confidence)))
    return to_jsonable(
        {
            "confidence": confidence,
            "mahalanobis": scored.mahalanobis,
            "max_mahalanobis": scored.risk.max_mahalanobis,
            "mean_mahalanobis": scored.risk.mean_mahalanobis,
            "probability_outside": scored.probability_outside,
            "max_probability_outside": float(scored.probability_outside.max()),
            "fraction_outside_envelope": float(1.0 - scored.inside_envelope.mean()),
            "violations": scored.violations,
            "acceptable": scored.acceptable,
        }
    )


def _score(ref: Mapping[str, Any], body: Mapping[str, Any]) -> dict[str, Any]:
    return score_for(load_skill(ref), body)


def score_task(ref: Mapping[str, Any], body: Mapping[str, Any]) -> dict[str, Any]:
    """Score a submitted trajectory against the skill's distribution and the given constraints."""
    return run_guarded(_score, ref, body)


def simulation_options(disturbances: Mapping[str, Any]) -> Any:
    """``robots.simulation.SimulationOptions`` from the JSON of ``DisturbancesIn``."""
    from robots.simulation import SimulationOptions

    push = disturbances.get("push")
    return SimulationOptions(
        position_noise=float(disturbances.get("position_noise", 0.0)),
        velocity_noise=float(disturbances.get("velocity_noise", 0.0)),
        mass_scale=float(disturbances.get("mass_scale", 1.0)),
        seed=int(disturbances.get("seed", 0)),
        push_time=None if not push else float(push["time"]),
        push_force=None if not push else tuple(float(f) for f in push["force"]),
        push_duration=0.2 if not push else float(push.get("duration", 0.2)),
    )


def _obstacle_objects(obstacles: Any) -> tuple:
    from planning import Box, Sphere

    out = []
    for ob in obstacles or ():
        if not isinstance(ob, Mapping):
            out.append(ob)
        elif "half_extents" in ob:
            out.append(Box(center=np.asarray(ob["center"], float), half_extents=np.asarray(ob["half_extents"], float)))
        else:
            out.append(Sphere(center=np.asarray(ob["center"], float), radius=float(ob["radius"])))
    return tuple(out)


def executable_from_dict(data: Mapping[str, Any]) -> Any:
    """A stored trajectory back as an object ``planning.closed_loop.check`` executes."""
    import planning

    cls = getattr(planning, "ExecutableTrajectory", None)
    if cls is not None and hasattr(cls, "from_dict"):
        return cls.from_dict(dict(data))
    out = {k: v for k, v in data.items() if k != "request"}
    out["obstacles"] = _obstacle_objects(data.get("obstacles") or (data.get("request") or {}).get("obstacles"))
    return out


def _simulate(
    ref: Mapping[str, Any],
    trajectory: Mapping[str, Any] | None,
    request: Mapping[str, Any] | None,
    robot: str,
    disturbances: Mapping[str, Any],
) -> dict[str, Any]:
    from planning import plan
    from planning.closed_loop import check

    options = simulation_options(disturbances)
    if trajectory is not None:
        executable = executable_from_dict(trajectory)
    else:
        executable = plan(load_skill(ref), build_plan_request(dict(request or {}), robot))
    report = check(executable, robot, options=options)
    return to_jsonable(report.to_dict(include_states=True))


def simulate_task(
    ref: Mapping[str, Any],
    trajectory: Mapping[str, Any] | None,
    request: Mapping[str, Any] | None,
    robot: str,
    disturbances: Mapping[str, Any],
) -> dict[str, Any]:
    """Run the closed-loop check of a stored or freshly planned trajectory."""
    return run_guarded(_simulate, ref, trajectory, request, robot, disturbances)


def _warm() -> int:
    """Import the heavy modules once per worker (first requests are then fast)."""
    import planning  # noqa: F401

    return 0


# ------------------------------------------------------------------------------------------------ server side


class ComputePool:
    """Spawn-context worker processes for planning, risk and simulation requests."""

    def __init__(self, workers: int = 2, *, timeout: float = 120.0) -> None:
        self.workers = workers
        self.timeout = timeout
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = self._new_pool()
        self._closed = False

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"))

    def warm_up(self) -> None:
        """Start every worker and import planning in it (call from the lifespan, off the event loop)."""
        with self._lock:
            pool = self._pool
        if pool is None:
            return
        for future in [pool.submit(_warm) for _ in range(self.workers)]:
            try:
                future.result(timeout=self.timeout)
            except Exception:  # an import failure shows up again, with its message, on the first request
                log.warning("compute worker warm-up failed", exc_info=True)

    def _current(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._closed or self._pool is None:
                raise ComputeUnavailable("the service is shutting down")
            return self._pool

    @contextmanager
    def _worker_failures(self, pool: ProcessPoolExecutor) -> Iterator[None]:
        """Worker loss (the pool is replaced) and time-outs become :class:`ComputeUnavailable`."""
        try:
            yield
        except BrokenProcessPool:
            self._replace(pool)
            raise ComputeUnavailable("a compute worker process died; retry the request") from None
        except TimeoutError:  # concurrent.futures' and asyncio's TimeoutError are this one since Python 3.11
            raise ComputeUnavailable(f"the computation took longer than {self.timeout:.0f} s") from None

    def run(self, fn: Callable[..., dict[str, Any]], *args: Any) -> Any:
        """Run a task and return its value; Cadence errors are re-raised, worker loss is ComputeUnavailable."""
        pool = self._current()
        with self._worker_failures(pool):
            result = pool.submit(fn, *args).result(timeout=self.timeout)
        return raise_task_error(result)

    async def run_async(self, fn: Callable[..., dict[str, Any]], *args: Any) -> Any:
        """:meth:`run` for the event loop: awaits the worker's answer without holding a thread of the pool."""
        pool = self._current()
        with self._worker_failures(pool):
            result = await asyncio.wait_for(asyncio.wrap_future(pool.submit(fn, *args)), self.timeout)
        return raise_task_error(result)

    def _replace(self, broken: ProcessPoolExecutor) -> None:
        with self._lock:
            if self._pool is broken and not self._closed:
                self._pool = self._new_pool()
        broken.shutdown(wait=False, cancel_futures=True)

    def alive(self, timeout: float = 10.0) -> bool:
        with self._lock:
            pool = self._pool
        if pool is None or self._closed:
            return False
        try:
            from service.jobs import ping_worker

            pool.submit(ping_worker).result(timeout=timeout)
            return True
        except Exception:
            return False

    def shutdown(self) -> None:
        from service.jobs import terminate_pool

        with self._lock:
            self._closed = True
            pool, self._pool = self._pool, None
        if pool is not None:
            terminate_pool(pool)
