"""What every task of the compute pool shares in its worker process: stores, the skill cache, the error envelope.

Compute tasks (:mod:`service.compute`, :mod:`service.viewer.data`) and training children (:mod:`service.jobs`) run in
spawned processes and exchange plain data with the server:

- :func:`worker_store` — one :class:`~service.store.Store` (engine) per database URL per process;
- :func:`load_skill` — a skill named by ``{"database_url", "skill_id", "version"}`` (the version is the row's
  ``updated_at``), read with ``Skill.from_json`` on first use and kept for the next requests (the last
  :data:`CACHE_SIZE`), so a request ships a few bytes instead of the skill;
- :func:`run_guarded` — a task's result as ``{"ok": value}`` or ``{"error": kind, "message", "reasons"}``:
  exceptions carrying extra fields (``InfeasibleRequestError.reasons``) do not survive pickling, so
  :func:`raise_task_error` rebuilds them in the server process.
"""

from __future__ import annotations

import logging
import threading
import traceback
from collections import OrderedDict
from collections.abc import Callable, Mapping
from typing import Any

from core.errors import (
    CadenceError,
    ConfigurationError,
    DemonstrationError,
    InfeasibleRequestError,
    NotFittedError,
)
from service.store import Store, UnknownSkillError

__all__ = ["CACHE_SIZE", "worker_store", "load_skill", "run_guarded", "raise_task_error"]

log = logging.getLogger(__name__)

CACHE_SIZE = 8

_STORES: dict[str, Store] = {}
_STORES_LOCK = threading.Lock()
_SKILLS: OrderedDict[tuple[str, str, float], Any] = OrderedDict()
_SKILLS_LOCK = threading.Lock()

_ERROR_KINDS: dict[type[CadenceError], str] = {
    InfeasibleRequestError: "infeasible",
    DemonstrationError: "demonstration",
    ConfigurationError: "configuration",
    NotFittedError: "not_fitted",
}


def worker_store(url: str) -> Store:
    """This process's Store for ``url`` (made on first use)."""
    with _STORES_LOCK:
        store = _STORES.get(url)
        if store is None:
            store = _STORES[url] = Store(url)
        return store


def load_skill(ref: Mapping[str, Any]) -> Any:
    """The trained :class:`core.skill.Skill` of ``ref`` (cached per process by database, id and version).

    Raises
    ------
    NotFittedError
        The skill has no trained model (not ready, or deleted).
    """
    key = (str(ref["database_url"]), str(ref["skill_id"]), float(ref["version"]))
    with _SKILLS_LOCK:
        skill = _SKILLS.get(key)
        if skill is not None:
            _SKILLS.move_to_end(key)
            return skill
    from core.skill import Skill

    record = worker_store(key[0]).get_skill(key[1], include_model=True)
    if record is None or record.skill_json is None:
        raise NotFittedError(f"skill {key[1]} is not trained (or was deleted)")
    skill = Skill.from_json(record.skill_json)
    with _SKILLS_LOCK:
        _SKILLS[key] = skill
        while len(_SKILLS) > CACHE_SIZE:
            _SKILLS.popitem(last=False)
    return skill


def run_guarded(fn: Callable[..., Any], *args: Any) -> dict[str, Any]:
    """``{"ok": fn(*args)}``, or the error as plain data (a Cadence error's kind, message and reasons; anything
    else is logged with its traceback and reported as ``internal``)."""
    try:
        return {"ok": fn(*args)}
    except UnknownSkillError as exc:
        return {"error": "gone", "message": str(exc), "reasons": []}
    except CadenceError as exc:
        kind = next((k for cls, k in _ERROR_KINDS.items() if isinstance(exc, cls)), "configuration")
        return {"error": kind, "message": str(exc), "reasons": list(getattr(exc, "reasons", []) or [])}
    except Exception as exc:
        log.error("compute task failed:\n%s", traceback.format_exc())
        return {"error": "internal", "message": f"{type(exc).__name__}: {exc}", "reasons": []}


def raise_task_error(result: Mapping[str, Any]) -> Any:
    """The value of a :func:`run_guarded` result, or the Cadence error it reported, raised in this process."""
    if "ok" in result:
        return result["ok"]
    kind = result.get("error")
    message = str(result.get("message", "the request failed"))
    if kind == "infeasible":
        raise InfeasibleRequestError(message, result.get("reasons") or None)
    if kind == "demonstration":
        raise DemonstrationError(message)
    if kind == "not_fitted":
        raise NotFittedError(message)
    if kind == "gone":
        raise UnknownSkillError(message)
    if kind == "configuration":
        raise ConfigurationError(message)
    raise RuntimeError(message)
