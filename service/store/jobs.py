"""Training jobs with leases: atomic claim, heartbeat renewal, takeover of expired leases, fenced writes, history.

A worker *claims* the oldest claimable job — queued, or running with an expired lease — in one ``UPDATE … WHERE id =
(SELECT … LIMIT 1 FOR UPDATE SKIP LOCKED) RETURNING …`` statement: on PostgreSQL ``SKIP LOCKED`` lets concurrent
claimers pass each other without waiting or double-claiming; SQLite (which renders no ``FOR UPDATE``) runs the
single statement under its one-writer lock.  The claim increments ``attempt``, sets the lease holder and
``lease_expires_at = now + lease`` in the database's clock, and opens a ``job_attempts`` row; a takeover also closes
the previous attempt's row as ``lease expired`` and counts the job as ``requeued``.

Every later write of the worker — heartbeat (:meth:`JobsMixin.renew_lease`), progress, result, failure, release —
is conditioned on the attempt it claimed and on the job still running, so a worker that lost its lease (or whose
skill was deleted) can never overwrite anything; its next heartbeat returns False and it stops the training.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import sqlalchemy as sa

from service.store.base import StoreBase
from service.store.schema import attempts_table, jobs_table, skills_table

__all__ = ["JobRecord", "AttemptRecord", "Claim", "JobsMixin"]


@dataclass(frozen=True)
class JobRecord:
    id: str
    skill_id: str
    kind: str
    status: str
    attempt: int
    requeued: int
    progress: dict[str, Any]
    error: str | None
    created_at: float
    started_at: float | None
    finished_at: float | None
    lease_owner: str | None = None
    lease_expires_at: float | None = None


@dataclass(frozen=True)
class AttemptRecord:
    """One attempt at a job: who held it, from when to when, and how it ended."""

    job_id: str
    attempt: int
    worker: str
    claimed_at: float
    heartbeat_at: float
    ended_at: float | None
    outcome: str | None


@dataclass(frozen=True)
class Claim:
    """What a worker holds after :meth:`JobsMixin.claim_next_job`."""

    job_id: str
    attempt: int
    skill_id: str
    taken_over: bool


def _job_from_row(row: Any) -> JobRecord:
    return JobRecord(
        id=row.id,
        skill_id=row.skill_id,
        kind=row.kind,
        status=row.status,
        attempt=row.attempt,
        requeued=row.requeued,
        progress=json.loads(row.progress),
        error=row.error,
        created_at=row.created_at,
        started_at=row.started_at,
        finished_at=row.finished_at,
        lease_owner=row.lease_owner,
        lease_expires_at=row.lease_expires_at,
    )


class JobsMixin(StoreBase):
    """The ``jobs`` and ``job_attempts`` tables."""

    def get_job(self, job_id: str) -> JobRecord | None:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(jobs_table).where(jobs_table.c.id == job_id)).first()
        return None if row is None else _job_from_row(row)

    def latest_job(self, skill_id: str) -> JobRecord | None:
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(jobs_table)
                .where(jobs_table.c.skill_id == skill_id)
                .order_by(jobs_table.c.created_at.desc())
                .limit(1)
            ).first()
        return None if row is None else _job_from_row(row)

    def attempts(self, job_id: str) -> list[AttemptRecord]:
        """The attempt history of a job, first attempt first."""
        with self.engine.connect() as conn:
            rows = conn.execute(
                sa.select(attempts_table).where(attempts_table.c.job_id == job_id).order_by(attempts_table.c.attempt)
            ).all()
        return [
            AttemptRecord(r.job_id, r.attempt, r.worker, r.claimed_at, r.heartbeat_at, r.ended_at, r.outcome)
            for r in rows
        ]

    # ---------------------------------------------------------------------------------------------- leases

    def claim_next_job(self, worker: str, lease_s: float) -> Claim | None:
        """Claim the oldest queued job, or the oldest running job whose lease has expired; None if there is none."""
        jobs = jobs_table.c
        for _ in range(5):  # a concurrent claimer may take the picked row between the pick and the update
            now = self._now_sql()
            claimable = sa.or_(jobs.status == "queued", sa.and_(jobs.status == "running", jobs.lease_expires_at < now))
            pick = sa.select(jobs.id).where(claimable).order_by(jobs.created_at, jobs.id).limit(1)
            if self.dialect == "postgresql":
                pick = pick.with_for_update(skip_locked=True)
            with self._tx() as conn:
                if conn.execute(sa.select(sa.func.count()).select_from(jobs_table).where(claimable)).scalar_one() == 0:
                    return None
                row = conn.execute(
                    sa.update(jobs_table)
                    .where(jobs.id == pick.scalar_subquery(), claimable)
                    .values(
                        status="running",
                        attempt=jobs.attempt + 1,
                        requeued=jobs.requeued + sa.case((jobs.status == "running", 1), else_=0),
                        lease_owner=worker,
                        lease_expires_at=now + float(lease_s),
                        started_at=now,
                        progress=json.dumps({"stage": "starting"}),
                    )
                    .returning(jobs.id, jobs.attempt, jobs.skill_id)
                ).first()
                if row is None:
                    continue
                closed = conn.execute(
                    sa.update(attempts_table)
                    .where(attempts_table.c.job_id == row.id, attempts_table.c.ended_at.is_(None))
                    .values(ended_at=now, outcome="lease expired")
                ).rowcount
                conn.execute(
                    sa.insert(attempts_table).values(
                        job_id=row.id, attempt=row.attempt, worker=worker, claimed_at=now, heartbeat_at=now
                    )
                )
                reason = (
                    f"its previous worker stopped renewing the lease; taken over by {worker} (attempt {row.attempt})"
                    if closed
                    else None
                )
                self._set_skill(conn, row.skill_id, status="training", status_reason=reason)
            return Claim(row.id, int(row.attempt), row.skill_id, bool(closed))
        return None

    def renew_lease(self, job_id: str, attempt: int, worker: str, lease_s: float) -> bool:
        """Heartbeat: extend the lease by ``lease_s`` from now; False when the job is no longer this attempt's
        (taken over, released, finished, or its skill deleted) — the worker must stop."""
        now = self._now_sql()
        with self._tx() as conn:
            result = conn.execute(
                sa.update(jobs_table)
                .where(
                    jobs_table.c.id == job_id,
                    jobs_table.c.attempt == attempt,
                    jobs_table.c.status == "running",
                    jobs_table.c.lease_owner == worker,
                )
                .values(lease_expires_at=now + float(lease_s))
            )
            if result.rowcount != 1:
                return False
            conn.execute(
                sa.update(attempts_table)
                .where(attempts_table.c.job_id == job_id, attempts_table.c.attempt == attempt)
                .values(heartbeat_at=now)
            )
        return True

    def release_job(self, job_id: str, attempt: int, worker: str) -> bool:
        """Put a job this attempt holds back in the queue now (a worker stopping cleanly), without waiting for the
        lease to expire.  The next claim is attempt + 1."""
        now = self._now_sql()
        with self._tx() as conn:
            row = conn.execute(
                sa.update(jobs_table)
                .where(
                    jobs_table.c.id == job_id,
                    jobs_table.c.attempt == attempt,
                    jobs_table.c.status == "running",
                    jobs_table.c.lease_owner == worker,
                )
                .values(
                    status="queued",
                    requeued=jobs_table.c.requeued + 1,
                    lease_owner=None,
                    lease_expires_at=None,
                    progress=json.dumps({"stage": "queued", "released_by": worker}),
                )
                .returning(jobs_table.c.skill_id)
            ).first()
            if row is None:
                return False
            self._close_attempt(conn, job_id, attempt, "released", now)
            reason = f"training was interrupted when {worker} stopped, and has been re-queued"
            self._set_skill(conn, row.skill_id, status="queued", status_reason=reason)
        return True

    @staticmethod
    def _set_skill(conn: Any, skill_id: str, **values: Any) -> None:
        """Update the skill's row (status, reason, result) inside the job's transaction, stamping ``updated_at``."""
        update = sa.update(skills_table).where(skills_table.c.id == skill_id)
        conn.execute(update.values(**values, updated_at=time.time()))

    @staticmethod
    def _close_attempt(conn: Any, job_id: str, attempt: int, outcome: str, now: Any) -> None:
        conn.execute(
            sa.update(attempts_table)
            .where(
                attempts_table.c.job_id == job_id,
                attempts_table.c.attempt == attempt,
                attempts_table.c.ended_at.is_(None),
            )
            .values(ended_at=now, outcome=outcome)
        )

    # ---------------------------------------------------------------------------------------------- fenced writes

    def update_progress(self, job_id: str, attempt: int, progress: Mapping[str, Any]) -> bool:
        """Record a running job's progress; False when the job is no longer this attempt's (superseded/deleted)."""
        with self._tx() as conn:
            result = conn.execute(
                sa.update(jobs_table)
                .where(jobs_table.c.id == job_id, jobs_table.c.attempt == attempt, jobs_table.c.status == "running")
                .values(progress=json.dumps(dict(progress)))
            )
        return result.rowcount == 1

    def finish_job(
        self, job_id: str, attempt: int, skill_json: str, summary: Mapping[str, Any], progress: Mapping[str, Any]
    ) -> bool:
        """Store a trained skill and mark the job done (only if ``attempt`` still owns the running job)."""
        now = self._now_sql()
        with self._tx() as conn:
            row = conn.execute(
                sa.update(jobs_table)
                .where(jobs_table.c.id == job_id, jobs_table.c.attempt == attempt, jobs_table.c.status == "running")
                .values(
                    status="done",
                    finished_at=now,
                    progress=json.dumps(dict(progress)),
                    error=None,
                    lease_expires_at=None,
                )
                .returning(jobs_table.c.skill_id)
            ).first()
            if row is None:
                return False
            self._close_attempt(conn, job_id, attempt, "done", now)
            self._set_skill(
                conn, row.skill_id, status="ready", status_reason=None, skill_json=skill_json,
                summary=json.dumps(dict(summary)),
            )
        return True

    def fail_job(self, job_id: str, attempt: int, error: str) -> bool:
        """Mark the job failed with ``error`` (only if ``attempt`` still owns it); the error becomes the skill's
        failure reason."""
        now = self._now_sql()
        with self._tx() as conn:
            row = conn.execute(
                sa.select(jobs_table.c.skill_id, jobs_table.c.progress).where(
                    jobs_table.c.id == job_id,
                    jobs_table.c.attempt == attempt,
                    jobs_table.c.status.in_(("queued", "running")),
                )
            ).first()
            if row is None:
                return False
            progress = json.loads(row.progress)
            progress["stage"] = "failed"
            conn.execute(
                sa.update(jobs_table)
                .where(jobs_table.c.id == job_id, jobs_table.c.attempt == attempt)
                .values(
                    status="failed", finished_at=now, error=error, progress=json.dumps(progress), lease_expires_at=None
                )
            )
            self._close_attempt(conn, job_id, attempt, "failed", now)
            self._set_skill(conn, row.skill_id, status="failed", status_reason=error)
        return True
