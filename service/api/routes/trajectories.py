"""Trajectories planned from a trained skill.

``POST`` is the service's hot path (see the load test, :mod:`tools.loadtest`): it is an ``async`` endpoint that
validates, sends the work to a compute worker process and awaits it without holding a thread; the worker plans and
stores a feasible result (:func:`service.compute.plan_and_store_task`), and the answer is the worker's JSON text
with the stored id prepended, not re-encoded.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, HTTPException, status
from fastapi.responses import JSONResponse, Response

from service.api.deps import ComputeDep, SkillDep, StoreDep
from service.api.errors import Infeasible
from service.api.routes.common import check_trajectory_request, require_ready, skill_ref
from service.compute import ComputePool, plan_and_store_task
from service.schemas import ErrorPublic, TrajectoryPublic, TrajectoryRequest
from service.store import SkillRecord, Store

router = APIRouter(prefix="/skills/{skill_id}/trajectories", tags=["trajectories"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "no such skill"},
    409: {"model": ErrorPublic, "description": "the skill is not trained yet (or failed)"},
    422: {"model": ErrorPublic, "description": "invalid request, or infeasible: the planner's reasons"},
    503: {"model": ErrorPublic, "description": "a worker process died or timed out; retry"},
}


def _prepare(record: SkillRecord, body: TrajectoryRequest, store: Store) -> tuple[dict[str, Any], tuple[Any, ...]]:
    require_ready(record)
    check_trajectory_request(record, body)
    request = body.model_dump(mode="json")
    return request, (skill_ref(store.url, record), request, record.config.get("robot"))


def _planned(record: SkillRecord, request: dict[str, Any], result: dict[str, Any]) -> PlannedTrajectory:
    if not result["feasible"]:
        raise Infeasible(result["reasons"] or ["the planner reported no feasible trajectory"])
    return PlannedTrajectory(result["id"], record.id, result["created_at"], result["json"], request)


def plan_and_store(
    record: SkillRecord, body: TrajectoryRequest, store: Store, compute: ComputePool
) -> PlannedTrajectory:
    """Plan and store (in a compute worker); an infeasible result is 422 with reasons, and is not stored.

    A skill deleted while its trajectory was planned surfaces as ``UnknownSkillError`` (404, api/errors.py).
    """
    request, args = _prepare(record, body, store)
    return _planned(record, request, compute.run(plan_and_store_task, *args))


async def plan_and_store_async(
    record: SkillRecord, body: TrajectoryRequest, store: Store, compute: ComputePool
) -> PlannedTrajectory:
    """:func:`plan_and_store` from the event loop (no thread is held while the worker plans)."""
    request, args = _prepare(record, body, store)
    return _planned(record, request, await compute.run_async(plan_and_store_task, *args))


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
async def create_trajectory(
    record: SkillDep, body: TrajectoryRequest, store: StoreDep, compute: ComputeDep
) -> Response:
    """Condition the skill on start/goal/via-points, respect limits and avoid obstacles at risk level ε."""
    planned = await plan_and_store_async(record, body, store, compute)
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
