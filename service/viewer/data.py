"""What the skill viewer draws, as JSON data, computed from the stored skill in a compute worker.

:func:`view_data` is pure (a Skill, its raw demonstrations, the stored summary and results in; plain data out);
:func:`viewer_task` is the compute-pool entry point that loads the skill and the demonstrations first.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from service.jsonable import to_jsonable

__all__ = ["thin", "view_data", "viewer_task", "DEFAULT_MAX_POINTS"]

DEFAULT_MAX_POINTS = 400


def thin(n: int, max_points: int) -> np.ndarray:
    """Indices of at most ``max_points`` samples of ``n``, evenly spread, first and last always included."""
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    if max_points < 2:
        raise ValueError("max_points must be at least 2")
    if n <= max_points:
        return np.arange(n, dtype=np.int64)
    return np.unique(np.round(np.linspace(0, n - 1, max_points)).astype(np.int64))


def _rounded(a: Any, digits: int = 5) -> Any:
    return np.round(np.asarray(a, dtype=float), digits)


def _demonstrations(skill: Any, demos: Sequence[Any], max_points: int) -> list[dict[str, Any]]:
    """Each demonstration after the skill's pre-processing: time, semantic time, positions, boundaries."""
    from core.alignment import semantic_time

    out = []
    for i, demo in enumerate(demos):
        prepared = skill.prepare(demo)
        b = np.asarray(skill.boundaries[i], dtype=int) if i < len(skill.boundaries) else np.zeros(0, int)
        phase, frac = semantic_time(prepared.n_samples, b)
        keep = thin(prepared.n_samples, max_points)
        t = np.asarray(prepared.t, float)
        out.append(
            {
                "name": prepared.name,
                "t": _rounded(t[keep] - t[0], 4),
                "semantic": _rounded((phase + frac)[keep], 4),
                "position": _rounded(prepared.positions[keep]),
                "boundaries_s": _rounded(t[np.clip(b, 0, prepared.n_samples - 1)] - t[0], 4),
            }
        )
    return out


