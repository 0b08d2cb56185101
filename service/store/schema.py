"""The tables of the service's database (SQLAlchemy Core) and the schema version they make up.

Tables
------
``cadence_meta``      key/value: ``schema_version``, checked at start-up (see *Versions* below).
``skills``            one row per skill: owner (the API key that created it), name, status (queued | training | ready |
                      failed), the failure reason, the training configuration (JSON), the learned skill
                      (``Skill.to_json()`` text) and its summary.
``demonstrations``    one row per demonstration, committed together with the skill row *before* training is queued.
``jobs``              one row per training job: status (queued | running | done | failed), attempt counter, the lease
                      (holder and expiry, in the database's clock), progress (JSON), error text, how often it was
                      taken over or released.
``job_attempts``      one row per attempt at a job: which worker, when claimed, last heartbeat, when and how it ended
                      (done, failed, released, lost, lease expired) — the history that shows no two live workers
                      trained a job at once.
``trajectories``      every trajectory served: the request and the ExecutableTrajectory (both JSON).
``simulations``       every simulation run: the request and the SimulationReport (both JSON).
``api_keys``          API keys per team: public id, name, SHA-256 of the secret (never the secret), created/revoked.
``idempotency_keys``  ``Idempotency-Key`` of ``POST /v1/skills`` per owner → the skill it created and the body's hash.

Versions
--------
1. the single-process service (no owners, no leases): refused at start-up with a message, never misread.
2. owners, job leases and attempts, API keys, idempotency keys.
3. ``demonstrations.orientations`` (``.npy`` bytes of the (T, 4) quaternions, NULL without them).  A version-2
   database is upgraded in place at start-up (:data:`MIGRATIONS`: one added nullable column, so version-2 rows read
   as demonstrations without orientations); a version-2 process refuses the upgraded database.
"""

from __future__ import annotations

import sqlalchemy as sa

__all__ = [
    "SCHEMA_VERSION",
    "MIGRATIONS",
    "SKILL_STATUSES",
    "JOB_STATUSES",
    "metadata",
    "meta_table",
    "skills_table",
    "demonstrations_table",
    "jobs_table",
    "attempts_table",
    "trajectories_table",
    "simulations_table",
    "api_keys_table",
    "idempotency_table",
]

SCHEMA_VERSION = 3

# from-version → the statements that bring a database of that version to the next one (additive only)
MIGRATIONS: dict[int, tuple[str, ...]] = {
    2: ("ALTER TABLE demonstrations ADD COLUMN orientations {blob}",),
}

SKILL_STATUSES = ("queued", "training", "ready", "failed")
JOB_STATUSES = ("queued", "running", "done", "failed")

metadata = sa.MetaData()

meta_table = sa.Table(
    "cadence_meta",
    metadata,
    sa.Column("key", sa.String(64), primary_key=True),
    sa.Column("value", sa.String(256), nullable=False),
)

skills_table = sa.Table(
    "skills",
    metadata,
    sa.Column("id", sa.String(32), primary_key=True),
    sa.Column("owner", sa.String(32), nullable=False, server_default=""),
    sa.Column("name", sa.String(200), nullable=False),
    sa.Column("status", sa.String(16), nullable=False),
    sa.Column("status_reason", sa.Text, nullable=True),
    sa.Column("created_at", sa.Float, nullable=False),
    sa.Column("updated_at", sa.Float, nullable=False),
    sa.Column("config", sa.Text, nullable=False),
    sa.Column("n_demonstrations", sa.Integer, nullable=False),
    sa.Column("n_dims", sa.Integer, nullable=False),
    sa.Column("skill_json", sa.Text, nullable=True),
    sa.Column("summary", sa.Text, nullable=True),
    sa.Index("ix_skills_owner_created", "owner", "created_at", "id"),
)

