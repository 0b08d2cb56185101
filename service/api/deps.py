"""``Annotated`` dependencies shared by the routers."""

from __future__ import annotations

import secrets
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, Security, status
from fastapi.security import APIKeyHeader

from service.compute import ComputePool
from service.jobs import JobManager
from service.settings import Settings, get_settings
from service.store import SkillRecord, Store

__all__ = [
    "ServiceState",
    "SettingsDep",
    "StateDep",
    "StoreDep",
    "JobsDep",
    "ComputeDep",
    "require_api_key",
    "get_skill_or_404",
    "SkillDep",
]


@dataclass
class ServiceState:
    """Everything heavy the app holds; built in the lifespan, torn down with it."""

    settings: Settings
    store: Store
    jobs: JobManager
    compute: ComputePool


SettingsDep = Annotated[Settings, Depends(get_settings)]


def get_state(request: Request) -> ServiceState:
    state = getattr(request.app.state, "cadence", None)
    if state is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the service is starting or stopping")
    return state


StateDep = Annotated[ServiceState, Depends(get_state)]


def get_store(state: StateDep) -> Store:
    return state.store


def get_jobs(state: StateDep) -> JobManager:
    return state.jobs


def get_compute(state: StateDep) -> ComputePool:
    return state.compute


StoreDep = Annotated[Store, Depends(get_store)]
JobsDep = Annotated[JobManager, Depends(get_jobs)]
ComputeDep = Annotated[ComputePool, Depends(get_compute)]

_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="required when CADENCE_API_KEY is set")


def require_api_key(settings: SettingsDep, key: Annotated[str | None, Security(_api_key_header)]) -> None:
    """401 unless ``X-API-Key`` matches ``CADENCE_API_KEY`` (no check when the setting is unset)."""
    if settings.api_key is None:
        return
    expected = settings.api_key.get_secret_value()
    if key is None or not secrets.compare_digest(key.encode(), expected.encode()):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing or wrong API key: send it in the X-API-Key header",
            headers={"WWW-Authenticate": "X-API-Key"},
        )


def get_skill_or_404(skill_id: str, store: StoreDep) -> SkillRecord:
    record = store.get_skill(skill_id) if len(skill_id) <= 64 else None
    if record is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no skill with id {skill_id!r}")
    return record


SkillDep = Annotated[SkillRecord, Depends(get_skill_or_404)]
