"""``Annotated`` dependencies shared by the routers.

The dependencies on the request path are ``async def`` and do no blocking work: FastAPI runs a plain ``def``
dependency in the thread pool, and a thread hop per dependency (seven on the trajectory endpoint) cost more CPU in
the event loop than the endpoint's own work.  The one that may touch the database, :func:`get_skill_or_404`, answers
ready skills from :class:`ReadySkillCache` and only goes to the database (in the thread pool) on a miss.

Authentication gives every request an *owner* (:func:`get_owner`): ``""`` without keys or with the one-key shortcut
``CADENCE_API_KEY``, else the id of the stored key (:mod:`service.store.keys`) it presented.  A skill of another
owner is answered exactly like a skill that does not exist (404), on every route.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, FastAPI, HTTPException, Request, Security, status
from fastapi.security import APIKeyHeader
from starlette.concurrency import run_in_threadpool

from service.api.viewlinks import sign_view, verify_view
from service.compute import ComputePool
from service.settings import Settings, get_settings
from service.store import ApiKeyRecord, SkillRecord, Store, parse_token, token_digest
from service.worker import Worker

log = logging.getLogger(__name__)

__all__ = [
    "ServiceState",
    "ReadySkillCache",
    "SettingsDep",
    "StateDep",
    "StoreDep",
    "ComputeDep",
    "OwnerDep",
    "KeyCache",
    "settings_for_app",
    "app_settings",
    "get_owner",
    "view_url",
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


class KeyCache:
    """What this process read of the stored API keys, trusted for ``ttl`` seconds (0: read every time).

    Whether any key exists, and each key's record by id.  A key revoked through another process (the CLI, another
    replica) is refused here at the latest ``ttl`` seconds later.
    """

    def __init__(self, store: Store, ttl: float) -> None:
        self.store = store
        self.ttl = ttl
        self._lock = threading.Lock()
        self._any: tuple[float, bool] | None = None
        self._keys: dict[str, tuple[float, ApiKeyRecord | None]] = {}

    def _fresh(self, stamp: float) -> bool:
        return self.ttl > 0 and time.monotonic() - stamp <= self.ttl

    def cached_any(self) -> bool | None:
        with self._lock:
            return self._any[1] if self._any is not None and self._fresh(self._any[0]) else None

    def any_keys(self) -> bool:
        cached = self.cached_any()
        if cached is not None:
            return cached
        value = self.store.has_api_keys()
        with self._lock:
            self._any = (time.monotonic(), value)
        return value

    def cached_key(self, key_id: str) -> tuple[bool, ApiKeyRecord | None]:
        with self._lock:
            entry = self._keys.get(key_id)
        if entry is not None and self._fresh(entry[0]):
            return True, entry[1]
        return False, None

    def key(self, key_id: str) -> ApiKeyRecord | None:
        hit, record = self.cached_key(key_id)
        if hit:
            return record
        record = self.store.get_api_key(key_id)
        with self._lock:
            if len(self._keys) > 10_000:
                self._keys.clear()
            self._keys[key_id] = (time.monotonic(), record)
        return record


@dataclass
class ServiceState:
    """Everything heavy the app holds; built in the lifespan, torn down with it."""

    settings: Settings
    store: Store
    worker: Worker | None  # the in-process training worker of ``cadence serve`` (None on an API replica)
    compute: ComputePool
    keys: KeyCache
    view_secret: bytes = b""  # signs viewer links (service.api.viewlinks); one per database
    skills: ReadySkillCache = field(default_factory=ReadySkillCache)


def settings_for_app(app: FastAPI) -> Settings:
    """The settings ``app`` runs with: ``app.dependency_overrides[get_settings]`` if set, else those given to
    ``create_app`` (``app.state.settings``), else the environment's."""
    factory = app.dependency_overrides.get(get_settings)
    if factory is not None:
        return factory()  # type: ignore[no-any-return]
    given = getattr(app.state, "settings", None)
    return given if isinstance(given, Settings) else get_settings()


async def app_settings(request: Request) -> Settings:
    """The settings dependency of the routes: :func:`settings_for_app` of the request's app."""
    return settings_for_app(request.app)


SettingsDep = Annotated[Settings, Depends(app_settings)]


