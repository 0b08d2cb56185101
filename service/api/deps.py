"""``Annotated`` dependencies shared by the routers.

The dependencies on the request path are ``async def`` and do no blocking work: FastAPI runs a plain ``def``
dependency in the thread pool, and a thread hop per dependency (seven on the trajectory endpoint) cost more CPU in
the event loop than the endpoint's own work.  The one that may touch the database, :func:`get_skill_or_404`, answers
ready skills from :class:`ReadySkillCache` and only goes to the database (in the thread pool) on a miss.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, FastAPI, HTTPException, Request, Security, status
from fastapi.security import APIKeyHeader
from starlette.concurrency import run_in_threadpool

from service.compute import ComputePool
from service.jobs import JobManager
from service.settings import Settings, get_settings
from service.store import SkillRecord, Store

__all__ = [
    "ServiceState",
    "ReadySkillCache",
    "SettingsDep",
    "StateDep",
    "StoreDep",
    "JobsDep",
    "ComputeDep",
    "settings_for_app",
    "require_api_key",
    "get_skill_or_404",
    "SkillDep",
]


class ReadySkillCache:
    """The records of *ready* skills, by id, for at most ``ttl`` seconds each (LRU, ``max_size`` entries).

    A ready skill's row does not change until the skill is deleted, so its record can be reused for the
    trajectory, risk and simulation requests that follow each other on it; queued, training and failed skills are
    never cached (their status and progress must be read fresh).  A DELETE through this process removes the entry
    at once (:meth:`invalidate`); ``ttl`` bounds how long a deletion made by *another* process (a second server on
    the same database, the CLI) can go unnoticed: within that window a request can still be planned, and storing
    its trajectory then fails on the foreign key and is answered 404.
    """

    def __init__(self, *, ttl: float = 2.0, max_size: int = 256) -> None:
        self.ttl = ttl
        self.max_size = max_size
        self._lock = threading.Lock()
        self._entries: OrderedDict[str, tuple[float, SkillRecord]] = OrderedDict()

    def get(self, skill_id: str) -> SkillRecord | None:
        now = time.monotonic()
        with self._lock:
            entry = self._entries.get(skill_id)
            if entry is None:
                return None
            if now - entry[0] > self.ttl:
                del self._entries[skill_id]
                return None
            self._entries.move_to_end(skill_id)
            return entry[1]

    def put(self, record: SkillRecord) -> None:
        if record.status != "ready" or not record.has_model:
            return
        with self._lock:
            self._entries[record.id] = (time.monotonic(), record)
            self._entries.move_to_end(record.id)
            while len(self._entries) > self.max_size:
                self._entries.popitem(last=False)

    def invalidate(self, skill_id: str) -> None:
        with self._lock:
            self._entries.pop(skill_id, None)

    def __len__(self) -> int:
        return len(self._entries)


@dataclass
class ServiceState:
    """Everything heavy the app holds; built in the lifespan, torn down with it."""

    settings: Settings
    store: Store
    jobs: JobManager
    compute: ComputePool
    skills: ReadySkillCache = field(default_factory=ReadySkillCache)


SettingsDep = Annotated[Settings, Depends(get_settings)]


def settings_for_app(app: FastAPI) -> Settings:
    """The settings ``app`` runs with: ``app.dependency_overrides[get_settings]`` if set, else the environment's."""
    factory = app.dependency_overrides.get(get_settings, get_settings)
    return factory()


async def get_state(request: Request) -> ServiceState:
    state = getattr(request.app.state, "cadence", None)
    if state is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the service is starting or stopping")
    return state


StateDep = Annotated[ServiceState, Depends(get_state)]


async def get_store(state: StateDep) -> Store:
    return state.store


async def get_jobs(state: StateDep) -> JobManager:
    return state.jobs


async def get_compute(state: StateDep) -> ComputePool:
    return state.compute


StoreDep = Annotated[Store, Depends(get_store)]
JobsDep = Annotated[JobManager, Depends(get_jobs)]
ComputeDep = Annotated[ComputePool, Depends(get_compute)]

_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="required when CADENCE_API_KEY is set")


async def require_api_key(request: Request, key: Annotated[str | None, Security(_api_key_header)]) -> None:
    """401 unless ``X-API-Key`` matches ``CADENCE_API_KEY`` (no check when the setting is unset).

    The settings are resolved like the ``get_settings`` dependency (overrides honoured, read at each request) but
    without a thread-pool hop.
    """
    settings = settings_for_app(request.app)
    if settings.api_key is None:
        return
    expected = settings.api_key.get_secret_value()
    if key is None or not secrets.compare_digest(key.encode(), expected.encode()):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing or wrong API key: send it in the X-API-Key header",
            headers={"WWW-Authenticate": "X-API-Key"},
        )


async def get_skill_or_404(skill_id: str, state: StateDep) -> SkillRecord:
    if len(skill_id) <= 64:
        record = state.skills.get(skill_id)
        if record is None:  # a miss: read the row (in the thread pool) and cache it if ready
            record = await run_in_threadpool(state.store.get_skill, skill_id)
            if record is not None:
                state.skills.put(record)
        if record is not None:
            return record
    raise HTTPException(status.HTTP_404_NOT_FOUND, f"no skill with id {skill_id!r}")


SkillDep = Annotated[SkillRecord, Depends(get_skill_or_404)]
