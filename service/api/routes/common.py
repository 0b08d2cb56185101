"""Helpers shared by the routers that work on a trained skill."""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException, status

from service.api.errors import FieldProblem
from service.schemas import MAX_TRAJECTORY_SAMPLES, TrajectoryRequest
from service.store import SkillRecord

__all__ = ["require_ready", "skill_ref", "check_trajectory_request", "check_sample_count"]


def require_ready(record: SkillRecord) -> None:
    if record.status != "ready" or not record.has_model:
        hint = f": {record.status_reason}" if record.status == "failed" and record.status_reason else ""
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            f"skill {record.id} is {record.status}{hint}; trajectories, risk and simulations need status ready",
        )


def skill_ref(database_url: str, record: SkillRecord) -> dict[str, Any]:
    """How a compute worker finds (and caches) the skill."""
    return {"database_url": database_url, "skill_id": record.id, "version": record.updated_at}


def check_trajectory_request(record: SkillRecord, body: TrajectoryRequest, prefix: str = "body") -> None:
    """Dimensions and sample count against the skill, before any planning."""
    for field, n in body.dims_used().items():
        if n != record.n_dims:
            raise FieldProblem(f"{prefix}.{field}", f"has {n} values but the skill has {record.n_dims} dimensions")
    for i, vp in enumerate(body.via_points):
        n_phases = (record.summary or {}).get("n_phases")
        if vp.phase is not None and n_phases is not None and vp.phase >= n_phases:
            raise FieldProblem(
                f"{prefix}.via_points.{i}.phase", f"is {vp.phase} but the skill has phases 0..{n_phases - 1}"
            )
    if not (record.summary or {}).get("has_orientation"):
        for name in ("goal_orientation", "orientation_limits"):
            if getattr(body, name) is not None:
                raise FieldProblem(
                    f"{prefix}.{name}",
                    "the skill was learned from demonstrations without orientations; post demonstrations with "
                    "orientations to plan its orientation",
                )
    check_sample_count(record, body.dt, body.duration_scale, f"{prefix}.dt")


def check_sample_count(record: SkillRecord, dt: float | None, duration_scale: float, field: str) -> None:
    """Refuse outputs of more than MAX_TRAJECTORY_SAMPLES samples (422 naming ``field``)."""
    summary = record.summary or {}
    durations = [d.get("mean_s") for d in summary.get("durations") or []]
    step = dt or summary.get("dt")
    if step and durations and all(isinstance(x, (int, float)) for x in durations):
        total = sum(durations) * duration_scale
        n = total / step
        if n > MAX_TRAJECTORY_SAMPLES:
            raise FieldProblem(
                field,
                f"gives about {int(n)} samples (duration {total:.1f} s); at most {MAX_TRAJECTORY_SAMPLES}: "
                "raise dt or lower duration_scale",
            )
