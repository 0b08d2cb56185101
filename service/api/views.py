"""Records → public schemas."""

from __future__ import annotations

from collections.abc import Sequence

from service.schemas import AttemptPublic, JobPublic, ProgressPublic, SkillConfig, SkillPublic
from service.store import AttemptRecord, JobRecord, SkillRecord

__all__ = ["skill_public", "job_public"]


def job_public(job: JobRecord, attempts: Sequence[AttemptRecord] = ()) -> JobPublic:
    return JobPublic(
        id=job.id,
        skill_id=job.skill_id,
        kind=job.kind,
        status=job.status,  # type: ignore[arg-type]
        attempt=job.attempt,
        requeued=job.requeued,
        progress=ProgressPublic(**{"stage": "queued", **job.progress}),
        error=job.error,
        created_at=job.created_at,
        started_at=job.started_at,
        finished_at=job.finished_at,
        lease_owner=job.lease_owner if job.status == "running" else None,
        lease_expires_at=job.lease_expires_at if job.status == "running" else None,
        attempts=[
            AttemptPublic(
                attempt=a.attempt,
                worker=a.worker,
                claimed_at=a.claimed_at,
                heartbeat_at=a.heartbeat_at,
                ended_at=a.ended_at,
                outcome=a.outcome,
            )
            for a in attempts
        ],
    )


def skill_public(record: SkillRecord, job: JobRecord | None, view_url: str | None = None) -> SkillPublic:
    summary = record.summary or {}
    return SkillPublic(
        id=record.id,
        skill_id=record.id,
        name=record.name,
        status=record.status,  # type: ignore[arg-type]
        reason=record.status_reason,
        requeued=job.requeued if job is not None else 0,
        created_at=record.created_at,
        updated_at=record.updated_at,
        config=SkillConfig(**record.config),
        n_demonstrations=record.n_demonstrations,
        n_dims=record.n_dims,
        has_orientation=summary.get("has_orientation"),
        job_id=job.id if job is not None else None,
        progress=ProgressPublic(**{"stage": "queued", **job.progress}) if job is not None else None,
        n_phases=summary.get("n_phases"),
        dt=summary.get("dt"),
        primitive=summary.get("primitive"),
        durations=summary.get("durations"),
        boundaries=summary.get("boundaries"),
        weights=summary.get("weights"),
        selection=summary.get("selection"),
        view_url=view_url if record.status == "ready" else None,
    )
