"""Orientations through the HTTP API: validation, byte-identical storage (and the version-2 → 3 upgrade), the skill
trained through the API equal to ``cadence learn``'s, trajectories with a goal orientation."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import sqlalchemy as sa
from _recordings import make_demos
from fastapi.testclient import TestClient
from scipy.spatial.transform import Rotation

from core.demos import Demonstration
from core.skill import Skill
from service.app import create_app
from service.compute import orientation_along, semantic_coordinates
from service.settings import Settings
from service.store import SCHEMA_VERSION, SchemaVersionError, Store
from tools.loadtest import synthetic_skill_body

SEED = 20261217


def _angle_deg(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    return np.degrees((Rotation.from_quat(q1).inv() * Rotation.from_quat(q2)).magnitude())


def _body(n_demos: int = 3, seed: int = 3) -> dict:
    demos = make_demos(n_demos, 60, seed=seed)
    return {
        "name": "reach-and-turn",
        "demonstrations": [
            {
                "positions": d.positions.tolist(),
                "timestamps": (d.t_ns / 1e9).tolist(),
                "orientations": d.quats.tolist(),
                "name": f"demo{i}",
            }
            for i, d in enumerate(demos)
        ],
        "config": {"n_phases": 2, "seed": 0},
    }


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("orient")
    settings = Settings(
        database_url=f"sqlite:///{tmp / 'o.sqlite'}", executor="serial", training_workers=1, compute_workers=1
    )
    with TestClient(create_app(settings)) as c:
        c.tmp = tmp
        yield c


@pytest.fixture(scope="module")
def trained(client):
    body = _body()
    r = client.post("/v1/skills?wait=true", json=body)
    assert r.status_code == 201, r.text
    skill = r.json()
    assert skill["status"] == "ready" and skill["has_orientation"] is True, skill
    model = client.get(f"/v1/skills/{skill['id']}/model")
    assert model.status_code == 200
    return body, skill, model.text


# ------------------------------------------------------------------------------------------------ validation


def _post_bad(client, mutate) -> dict:  # type: ignore[no-untyped-def]
    body = _body(2)
    mutate(body["demonstrations"])
    r = client.post("/v1/skills", json=body)
    assert r.status_code == 422, r.text
    return r.json()


def test_zero_norm_quaternion_is_422_naming_the_demonstration_and_the_sample(client) -> None:  # type: ignore[no-untyped-def]
    def zero(demos):  # type: ignore[no-untyped-def]
        demos[1]["orientations"][7] = [0.0, 0.0, 0.0, 0.0]

    err = _post_bad(client, zero)
    assert err["errors"][0]["field"] == "body.demonstrations.1.orientations"
    assert "orientations[7]" in err["errors"][0]["message"] and "norm 0" in err["errors"][0]["message"]


@pytest.mark.parametrize(
    ("mutate", "field_suffix", "words"),
    [
        (lambda d: d[0]["orientations"].__setitem__(4, [0.0, None, 0.0, 1.0]), "0.orientations", "orientations[4]"),
        (lambda d: d[0]["orientations"].__setitem__(2, [0.0, 0.0, 1.0]), "0.orientations.2", "at least 4"),
        (lambda d: d[1]["orientations"].pop(), "1.orientations", "59 orientations for 60 position rows"),
        (lambda d: d[1].pop("orientations"), "", "every demonstration carries orientations or none"),
    ],
)
def test_malformed_orientations_are_422_with_what_to_change(client, mutate, field_suffix, words) -> None:  # type: ignore[no-untyped-def]
    err = _post_bad(client, mutate)
    fields = [e["field"] for e in err["errors"]]
    assert any(f.startswith("body") and f.endswith(field_suffix) for f in fields), fields
    assert words in err["detail"], err["detail"]


def test_non_finite_orientation_is_refused(client) -> None:  # type: ignore[no-untyped-def]
    text = re.sub(r'"orientations": \[\[[-0-9.e]+', '"orientations": [[NaN', json.dumps(_body(2)), count=1)
    assert "[[NaN," in text
    r = client.post("/v1/skills", content=text, headers={"content-type": "application/json"})
    assert r.status_code == 422
    r = client.post("/v1/skills", json=_body(2) | {"demonstrations": [
        {**d, "orientations": [["inf", 0, 0, 1]] + d["orientations"][1:]} for d in _body(2)["demonstrations"]]})
    assert r.status_code == 422 and "NaN and infinity are not accepted" in r.text


def test_a_gap_row_of_nulls_is_accepted_and_stored_as_nan(client) -> None:  # type: ignore[no-untyped-def]
    body = _body(2)
    body["demonstrations"][0]["orientations"][10] = [None, None, None, None]
    r = client.post("/v1/skills", json=body)
    assert r.status_code == 202, r.text
    store = client.app.state.cadence.store
    demos = store.load_demonstrations(r.json()["skill_id"])
    assert np.isnan(demos[0].orientations[10]).all() and not np.isnan(np.delete(demos[0].orientations, 10, 0)).any()
    assert client.delete(f"/v1/skills/{r.json()['skill_id']}").status_code == 204


# ------------------------------------------------------------------------------------------------ storage


def test_store_keeps_orientations_byte_identical(tmp_path) -> None:
    rng = np.random.default_rng(SEED)
    raw = rng.normal(size=(40, 4)) * rng.uniform(0.2, 3.0, size=(40, 1))  # not unit: normalised on construction
    raw[5] = np.nan
    demo = Demonstration(rng.normal(size=(40, 3)), dt=0.05, orientations=raw, name="q")
    plain = Demonstration(rng.normal(size=(40, 3)), dt=0.05, name="plain")
    store = Store(f"sqlite:///{tmp_path / 's.sqlite'}")
    store.init_schema()
    sid, _ = store.create_skill("q", {}, [demo, demo])
    back = store.load_demonstrations(sid)
    for d in back:
        assert d.orientations.dtype == np.float64 and d.orientations.tobytes() == demo.orientations.tobytes()
        assert d.positions.tobytes() == demo.positions.tobytes()
    sid2, _ = store.create_skill("plain", {}, [plain, plain])
    assert all(d.orientations is None for d in store.load_demonstrations(sid2))


def test_a_version_2_database_is_upgraded_in_place_and_keeps_its_demonstrations(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'v2.sqlite'}"
    store = Store(url)
    store.init_schema()
    sid, _ = store.create_skill("old", {}, [Demonstration(np.arange(12.0).reshape(6, 2), dt=0.1)] * 2)
    with store.engine.begin() as conn:  # what a version-2 service left: no orientations column, version 2
        conn.execute(sa.text("ALTER TABLE demonstrations DROP COLUMN orientations"))
        conn.execute(sa.text("UPDATE cadence_meta SET value = '2' WHERE key = 'schema_version'"))
    store.dispose()
    upgraded = Store(url)
    upgraded.init_schema()
    assert upgraded.schema_version() == SCHEMA_VERSION == 3
    old = upgraded.load_demonstrations(sid)
    assert [d.orientations for d in old] == [None, None]
    np.testing.assert_array_equal(old[0].positions, np.arange(12.0).reshape(6, 2))
    q = Rotation.from_rotvec(np.outer(np.linspace(0, 1, 6), [0, 0, 1])).as_quat()
    sid2, _ = upgraded.create_skill("new", {}, [Demonstration(np.zeros((6, 2)), dt=0.1, orientations=q)] * 2)
    assert upgraded.load_demonstrations(sid2)[1].orientations.tobytes() == q.tobytes()
    Store(url).init_schema()  # a second start finds version 3: nothing to do
    with upgraded.engine.begin() as conn:
        conn.execute(sa.text("UPDATE cadence_meta SET value = '1' WHERE key = 'schema_version'"))
    with pytest.raises(SchemaVersionError, match="version 1"):
        Store(url).init_schema()  # version 1 has no migration: still refused


# ------------------------------------------------------------------------------------------------ training


def test_skill_trained_through_the_api_equals_cadence_learn(client, trained, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from service.cli import main

    body, skill, model_json = trained
    path = tmp_path / "demos.json"
    path.write_text(json.dumps({"demonstrations": body["demonstrations"]}))
    out = tmp_path / "skill.json"
    assert main(["learn", str(path), "--out", str(out), "--n-phases", "2", "--executor", "serial", "--quiet"]) == 0
    assert out.read_text() == model_json
    learned = Skill.from_json(model_json)
    assert learned.has_orientation and learned.n_dims == 3
    # and the stored demonstrations are the posted ones, bit for bit
    posted = [
        Demonstration(d["positions"], timestamps=d["timestamps"], orientations=d["orientations"], name=d["name"])
        for d in body["demonstrations"]
    ]
    stored = client.app.state.cadence.store.load_demonstrations(skill["id"])
    for a, b in zip(posted, stored):
        assert a.orientations.tobytes() == b.orientations.tobytes() and a.timestamps.tobytes() == b.timestamps.tobytes()


def test_model_of_a_skill_not_ready_is_409(tmp_path) -> None:
    settings = Settings(
        database_url=f"sqlite:///{tmp_path / 'r.sqlite'}", executor="serial", compute_workers=1, serve_worker=False
    )
    with TestClient(create_app(settings)) as c:  # an API replica: nothing trains the skill
        sid = c.post("/v1/skills", json=_body(2)).json()["skill_id"]
        model = c.get(f"/v1/skills/{sid}/model")
        assert model.status_code == 409 and "is queued" in model.json()["detail"]
        assert c.get("/v1/skills/0123/model").status_code == 404


# ------------------------------------------------------------------------------------------------ trajectories


def _in_process_plan(model_json: str, request: dict):  # type: ignore[no-untyped-def]
    from planning import plan
    from service.compute import build_plan_request

    return plan(Skill.from_json(model_json), build_plan_request(request, None))


@pytest.mark.parametrize("duration_scale", [1.0, 1.5])
def test_trajectory_to_a_goal_orientation_equals_the_in_process_plan(client, trained, duration_scale) -> None:  # type: ignore[no-untyped-def]
    _, skill, model_json = trained
    learned = Skill.from_json(model_json)
    goal_q = Rotation.from_rotvec([0.05, -0.1, 1.1]).as_quat() * -2.0  # another sign and norm: the same rotation
    request = {"goal_orientation": goal_q.tolist(), "duration_scale": duration_scale}
    r = client.post(f"/v1/skills/{skill['id']}/trajectories", json=request)
    assert r.status_code == 201, r.text
    tr = r.json()
    local = _in_process_plan(model_json, request)
    assert local.feasible and local.orientations is not None
    np.testing.assert_array_equal(tr["t"], local.t)
    np.testing.assert_array_equal(tr["orientations"], local.orientations)
    np.testing.assert_array_equal(tr["angular_velocity"], local.angular_velocity)
    q = np.asarray(tr["orientations"])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert _angle_deg(q[-1], goal_q) < 0.5
    # the learned sigma along the plan is the skill's own on its time grid (the plan keeps the reference's grid)
    gen = learned.generate(goal_orientation=goal_q, duration_scale=duration_scale)
    np.testing.assert_allclose(tr["t"], gen.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr["angular_std_deg"], gen.angular_std_deg, rtol=0, atol=1e-12)
    stored = client.get(f"/v1/skills/{skill['id']}/trajectories/{tr['id']}").json()
    assert stored["orientations"] == tr["orientations"]


def test_without_a_goal_orientation_the_trajectory_carries_the_planned_orientation(client, trained) -> None:  # type: ignore[no-untyped-def]
    _, skill, model_json = trained
    tr = client.post(f"/v1/skills/{skill['id']}/trajectories", json={}).json()
    local = _in_process_plan(model_json, {})
    np.testing.assert_array_equal(tr["orientations"], local.orientations)


def test_orientation_limits_reach_the_planner(client, trained) -> None:  # type: ignore[no-untyped-def]
    _, skill, _ = trained
    url = f"/v1/skills/{skill['id']}/trajectories"
    assert client.post(url, json={"orientation_limits": {"velocity": 50.0}}).status_code == 201
    r = client.post(url, json={"orientation_limits": {"velocity": 1e-3}})
    assert r.status_code == 422 and r.json()["reasons"], r.text
    assert "orientation_limits" in " ".join(r.json()["reasons"])
    r = client.post(url, json={"orientation_limits": {"velocity": [1.0, 2.0]}})
    assert r.status_code == 422 and r.json()["errors"][0]["field"].startswith("body.orientation_limits.velocity")


def test_goal_orientation_errors(client, trained) -> None:  # type: ignore[no-untyped-def]
    _, skill, _ = trained
    url = f"/v1/skills/{skill['id']}/trajectories"
    r = client.post(url, json={"goal_orientation": [0.0, 0.0, 0.0, 0.0]})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.goal_orientation"
    assert "norm 0" in r.json()["detail"]
    r = client.post(url, json={"goal_orientation": [0.0, 0.0, 1.0]})
    assert r.status_code == 422 and r.json()["errors"][0]["field"].startswith("body.goal_orientation")
    plain = client.post("/v1/skills?wait=true", json=synthetic_skill_body("plain2d")).json()
    assert plain["status"] == "ready" and plain["has_orientation"] is False
    r = client.post(f"/v1/skills/{plain['id']}/trajectories", json={"goal_orientation": [0, 0, 0, 1]})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.goal_orientation"
    assert "without orientations" in r.json()["detail"]
    r = client.post(f"/v1/skills/{plain['id']}/trajectories", json={"orientation_limits": {"velocity": 1.0}})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.orientation_limits"
    r = client.post(f"/v1/skills/{plain['id']}/trajectories", json={})
    assert r.status_code == 201 and r.json().get("orientations") is None


# ------------------------------------------------------------------------------------------------ retimed plans


class _Timeline:
    """Just what semantic_coordinates reads of a skill."""

    def __init__(self, durations: list[float], dt: float) -> None:
        self.phase_durations = np.asarray(durations)
        self.dt = dt


def test_semantic_coordinates_of_a_retimed_plan_hand_worked() -> None:
    skill = _Timeline([1.0, 2.0], 0.5)
    # the plan's grid is not the reference's (0, 0.5, ..., 3): phase 0 lasts 2 s, phase 1 lasts 4 s
    t = np.arange(7.0)
    phase = np.array([0, 0, 1, 1, 1, 1, 1])
    k, s, durations = semantic_coordinates(skill, t, phase)
    np.testing.assert_array_equal(k, [0, 0, 1, 1, 1, 1, 1])
    np.testing.assert_allclose(s, [0.0, 0.5, 0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(durations, [2.0, 4.0])
    # the reference grid itself comes back exactly as core.alignment.time_grid makes it
    from core.alignment import time_grid

    grid = time_grid(np.array([1.0, 2.0]) * 1.5, 0.5)
    k, s, durations = semantic_coordinates(skill, grid[0], grid[1], duration_scale=1.5)
    np.testing.assert_array_equal(k, grid[1])
    np.testing.assert_array_equal(s, grid[2])
    np.testing.assert_array_equal(durations, [1.5, 3.0])


def test_orientation_along_a_retimed_plan_reaches_the_goal_and_its_rate_is_the_derivative(trained) -> None:  # type: ignore[no-untyped-def]
    _, _, model_json = trained
    learned = Skill.from_json(model_json)
    gen = learned.generate()
    # a plan slowed down non-uniformly: phase 0 at 1.3x, the last phase at 2x, on a finer grid
    stretch = np.array([1.3, 2.0])
    new_offsets = np.concatenate([[0.0], np.cumsum(learned.phase_durations * stretch)])
    t = np.linspace(0.0, new_offsets[-1], 801)
    phase = np.clip(np.searchsorted(new_offsets, t, side="right") - 1, 0, 1)
    goal_q = Rotation.from_rotvec([0.0, 0.1, 0.9]).as_quat()
    out = orientation_along(learned, {"t": t, "phase": phase}, {"goal_orientation": goal_q.tolist()})
    q = np.asarray(out["orientations"])
    w = np.asarray(out["angular_velocity"])
    assert q.shape == (801, 4) and w.shape == (801, 3)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert _angle_deg(q[-1], goal_q) < 0.5
    # world-frame angular velocity = the rotation vector of q[i+1] q[i]^-1 per second (central, inside phases)
    rot = Rotation.from_quat(q)
    fd = (rot[2:] * rot[:-2].inv()).as_rotvec() / (t[2:] - t[:-2])[:, None]
    inside = np.abs(t[1:-1, None] - new_offsets[None, 1:-1]).min(axis=1) > 0.02
    np.testing.assert_allclose(fd[inside], w[1:-1][inside], atol=2e-3 * max(1.0, np.abs(w).max()))
    # a uniformly slowed plan (every sample at twice its reference time) has the reference's orientations at
    # the same samples, and half its angular velocity
    slow = orientation_along(learned, {"t": 2.0 * gen.t, "phase": gen.phase}, {})
    np.testing.assert_allclose(slow["orientations"], gen.orientations, rtol=0, atol=1e-9)
    np.testing.assert_allclose(slow["angular_velocity"], 0.5 * gen.angular_velocity, rtol=0, atol=1e-9)
    assert math.isfinite(float(np.asarray(out["angular_std_deg"]).max()))


def test_a_simulation_plans_its_trajectory_request_for_the_robot_that_executes_it(client, trained) -> None:  # type: ignore[no-untyped-def]
    _, skill, model_json = trained
    request = {"goal_orientation": Rotation.from_rotvec([0.0, 0.0, 0.6]).as_quat().tolist()}
    r = client.post(f"/v1/skills/{skill['id']}/simulations", json={"trajectory_request": request, "robot": "panda"})
    local = _in_process_plan(model_json, {**request, "robot": "panda"})
    if local.feasible:
        assert r.status_code == 201, r.text
        assert r.json()["robot"] == "panda" and r.json()["orientation_rmse_deg"] is not None
    else:  # the Panda plan of this request is infeasible: the same reasons as POST /trajectories, nothing run
        assert r.status_code == 422 and r.json()["reasons"] == local.reasons
