"""Skills: post demonstrations (JSON, or recording files as multipart) — stored first, then trained by a worker —
read, list by cursor, fetch the trained model, delete."""

from __future__ import annotations

import base64
import hashlib
import json
import logging
import time
from typing import Annotated, Any

from fastapi import APIRouter, Header, HTTPException, Query, Request, Response, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from core.demos import demonstrations_from_dict, prepare
from service.api.deps import OwnerDep, SettingsDep, SkillDep, StateDep, view_url
from service.api.errors import FieldProblem
from service.api.routes.common import require_ready
from service.api.upload import (
    MAX_FILES,
    MAX_UNPACKED_FACTOR,
    SkillUpload,
    UploadedFile,
    demonstrations_payload,
    parse_form,
    read_uploaded,
    upload_digest,
    validation_errors,
)
from service.api.views import skill_public
from service.schemas import ErrorPublic, SkillCreate, SkillCreated, SkillList, SkillPublic
from service.store import Cursor

router = APIRouter(prefix="/skills", tags=["skills"])
log = logging.getLogger(__name__)

_WAIT_POLL_S = 0.05


def _encode_cursor(cursor: Cursor) -> str:
    return base64.urlsafe_b64encode(json.dumps([cursor[0], cursor[1]]).encode()).decode().rstrip("=")


def _decode_cursor(text: str) -> Cursor:
    try:
        created, sid = json.loads(base64.urlsafe_b64decode(text + "=" * (-len(text) % 4)))
        if not isinstance(sid, str) or not isinstance(created, (int, float)) or len(sid) > 64:
            raise ValueError
        return float(created), sid
    except (ValueError, TypeError, UnicodeDecodeError):
        raise FieldProblem("query.cursor", "is not a cursor of this API; give a page's next_cursor") from None


_CREATE_BODY = {
    "required": True,
    "content": {
        "application/json": {"schema": {"$ref": "#/components/schemas/SkillCreate"}},
        "multipart/form-data": {"schema": {"$ref": "#/components/schemas/SkillUpload"}},
    },
}


def openapi_components() -> dict[str, Any]:
    """The schemas of ``POST /v1/skills``' two body types (the route reads its body itself, so FastAPI does not
    collect them): merged into the app's OpenAPI components by :func:`service.app.create_app`."""
    out: dict[str, Any] = {}
    for model in (SkillCreate, SkillUpload):
        schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
        out.update(schema.pop("$defs", {}))
        out[model.__name__] = schema
    return out


def _invalid(exc: ValidationError) -> RequestValidationError:
    return RequestValidationError(validation_errors(exc))


async def _json_body(request: Request) -> SkillCreate:
    raw = await request.body()
    try:
        return SkillCreate.model_validate_json(raw)
    except ValidationError as exc:
        raise _invalid(exc) from None


