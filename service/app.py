"""The FastAPI application: ``create_app()`` builds it; the lifespan builds the heavy state.

Nothing happens at import: the database engine, the schema check, the training pool (with the re-queueing of jobs
interrupted by a previous stop) and the compute pool are built in :func:`lifespan` and torn down with it.  The
settings come from the cached :func:`service.settings.get_settings` dependency; tests override it with
``app.dependency_overrides[get_settings]`` (the lifespan honours the override) or pass settings to ``create_app``.

Run it with ``cadence serve --host 127.0.0.1 --port 8000`` (or ``uvicorn service.app:create_app --factory``).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, Depends, FastAPI
from starlette.concurrency import run_in_threadpool

from service.api.deps import ServiceState, require_api_key, settings_for_app
from service.api.errors import install_error_handlers
from service.api.middleware import BodySizeLimit
from service.api.routes import health, jobs, risk, simulations, skills, trajectories
from service.compute import ComputePool
from service.jobs import JobManager
from service.settings import Settings, get_settings
from service.store import Store

__all__ = ["create_app", "lifespan", "API_VERSION"]

log = logging.getLogger(__name__)

API_VERSION = "v1"


def _build_state(settings: Settings) -> ServiceState:
    store = Store(settings.database_url)
    store.init_schema()
    jobs_manager = JobManager(store, workers=settings.training_workers, executor_spec=settings.executor)
    compute = ComputePool(settings.compute_workers, timeout=settings.compute_timeout_s)
    try:
        jobs_manager.start()
        jobs_manager.warm_up()  # spawns the training workers while the compute workers warm up
        compute.warm_up()
    except BaseException:
        jobs_manager.shutdown()
        compute.shutdown()
        raise
    return ServiceState(settings=settings, store=store, jobs=jobs_manager, compute=compute)


def _teardown(state: ServiceState) -> None:
    state.jobs.shutdown()
    state.compute.shutdown()
    state.store.dispose()


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings = settings_for_app(app)
    state = await run_in_threadpool(_build_state, settings)
    app.state.cadence = state
    log.info("Cadence service ready (database %s)", settings.database_url.split("@")[-1])
    try:
        yield
    finally:
        app.state.cadence = None
        await run_in_threadpool(_teardown, state)


def _body_limit(scope: dict[str, Any]) -> int:
    app = scope.get("app")
    if isinstance(app, FastAPI):
        return int(settings_for_app(app).max_body_bytes)
    return int(get_settings().max_body_bytes)


def create_app(settings: Settings | None = None) -> FastAPI:
    """A new application; ``settings`` (optional) replaces the environment's for this app."""
    app = FastAPI(
        title="Cadence",
        version="1.0.0",
        summary="Skills learned from demonstrations: phases, executable trajectories, risk and simulation checks.",
        lifespan=lifespan,
    )
    if settings is not None:
        app.dependency_overrides[get_settings] = lambda: settings
    install_error_handlers(app)
    app.add_middleware(BodySizeLimit, limit=_body_limit)
    v1 = APIRouter(prefix=f"/{API_VERSION}", dependencies=[Depends(require_api_key)])
    for module in (skills, jobs, trajectories, risk, simulations):
        v1.include_router(module.router)
    app.include_router(v1)
    app.include_router(health.router)
    return app
