"""Persistent storage of the service (SQLAlchemy Core), one module per table group.

One database, either an embedded SQLite file (the default) or a PostgreSQL server reached through a URL, shared by
every API replica and training worker.  The schema is created on start-up and carries a version number; a database
written by another schema version is refused rather than misread.

- :mod:`service.store.schema`  the tables and ``SCHEMA_VERSION``
- :mod:`service.store.arrays`  the ``.npy``/``.npz`` array format of demonstrations (never pickle)
- :mod:`service.store.base`    engine, schema check, transactions, the database clock, errors
- :mod:`service.store.skills`  skills, demonstrations, idempotency keys, cursor pages
- :mod:`service.store.jobs`    training jobs with leases and their attempt history
- :mod:`service.store.results` trajectories and simulation reports
- :mod:`service.store.keys`    API keys per team (hashed)

:class:`Store` is all of them over one engine; thread-safe, one per process (workers open their own).
"""

from __future__ import annotations

from service.store.arrays import decode_array, encode_array
from service.store.base import SchemaVersionError, StoreError, UnknownSkillError
from service.store.jobs import AttemptRecord, Claim, JobRecord, JobsMixin
from service.store.keys import ApiKeyRecord, KeysMixin, parse_token, token_digest
from service.store.results import ResultsMixin, StoredResult
from service.store.schema import SCHEMA_VERSION, metadata
from service.store.skills import Cursor, IdempotencyConflict, SkillRecord, SkillsMixin

__all__ = [
    "SCHEMA_VERSION",
    "Store",
    "StoreError",
    "SchemaVersionError",
    "UnknownSkillError",
    "IdempotencyConflict",
    "SkillRecord",
    "JobRecord",
    "AttemptRecord",
    "Claim",
    "StoredResult",
    "ApiKeyRecord",
    "Cursor",
    "encode_array",
    "decode_array",
    "metadata",
    "parse_token",
    "token_digest",
]


class Store(SkillsMixin, JobsMixin, ResultsMixin, KeysMixin):
    """All database access of the service.

    Parameters
    ----------
    url : str
        SQLAlchemy URL: ``sqlite:///path/to/file.sqlite`` or ``postgresql+psycopg://user:pw@host/db``.
    """
