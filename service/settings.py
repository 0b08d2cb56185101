"""Service settings, read from the environment (prefix ``CADENCE_``) by pydantic-settings.

- ``CADENCE_DATABASE_URL`` — SQLAlchemy URL, ``sqlite:///path`` or ``postgresql+psycopg://user@host/db``
  (default: the SQLite file ``cadence.sqlite`` in the working folder);
- ``CADENCE_API_KEY`` — the one-key shortcut: when set, ``/v1`` requests must carry it (or a key made with
  ``cadence keys create``) in the ``X-API-Key`` header; without it and without stored keys there is no auth;
- ``CADENCE_KEY_CACHE_S`` — how long an API replica trusts what it read of a stored key (a revocation takes effect
  on every replica within this time; default 2 s); ``CADENCE_VIEW_LINK_S`` — lifetime of the signed ``view_url``
  a browser opens without a key header (default 1 h);
- ``CADENCE_MAX_BODY_BYTES`` — larger request bodies are refused with 413 (default 8 MiB);
- ``CADENCE_EXECUTOR`` — inner parallelism of training: ``local``, ``serial``, ``dask://host:port``, ``ray://...``;
- ``CADENCE_TRAINING_WORKERS`` (1), ``CADENCE_COMPUTE_WORKERS`` (2) — training slots of a worker (child processes),
  and processes that plan trajectories and run simulations; ``CADENCE_INLINE_MAX_SAMPLES``,
  ``CADENCE_INLINE_TIMEOUT_S``, ``CADENCE_COMPUTE_TIMEOUT_S``;
- ``CADENCE_SERVE_WORKER`` — ``cadence serve`` also runs a training worker in its process (default true; false for
  API replicas when ``cadence worker`` processes train);
- ``CADENCE_JOB_LEASE_S`` (20), ``CADENCE_JOB_HEARTBEAT_S`` (2), ``CADENCE_JOB_POLL_S`` (the heartbeat) — job leases:
  a worker renews its lease every heartbeat; a job whose lease has expired is taken over by another worker.

Settings are never built at import: :func:`get_settings` builds them once on first use (a cached dependency
that tests override with ``app.dependency_overrides`` or by passing a :class:`Settings` to ``create_app``).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings", "get_settings", "default_database_url"]


def default_database_url() -> str:
    """An SQLite file in the current working folder."""
    return f"sqlite:///{Path.cwd() / 'cadence.sqlite'}"


class Settings(BaseSettings):
    """Everything the service can be configured with."""

    model_config = SettingsConfigDict(env_prefix="CADENCE_", extra="ignore")

    database_url: str = Field(default_factory=default_database_url, description="SQLAlchemy database URL")
    api_key: SecretStr | None = Field(default=None, description="required X-API-Key value, if set")
    max_body_bytes: int = Field(default=8 * 1024 * 1024, ge=1024, description="request body cap in bytes")
    executor: str = Field(default="local", description="local | serial | dask://host:port | ray://host:port")
    training_workers: int = Field(default=1, ge=1, le=64)
    compute_workers: int = Field(default=2, ge=1, le=64)
    inline_max_samples: int = Field(default=5_000, ge=10, description="?wait=true only below this many samples")
    inline_timeout_s: float = Field(default=120.0, gt=0)
    compute_timeout_s: float = Field(default=120.0, gt=0)
    page_size_max: int = Field(default=100, ge=1)
    serve_worker: bool = Field(default=True, description="cadence serve runs a training worker in-process")
    job_lease_s: float = Field(default=20.0, gt=0, le=3600)
    job_heartbeat_s: float = Field(default=2.0, gt=0, le=600)
    job_poll_s: float | None = Field(default=None, gt=0, le=600)
    key_cache_s: float = Field(default=2.0, ge=0, le=300)
    view_link_s: float = Field(default=3600.0, gt=0, le=30 * 86400, description="lifetime of signed viewer links")

    @model_validator(mode="after")
    def _heartbeat_below_lease(self) -> Settings:
        if self.job_heartbeat_s >= self.job_lease_s:
            raise ValueError(
                f"CADENCE_JOB_HEARTBEAT_S ({self.job_heartbeat_s}) must be shorter than CADENCE_JOB_LEASE_S "
                f"({self.job_lease_s}); a few heartbeats should fit in one lease"
            )
        return self

    @field_validator("api_key", mode="before")
    @classmethod
    def _empty_key_is_none(cls, value: object) -> object:
        if isinstance(value, str) and not value.strip():
            return None
        return value

    @field_validator("executor")
    @classmethod
    def _executor_spec(cls, value: str) -> str:
        value = value.strip()
        if value in ("local", "serial", "") or value.startswith(("dask://", "ray://", "tcp://")):
            return value or "local"
        raise ValueError("CADENCE_EXECUTOR must be local, serial, dask://host:port or ray://host:port")


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read from the environment once."""
    return Settings()
