"""service.settings: CADENCE_* environment variables, validation, the cached dependency."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from service.settings import Settings, get_settings


def test_environment_with_prefix(monkeypatch, tmp_path):
    monkeypatch.setenv("CADENCE_DATABASE_URL", f"sqlite:///{tmp_path / 'x.sqlite'}")
    monkeypatch.setenv("CADENCE_MAX_BODY_BYTES", "4096")
    monkeypatch.setenv("CADENCE_EXECUTOR", "dask://127.0.0.1:8786")
    monkeypatch.setenv("CADENCE_API_KEY", "zq-secret-17")
    s = Settings()
    assert s.database_url.endswith("x.sqlite") and s.max_body_bytes == 4096
    assert s.executor == "dask://127.0.0.1:8786" and s.api_key.get_secret_value() == "zq-secret-17"
    assert "zq-secret-17" not in repr(s)  # the key is a secret


def test_defaults_and_validation(monkeypatch, tmp_path):
    for name in ("CADENCE_DATABASE_URL", "CADENCE_API_KEY", "CADENCE_EXECUTOR", "CADENCE_MAX_BODY_BYTES"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(tmp_path)
    s = Settings()
    assert s.database_url == f"sqlite:///{tmp_path / 'cadence.sqlite'}"
    assert s.api_key is None and s.executor == "local"
    monkeypatch.setenv("CADENCE_API_KEY", "  ")
    assert Settings().api_key is None  # an empty key does not switch authentication on with an empty secret
    with pytest.raises(ValidationError, match="CADENCE_EXECUTOR"):
        Settings(executor="spark://x")
    with pytest.raises(ValidationError):
        Settings(max_body_bytes=10)


def test_get_settings_is_cached():
    get_settings.cache_clear()
    try:
        assert get_settings() is get_settings()
    finally:
        get_settings.cache_clear()


def test_job_lease_settings(monkeypatch):
    monkeypatch.setenv("CADENCE_JOB_LEASE_S", "6")
    monkeypatch.setenv("CADENCE_JOB_HEARTBEAT_S", "0.5")
    monkeypatch.setenv("CADENCE_SERVE_WORKER", "false")
    s = Settings()
    assert (s.job_lease_s, s.job_heartbeat_s, s.job_poll_s, s.serve_worker) == (6.0, 0.5, None, False)
    with pytest.raises(ValidationError, match="CADENCE_JOB_HEARTBEAT_S"):
        Settings(job_lease_s=2.0, job_heartbeat_s=2.0)  # a heartbeat must fit in the lease
