"""Training jobs (read-only): status, progress, the lease and the attempt history."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status

from service.api.deps import OwnerDep, StoreDep
from service.api.views import job_public
from service.schemas import ErrorPublic, JobPublic

router = APIRouter(prefix="/jobs", tags=["jobs"])


@router.get("/{job_id}", response_model=JobPublic, responses={404: {"model": ErrorPublic}})
def get_job(job_id: str, store: StoreDep, owner: OwnerDep) -> JobPublic:
    """A training job: status, progress (stage, EM iteration, CMA-ES generation), error, lease, attempts."""
    job = store.get_job(job_id) if len(job_id) <= 64 else None
    skill = store.get_skill(job.skill_id) if job is not None else None
    if job is None or skill is None or skill.owner != owner:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no job with id {job_id!r}")
    return job_public(job, store.attempts(job.id))