async def get_state(request: Request) -> ServiceState:
    state = getattr(request.app.state, "cadence", None)
    if state is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the service is starting or stopping")
    return state


StateDep = Annotated[ServiceState, Depends(get_state)]


async def get_store(state: StateDep) -> Store:
    return state.store


async def get_compute(state: StateDep) -> ComputePool:
    return state.compute


StoreDep = Annotated[Store, Depends(get_store)]
ComputeDep = Annotated[ComputePool, Depends(get_compute)]

_api_key_header = APIKeyHeader(
    name="X-API-Key", auto_error=False, description="required when CADENCE_API_KEY is set or keys were created"
)


def _unauthorized(detail: str) -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, detail, headers={"WWW-Authenticate": "X-API-Key"})


async def get_owner(
    request: Request, state: StateDep, key: Annotated[str | None, Security(_api_key_header)]
) -> str:
    """The owner of this request: 401 unless the ``X-API-Key`` is the ``CADENCE_API_KEY`` or an active stored key.

    Without ``CADENCE_API_KEY`` and without stored keys every request is the anonymous owner ``""``.  The key is
    never logged; what is compared is its SHA-256.
    """
    env_key = settings_for_app(request.app).api_key  # resolved per request: overrides honoured, no thread hop
    any_keys = state.keys.cached_any()
    if any_keys is None:
        any_keys = await run_in_threadpool(state.keys.any_keys)
    request.state.authenticated = env_key is not None or any_keys
    if not request.state.authenticated:
        return ""
    if key is None:
        link = await _view_link_owner(request, state)
        if link is not None:
            return link
        raise _unauthorized("missing API key: send it in the X-API-Key header")
    if env_key is not None and secrets.compare_digest(key.encode(), env_key.get_secret_value().encode()):
        return ""
    key_id = parse_token(key) if any_keys else None
    if key_id is not None:
        hit, record = state.keys.cached_key(key_id)
        if not hit:
            record = await run_in_threadpool(state.keys.key, key_id)
        if record is not None and secrets.compare_digest(record.secret_sha256, token_digest(key)):
            if record.revoked:
                raise _unauthorized(f"API key {key_id} was revoked; ask for a new one (cadence keys create)")
            return record.id
    raise _unauthorized("wrong API key: send a valid key in the X-API-Key header")


async def _view_link_owner(request: Request, state: ServiceState) -> str | None:
    """The owner of a signed viewer link (``?token=`` on ``GET /v1/skills/{id}/view`` only), if it is valid and its
    key is not revoked."""
    token = request.query_params.get("token")
    skill_id = request.path_params.get("skill_id")
    if token is None or skill_id is None or request.method != "GET" or not request.url.path.endswith("/view"):
        return None
    owner = verify_view(state.view_secret, str(skill_id), token)
    if owner is None:
        raise _unauthorized("the viewer link is expired or not valid for this skill; ask the API for a new view_url")
    if owner:
        record = await run_in_threadpool(state.keys.key, owner)
        if record is None or record.revoked:
            raise _unauthorized(f"API key {owner} was revoked; its viewer links no longer open")
    return owner


def view_url(request: Request, state: ServiceState, skill_id: str, owner: str) -> str:
    """The viewer URL of a skill for this caller: signed (``?token=``) when requests need a key, so that a browser
    can open it without sending one."""
    url = str(request.url_for("view_skill", skill_id=skill_id))
    if getattr(request.state, "authenticated", False):
        url += "?token=" + sign_view(state.view_secret, skill_id, owner, state.settings.view_link_s)
    return url


OwnerDep = Annotated[str, Depends(get_owner)]


async def get_skill_or_404(skill_id: str, state: StateDep, owner: OwnerDep) -> SkillRecord:
    if len(skill_id) <= 64:
        record = state.skills.get(skill_id)
        if record is None:  # a miss: read the row (in the thread pool) and cache it if ready
            record = await run_in_threadpool(state.store.get_skill, skill_id)
            if record is not None:
                state.skills.put(record)
        if record is not None and record.owner == owner:
            return record
    raise HTTPException(status.HTTP_404_NOT_FOUND, f"no skill with id {skill_id!r}")


SkillDep = Annotated[SkillRecord, Depends(get_skill_or_404)]