def _durations(skill: Any, summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per phase: the family, mean and std (s), and the HSMM's duration pmf over seconds (support above 1e-4 of
    its peak)."""
    rows = []
    hsmm = getattr(skill, "hsmm", None)
    log_pmf = getattr(hsmm, "log_duration_", None)
    step = float(skill.dt) * float(getattr(hsmm, "decimation_", 1) or 1)
    for k, d in enumerate(skill.durations):
        row: dict[str, Any] = {
            "phase": k,
            "family": getattr(d, "family", None),
            "mean_s": float(getattr(d, "mean_s", np.nan)),
            "std_s": float(getattr(d, "std_s", np.nan)),
            "x_s": [],
            "pmf": [],
        }
        if log_pmf is not None and k < np.shape(log_pmf)[0]:
            pmf = np.exp(np.asarray(log_pmf[k], dtype=float))
            support = np.flatnonzero(pmf >= 1e-4 * pmf.max()) if pmf.max() > 0 else np.zeros(0, int)
            if support.size:
                lo, hi = int(support[0]), int(support[-1]) + 1
                row["x_s"] = _rounded((np.arange(lo, hi) + 1) * step, 4)
                row["pmf"] = _rounded(pmf[lo:hi], 6)
        rows.append(row)
    return rows


def _trajectory(stored: Mapping[str, Any] | None, max_points: int) -> dict[str, Any] | None:
    if not stored:
        return None
    result = stored.get("result") or {}
    t = np.asarray(result.get("t") or [], float)
    position = np.asarray(result.get("position") or [], float)
    if t.size == 0 or position.ndim != 2:
        return None
    keep = thin(t.size, max_points)
    request = stored.get("request") or {}
    return {
        "id": stored.get("id"),
        "feasible": bool(result.get("feasible", True)),
        "t": _rounded(t[keep], 4),
        "position": _rounded(position[keep]),
        "obstacles": list(request.get("obstacles") or []),
        "goal": request.get("goal"),
    }


def _simulation(stored: Mapping[str, Any] | None, max_points: int) -> dict[str, Any] | None:
    if not stored:
        return None
    report = stored.get("result") or {}
    states = report.get("states") or {}
    t = np.asarray(states.get("t") or [], float)
    deviation = states.get("deviation")
    error = np.zeros(0)
    if deviation is not None and t.size:
        dev = np.asarray(deviation, dtype=float)
        error = np.linalg.norm(dev.reshape(dev.shape[0], -1), axis=1) if dev.ndim > 1 else np.abs(dev)
    keep = thin(t.size, max_points)
    return {
        "id": stored.get("id"),
        "robot": report.get("robot"),
        "success": report.get("success"),
        "tracking_rmse": report.get("tracking_rmse"),
        "max_deviation": report.get("max_deviation"),
        "goal_reached": report.get("goal_reached"),
        "collisions": report.get("collisions"),
        "t": _rounded(t[keep], 4) if t.size else [],
        "tracking_error": _rounded(error[keep]) if error.size else [],
    }


def view_data(
    skill: Any,
    demos: Sequence[Any],
    record: Mapping[str, Any],
    trajectory: Mapping[str, Any] | None = None,
    simulation: Mapping[str, Any] | None = None,
    *,
    max_points: int = DEFAULT_MAX_POINTS,
    confidence: float = 0.95,
) -> dict[str, Any]:
    """Everything the viewer page draws (see the package docstring), as JSON-ready data.

    Parameters
    ----------
    skill : core Skill
    demos : raw demonstrations of the skill as stored
    record : ``{"id", "name", "summary"}`` of the stored skill
    trajectory, simulation : ``{"id", "request", "result"}`` of the latest stored ones, or None
    max_points : int
        Samples per drawn series at most (demonstrations, envelope, trajectory, tracking error).
    """
    from service.compute import envelope_for

    summary = dict(record.get("summary") or {})
    env = envelope_for(skill, {"confidence": confidence})
    t_env = np.asarray(env["t"], float)
    keep = thin(t_env.size, max_points)
    phase = np.asarray(env["phase"], int)
    phase_starts = [float(t_env[np.argmax(phase == k)]) for k in range(int(skill.n_phases)) if (phase == k).any()]
    selection = summary.get("selection")
    data = {
        "skill": {
            "id": record.get("id"),
            "name": record.get("name"),
            "n_phases": int(skill.n_phases),
            "n_dims": int(skill.n_dims),
            "dt": float(skill.dt),
            "primitive": summary.get("primitive"),
            "weights": summary.get("weights"),
            "n_demonstrations": len(demos),
        },
        "axes": [["x", "y", "z"][i] if skill.n_dims <= 3 else f"q{i}" for i in range(int(skill.n_dims))],
        "demos": _demonstrations(skill, demos, max_points),
        "durations": _durations(skill, summary),
        "selection": selection,
        "envelope": {
            "confidence": confidence,
            "t": _rounded(t_env[keep], 4),
            "mean": _rounded(np.asarray(env["mean"], float)[keep]),
            "lower": _rounded(np.asarray(env["lower"], float)[keep]),
            "upper": _rounded(np.asarray(env["upper"], float)[keep]),
            "phase_starts_s": phase_starts,
        },
        "trajectory": _trajectory(trajectory, max_points),
        "simulation": _simulation(simulation, max_points),
        "max_points": max_points,
    }
    return to_jsonable(data)  # type: ignore[no-any-return]


def _view(ref: Mapping[str, Any], record: Mapping[str, Any], trajectory: Any, simulation: Any, max_points: int) -> Any:
    from service.tasks import load_skill, worker_store

    skill = load_skill(ref)
    demos = worker_store(str(ref["database_url"])).load_demonstrations(str(ref["skill_id"]))
    return view_data(skill, demos, record, trajectory, simulation, max_points=max_points)


def viewer_task(
    ref: Mapping[str, Any],
    record: Mapping[str, Any],
    trajectory: Mapping[str, Any] | None,
    simulation: Mapping[str, Any] | None,
    max_points: int = DEFAULT_MAX_POINTS,
) -> dict[str, Any]:
    """Compute-pool entry point: :func:`view_data` of the stored skill ``ref``."""
    from service.tasks import run_guarded

    return run_guarded(_view, ref, record, trajectory, simulation, max_points)
