"""Results served for a skill: trajectories and simulation reports (request and result, both JSON)."""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import sqlalchemy as sa

from service.store.base import StoreBase, UnknownSkillError, new_id
from service.store.schema import simulations_table, trajectories_table

__all__ = ["StoredResult", "ResultsMixin"]


@dataclass(frozen=True)
class StoredResult:
    """A stored trajectory or simulation: its request and its result, both decoded JSON."""

    id: str
    skill_id: str
    created_at: float
    request: dict[str, Any]
    result: dict[str, Any]
    trajectory_id: str | None = None


class ResultsMixin(StoreBase):
    """The ``trajectories`` and ``simulations`` tables."""

    def save_trajectory(
        self, skill_id: str, request: Mapping[str, Any], result: Mapping[str, Any] | str
    ) -> tuple[str, float]:
        """Store a served trajectory (``result`` as data or as its JSON text); returns ``(id, created_at)``."""
        trajectory_id, created_at = new_id(), time.time()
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

    _INSERTS: dict[str, Any] = {}

    def _insert_result(self, table: sa.Table, what: str, **values: Any) -> None:
        """Insert a result row of a skill; a skill deleted meanwhile (foreign key) is :class:`UnknownSkillError`.

        One prebuilt ``INSERT`` per table with the row as parameters (about half the CPU of building
        ``insert().values(...)`` per row: this runs once per served trajectory)."""
        statement = self._INSERTS.get(table.name)
        if statement is None:
            statement = self._INSERTS[table.name] = sa.insert(table)
        try:
            with self._tx() as conn:
                conn.execute(statement, values)
        except sa.exc.IntegrityError:
            skill_id = values["skill_id"]
            raise UnknownSkillError(f"skill {skill_id} was deleted before its {what} could be stored") from None

    def get_trajectory(self, trajectory_id: str) -> StoredResult | None:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(trajectories_table).where(trajectories_table.c.id == trajectory_id)).first()
        if row is None:
            return None
        return StoredResult(row.id, row.skill_id, row.created_at, json.loads(row.request), json.loads(row.result))

    def latest_trajectory(self, skill_id: str) -> StoredResult | None:
        """The skill's most recent stored trajectory (the viewer shows it)."""
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(trajectories_table)
                .where(trajectories_table.c.skill_id == skill_id)
                .order_by(trajectories_table.c.created_at.desc())
                .limit(1)
            ).first()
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
        simulation_id = new_id()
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

    def latest_simulation(self, skill_id: str) -> StoredResult | None:
        """The skill's most recent simulation report (the viewer shows it)."""
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(simulations_table)
                .where(simulations_table.c.skill_id == skill_id)
                .order_by(simulations_table.c.created_at.desc())
                .limit(1)
            ).first()
        if row is None:
            return None
        return StoredResult(
            row.id, row.skill_id, row.created_at, json.loads(row.request), json.loads(row.report), row.trajectory_id
        )
