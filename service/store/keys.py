"""API keys per team: created with a random secret shown once, stored as its SHA-256 only, revoked by id.

A key reads ``cad_<id>_<secret>``: ``id`` (12 hex digits) is public and names the key in ``cadence keys list`` and
as the ``owner`` of what it creates; ``secret`` is 32 random bytes (``secrets.token_urlsafe``).  The database holds
``sha256(token)``; a presented token is checked by looking its id up and comparing digests in constant time.  A
plain SHA-256 is enough because the secret is random and 256 bits long (no dictionary to guess from); a slow password
hash would only cost CPU on every request.
"""

from __future__ import annotations

import hashlib
import re
import secrets
import time
from dataclasses import dataclass

import sqlalchemy as sa

from service.store.base import StoreBase
from service.store.schema import api_keys_table

__all__ = ["ApiKeyRecord", "KeysMixin", "token_digest", "parse_token"]

_TOKEN = re.compile(r"^cad_([0-9a-f]{12})_([A-Za-z0-9_-]{20,100})$")


@dataclass(frozen=True)
class ApiKeyRecord:
    id: str
    name: str
    created_at: float
    revoked_at: float | None
    secret_sha256: str = ""

    @property
    def revoked(self) -> bool:
        return self.revoked_at is not None


def token_digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def parse_token(token: str) -> str | None:
    """The key id of a well-formed token, else None."""
    match = _TOKEN.match(token)
    return match.group(1) if match else None


def _record(row: sa.Row) -> ApiKeyRecord:
    return ApiKeyRecord(row.id, row.name, row.created_at, row.revoked_at, row.secret_sha256)


class KeysMixin(StoreBase):
    """The ``api_keys`` table."""

    def create_api_key(self, name: str) -> tuple[ApiKeyRecord, str]:
        """A new key for ``name`` (a team); returns its record and the token, which is not stored anywhere."""
        name = name.strip()
        if not name or len(name) > 200:
            raise ValueError("a key needs a name of 1 to 200 characters (the team or client it is for)")
        key_id = secrets.token_hex(6)
        token = f"cad_{key_id}_{secrets.token_urlsafe(32)}"
        record = ApiKeyRecord(key_id, name, time.time(), None, token_digest(token))
        with self._tx() as conn:
            conn.execute(
                sa.insert(api_keys_table).values(
                    id=record.id, name=record.name, secret_sha256=record.secret_sha256, created_at=record.created_at
                )
            )
        return record, token

    def revoke_api_key(self, key_id: str) -> bool:
        """Revoke a key (requests with it get 401 from then on); False when there is no such active key."""
        with self._tx() as conn:
            result = conn.execute(
                sa.update(api_keys_table)
                .where(api_keys_table.c.id == key_id, api_keys_table.c.revoked_at.is_(None))
                .values(revoked_at=time.time())
            )
        return result.rowcount == 1

    def list_api_keys(self) -> list[ApiKeyRecord]:
        """Every key, oldest first, without digests."""
        with self.engine.connect() as conn:
            rows = conn.execute(sa.select(api_keys_table).order_by(api_keys_table.c.created_at)).all()
        return [ApiKeyRecord(r.id, r.name, r.created_at, r.revoked_at) for r in rows]

    def get_api_key(self, key_id: str) -> ApiKeyRecord | None:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(api_keys_table).where(api_keys_table.c.id == key_id)).first()
        return None if row is None else _record(row)

    def has_api_keys(self) -> bool:
        """True once any key was ever created (revoked ones included): from then on every request needs a key."""
        with self.engine.connect() as conn:
            return conn.execute(sa.select(api_keys_table.c.id).limit(1)).first() is not None
