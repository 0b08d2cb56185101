"""Signed viewer links: a browser cannot send ``X-API-Key``, so with keys the ``view_url`` carries a capability.

``token = <owner>.<expiry>.<signature>`` with ``signature = HMAC-SHA256(secret, "view|skill_id|owner|expiry")``
(first 32 hex digits).  It opens ``GET /v1/skills/{skill_id}/view`` of that one skill, read-only, until ``expiry``
(``CADENCE_VIEW_LINK_S`` after it was issued) and only while the owning key is not revoked; it opens nothing else.
The secret is random, made once per database (``cadence_meta``), so every replica issues and accepts the same links.
A link can end up in access logs and browser history like any URL: it is scoped and short-lived for that reason.
"""

from __future__ import annotations

import hashlib
import hmac
import time

__all__ = ["sign_view", "verify_view"]

_ANONYMOUS = "-"


def _signature(secret: bytes, skill_id: str, owner: str, expiry: int) -> str:
    message = f"view|{skill_id}|{owner}|{expiry}".encode()
    return hmac.new(secret, message, hashlib.sha256).hexdigest()[:32]


def sign_view(secret: bytes, skill_id: str, owner: str, lifetime_s: float, *, now: float | None = None) -> str:
    """A token that opens the viewer of ``skill_id`` as ``owner`` for ``lifetime_s`` seconds."""
    expiry = int((time.time() if now is None else now) + lifetime_s)
    who = owner or _ANONYMOUS
    return f"{who}.{expiry}.{_signature(secret, skill_id, who, expiry)}"


def verify_view(secret: bytes, skill_id: str, token: str, *, now: float | None = None) -> str | None:
    """The owner a token was issued for, if it is this skill's, unexpired and untampered; else None."""
    parts = token.split(".")
    if len(parts) != 3 or not parts[1].isdigit() or len(token) > 200:
        return None
    who, expiry_text, signature = parts
    expiry = int(expiry_text)
    if expiry < (time.time() if now is None else now):
        return None
    if not hmac.compare_digest(signature, _signature(secret, skill_id, who, expiry)):
        return None
    return "" if who == _ANONYMOUS else who
