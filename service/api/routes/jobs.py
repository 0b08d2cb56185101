"""Training jobs (read-only)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status

from service.api.deps import StoreDep
from service.api.views import job_public
from service.schemas import ErrorPublic, JobPublic

router = APIRouter(prefix="/jobs", tags=["jobs"])


@router.get("/{job_id}", response_model=JobPublic, responses={404: {"model": ErrorPublic}})
def get_job(job_id: str, store: StoreDep) -> JobPublic:
    """A training job: status, progress (stage, EM iteration, CMA-ES generation), error."""
    job = store.get_job(job_id) if len(job_id) <= 64 else None
    if job is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no job with id {job_id!r}")
    return job_public(job)
