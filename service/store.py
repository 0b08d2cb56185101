"""Persistent storage of skills, demonstrations, jobs, trajectories and simulations (SQLAlchemy Core).

One database, either an embedded SQLite file (the default) or a PostgreSQL server reached through a URL.  The schema
is created on start-up and carries a version number (table ``cadence_meta``, key ``schema_version``); a database
written by another schema version is refused at start-up rather than misread.

Tables
------
``skills``          one row per skill: name, status (queued | training | ready | failed), the failure reason, the
                    training configuration (JSON), the learned skill (``Skill.to_json()`` text) and its summary.
``demonstrations``  one row per demonstration, committed together with the skill row *before* training is queued.
``jobs``            one row per training job: status (queued | running | done | failed), attempt counter, progress
                    (JSON), error text, how often it was re-queued after a restart.
``trajectories``    every trajectory served: the request and the ExecutableTrajectory (both JSON).
``simulations``     every simulation run: the request and the SimulationReport (both JSON).

Array format
------------
Raw demonstration arrays are stored as NumPy ``.npy`` bytes (format version 1.0, written by ``numpy.save`` with
``allow_pickle=False``, read back with ``numpy.load(..., allow_pickle=False)``): ``positions`` (T, d) float64 with NaN
for missing samples, ``timestamps`` (T,) float64 or NULL when the demonstration has a fixed ``dt``.  Extra channels
are one ``.npz`` archive (a zip of ``.npy`` members, one per channel name, each (T, k) float64).  Never pickle.

Job ownership
-------------
A worker *claims* a job by incrementing its ``attempt``; every later write from that worker is conditioned on the
attempt it claimed, so a worker left over from a killed server can never overwrite the result of the re-queued run.
"""

from __future__ import annotations

import io
import json
import logging
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from core.demos import Demonstration

__all__ = [
    "SCHEMA_VERSION",
    "Store",
    "StoreError",
    "SchemaVersionError",
    "UnknownSkillError",
    "SkillRecord",
    "JobRecord",
    "StoredResult",
    "encode_array",
    "decode_array",
]

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1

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
    sa.Column("progress", sa.Text, nullable=False),
    sa.Column("error", sa.Text, nullable=True),
    sa.Column("created_at", sa.Float, nullable=False),
    sa.Column("started_at", sa.Float, nullable=True),
    sa.Column("finished_at", sa.Float, nullable=True),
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


class StoreError(RuntimeError):
    """The database cannot be used (unreachable, or written by an incompatible version)."""


class SchemaVersionError(StoreError):
    """The database was created by a different schema version."""


class UnknownSkillError(StoreError, LookupError):
    """A result was to be stored for a skill that no longer exists (deleted meanwhile); the API answers 404."""


# ------------------------------------------------------------------------------------------------ array format


