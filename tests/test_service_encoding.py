"""The service's fast paths keep their meaning: compact JSON of results, settings without dependency overrides."""

from __future__ import annotations

import json
import math

import numpy as np
from fastapi.testclient import TestClient

from service.app import create_app
from service.compute import dumps_strict
from service.settings import Settings


def test_dumps_strict_writes_null_for_non_finite_and_cleans_numpy_values() -> None:
    rng = np.random.default_rng(7)
    values = rng.normal(size=50).tolist()
    text = dumps_strict({"t": values, "nan": math.nan, "inf": [1.0, -math.inf], "ok": True, "none": None})
    assert json.loads(text) == {"t": values, "nan": None, "inf": [1.0, None], "ok": True, "none": None}
    assert " " not in text  # compact
    mixed = {"a": np.float64(1.5), "b": np.arange(3), "c": {1: np.array([np.nan, 2.0])}, "d": np.bool_(True)}
    assert json.loads(dumps_strict(mixed)) == {"a": 1.5, "b": [0, 1, 2], "c": {"1": [None, 2.0]}, "d": True}
    # every float comes back bit for bit (shortest round-trip representation)
    assert json.loads(dumps_strict(values)) == values


def test_create_app_settings_are_not_a_dependency_override(tmp_path) -> None:
    settings = Settings(database_url=f"sqlite:///{tmp_path / 's.sqlite'}", executor="serial", compute_workers=1,
                        serve_worker=False, max_body_bytes=2048)
    app = create_app(settings)
    assert app.dependency_overrides == {}
    with TestClient(app) as client:
        r = client.post("/v1/skills", content=b"x" * 4096, headers={"content-type": "application/json"})
        assert r.status_code == 413 and "2048 bytes" in r.json()["detail"]  # the given settings are in force
        assert client.get("/readyz").json()["database"] is True
