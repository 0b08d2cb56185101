"""Trajectories planned from a trained skill."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, HTTPException, status
from fastapi.responses import JSONResponse, Response

from service.api.deps import ComputeDep, SkillDep, StoreDep
from service.api.errors import Infeasible
from service.api.routes.common import check_trajectory_request, require_ready, skill_ref
from service.compute import ComputePool, plan_task
from service.schemas import ErrorPublic, TrajectoryPublic, TrajectoryRequest
from service.store import SkillRecord, Store

router = APIRouter(prefix="/skills/{skill_id}/trajectories", tags=["trajectories"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "no such skill"},
    409: {"model": ErrorPublic, "description": "the skill is not trained yet (or failed)"},
    422: {"model": ErrorPublic, "description": "invalid request, or infeasible: the planner's reasons"},
    503: {"model": ErrorPublic, "description": "a worker process died or timed out; retry"},
}


def plan_and_store(
    record: SkillRecord, body: TrajectoryRequest, store: Store, compute: ComputePool
) -> PlannedTrajectory:
    """Plan, refuse an infeasible result (422 with reasons), store; returns the stored trajectory's id and JSON."""
    require_ready(record)
    check_trajectory_request(record, body)
    request = body.model_dump(mode="json")
    result = compute.run(plan_task, skill_ref(store.url, record), request, record.config.get("robot"))
    if not result["feasible"]:
        raise Infeasible(result["reasons"] or ["the planner reported no feasible trajectory"])
    trajectory_id, created_at = store.save_trajectory(record.id, request, result["json"])
    return PlannedTrajectory(trajectory_id, record.id, created_at, result["json"], request)


@dataclass(frozen=True)
class PlannedTrajectory:
    id: str
    skill_id: str
    created_at: float
    json: str  # the ExecutableTrajectory's JSON object, as stored
    request: dict[str, Any]

    def response_body(self) -> bytes:
        """The stored JSON object with ``id``, ``skill_id`` and ``created_at`` prepended (no re-encoding)."""
        head = json.dumps({"id": self.id, "skill_id": self.skill_id, "created_at": self.created_at})
        rest = self.json.strip()[1:].strip()
        return (head[:-1] + ("," + rest if rest != "}" else "}")).encode()

    def as_dict(self) -> dict[str, Any]:
        return {**json.loads(self.json), "id": self.id, "skill_id": self.skill_id, "created_at": self.created_at}


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=TrajectoryPublic,
    responses=_ERRORS,
    summary="plan an executable trajectory (stored with an id)",
)
def create_trajectory(record: SkillDep, body: TrajectoryRequest, store: StoreDep, compute: ComputeDep) -> Response:
    """Condition the skill on start/goal/via-points, respect limits and avoid obstacles at risk level ε."""
    planned = plan_and_store(record, body, store, compute)
    return Response(planned.response_body(), status_code=status.HTTP_201_CREATED, media_type="application/json")


@router.get("/{trajectory_id}", response_model=TrajectoryPublic, responses={404: _ERRORS[404]})
def get_trajectory(record: SkillDep, trajectory_id: str, store: StoreDep) -> JSONResponse:
    """A trajectory served earlier."""
    stored = store.get_trajectory(trajectory_id) if len(trajectory_id) <= 64 else None
    if stored is None or stored.skill_id != record.id:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"skill {record.id} has no trajectory {trajectory_id!r}")
    return JSONResponse(
        {**stored.result, "id": stored.id, "skill_id": stored.skill_id, "created_at": stored.created_at}
    )
