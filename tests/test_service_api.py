"""The HTTP API through TestClient: skills, jobs, trajectories, risk, simulations, validation and auth."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from _waiting import wait_trained
from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings, get_settings
from tools.demo_client import uav_demonstrations
from tools.loadtest import synthetic_skill_body


def _settings(tmp_path, **kw) -> Settings:
    return Settings(
        database_url=f"sqlite:///{tmp_path / 'api.sqlite'}",
        executor="serial",
        training_workers=1,
        compute_workers=1,
        **kw,
    )


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = _settings(tmp_path_factory.mktemp("api"))
    app = create_app(settings)
    with TestClient(app) as c:
        c.app_settings = settings
        yield c


@pytest.fixture(scope="module")
def skill2d(client):
    r = client.post("/v1/skills", json=synthetic_skill_body("reach2d"))
    assert r.status_code == 202, r.text
    body = r.json()
    assert set(body) >= {"skill_id", "job_url", "skill_url", "status"}
    skill = wait_trained(client, body["skill_id"])
    assert skill["status"] == "ready", skill
    return skill


@pytest.fixture(scope="module")
def skill_uav(client):
    body = {
        "name": "uav",
        "dt": 0.05,
        "demonstrations": uav_demonstrations(4),
        "config": {"n_phases": 3, "learn_weights": False, "robot": "uav"},
    }
    r = client.post("/v1/skills?wait=true", json=body)
    assert r.status_code == 201, r.text
    skill = r.json()
    assert skill["status"] == "ready", skill
    return skill


# ------------------------------------------------------------------------------------------------ health, docs


def test_health_and_readiness(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200
    assert ready.json()["database"] and ready.json()["training_workers"] and ready.json()["compute_workers"]


def test_openapi_is_versioned_and_has_examples(client):
    spec = client.get("/openapi.json").json()
    paths = set(spec["paths"])
    for p in (
        "/v1/skills",
        "/v1/skills/{skill_id}",
        "/v1/skills/{skill_id}/trajectories",
        "/v1/skills/{skill_id}/risk",
        "/v1/skills/{skill_id}/simulations",
        "/v1/jobs/{job_id}",
        "/healthz",
        "/readyz",
    ):
        assert p in paths
    schemas = spec["components"]["schemas"]
    assert schemas["SkillCreate"]["examples"] and schemas["TrajectoryRequest"]["examples"]
    assert schemas["SkillCreate"]["properties"]["demonstrations"]["maxItems"] == 50


# ------------------------------------------------------------------------------------------------ skills


def test_trained_skill_reports_phases_boundaries_and_weights(client, skill2d):
    s = skill2d
    assert s["n_phases"] == 2 and s["n_demonstrations"] == 4 and s["n_dims"] == 2
    assert len(s["boundaries"]) == 4
    for b in s["boundaries"]:
        assert len(b["samples"]) == s["n_phases"] - 1
        assert b["seconds"] == pytest.approx([k * s["dt"] for k in b["samples"]])
    assert len(s["durations"]) == 2 and all(d["mean_s"] > 0 for d in s["durations"])
    assert set(s["weights"]) == {"velocity", "acceleration", "curvature", "dcr"}
    assert sum(s["weights"].values()) == pytest.approx(1.0)
    assert s["progress"]["stage"] == "done" and s["reason"] is None
    job = client.get(f"/v1/jobs/{s['job_id']}").json()
    assert job["status"] == "done" and job["attempt"] == 1 and job["skill_id"] == s["skill_id"]


def test_auto_selection_reports_curves(client):
    body = synthetic_skill_body("auto", n_demos=3)
    body["config"] = {"n_phases": "auto", "learn_weights": False}
    r = client.post("/v1/skills?wait=true", json=body)
    assert r.status_code == 201, r.text
    s = r.json()
    assert s["status"] == "ready"
    sel = s["selection"]
    assert sel is not None and s["n_phases"] == sel["best"] and s["n_phases"] in sel["n_values"]
    assert len(sel["j"]) == len(sel["n_values"])


def test_list_paging_and_delete(client, skill2d):
    body = synthetic_skill_body("to-delete", n_demos=2)
    created = client.post("/v1/skills", json=body).json()
    page = client.get("/v1/skills", params={"limit": 1}).json()
    assert page["total"] >= 2 and len(page["items"]) == 1 and page["next"] and page["next_cursor"]
    assert "limit=1" in page["next"] and f"cursor={page['next_cursor']}" in page["next"]
    walked, url = [], "/v1/skills?limit=1"
    while url:  # the cursor pages together are every skill, newest first, each once
        page = client.get(url).json()
        walked += [i["skill_id"] for i in page["items"]]
        url = page["next"]
    everything = client.get("/v1/skills", params={"limit": 100}).json()
    assert walked == [i["skill_id"] for i in everything["items"]] and len(walked) == everything["total"]
    assert {created["skill_id"], skill2d["skill_id"]} <= set(walked)
    assert client.get("/v1/skills", params={"cursor": "not-a-cursor"}).status_code == 422
    assert client.delete(f"/v1/skills/{created['skill_id']}").status_code == 204
    assert client.get(f"/v1/skills/{created['skill_id']}").status_code == 404
    assert client.delete(f"/v1/skills/{created['skill_id']}").status_code == 404
    assert client.get("/v1/skills", params={"limit": 0}).status_code == 422


def test_a_failing_training_job_reports_why_and_others_still_train(client):
    bad = synthetic_skill_body("too-many-phases", n_demos=2)
    for demo in bad["demonstrations"]:
        demo["positions"] = demo["positions"][:9]  # long enough to smooth, too short for 12 phases
    bad["config"]["n_phases"] = 12
    good = synthetic_skill_body("fine", n_demos=2, seed=3)
    bad_id = client.post("/v1/skills", json=bad).json()["skill_id"]
    good_id = client.post("/v1/skills", json=good).json()["skill_id"]
    failed, fine = wait_trained(client, bad_id), wait_trained(client, good_id)
    assert failed["status"] == "failed" and "fewer than the 12 phases" in failed["reason"]
    assert fine["status"] == "ready"
    r = client.post(f"/v1/skills/{bad_id}/trajectories", json={})
    assert r.status_code == 409 and "failed" in r.json()["detail"]


@pytest.mark.parametrize(
    ("mutate", "field", "words"),
    [
        (lambda b: b["demonstrations"].pop(), "body.demonstrations", "at least 2"),
        (lambda b: b["demonstrations"][1]["positions"][3].append(1.0), "body.demonstrations.1", "values"),
        (lambda b: b["demonstrations"][0]["positions"][2].__setitem__(0, "nan"), "positions.2.0", "finite"),
        (lambda b: b.pop("dt"), "body", "neither dt nor timestamps"),
        (lambda b: b.__setitem__("dt", -1), "body.dt", "greater than 0"),
        (lambda b: b["config"].__setitem__("primitive", "spline"), "body.config.primitive", "promp"),
        (lambda b: b["config"].__setitem__("n_phases", 1), "body.config.n_phases", ""),
        (lambda b: b.__setitem__("unexpected", 1), "body.unexpected", "not permitted"),
        (
            lambda b: b["demonstrations"][0].update(timestamps=[0.0] * len(b["demonstrations"][0]["positions"])),
            "body.demonstrations.0",
            "increasing",
        ),
        (
            lambda b: b["demonstrations"][1].update(positions=[[v[0]] for v in b["demonstrations"][1]["positions"]]),
            "body",
            "same dimension",
        ),
    ],
)
def test_bad_skill_input_is_a_4xx_naming_the_field(client, mutate, field, words):
    body = synthetic_skill_body("bad", n_demos=2)
    mutate(body)
    r = client.post("/v1/skills", json=body)
    assert r.status_code == 422, r.text
    out = r.json()
    assert any(e["field"].startswith(field) or field in e["field"] for e in out["errors"]), out
    assert words in out["detail"]


def test_bare_nan_and_broken_json_are_bad_input(client):
    body = json.dumps(synthetic_skill_body("nan", n_demos=2)).replace("0.05", "NaN", 1)
    r = client.post("/v1/skills", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422 and "finite" in r.json()["detail"]
    r = client.post(
        "/v1/skills", content=b'{"name": "x", "demonstrations": [', headers={"content-type": "application/json"}
    )
    assert r.status_code == 422 and "not valid JSON" in r.json()["detail"]


def test_gaps_marked_null_are_accepted_but_too_short_recordings_are_not(client):
    body = synthetic_skill_body("gaps", n_demos=2)
    body["demonstrations"][0]["positions"][5] = [None, None]
    r = client.post("/v1/skills", json=body)
    assert r.status_code == 202
    short = synthetic_skill_body("short", n_demos=2)
    short["demonstrations"][0]["positions"] = short["demonstrations"][0]["positions"][:4]
    r = client.post("/v1/skills", json=short)
    assert r.status_code == 422 and "window" in r.json()["detail"]


def test_payload_cap_is_413(client):
    app = client.app
    small = Settings(**{**client.app_settings.model_dump(), "max_body_bytes": 2048})
    app.dependency_overrides[get_settings] = lambda: small
    try:
        r = client.post("/v1/skills", json=synthetic_skill_body("big", n_demos=4))
        assert r.status_code == 413 and "CADENCE_MAX_BODY_BYTES" in r.json()["detail"]
        # the same body without a Content-Length (chunked): 413 naming the limit, not a 400 from the body parser
        data = json.dumps(synthetic_skill_body("big", n_demos=4)).encode()
        chunks = (data[i : i + 500] for i in range(0, len(data), 500))
        r = client.post("/v1/skills", content=chunks, headers={"content-type": "application/json"})
        assert r.status_code == 413 and "2048 bytes" in r.json()["detail"], r.text
        # a chunked body within the limit is handed on whole
        small_body = json.dumps({"name": "x", "demonstrations": []}).encode()
        r = client.post("/v1/skills", content=iter([small_body[:10], small_body[10:]]),
                        headers={"content-type": "application/json"})
        assert r.status_code == 422 and "demonstrations" in r.text
        assert client.get("/healthz").status_code == 200
    finally:
        app.dependency_overrides.pop(get_settings, None)


def test_api_key_when_configured(client):
    app = client.app
    keyed = Settings(**{**client.app_settings.model_dump(), "api_key": "s3cret-test-key"})
    app.dependency_overrides[get_settings] = lambda: keyed
    try:
        assert client.get("/v1/skills").status_code == 401
        assert client.get("/v1/skills", headers={"X-API-Key": "wrong"}).status_code == 401
        assert client.get("/v1/skills", headers={"X-API-Key": "s3cret-test-key"}).status_code == 200
        assert client.get("/healthz").status_code == 200  # probes stay open
    finally:
        app.dependency_overrides.pop(get_settings, None)


def test_unknown_ids_are_404(client):
    assert client.get("/v1/skills/doesnotexist").status_code == 404
    assert client.get("/v1/jobs/doesnotexist").status_code == 404
    assert client.post("/v1/skills/doesnotexist/trajectories", json={}).status_code == 404
    assert client.get("/v1/skills/doesnotexist/risk").status_code == 404
    assert client.get("/v1/skills/" + "x" * 500).status_code == 404


# ------------------------------------------------------------------------------------------------ trajectories


def test_trajectory_with_new_goal_is_stored(client, skill2d):
    sid = skill2d["skill_id"]
    r = client.post(f"/v1/skills/{sid}/trajectories", json={"goal": [1.05, 0.05], "limits": {"velocity": 5.0}})
    assert r.status_code == 201, r.text
    tr = r.json()
    for key in ("id", "t", "position", "velocity", "acceleration", "std", "phase", "feasible", "reasons"):
        assert key in tr
    T = len(tr["t"])
    assert T > 10 and len(tr["position"]) == T and len(tr["phase"]) == T and len(tr["std"]) == T
    assert tr["feasible"] is True
    assert np.allclose(tr["position"][-1], [1.05, 0.05], atol=0.05)
    assert sorted(set(tr["phase"])) == [0, 1]
    again = client.get(f"/v1/skills/{sid}/trajectories/{tr['id']}").json()
    assert again["position"] == tr["position"]
    assert client.get(f"/v1/skills/{sid}/trajectories/nope").status_code == 404


def test_trajectory_input_checked_against_the_skill(client, skill2d):
    sid = skill2d["skill_id"]
    r = client.post(f"/v1/skills/{sid}/trajectories", json={"goal": [1.0, 2.0, 3.0]})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.goal"
    r = client.post(
        f"/v1/skills/{sid}/trajectories", json={"via_points": [{"phase": 5, "fraction": 0.5, "position": [0.5, 0.5]}]}
    )
    assert r.status_code == 422 and "via_points.0.phase" in r.json()["detail"]
    r = client.post(
        f"/v1/skills/{sid}/trajectories", json={"obstacles": [{"type": "sphere", "center": [0, 0], "radius": 0.1}] * 65}
    )
    assert r.status_code == 422
    r = client.post(f"/v1/skills/{sid}/trajectories", json={"via_points": [{"position": [0.1, 0.1]}]})
    assert r.status_code == 422 and "phase and fraction, or t" in r.json()["detail"]
    r = client.post(f"/v1/skills/{sid}/trajectories", json={"dt": 0.001, "duration_scale": 10})
    assert r.status_code == 422 and "body.dt" in r.json()["detail"]


def test_infeasible_request_is_422_with_reasons(client, skill2d):
    sid = skill2d["skill_id"]
    # the goal sits inside an obstacle: no trajectory can end there without colliding
    req = {"goal": [1.0, 0.0], "obstacles": [{"type": "sphere", "center": [1.0, 0.0], "radius": 0.3}]}
    r = client.post(f"/v1/skills/{sid}/trajectories", json=req)
    assert r.status_code == 422, r.text
    assert r.json()["reasons"] and all(isinstance(x, str) and x for x in r.json()["reasons"])


# ------------------------------------------------------------------------------------------------ risk


def test_risk_envelope_per_sample_and_phase(client, skill2d):
    sid = skill2d["skill_id"]
    env = client.get(f"/v1/skills/{sid}/risk", params={"confidence": 0.9}).json()
    mean, lower, upper, std = (np.asarray(env[k]) for k in ("mean", "lower", "upper", "std"))
    assert mean.shape == lower.shape == upper.shape == std.shape and mean.shape[1] == 2
    assert np.all(lower <= mean + 1e-12) and np.all(mean <= upper + 1e-12)
    assert np.allclose(upper - mean, 1.6448536 * std, atol=1e-6)  # 90 % per axis: z = 1.645
    assert [p["phase"] for p in env["phases"]] == [0, 1]
    assert env["covariance"] is None
    assert env["joint_radius"] > 0  # the skill's calibrated joint ellipsoid radius at the same confidence
    window = client.get(
        f"/v1/skills/{sid}/risk", params={"t_start": 0.5, "t_end": 1.0, "include_covariance": True}
    ).json()
    assert min(window["t"]) >= 0.5 - 1e-9 and max(window["t"]) <= 1.0 + 1e-9
    assert np.asarray(window["covariance"]).shape == (len(window["t"]), 2, 2)
    assert client.get(f"/v1/skills/{sid}/risk", params={"t_start": 2, "t_end": 1}).status_code == 422
    assert client.get(f"/v1/skills/{sid}/risk", params={"confidence": "nan"}).status_code == 422
    assert client.get(f"/v1/skills/{sid}/risk", params={"confidence": 1.0}).status_code == 422


def test_risk_score_of_a_submitted_trajectory(client, skill2d):
    sid = skill2d["skill_id"]
    env = client.get(f"/v1/skills/{sid}/risk").json()
    on_mean = client.post(f"/v1/skills/{sid}/risk", json={"position": env["mean"], "t": env["t"]}).json()
    assert on_mean["max_mahalanobis"] < 1e-3 and on_mean["fraction_outside_envelope"] == 0.0
    assert on_mean["acceptable"] is True
    shifted = (np.asarray(env["mean"]) + [0.0, 0.5]).tolist()
    obstacle = {"type": "sphere", "center": env["mean"][len(env["t"]) // 2], "radius": 0.05}
    off = client.post(f"/v1/skills/{sid}/risk", json={"position": shifted, "t": env["t"]}).json()
    # far from the learned mean is reported, not a violated check: plan() would call it feasible too
    assert off["max_mahalanobis"] > 3 and off["fraction_outside_envelope"] > 0.5 and off["acceptable"]
    hit = client.post(
        f"/v1/skills/{sid}/risk",
        json={"position": env["mean"], "t": env["t"], "obstacles": [obstacle], "limits": {"velocity": 0.01}},
    ).json()
    names = [v["constraint"] for v in hit["violations"]]
    assert any("obstacles[0]" in n for n in names) and any("velocity" in n for n in names)
    assert not hit["acceptable"]
    bad = client.post(f"/v1/skills/{sid}/risk", json={"position": [[0.0, 0.0, 0.0]] * 3})
    assert bad.status_code == 422 and "body.position" in bad.json()["detail"]


# ------------------------------------------------------------------------------------------------ simulations


def test_simulation_of_a_stored_trajectory(client, skill_uav):
    sid = skill_uav["skill_id"]
    env = client.get(f"/v1/skills/{sid}/risk").json()
    goal = (np.asarray(env["mean"][-1]) + [0.2, 0.0, 0.0]).tolist()
    tr = client.post(f"/v1/skills/{sid}/trajectories", json={"goal": goal})
    assert tr.status_code == 201, tr.text
    r = client.post(f"/v1/skills/{sid}/simulations", json={"trajectory_id": tr.json()["id"], "robot": "uav"})
    assert r.status_code == 201, r.text
    rep = r.json()
    for key in (
        "collisions",
        "tracking_rmse",
        "max_deviation",
        "inside_envelope",
        "limit_violations",
        "goal_reached",
        "success",
    ):
        assert key in rep
    assert rep["collisions"] == 0 and rep["tracking_rmse"] < 0.2 and rep["goal_reached"]
    assert client.get(f"/v1/skills/{sid}/simulations/{rep['id']}").json()["success"] == rep["success"]


def test_simulation_from_a_request_and_bad_simulation_input(client, skill_uav, skill2d):
    sid = skill_uav["skill_id"]
    r = client.post(
        f"/v1/skills/{sid}/simulations",
        json={"trajectory_request": {"duration_scale": 1.2}, "disturbances": {"mass_scale": 1.1}},
    )
    assert r.status_code == 201, r.text
    assert r.json()["robot"] == "uav" and r.json()["trajectory_id"]
    both = {"trajectory_id": "abc", "trajectory_request": {}, "robot": "uav"}
    assert client.post(f"/v1/skills/{sid}/simulations", json=both).status_code == 422
    assert client.post(f"/v1/skills/{sid}/simulations", json={"trajectory_id": "abc"}).status_code == 404
    # a trajectory of another skill is not this skill's
    other = client.post(f"/v1/skills/{skill2d['skill_id']}/trajectories", json={}).json()["id"]
    assert client.post(f"/v1/skills/{sid}/simulations", json={"trajectory_id": other}).status_code == 404
    # the 2-D skill has no robot configured
    r = client.post(f"/v1/skills/{skill2d['skill_id']}/simulations", json={"trajectory_id": other})
    assert r.status_code == 422 and "body.robot" in r.json()["detail"]
    # a 2-D skill cannot fly the UAV (x, y, z): 422 before any planning, not a crash in the closed loop
    for body in ({"trajectory_id": other, "robot": "uav"}, {"trajectory_request": {}, "robot": "panda"}):
        r = client.post(f"/v1/skills/{skill2d['skill_id']}/simulations", json=body)
        assert r.status_code == 422 and "at least 3 dimensions" in r.json()["detail"], r.text


def test_timestamps_that_would_resample_to_huge_lengths_are_refused(client):
    body = synthetic_skill_body("irregular", n_demos=3)
    # two demos at 0.05 s and one whose 40 samples span 100 000 s: 2 million samples at the common period
    n = len(body["demonstrations"][2]["positions"])
    body["demonstrations"][2]["timestamps"] = [0.0] + [1e5 * (k + 1) / (n - 1) for k in range(n - 1)]
    r = client.post("/v1/skills", json=body)
    assert r.status_code == 422 and "demonstrations[2] lasts" in r.json()["detail"]


def test_planned_trajectory_body_is_the_stored_json_with_ids():
    from service.api.routes.trajectories import PlannedTrajectory

    full = PlannedTrajectory("abc", "s1", 12.5, '{"t": [0.0, 0.1], "feasible": true}', {})
    assert json.loads(full.response_body()) == {
        "id": "abc",
        "skill_id": "s1",
        "created_at": 12.5,
        "t": [0.0, 0.1],
        "feasible": True,
    }
    assert json.loads(PlannedTrajectory("abc", "s1", 1.0, "{}", {}).response_body()) == {
        "id": "abc",
        "skill_id": "s1",
        "created_at": 1.0,
    }


# ------------------------------------------------------------------------------------------------ caching, storage


def test_ready_skill_cache_keeps_only_ready_records_and_expires():
    from service.api.deps import ReadySkillCache
    from service.store import SkillRecord

    def record(sid, status, has_model=True):
        return SkillRecord(sid, "n", status, None, 0.0, 1.0, {}, 2, 2, None, None, has_model)

    cache = ReadySkillCache(ttl=0.2, max_size=2)
    cache.put(record("q", "queued", False))
    cache.put(record("t", "training", False))
    cache.put(record("f", "failed", False))
    assert len(cache) == 0 and cache.get("q") is None
    cache.put(record("a", "ready"))
    cache.put(record("b", "ready"))
    assert cache.get("a").id == "a"
    cache.put(record("c", "ready"))  # LRU: "b" was the least recently used
    assert cache.get("b") is None and cache.get("a") is not None and cache.get("c") is not None
    cache.invalidate("a")
    assert cache.get("a") is None
    time.sleep(0.25)
    assert cache.get("c") is None and len(cache) == 0


def test_deleted_skill_is_404_for_trajectories_right_after_use(client):
    created = client.post("/v1/skills?wait=true", json=synthetic_skill_body("short-lived", n_demos=3))
    assert created.status_code == 201, created.text
    sid = created.json()["skill_id"]
    first = client.post(f"/v1/skills/{sid}/trajectories", json={"goal": [1.0, 0.0]})
    assert first.status_code == 201, first.text  # the ready record is now cached
    assert client.get(f"/v1/skills/{sid}/trajectories/{first.json()['id']}").status_code == 200
    assert client.delete(f"/v1/skills/{sid}").status_code == 204
    assert client.post(f"/v1/skills/{sid}/trajectories", json={"goal": [1.0, 0.0]}).status_code == 404
    assert client.get(f"/v1/skills/{sid}").status_code == 404
    assert client.get(f"/v1/skills/{sid}/trajectories/{first.json()['id']}").status_code == 404


def test_worker_stores_feasible_plans_and_reports_a_skill_deleted_meanwhile(client):
    """plan_and_store_task in this process: it stores what it plans; a skill deleted meanwhile is 'gone'."""
    from service.compute import plan_and_store_task, raise_task_error
    from service.store import Store, UnknownSkillError

    created = client.post("/v1/skills?wait=true", json=synthetic_skill_body("worker-store", n_demos=3))
    assert created.status_code == 201, created.text
    sid = created.json()["skill_id"]
    store = Store(client.app_settings.database_url)
    try:
        record = store.get_skill(sid)
        ref = {"database_url": store.url, "skill_id": sid, "version": record.updated_at}
        request = {"goal": [1.0, 0.02]}
        out = raise_task_error(plan_and_store_task(ref, request, None))
        assert out["feasible"] and out["id"]
        stored = store.get_trajectory(out["id"])
        assert stored is not None and stored.skill_id == sid and stored.request == request
        assert stored.result == json.loads(out["json"])
        store.delete_skill(sid)  # the skill stays in this process's model cache: planning works, storing cannot
        gone = plan_and_store_task(ref, request, None)
        assert gone["error"] == "gone"
        with pytest.raises(UnknownSkillError):
            raise_task_error(gone)
    finally:
        store.dispose()


def test_a_skill_deleted_while_its_result_was_stored_is_answered_404():
    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    from service.api.errors import install_error_handlers
    from service.store import UnknownSkillError

    app = FastAPI()
    install_error_handlers(app)

    @app.post("/store")
    def store_result() -> None:
        raise UnknownSkillError("skill s1 was deleted before its simulation could be stored")

    r = TestClient(app).post("/store")
    assert r.status_code == 404 and "deleted" in r.json()["detail"]


def test_delete_during_training_stops_the_job_within_one_heartbeat(client):
    body = synthetic_skill_body("deleted-while-training", n_demos=4, seed=5)
    body["config"].update({"n_phases": "auto", "learn_weights": True})  # several seconds of training
    worker = client.app.state.cadence.worker
    sid = client.post("/v1/skills", json=body).json()["skill_id"]
    job_id = client.get(f"/v1/skills/{sid}").json()["job_id"]
    deadline = time.monotonic() + 120
    while job_id not in worker.running() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert job_id in worker.running()
    deleted = time.monotonic()
    assert client.delete(f"/v1/skills/{sid}").status_code == 204
    while job_id in worker.running() and time.monotonic() < deleted + 10:
        time.sleep(0.02)
    stopped_after = time.monotonic() - deleted
    assert job_id not in worker.running()
    assert stopped_after <= client.app_settings.job_heartbeat_s + 1.0, stopped_after
    assert client.get(f"/v1/jobs/{job_id}").status_code == 404
