"""The FastAPI application: ``create_app()`` builds it; the lifespan builds the heavy state.

Nothing happens at import: the database engine, the schema check, the in-process training worker (unless
``CADENCE_SERVE_WORKER=false``: an API replica beside ``cadence worker`` processes) and the compute pool are built
in :func:`lifespan` and torn down with it.  Start-up re-queues nothing: jobs another process is training keep their
lease, and jobs of a process that died are taken over by any worker once their lease expires.  The
settings are those passed to ``create_app`` (kept in ``app.state.settings``), else the environment's (the cached
:func:`service.settings.get_settings`); an ``app.dependency_overrides[get_settings]`` still takes precedence (tests
swap settings that way), though any dependency override makes FastAPI re-inspect every dependency per request.

Run it with ``cadence serve --host 127.0.0.1 --port 8000`` (or ``uvicorn service.app:create_app --factory``).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, Depends, FastAPI
from starlette.concurrency import run_in_threadpool

from service.api.deps import KeyCache, ServiceState, get_owner, settings_for_app
from service.api.errors import install_error_handlers
from service.api.middleware import BodySizeLimit
from service.api.routes import health, jobs, risk, simulations, skills, trajectories, view
from service.compute import ComputePool
from service.settings import Settings, get_settings
from service.store import Store
from service.worker import Worker

__all__ = ["create_app", "lifespan", "API_VERSION"]

log = logging.getLogger(__name__)

API_VERSION = "v1"


def _build_state(settings: Settings) -> ServiceState:
    store = Store(settings.database_url)
    store.init_schema()
    worker = None
    if settings.serve_worker:
        worker = Worker(
            store,
            slots=settings.training_workers,
            executor_spec=settings.executor,
            lease_s=settings.job_lease_s,
            heartbeat_s=settings.job_heartbeat_s,
            poll_s=settings.job_poll_s,
        )
    compute = ComputePool(settings.compute_workers, timeout=settings.compute_timeout_s)
    try:
        if worker is not None:
            worker.start()  # spawns the training children while the compute workers warm up
        compute.warm_up()
    except BaseException:
        if worker is not None:
            worker.stop()
        compute.shutdown()
        raise
    keys = KeyCache(store, settings.key_cache_s)
    return ServiceState(
        settings=settings, store=store, worker=worker, compute=compute, keys=keys, view_secret=store.view_link_secret()
    )


def _teardown(state: ServiceState) -> None:
    if state.worker is not None:
        state.worker.stop(release=True)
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
        # Not as a dependency override: with any override present FastAPI rebuilds every dependency's signature
        # on every request (measured: 0.28 -> 1.57 ms of app CPU per trajectory request).
        app.state.settings = settings
    install_error_handlers(app)
    app.add_middleware(BodySizeLimit, limit=_body_limit)
    v1 = APIRouter(prefix=f"/{API_VERSION}", dependencies=[Depends(get_owner)])
    for module in (skills, jobs, trajectories, risk, simulations, view):
        v1.include_router(module.router)
    app.include_router(v1)
    app.include_router(health.router)
    view.mount_assets(app)
    _document_bodies(app)
    return app


def _document_bodies(app: FastAPI) -> None:
    """Add the schemas of bodies a route reads itself (``POST /v1/skills``: JSON or multipart) to the OpenAPI."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            spec = build()
            spec.setdefault("components", {}).setdefault("schemas", {}).update(skills.openapi_components())
            app.openapi_schema = spec
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