def encode_array(array: np.ndarray) -> bytes:
    """``.npy`` bytes of a float64 array (``numpy.save``, ``allow_pickle=False``)."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array, dtype=np.float64), allow_pickle=False)
    return buf.getvalue()


def decode_array(data: bytes) -> np.ndarray:
    """The array of :func:`encode_array` bytes (refuses pickled object arrays)."""
    return np.load(io.BytesIO(data), allow_pickle=False)


def _encode_channels(channels: Mapping[str, np.ndarray]) -> bytes | None:
    if not channels:
        return None
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v, dtype=np.float64) for k, v in channels.items()})
    return buf.getvalue()


def _decode_channels(data: bytes | None) -> dict[str, np.ndarray]:
    if not data:
        return {}
    with np.load(io.BytesIO(data), allow_pickle=False) as archive:
        return {k: archive[k] for k in archive.files}


# ------------------------------------------------------------------------------------------------ records


@dataclass(frozen=True)
class SkillRecord:
    id: str
    name: str
    status: str
    status_reason: str | None
    created_at: float
    updated_at: float
    config: dict[str, Any]
    n_demonstrations: int
    n_dims: int
    skill_json: str | None
    summary: dict[str, Any] | None
    has_model: bool = False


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


@dataclass(frozen=True)
class StoredResult:
    """A stored trajectory or simulation: its request and its result, both decoded JSON."""

    id: str
    skill_id: str
    created_at: float
    request: dict[str, Any]
    result: dict[str, Any]
    trajectory_id: str | None = None


def _new_id() -> str:
    return uuid.uuid4().hex


def _skill_from_row(row: Any) -> SkillRecord:
    return SkillRecord(
        id=row.id,
        name=row.name,
        status=row.status,
        status_reason=row.status_reason,
        created_at=row.created_at,
        updated_at=row.updated_at,
        config=json.loads(row.config),
        n_demonstrations=row.n_demonstrations,
        n_dims=row.n_dims,
        skill_json=row.skill_json,
        summary=json.loads(row.summary) if row.summary else None,
        has_model=bool(row.has_model),
    )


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
    )


# ------------------------------------------------------------------------------------------------ the store


def _make_engine(url: str) -> Engine:
    if url.startswith("sqlite"):
        db_path = sa.engine.make_url(url).database
        if db_path and db_path != ":memory:":
            Path(db_path).parent.mkdir(parents=True, exist_ok=True)
        engine = sa.create_engine(url, connect_args={"check_same_thread": False, "timeout": 30.0})

        @sa.event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
            cur = dbapi_connection.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

        return engine
    return sa.create_engine(url, pool_pre_ping=True, pool_size=8, max_overflow=16)


class Store:
    """All database access of the service.  Thread-safe; one per process (workers open their own).

    Parameters
    ----------
    url : str
        SQLAlchemy URL: ``sqlite:///path/to/file.sqlite`` or ``postgresql+psycopg://user:pw@host/db``.
    """

    def __init__(self, url: str) -> None:
        self.url = url
        try:
            self.engine = _make_engine(url)
        except (sa.exc.ArgumentError, sa.exc.NoSuchModuleError) as exc:
            raise StoreError(f"CADENCE_DATABASE_URL is not a usable SQLAlchemy URL: {exc}") from None

    # ---------------------------------------------------------------------------------------------- lifecycle

    def init_schema(self) -> None:
        """Create missing tables and check (or record) the schema version."""
        try:
            metadata.create_all(self.engine)
            with self.engine.begin() as conn:
                row = conn.execute(sa.select(meta_table.c.value).where(meta_table.c.key == "schema_version")).first()
                if row is None:
                    conn.execute(sa.insert(meta_table).values(key="schema_version", value=str(SCHEMA_VERSION)))
                elif row.value != str(SCHEMA_VERSION):
                    raise SchemaVersionError(
                        f"the database has schema version {row.value} but this Cadence uses version "
                        f"{SCHEMA_VERSION}; point CADENCE_DATABASE_URL at a new database or migrate it"
                    )
        except sa.exc.OperationalError as exc:
            raise StoreError(f"cannot open the database: {exc.orig}") from None

    def schema_version(self) -> int:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(meta_table.c.value).where(meta_table.c.key == "schema_version")).first()
        if row is None:
            raise StoreError("the database has no schema version; call init_schema first")
        return int(row.value)

    def ping(self) -> bool:
        """True when the database answers a trivial query."""
        try:
            with self.engine.connect() as conn:
                conn.execute(sa.text("SELECT 1"))
            return True
        except sa.exc.SQLAlchemyError:
            return False

    def dispose(self) -> None:
        self.engine.dispose()

    @contextmanager
    def _tx(self) -> Iterator[Connection]:
        with self.engine.begin() as conn:
            yield conn

    # ---------------------------------------------------------------------------------------------- skills

    def create_skill(
        self, name: str, config: Mapping[str, Any], demonstrations: Sequence[Demonstration]
    ) -> tuple[str, str]:
        """Store a skill, all its demonstrations and a queued training job in one transaction.

        Returns ``(skill_id, job_id)``.  When this returns, everything is committed: queueing the job may fail or
        the process may die, and a restart will find the job and the demonstrations.
        """
        if not demonstrations:
            raise ValueError("a skill needs demonstrations")
        now = time.time()
        skill_id, job_id = _new_id(), _new_id()
        rows = []
        for i, demo in enumerate(demonstrations):
            rows.append(
                {
                    "skill_id": skill_id,
                    "idx": i,
                    "name": demo.name[:200],
                    "n_samples": demo.n_samples,
                    "n_dims": demo.n_dims,
                    "dt": demo.dt,
                    "positions": encode_array(demo.positions),
                    "timestamps": None if demo.timestamps is None else encode_array(demo.timestamps),
                    "channels": _encode_channels(demo.channels),
                }
            )
        with self._tx() as conn:
            conn.execute(
                sa.insert(skills_table).values(
                    id=skill_id,
                    name=name,
                    status="queued",
                    status_reason=None,
                    created_at=now,
                    updated_at=now,
                    config=json.dumps(dict(config)),
                    n_demonstrations=len(demonstrations),
                    n_dims=demonstrations[0].n_dims,
                    skill_json=None,
                    summary=None,
                )
            )
            conn.execute(sa.insert(demonstrations_table), rows)
            conn.execute(
                sa.insert(jobs_table).values(
                    id=job_id,
                    skill_id=skill_id,
                    kind="train",
                    status="queued",
                    attempt=0,
                    requeued=0,
                    progress=json.dumps({"stage": "queued"}),
                    error=None,
                    created_at=now,
                )
            )
        return skill_id, job_id

    @staticmethod
    def _skill_columns(include_model: bool) -> list[Any]:
        cols: list[Any] = [c for c in skills_table.c if c.name != "skill_json"]
        cols.append(skills_table.c.skill_json if include_model else sa.null().label("skill_json"))
        cols.append(skills_table.c.skill_json.is_not(None).label("has_model"))
        return cols

    def get_skill(self, skill_id: str, *, include_model: bool = False) -> SkillRecord | None:
        """A skill's record; the learned model (``Skill.to_json()`` text, large) only with ``include_model``."""
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(*self._skill_columns(include_model)).where(skills_table.c.id == skill_id)
            ).first()
        return None if row is None else _skill_from_row(row)

    def list_skills(self, *, offset: int = 0, limit: int = 20) -> tuple[list[SkillRecord], int]:
        """A page of skills, newest first, and the total count (without the models)."""
        with self.engine.connect() as conn:
            total = conn.execute(sa.select(sa.func.count()).select_from(skills_table)).scalar_one()
            rows = conn.execute(
                sa.select(*self._skill_columns(False))
                .order_by(skills_table.c.created_at.desc(), skills_table.c.id)
                .offset(offset)
                .limit(limit)
            ).all()
        return [_skill_from_row(r) for r in rows], int(total)

    def delete_skill(self, skill_id: str) -> bool:
        """Delete a skill and everything that belongs to it; False if there was no such skill."""
        with self._tx() as conn:
            for table in (simulations_table, trajectories_table, jobs_table, demonstrations_table):
                conn.execute(sa.delete(table).where(table.c.skill_id == skill_id))
            result = conn.execute(sa.delete(skills_table).where(skills_table.c.id == skill_id))
        return result.rowcount > 0

    def load_demonstrations(self, skill_id: str) -> list[Demonstration]:
        """The skill's demonstrations exactly as they were posted."""
        with self.engine.connect() as conn:
            rows = conn.execute(
                sa.select(demonstrations_table)
                .where(demonstrations_table.c.skill_id == skill_id)
                .order_by(demonstrations_table.c.idx)
            ).all()
        demos = []
        for row in rows:
            positions = decode_array(row.positions)
            timestamps = None if row.timestamps is None else decode_array(row.timestamps)
            demos.append(
                Demonstration(
                    positions,
                    dt=row.dt if timestamps is None else None,
                    timestamps=timestamps,
                    channels=_decode_channels(row.channels),
                    name=row.name,
                )
            )
        return demos

    # ---------------------------------------------------------------------------------------------- jobs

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

    def claim_job(self, job_id: str) -> tuple[int, str] | None:
        """Mark a queued (or interrupted) job as running; returns ``(attempt, skill_id)`` or None if not claimable."""
        now = time.time()
        with self._tx() as conn:
            row = conn.execute(
                sa.select(jobs_table.c.attempt, jobs_table.c.skill_id, jobs_table.c.status).where(
                    jobs_table.c.id == job_id
                )
            ).first()
            if row is None or row.status != "queued":
                return None
            attempt = row.attempt + 1
            result = conn.execute(
                sa.update(jobs_table)
                .where(jobs_table.c.id == job_id, jobs_table.c.attempt == row.attempt)
                .values(
                    status="running",
                    attempt=attempt,
                    started_at=now,
                    progress=json.dumps({"stage": "starting"}),
                )
            )
            if result.rowcount != 1:
                return None
            conn.execute(
                sa.update(skills_table)
                .where(skills_table.c.id == row.skill_id)
                .values(status="training", updated_at=now)
            )
        return attempt, row.skill_id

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
        """Store a trained skill and mark the job done (only if ``attempt`` still owns the job)."""
        now = time.time()
        with self._tx() as conn:
            row = conn.execute(
                sa.select(jobs_table.c.skill_id).where(
                    jobs_table.c.id == job_id, jobs_table.c.attempt == attempt, jobs_table.c.status == "running"
                )
            ).first()
            if row is None:
                return False
            conn.execute(
                sa.update(jobs_table)
                .where(jobs_table.c.id == job_id)
                .values(status="done", finished_at=now, progress=json.dumps(dict(progress)), error=None)
            )
            conn.execute(
                sa.update(skills_table)
                .where(skills_table.c.id == row.skill_id)
                .values(
                    status="ready",
                    status_reason=None,
                    skill_json=skill_json,
                    summary=json.dumps(dict(summary)),
                    updated_at=now,
                )
            )
        return True

    def fail_job(self, job_id: str, attempt: int | None, error: str) -> bool:
        """Mark a job failed with ``error``, which becomes the skill's failure reason.

        ``attempt=None`` fails the job whatever attempt owns it (used when a worker process died).
        """
        now = time.time()
        cond = [jobs_table.c.id == job_id, jobs_table.c.status.in_(("queued", "running"))]
        if attempt is not None:
            cond.append(jobs_table.c.attempt == attempt)
        with self._tx() as conn:
            row = conn.execute(sa.select(jobs_table.c.skill_id, jobs_table.c.progress).where(*cond)).first()
            if row is None:
                return False
            progress = json.loads(row.progress)
            progress["stage"] = "failed"
            conn.execute(
                sa.update(jobs_table)
                .where(jobs_table.c.id == job_id)
                .values(status="failed", finished_at=now, error=error, progress=json.dumps(progress))
            )
            conn.execute(
                sa.update(skills_table)
                .where(skills_table.c.id == row.skill_id)
                .values(status="failed", status_reason=error, updated_at=now)
            )
        return True

    def requeue_interrupted(self) -> list[str]:
        """Put every job that was queued or running when the service stopped back in the queue.

        Idempotent: a job already queued stays queued.  A job that was running gets ``requeued + 1`` and its skill's
        status reason says that it was re-queued after a restart.  Returns the ids of the jobs to submit, oldest first.
        """
        now = time.time()
        with self._tx() as conn:
            rows = conn.execute(
                sa.select(jobs_table.c.id, jobs_table.c.skill_id, jobs_table.c.status)
                .where(jobs_table.c.status.in_(("queued", "running")))
                .order_by(jobs_table.c.created_at)
            ).all()
            for row in rows:
                if row.status == "running":
                    conn.execute(
                        sa.update(jobs_table)
                        .where(jobs_table.c.id == row.id)
                        .values(
                            status="queued",
                            requeued=jobs_table.c.requeued + 1,
                            progress=json.dumps({"stage": "queued", "requeued_after_restart": True}),
                        )
                    )
                    conn.execute(
                        sa.update(skills_table)
                        .where(skills_table.c.id == row.skill_id)
                        .values(
                            status="queued",
                            status_reason="training was interrupted by a restart and has been re-queued",
                            updated_at=now,
                        )
                    )
        return [row.id for row in rows]

    # ---------------------------------------------------------------------------------------------- results

    def save_trajectory(
        self, skill_id: str, request: Mapping[str, Any], result: Mapping[str, Any] | str
    ) -> tuple[str, float]:
        """Store a served trajectory (``result`` as data or as its JSON text); returns ``(id, created_at)``."""
        trajectory_id, created_at = _new_id(), time.time()
        self._insert_result(
            trajectories_table,
            "trajectory",
            id=trajectory_id,
            skill_id=skill_id,
            created_at=created_at,
            request=json.dumps(dict(request)),
            result=result if isinstance(result, str) else json.dumps(dict(result)),
        )
        return trajectory_id, created_at

    def _insert_result(self, table: sa.Table, what: str, **values: Any) -> None:
        """Insert a result row of a skill; a skill deleted meanwhile (foreign key) is :class:`UnknownSkillError`."""
        try:
            with self._tx() as conn:
                conn.execute(sa.insert(table).values(**values))
        except sa.exc.IntegrityError:
            skill_id = values["skill_id"]
            raise UnknownSkillError(f"skill {skill_id} was deleted before its {what} could be stored") from None

    def get_trajectory(self, trajectory_id: str) -> StoredResult | None:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(trajectories_table).where(trajectories_table.c.id == trajectory_id)).first()
        if row is None:
            return None
        return StoredResult(row.id, row.skill_id, row.created_at, json.loads(row.request), json.loads(row.result))

    def save_simulation(
        self,
        skill_id: str,
        trajectory_id: str | None,
        request: Mapping[str, Any],
        report: Mapping[str, Any],
    ) -> str:
        simulation_id = _new_id()
        self._insert_result(
            simulations_table,
            "simulation",
            id=simulation_id,
            skill_id=skill_id,
            trajectory_id=trajectory_id,
            created_at=time.time(),
            request=json.dumps(dict(request)),
            report=json.dumps(dict(report)),
        )
        return simulation_id

    def get_simulation(self, simulation_id: str) -> StoredResult | None:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(simulations_table).where(simulations_table.c.id == simulation_id)).first()
        if row is None:
            return None
        return StoredResult(
            row.id, row.skill_id, row.created_at, json.loads(row.request), json.loads(row.report), row.trajectory_id
        )

    def count_rows(self, table: str) -> int:
        """Rows in one of the tables (diagnostics and tests)."""
        tables = {t.name: t for t in metadata.sorted_tables}
        if table not in tables:
            raise KeyError(table)
        with self.engine.connect() as conn:
            return int(conn.execute(sa.select(sa.func.count()).select_from(tables[table])).scalar_one())
