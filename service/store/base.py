"""The database connection shared by the table groups: engine, schema check, transactions, the database clock.

Lease times (claims, heartbeats, expiry) are read from the *database's* clock (:meth:`StoreBase.db_now`), so workers
on machines whose clocks disagree still agree on when a lease has expired.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from service.store.schema import MIGRATIONS, SCHEMA_VERSION, meta_table, metadata

__all__ = ["StoreError", "SchemaVersionError", "UnknownSkillError", "StoreBase", "new_id"]


class StoreError(RuntimeError):
    """The database cannot be used (unreachable, or written by an incompatible version)."""


class SchemaVersionError(StoreError):
    """The database was created by a different schema version."""


class UnknownSkillError(StoreError, LookupError):
    """A result was to be stored for a skill that no longer exists (deleted meanwhile); the API answers 404."""


def new_id() -> str:
    return uuid.uuid4().hex


def _make_engine(url: str) -> Engine:
    if url.startswith("sqlite"):
        db_path = sa.engine.make_url(url).database
        if db_path and db_path != ":memory:":
            Path(db_path).parent.mkdir(parents=True, exist_ok=True)
        engine = sa.create_engine(url, connect_args={"check_same_thread": False, "timeout": 30.0})

        @sa.event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
            cur = dbapi_connection.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

        return engine
    return sa.create_engine(url, pool_pre_ping=True, pool_size=8, max_overflow=16)


class StoreBase:
    """Engine, schema and transactions; the table groups (skills, jobs, results, keys) are mixins over it.

    Parameters
    ----------
    url : str
        SQLAlchemy URL: ``sqlite:///path/to/file.sqlite`` or ``postgresql+psycopg://user:pw@host/db``.
    """

    def __init__(self, url: str) -> None:
        self.url = url
        try:
            self.engine = _make_engine(url)
        except (sa.exc.ArgumentError, sa.exc.NoSuchModuleError) as exc:
            raise StoreError(f"CADENCE_DATABASE_URL is not a usable SQLAlchemy URL: {exc}") from None
        self.dialect = self.engine.dialect.name

    # ---------------------------------------------------------------------------------------------- lifecycle

    def init_schema(self) -> None:
        """Create missing tables and check (or record) the schema version.

        Safe when several processes start at once on one database: on PostgreSQL the creation runs under a
        transaction-level advisory lock; elsewhere a creation that loses the race to another process is retried
        (the second attempt finds the tables).
        """
        for attempt in range(3):
            try:
                self._create_tables()
                break
            except (sa.exc.ProgrammingError, sa.exc.IntegrityError, sa.exc.OperationalError) as exc:
                if attempt == 2 or "already exists" not in str(exc.orig).lower():
                    if isinstance(exc, sa.exc.OperationalError):
                        raise StoreError(f"cannot open the database: {exc.orig}") from None
                    raise
                time.sleep(0.1)
        self._check_version()

    def _create_tables(self) -> None:
        with self.engine.begin() as conn:
            if self.dialect == "postgresql":
                conn.execute(sa.text("SELECT pg_advisory_xact_lock(7243251517)"))  # one creator at a time
            metadata.create_all(conn)

    def _check_version(self) -> None:
        try:
            row = self._version_row()
            if row is None:
                try:
                    with self.engine.begin() as conn:
                        conn.execute(sa.insert(meta_table).values(key="schema_version", value=str(SCHEMA_VERSION)))
                    return
                except sa.exc.IntegrityError:  # another process recorded it at the same moment
                    row = self._version_row()
            if row is not None and row.value != str(SCHEMA_VERSION) and row.value.isdigit():
                self._migrate(int(row.value))
                row = self._version_row()
            if row is not None and row.value != str(SCHEMA_VERSION):
                raise SchemaVersionError(
                    f"the database has schema version {row.value} but this Cadence uses version "
                    f"{SCHEMA_VERSION}; point CADENCE_DATABASE_URL at a new database or migrate it"
                )
        except sa.exc.OperationalError as exc:
            raise StoreError(f"cannot open the database: {exc.orig}") from None

    def _migrate(self, found: int) -> None:
        """Bring a database of an older, migratable version up to :data:`SCHEMA_VERSION`, one version per
        transaction (PostgreSQL: under the creation lock; each step re-reads the version, so two processes
        starting at once apply it once).  Versions without a migration are left alone (and then refused)."""
        version = found
        while version < SCHEMA_VERSION and version in MIGRATIONS:
            try:
                self._migrate_step(version)
            except sa.exc.DBAPIError:
                row = self._version_row()  # another process applied this step at the same moment (SQLite)
                if row is None or row.value == str(version):
                    raise
            version += 1

    def _migrate_step(self, version: int) -> None:
        with self.engine.begin() as conn:
            if self.dialect == "postgresql":
                conn.execute(sa.text("SELECT pg_advisory_xact_lock(7243251517)"))
            current = conn.execute(
                sa.select(meta_table.c.value).where(meta_table.c.key == "schema_version")
            ).scalar_one()
            if current != str(version):
                return
            blob = "BYTEA" if self.dialect == "postgresql" else "BLOB"
            for statement in MIGRATIONS[version]:
                conn.execute(sa.text(statement.format(blob=blob)))
            conn.execute(
                sa.update(meta_table).where(meta_table.c.key == "schema_version").values(value=str(version + 1))
            )

    def view_link_secret(self) -> bytes:
        """The random secret viewer links are signed with (:mod:`service.api.viewlinks`), made once per database."""
        import secrets

        key = "view_link_secret"
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(meta_table.c.value).where(meta_table.c.key == key)).first()
        if row is None:
            try:
                with self.engine.begin() as conn:
                    conn.execute(sa.insert(meta_table).values(key=key, value=secrets.token_hex(32)))
            except sa.exc.IntegrityError:  # another process made it first: use theirs
                pass
            with self.engine.connect() as conn:
                row = conn.execute(sa.select(meta_table.c.value).where(meta_table.c.key == key)).first()
        return bytes.fromhex(row.value)

    def _version_row(self) -> Any:
        with self.engine.connect() as conn:
            return conn.execute(sa.select(meta_table.c.value).where(meta_table.c.key == "schema_version")).first()

    def schema_version(self) -> int:
        row = self._version_row()
        if row is None:
            raise StoreError("the database has no schema version; call init_schema first")
        return int(row.value)

    def ping(self) -> bool:
        """True when the database answers a trivial query."""
        try:
            with self.engine.connect() as conn:
                conn.execute(sa.text("SELECT 1"))
            return True
        except sa.exc.SQLAlchemyError:
            return False

    def dispose(self) -> None:
        self.engine.dispose()

    @contextmanager
    def _tx(self) -> Iterator[Connection]:
        with self.engine.begin() as conn:
            yield conn

    # ---------------------------------------------------------------------------------------------- clock

    def _now_sql(self) -> Any:
        """The database's current time in seconds since the epoch, as an SQL expression."""
        if self.dialect == "postgresql":
            return sa.cast(sa.func.extract("epoch", sa.func.clock_timestamp()), sa.Float)
        if self.dialect == "sqlite":
            return sa.literal_column("((julianday('now') - 2440587.5) * 86400.0)", sa.Float)
        return sa.literal(time.time(), sa.Float)

    def db_now(self) -> float:
        """The database's clock (seconds since the epoch): the time base of leases and attempt history."""
        with self.engine.connect() as conn:
            return float(conn.execute(sa.select(self._now_sql())).scalar_one())

    # ---------------------------------------------------------------------------------------------- diagnostics

    def count_rows(self, table: str) -> int:
        """Rows in one of the tables (diagnostics and tests)."""
        tables = {t.name: t for t in metadata.sorted_tables}
        if table not in tables:
            raise KeyError(table)
        with self.engine.connect() as conn:
            return int(conn.execute(sa.select(sa.func.count()).select_from(tables[table])).scalar_one())
