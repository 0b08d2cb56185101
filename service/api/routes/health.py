"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from service.api.deps import StateDep
from service.schemas import HealthPublic, ReadyPublic

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=HealthPublic, summary="the process answers")
async def healthz() -> HealthPublic:
    return HealthPublic(status="ok")


@router.get(
    "/readyz",
    response_model=ReadyPublic,
    responses={503: {"model": ReadyPublic, "description": "database or workers not ready"}},
    summary="database reachable and worker processes up",
)
def readyz(state: StateDep) -> JSONResponse:
    database = state.store.ping()
    version = None
    if database:
        try:
            version = state.store.schema_version()
        except Exception:
            database = False
    training = state.worker.alive(timeout=10.0) if state.worker is not None else None
    compute = state.compute.alive(timeout=10.0)
    ok = database and training is not False and compute
    body = ReadyPublic(
        status="ready" if ok else "not ready",
        database=database,
        training_workers=training,
        compute_workers=compute,
        schema_version=version,
    )
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)
