"""Skills: post demonstrations (stored first, then trained in a worker), read, list, delete."""

from __future__ import annotations

import logging
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.responses import JSONResponse

from core.demos import demonstrations_from_dict, prepare
from service.api.deps import JobsDep, SettingsDep, SkillDep, StateDep, StoreDep
from service.api.views import skill_public
from service.schemas import ErrorPublic, SkillCreate, SkillCreated, SkillList, SkillPublic

router = APIRouter(prefix="/skills", tags=["skills"])
log = logging.getLogger(__name__)


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=None,
    responses={
        202: {"model": SkillCreated, "description": "demonstrations stored, training queued"},
        201: {"model": SkillPublic, "description": "?wait=true: trained inline (small inputs)"},
        413: {"model": ErrorPublic},
        422: {"model": ErrorPublic},
    },
    summary="store demonstrations and train a skill",
)
def create_skill(
    body: SkillCreate,
    request: Request,
    store: StoreDep,
    jobs: JobsDep,
    settings: SettingsDep,
    wait: Annotated[bool, Query(description="train inline and answer 201 with the skill (small inputs only)")] = False,
) -> JSONResponse:
    """Validate and store the demonstrations, then queue training.

    The demonstrations are committed before the job is queued: a crash after this point loses nothing, and the job
    is re-queued at the next start.  With ``?wait=true`` and at most ``CADENCE_INLINE_MAX_SAMPLES`` samples in
    total, the answer waits for training (201 with the skill); bigger inputs are queued as usual (202).
    """
    payload = {
        "dt": body.dt,
        "demonstrations": [d.model_dump(exclude_none=True) for d in body.demonstrations],
    }
    demos = demonstrations_from_dict(payload)
    prepare(demos, min_demos=2)  # cheap pre-flight: resampling, gaps and smoothing window problems become 422 now
    config = body.config.model_dump()
    skill_id, job_id = store.create_skill(body.name, config, demos)
    jobs.submit(job_id)
    skill_url = str(request.url_for("get_skill", skill_id=skill_id))
    job_url = str(request.url_for("get_job", job_id=job_id))
    if wait and body.total_samples <= settings.inline_max_samples:
        if jobs.wait(job_id, timeout=settings.inline_timeout_s) is not None:
            record = store.get_skill(skill_id)
            if record is not None:
                public = skill_public(record, store.get_job(job_id))
                return JSONResponse(
                    public.model_dump(mode="json"),
                    status_code=status.HTTP_201_CREATED,
                    headers={"Location": skill_url},
                )
    created = SkillCreated(skill_id=skill_id, status="queued", job_id=job_id, job_url=job_url, skill_url=skill_url)
    return JSONResponse(created.model_dump(), status_code=status.HTTP_202_ACCEPTED, headers={"Location": skill_url})


@router.get("", response_model=SkillList, summary="list skills, newest first")
def list_skills(
    request: Request,
    store: StoreDep,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
) -> SkillList:
    records, total = store.list_skills(offset=offset, limit=limit)
    items = [skill_public(r, None) for r in records]
    nxt = None
    if offset + len(items) < total:
        nxt = str(request.url.include_query_params(offset=offset + limit, limit=limit))
    return SkillList(items=items, total=total, offset=offset, limit=limit, next=nxt)


@router.get("/{skill_id}", response_model=SkillPublic, responses={404: {"model": ErrorPublic}})
def get_skill(record: SkillDep, store: StoreDep) -> SkillPublic:
    """Status and progress; when ready, N*, phase durations, per-demo boundaries, weights and selection curves."""
    return skill_public(record, store.latest_job(record.id))


@router.delete("/{skill_id}", status_code=status.HTTP_204_NO_CONTENT, responses={404: {"model": ErrorPublic}})
def delete_skill(record: SkillDep, state: StateDep) -> Response:
    """Delete a skill with its demonstrations, jobs, trajectories and simulations (a running job stops)."""
    state.store.delete_skill(record.id)
    state.skills.invalidate(record.id)  # after the delete: a lookup made meanwhile must not stay cached
    return Response(status_code=status.HTTP_204_NO_CONTENT)