demonstrations_table = sa.Table(
    "demonstrations",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("skill_id", sa.String(32), sa.ForeignKey("skills.id", ondelete="CASCADE"), nullable=False, index=True),
    sa.Column("idx", sa.Integer, nullable=False),
    sa.Column("name", sa.String(200), nullable=False),
    sa.Column("n_samples", sa.Integer, nullable=False),
    sa.Column("n_dims", sa.Integer, nullable=False),
    sa.Column("dt", sa.Float, nullable=True),
    sa.Column("positions", sa.LargeBinary, nullable=False),
    sa.Column("timestamps", sa.LargeBinary, nullable=True),
    sa.Column("channels", sa.LargeBinary, nullable=True),
    sa.Column("orientations", sa.LargeBinary, nullable=True),
    sa.UniqueConstraint("skill_id", "idx", name="uq_demonstration_index"),
)

jobs_table = sa.Table(
    "jobs",
    metadata,
    sa.Column("id", sa.String(32), primary_key=True),
    sa.Column("skill_id", sa.String(32), sa.ForeignKey("skills.id", ondelete="CASCADE"), nullable=False, index=True),
    sa.Column("kind", sa.String(16), nullable=False),
    sa.Column("status", sa.String(16), nullable=False, index=True),
    sa.Column("attempt", sa.Integer, nullable=False, default=0),
    sa.Column("requeued", sa.Integer, nullable=False, default=0),
    sa.Column("lease_owner", sa.String(128), nullable=True),
    sa.Column("lease_expires_at", sa.Float, nullable=True),
    sa.Column("progress", sa.Text, nullable=False),
    sa.Column("error", sa.Text, nullable=True),
    sa.Column("created_at", sa.Float, nullable=False),
    sa.Column("started_at", sa.Float, nullable=True),
    sa.Column("finished_at", sa.Float, nullable=True),
)

attempts_table = sa.Table(
    "job_attempts",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("job_id", sa.String(32), sa.ForeignKey("jobs.id", ondelete="CASCADE"), nullable=False, index=True),
    sa.Column("attempt", sa.Integer, nullable=False),
    sa.Column("worker", sa.String(128), nullable=False),
    sa.Column("claimed_at", sa.Float, nullable=False),
    sa.Column("heartbeat_at", sa.Float, nullable=False),
    sa.Column("ended_at", sa.Float, nullable=True),
    sa.Column("outcome", sa.String(32), nullable=True),
    sa.UniqueConstraint("job_id", "attempt", name="uq_job_attempt"),
)

trajectories_table = sa.Table(
    "trajectories",
    metadata,
    sa.Column("id", sa.String(32), primary_key=True),
    sa.Column("skill_id", sa.String(32), sa.ForeignKey("skills.id", ondelete="CASCADE"), nullable=False, index=True),
    sa.Column("created_at", sa.Float, nullable=False),
    sa.Column("request", sa.Text, nullable=False),
    sa.Column("result", sa.Text, nullable=False),
)

simulations_table = sa.Table(
    "simulations",
    metadata,
    sa.Column("id", sa.String(32), primary_key=True),
    sa.Column("skill_id", sa.String(32), sa.ForeignKey("skills.id", ondelete="CASCADE"), nullable=False, index=True),
    sa.Column("trajectory_id", sa.String(32), nullable=True),
    sa.Column("created_at", sa.Float, nullable=False),
    sa.Column("request", sa.Text, nullable=False),
    sa.Column("report", sa.Text, nullable=False),
)

api_keys_table = sa.Table(
    "api_keys",
    metadata,
    sa.Column("id", sa.String(32), primary_key=True),
    sa.Column("name", sa.String(200), nullable=False),
    sa.Column("secret_sha256", sa.String(64), nullable=False),
    sa.Column("created_at", sa.Float, nullable=False),
    sa.Column("revoked_at", sa.Float, nullable=True),
)

idempotency_table = sa.Table(
    "idempotency_keys",
    metadata,
    sa.Column("owner", sa.String(32), primary_key=True),
    sa.Column("key", sa.String(200), primary_key=True),
    sa.Column("skill_id", sa.String(32), sa.ForeignKey("skills.id", ondelete="CASCADE"), nullable=False, index=True),
    sa.Column("job_id", sa.String(32), nullable=False),
    sa.Column("body_sha256", sa.String(64), nullable=False),
    sa.Column("created_at", sa.Float, nullable=False),
)
