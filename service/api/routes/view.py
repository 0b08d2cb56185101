"""The skill viewer page (HTML, data inline) and its static assets (``/viewer-assets/``, no CDN)."""

from __future__ import annotations

import html
import json
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, FastAPI, Query
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

from service.api.deps import ComputeDep, SkillDep, StoreDep
from service.api.routes.common import require_ready, skill_ref
from service.schemas import ErrorPublic
from service.store import StoredResult
from service.viewer.data import DEFAULT_MAX_POINTS, viewer_task

router = APIRouter(prefix="/skills/{skill_id}/view", tags=["viewer"])

STATIC = Path(__file__).resolve().parents[2] / "viewer" / "static"

# The page runs only the packaged script; the inline JSON is a data block, which CSP does not execute.
_CSP = "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'"


@lru_cache(maxsize=1)
def _template() -> str:
    return (STATIC / "index.html").read_text(encoding="utf-8")


def _stored(result: StoredResult | None) -> dict[str, Any] | None:
    return None if result is None else {"id": result.id, "request": result.request, "result": result.result}


@router.get(
    "",
    name="view_skill",
    response_class=HTMLResponse,
    responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}},
    summary="the skill viewer (HTML): phases, durations, J(N), envelopes, the latest plan and simulation",
)
def view_skill(
    record: SkillDep,
    store: StoreDep,
    compute: ComputeDep,
    max_points: Annotated[int, Query(ge=50, le=5000, description="samples per drawn series at most")] = (
        DEFAULT_MAX_POINTS
    ),
) -> HTMLResponse:
    """One self-contained page: the data inline as JSON, drawn by ``/viewer-assets/viewer.js`` (plain SVG)."""
    require_ready(record)
    trajectory = store.latest_trajectory(record.id)
    simulation = store.latest_simulation(record.id)
    data = compute.run(
        viewer_task,
        skill_ref(store.url, record),
        {"id": record.id, "name": record.name, "summary": record.summary},
        _stored(trajectory),
        _stored(simulation),
        max_points,
    )
    payload = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    page = _template().replace("__CADENCE_TITLE__", html.escape(record.name)).replace("__CADENCE_DATA__", payload)
    return HTMLResponse(page, headers={"Content-Security-Policy": _CSP, "Cache-Control": "no-store"})


def mount_assets(app: FastAPI) -> None:
    """Serve ``service/viewer/static`` at ``/viewer-assets`` (no authentication: it holds no data)."""
    app.mount("/viewer-assets", StaticFiles(directory=STATIC), name="viewer-assets")