def _body_from_upload(upload: SkillUpload, files: list[UploadedFile], settings: Any) -> SkillCreate:
    """Read the uploaded files (blocking) and validate their demonstrations like a JSON body's."""
    demos = read_uploaded(upload, files, unpacked_limit=MAX_UNPACKED_FACTOR * int(settings.max_body_bytes))
    payload = {"name": upload.name, "dt": upload.dt, "demonstrations": demonstrations_payload(demos)}
    config = upload.config_dict()
    if config:
        payload["config"] = config
    try:
        return SkillCreate.model_validate(payload)
    except ValidationError as exc:
        errors = validation_errors(exc)
        for err in errors:  # say which file a demonstration came from
            loc = err["loc"]
            if len(loc) > 2 and loc[1] == "demonstrations" and isinstance(loc[2], int) and loc[2] < len(demos):
                err["msg"] = f"{err['msg']} (demonstration {demos[loc[2]].name!r})"
        raise RequestValidationError(errors) from None


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=None,
    responses={
        202: {"model": SkillCreated, "description": "demonstrations stored, training queued"},
        201: {"model": SkillPublic, "description": "?wait=true: trained inline (small inputs)"},
        413: {"model": ErrorPublic},
        422: {"model": ErrorPublic},
    },
    openapi_extra={"requestBody": _CREATE_BODY},
    summary="store demonstrations (JSON, or recording files as multipart/form-data) and train a skill",
)
async def create_skill(
    request: Request,
    state: StateDep,
    settings: SettingsDep,
    owner: OwnerDep,
    wait: Annotated[bool, Query(description="train inline and answer 201 with the skill (small inputs only)")] = False,
    idempotency_key: Annotated[
        str | None,
        Header(
            min_length=1,
            max_length=200,
            description="the same key (per API key) with the same body creates one skill; a retry gets its ids",
        ),
    ] = None,
) -> JSONResponse:
    """Validate and store the demonstrations, then queue training.

    The body is either JSON (``SkillCreate``: demonstrations as arrays) or ``multipart/form-data``
    (``SkillUpload``: recording files — ROS bags, MCAP, robomimic HDF5, a LeRobot dataset as an archive — with the
    import options as form fields; see :mod:`service.api.upload`).  The demonstrations are committed before the job
    is queued: a crash after this point loses nothing, and a worker claims the job.  With ``?wait=true`` and at
    most ``CADENCE_INLINE_MAX_SAMPLES`` samples in total, the answer waits for training (201 with the skill);
    bigger inputs are queued as usual (202).  With an ``Idempotency-Key`` a repeated request answers with the
    skill the first one created (header ``Idempotent-Replayed: true``).
    """
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if content_type == "multipart/form-data":
        form = await request.form(max_files=MAX_FILES + 1, max_fields=1000)  # malformed: starlette's 400
        try:
            try:
                upload, files = parse_form(form)
            except ValidationError as exc:
                raise _invalid(exc) from None
            digest = await run_in_threadpool(upload_digest, upload, files) if idempotency_key else None
            body = await run_in_threadpool(_body_from_upload, upload, files, settings)
        finally:
            await form.close()
    else:
        body = await _json_body(request)
        digest = None
        if idempotency_key is not None:
            digest = hashlib.sha256(json.dumps(body.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()
    return await run_in_threadpool(_create, body, request, state, settings, owner, wait, idempotency_key, digest)


def _create(
    body: SkillCreate,
    request: Request,
    state: Any,
    settings: Any,
    owner: str,
    wait: bool,
    idempotency_key: str | None,
    digest: str | None,
) -> JSONResponse:
    store = state.store
    payload = {
        "dt": body.dt,
        "demonstrations": [d.model_dump(exclude_none=True) for d in body.demonstrations],
    }
    demos = demonstrations_from_dict(payload)
    prepare(demos, min_demos=2)  # cheap pre-flight: resampling, gaps and smoothing window problems become 422 now
    config = body.config.model_dump()
    replayed = False
    if idempotency_key is None or digest is None:
        skill_id, job_id = store.create_skill(body.name, config, demos, owner=owner)
    else:
        skill_id, job_id, replayed = store.create_skill_idempotent(
            body.name, config, demos, owner=owner, key=idempotency_key, body_sha256=digest
        )
    if state.worker is not None and not replayed:
        state.worker.wake()
    skill_url = str(request.url_for("get_skill", skill_id=skill_id))
    job_url = str(request.url_for("get_job", job_id=job_id))
    headers = {"Location": skill_url}
    if replayed:
        headers["Idempotent-Replayed"] = "true"
    if wait and body.total_samples <= settings.inline_max_samples:
        deadline = time.monotonic() + settings.inline_timeout_s
        job = store.get_job(job_id)
        while job is not None and job.status in ("queued", "running") and time.monotonic() < deadline:
            time.sleep(_WAIT_POLL_S)
            job = store.get_job(job_id)
        record = store.get_skill(skill_id)
        if job is not None and job.status in ("done", "failed") and record is not None:
            public = skill_public(record, job, view_url(request, state, skill_id, owner))
            return JSONResponse(public.model_dump(mode="json"), status_code=status.HTTP_201_CREATED, headers=headers)
    created = SkillCreated(skill_id=skill_id, status="queued", job_id=job_id, job_url=job_url, skill_url=skill_url)
    return JSONResponse(created.model_dump(), status_code=status.HTTP_202_ACCEPTED, headers=headers)


@router.get("", response_model=SkillList, summary="list skills, newest first (cursor pages)")
def list_skills(
    request: Request,
    state: StateDep,
    owner: OwnerDep,
    cursor: Annotated[str | None, Query(max_length=200, description="next_cursor of the previous page")] = None,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
) -> SkillList:
    after = _decode_cursor(cursor) if cursor is not None else None
    records, total, nxt = state.store.list_skills(owner=owner, after=after, limit=limit)
    items = [skill_public(r, None, view_url(request, state, r.id, owner)) for r in records]
    next_cursor = _encode_cursor(nxt) if nxt is not None else None
    next_url = None
    if next_cursor is not None:
        next_url = str(request.url.remove_query_params("cursor").include_query_params(cursor=next_cursor, limit=limit))
    return SkillList(items=items, total=total, limit=limit, next_cursor=next_cursor, next=next_url)


@router.get("/{skill_id}", response_model=SkillPublic, responses={404: {"model": ErrorPublic}})
def get_skill(record: SkillDep, state: StateDep, owner: OwnerDep, request: Request) -> SkillPublic:
    """Status and progress; when ready, N*, phase durations, per-demo boundaries, weights, selection curves and the
    viewer's URL (signed when requests need a key, so a browser opens it)."""
    return skill_public(record, state.store.latest_job(record.id), view_url(request, state, record.id, owner))


@router.get(
    "/{skill_id}/model",
    responses={
        200: {"content": {"application/json": {}}, "description": "the Skill's versioned JSON (core.skill)"},
        404: {"model": ErrorPublic},
        409: {"model": ErrorPublic},
    },
    summary="the trained skill as the JSON file cadence learn writes",
)
def get_skill_model(record: SkillDep, state: StateDep) -> Response:
    """The learned skill, ``Skill.to_json()`` text exactly as stored: ``core.skill.Skill.from_json`` reads it, and
    it is the file ``cadence learn`` writes for the same demonstrations and options."""
    require_ready(record)
    stored = state.store.get_skill(record.id, include_model=True)
    if stored is None or stored.skill_json is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no skill with id {record.id!r}")
    return Response(stored.skill_json, media_type="application/json")


@router.delete("/{skill_id}", status_code=status.HTTP_204_NO_CONTENT, responses={404: {"model": ErrorPublic}})
def delete_skill(record: SkillDep, state: StateDep) -> Response:
    """Delete a skill with its demonstrations, jobs, trajectories and simulations; a worker training it stops at
    its next heartbeat."""
    state.store.delete_skill(record.id)
    state.skills.invalidate(record.id)  # after the delete: a lookup made meanwhile must not stay cached
    return Response(status_code=status.HTTP_204_NO_CONTENT)
