"""Skills and their demonstrations: create (with an optional idempotency key), read, list by cursor, delete.

Demonstrations are committed together with the skill and its queued job in one transaction, before any worker can
see the job.  Every skill has an ``owner`` (the id of the API key that created it; ``""`` without keys) and every
read here takes the owner it is made for, so one team's skills are invisible to another.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import sqlalchemy as sa

from core.demos import Demonstration
from service.store.arrays import decode_array, decode_channels, encode_array, encode_channels
from service.store.base import StoreBase, StoreError, new_id
from service.store.schema import (
    attempts_table,
    demonstrations_table,
    idempotency_table,
    jobs_table,
    simulations_table,
    skills_table,
    trajectories_table,
)

__all__ = ["SkillRecord", "SkillsMixin", "IdempotencyConflict", "Cursor"]

Cursor = tuple[float, str]  # (created_at, id) of the last skill of a page


class IdempotencyConflict(StoreError):
    """An ``Idempotency-Key`` was used again with a different request body (the API answers 422)."""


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
    owner: str = ""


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
        owner=row.owner,
    )


class SkillsMixin(StoreBase):
    """The ``skills``, ``demonstrations`` and ``idempotency_keys`` tables."""

    def create_skill(
        self, name: str, config: Mapping[str, Any], demonstrations: Sequence[Demonstration], *, owner: str = ""
    ) -> tuple[str, str]:
        """Store a skill, all its demonstrations and a queued training job in one transaction.

        Returns ``(skill_id, job_id)``.  When this returns, everything is committed: the process may die now and a
        worker will still find the job and the demonstrations.
        """
        with self._tx() as conn:
            return self._insert_skill(conn, name, config, demonstrations, owner)

    def create_skill_idempotent(
        self,
        name: str,
        config: Mapping[str, Any],
        demonstrations: Sequence[Demonstration],
        *,
        owner: str,
        key: str,
        body_sha256: str,
    ) -> tuple[str, str, bool]:
        """:meth:`create_skill` once per ``(owner, key)``: ``(skill_id, job_id, replayed)``.

        The same key with the same body hash returns the first call's ids (``replayed=True``), also when two calls
        race (the primary key on ``(owner, key)`` lets only one insert commit).  The same key with another body
        raises :class:`IdempotencyConflict`.
        """
        for _ in range(2):
            existing = self._idempotent_lookup(owner, key)
            if existing is not None:
                if existing[2] != body_sha256:
                    raise IdempotencyConflict(
                        f"Idempotency-Key {key!r} was already used with a different request body; "
                        "use a new key for a new skill"
                    )
                return existing[0], existing[1], True
            try:
                with self._tx() as conn:
                    skill_id, job_id = self._insert_skill(conn, name, config, demonstrations, owner)
                    conn.execute(
                        sa.insert(idempotency_table).values(
                            owner=owner,
                            key=key,
                            skill_id=skill_id,
                            job_id=job_id,
                            body_sha256=body_sha256,
                            created_at=time.time(),
                        )
                    )
                return skill_id, job_id, False
            except sa.exc.IntegrityError:
                continue  # a concurrent request with the same key committed first: answer with its skill
        raise StoreError(f"Idempotency-Key {key!r}: could not create or find the skill")  # pragma: no cover

    def _idempotent_lookup(self, owner: str, key: str) -> tuple[str, str, str] | None:
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(idempotency_table.c.skill_id, idempotency_table.c.job_id, idempotency_table.c.body_sha256)
                .where(idempotency_table.c.owner == owner, idempotency_table.c.key == key)
            ).first()
        return None if row is None else (row.skill_id, row.job_id, row.body_sha256)

    def _insert_skill(
        self,
        conn: Any,
        name: str,
        config: Mapping[str, Any],
        demonstrations: Sequence[Demonstration],
        owner: str,
    ) -> tuple[str, str]:
        if not demonstrations:
            raise ValueError("a skill needs demonstrations")
        now = time.time()
        skill_id, job_id = new_id(), new_id()
        rows = [
            {
                "skill_id": skill_id,
                "idx": i,
                "name": demo.name[:200],
                "n_samples": demo.n_samples,
                "n_dims": demo.n_dims,
                "dt": demo.dt,
                "positions": encode_array(demo.positions),
                "timestamps": None if demo.timestamps is None else encode_array(demo.timestamps),
                "channels": encode_channels(demo.channels),
                "orientations": None if demo.orientations is None else encode_array(demo.orientations),
            }
            for i, demo in enumerate(demonstrations)
        ]
        conn.execute(
            sa.insert(skills_table).values(
                id=skill_id,
                owner=owner,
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
        """A skill's record, whoever owns it (the API compares ``owner``); the model only with ``include_model``."""
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(*self._skill_columns(include_model)).where(skills_table.c.id == skill_id)
            ).first()
        return None if row is None else _skill_from_row(row)

    def list_skills(
        self, *, owner: str = "", after: Cursor | None = None, limit: int = 20
    ) -> tuple[list[SkillRecord], int, Cursor | None]:
        """A page of ``owner``'s skills, newest first, after ``after``; the owner's total and the next cursor.

        Keyset pagination on ``(created_at, id)``: a page never repeats or skips a skill when skills are created or
        deleted between pages (unlike an offset).
        """
        cond: list[Any] = [skills_table.c.owner == owner]
        if after is not None:
            created, sid = after
            cond.append(
                sa.or_(
                    skills_table.c.created_at < created,
                    sa.and_(skills_table.c.created_at == created, skills_table.c.id < sid),
                )
            )
        with self.engine.connect() as conn:
            total = conn.execute(
                sa.select(sa.func.count()).select_from(skills_table).where(skills_table.c.owner == owner)
            ).scalar_one()
            rows = conn.execute(
                sa.select(*self._skill_columns(False))
                .where(*cond)
                .order_by(skills_table.c.created_at.desc(), skills_table.c.id.desc())
                .limit(limit + 1)
            ).all()
        records = [_skill_from_row(r) for r in rows[:limit]]
        nxt = (records[-1].created_at, records[-1].id) if len(rows) > limit else None
        return records, int(total), nxt

    def delete_skill(self, skill_id: str) -> bool:
        """Delete a skill and everything that belongs to it; False if there was no such skill.

        Its job row goes too, so the worker training it fails its next heartbeat and stops the training.
        """
        with self._tx() as conn:
            for table in (simulations_table, trajectories_table, idempotency_table, demonstrations_table):
                conn.execute(sa.delete(table).where(table.c.skill_id == skill_id))
            job_ids = sa.select(jobs_table.c.id).where(jobs_table.c.skill_id == skill_id)
            conn.execute(sa.delete(attempts_table).where(attempts_table.c.job_id.in_(job_ids)))
            conn.execute(sa.delete(jobs_table).where(jobs_table.c.skill_id == skill_id))
            result = conn.execute(sa.delete(skills_table).where(skills_table.c.id == skill_id))
        return result.rowcount > 0

    def load_demonstrations(self, skill_id: str) -> list[Demonstration]:
        """The skill's demonstrations exactly as they were posted (orientations as the normalised quaternions the
        posted ``Demonstration`` held: ``Demonstration`` keeps unit rows bit for bit, so the arrays come back
        byte-identical)."""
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
                    channels=decode_channels(row.channels),
                    name=row.name,
                    orientations=None if row.orientations is None else decode_array(row.orientations),
                )
            )
        return demos
