"""API keys per team: created/revoked/listed with ``cadence keys``, stored hashed, each owning what it creates.

A skill made with key A is answered 404 for key B on every route that names it (and its jobs, trajectories and
simulations); a revoked key gets 401; the token never appears in a log or in the database; ``CADENCE_API_KEY``
stays the one-key shortcut.  Also the ``Idempotency-Key`` of ``POST /v1/skills``.
"""

from __future__ import annotations

import json
import logging

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.cli import EXIT_BAD_INPUT, EXIT_OK, main
from service.settings import Settings
from service.store import Store
from tools.loadtest import synthetic_skill_body


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("keys")
    url = f"sqlite:///{tmp / 'keys.sqlite'}"
    settings = Settings(
        database_url=url,
        executor="serial",
        training_workers=1,
        compute_workers=1,
        key_cache_s=0.0,  # every request reads the key: a revocation counts at once
        api_key="one-key-shortcut",
    )
    app = create_app(settings)
    with TestClient(app) as client:
        yield client, url, tmp


def _cli(url, monkeypatch, capsys, *args):
    monkeypatch.setenv("CADENCE_DATABASE_URL", url)
    code = main(["keys", *args, "--json"])
    out = capsys.readouterr().out
    return code, (json.loads(out) if out.strip() else None)


def test_keys_own_their_skills_on_every_route(env, monkeypatch, capsys, caplog):
    client, url, tmp = env
    caplog.set_level(logging.DEBUG)
    code, a = _cli(url, monkeypatch, capsys, "create", "team-a")
    assert code == EXIT_OK and a["token"].startswith("cad_" + a["id"])
    _, b = _cli(url, monkeypatch, capsys, "create", "team-b")
    A, B = {"X-API-Key": a["token"]}, {"X-API-Key": b["token"]}

    assert client.get("/v1/skills").status_code == 401
    assert client.get("/v1/skills", headers={"X-API-Key": "cad_000000000000_" + "x" * 43}).status_code == 401
    assert client.get("/healthz").status_code == 200  # probes stay open

    created = client.post("/v1/skills?wait=true", json=synthetic_skill_body("a-skill"), headers=A)
    assert created.status_code == 201, created.text
    skill = created.json()
    sid, job_id = skill["skill_id"], skill["job_id"]
    traj = client.post(f"/v1/skills/{sid}/trajectories", json={"goal": [1.0, 0.05]}, headers=A)
    assert traj.status_code == 201, traj.text
    tid = traj.json()["id"]
    sim_id = Store(url).save_simulation(sid, tid, {"robot": "uav"}, {"success": True})

    routes = [
        ("GET", f"/v1/skills/{sid}", None),
        ("GET", f"/v1/jobs/{job_id}", None),
        ("POST", f"/v1/skills/{sid}/trajectories", {"goal": [1.0, 0.05]}),
        ("GET", f"/v1/skills/{sid}/trajectories/{tid}", None),
        ("GET", f"/v1/skills/{sid}/risk", None),
        ("POST", f"/v1/skills/{sid}/risk", {"position": [[0.0, 0.0], [1.0, 0.0]], "t": [0.0, 1.0]}),
        ("POST", f"/v1/skills/{sid}/simulations", {"trajectory_id": tid, "robot": "uav"}),
        ("GET", f"/v1/skills/{sid}/simulations/{sim_id}", None),
        ("GET", f"/v1/skills/{sid}/view", None),
        ("DELETE", f"/v1/skills/{sid}", None),
    ]
    for method, path, body in routes:
        r = client.request(method, path, json=body, headers=B)
        assert r.status_code == 404, (method, path, r.status_code, r.text)
        assert sid not in r.text or "no skill" in r.text  # nothing of A's skill leaks
    for method, path, body in routes[:2] + routes[3:5] + routes[7:9]:  # the reads work for the owner
        assert client.request(method, path, json=body, headers=A).status_code == 200, path
    assert client.get("/v1/skills", headers=B).json()["total"] == 0

    assert [s["skill_id"] for s in client.get("/v1/skills", headers=A).json()["items"]] == [sid]
    # the one-key shortcut is the anonymous owner: it sees neither team's skills
    assert client.get("/v1/skills", headers={"X-API-Key": "one-key-shortcut"}).json()["total"] == 0

    code, _ = _cli(url, monkeypatch, capsys, "revoke", b["id"])
    assert code == EXIT_OK
    r = client.get("/v1/skills", headers=B)
    assert r.status_code == 401 and "revoked" in r.json()["detail"]
    assert _cli(url, monkeypatch, capsys, "revoke", b["id"])[0] == EXIT_BAD_INPUT  # already revoked
    code, listed = _cli(url, monkeypatch, capsys, "list")
    assert code == EXIT_OK and [(k["id"], k["revoked_at"] is not None) for k in listed] == [(a["id"], False),
                                                                                           (b["id"], True)]
    assert all("token" not in k and "secret_sha256" not in k for k in listed)
    assert client.delete(f"/v1/skills/{sid}", headers=A).status_code == 204

    # neither token is in any log record or anywhere in the database file
    for token in (a["token"], b["token"]):
        assert token not in caplog.text
        secret = token.split("_", 2)[2]  # cad_<id>_<secret>; the secret itself may contain "_"
        assert len(secret) >= 40
        for path in tmp.glob("keys.sqlite*"):
            assert secret.encode() not in path.read_bytes()


def test_same_idempotency_key_twice_creates_one_skill(env):
    client, _, _ = env
    headers = {"X-API-Key": "one-key-shortcut", "Idempotency-Key": "retry-42"}
    body = synthetic_skill_body("once", n_demos=2)
    first = client.post("/v1/skills", json=body, headers=headers)
    again = client.post("/v1/skills", json=body, headers=headers)
    assert first.status_code == again.status_code == 202
    assert first.json()["skill_id"] == again.json()["skill_id"] and first.json()["job_id"] == again.json()["job_id"]
    assert again.headers["Idempotent-Replayed"] == "true" and "Idempotent-Replayed" not in first.headers
    names = [s["name"] for s in client.get("/v1/skills", headers=headers).json()["items"]]
    assert names.count("once") == 1
    other = client.post("/v1/skills", json={**body, "name": "changed"}, headers=headers)
    assert other.status_code == 422 and "Idempotency-Key" in other.json()["detail"]
    fresh = client.post("/v1/skills", json=body, headers={**headers, "Idempotency-Key": "retry-43"})
    assert fresh.status_code == 202 and fresh.json()["skill_id"] != first.json()["skill_id"]


def test_keys_cli_refuses_an_empty_name(env, monkeypatch, capsys):
    _, url, _ = env
    assert _cli(url, monkeypatch, capsys, "create", "  ")[0] == EXIT_BAD_INPUT


def test_signed_viewer_links_open_one_skill_until_the_key_is_revoked(env, monkeypatch, capsys):
    client, url, _ = env
    _, c = _cli(url, monkeypatch, capsys, "create", "team-c")
    C = {"X-API-Key": c["token"]}
    sid = client.post("/v1/skills?wait=true", json=synthetic_skill_body("c-skill", n_demos=2), headers=C).json()["id"]
    link = client.get(f"/v1/skills/{sid}", headers=C).json()["view_url"]
    assert "?token=" in link and c["token"] not in link and c["token"].split("_", 2)[2] not in link
    page = client.get(link)  # a browser: no X-API-Key
    assert page.status_code == 200 and "cadence-data" in page.text
    token = link.split("?token=")[1]
    assert client.get(f"/v1/skills/{sid}", params={"token": token}).status_code == 401  # it opens the viewer only
    assert client.get(f"/v1/skills/{sid}/view", params={"token": token[:-1] + "x"}).status_code == 401
    assert client.get(f"/v1/skills/{'0' * 32}/view", params={"token": token}).status_code == 401  # this skill only
    assert _cli(url, monkeypatch, capsys, "revoke", c["id"])[0] == EXIT_OK
    assert client.get(link).status_code == 401  # the links of a revoked key stop working


def test_viewer_link_tokens_expire_and_bind_skill_and_owner():
    from service.api.viewlinks import sign_view, verify_view

    secret = bytes(range(32))
    token = sign_view(secret, "skill-1", "abc123", 60.0, now=1000.0)
    assert verify_view(secret, "skill-1", token, now=1059.0) == "abc123"
    assert verify_view(secret, "skill-1", token, now=1061.0) is None  # expired
    assert verify_view(secret, "skill-2", token, now=1000.0) is None  # another skill
    assert verify_view(bytes(32), "skill-1", token, now=1000.0) is None  # another database's secret
    forged = token.replace("abc123", "zzz999")
    assert verify_view(secret, "skill-1", forged, now=1000.0) is None  # another owner
    anonymous = sign_view(secret, "skill-1", "", 60.0, now=1000.0)
    assert anonymous.startswith("-.") and verify_view(secret, "skill-1", anonymous, now=1000.0) == ""
    assert verify_view(secret, "skill-1", "garbage", now=1000.0) is None


def test_worker_command_refuses_bad_lease_settings(monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("CADENCE_DATABASE_URL", f"sqlite:///{tmp_path / 'w.sqlite'}")
    monkeypatch.setenv("CADENCE_JOB_LEASE_S", "2")
    monkeypatch.setenv("CADENCE_JOB_HEARTBEAT_S", "5")
    assert main(["worker"]) == EXIT_BAD_INPUT
    assert "CADENCE_JOB_HEARTBEAT_S" in capsys.readouterr().err


def test_keys_list_in_text(env, monkeypatch, capsys):
    _, url, _ = env
    _cli(url, monkeypatch, capsys, "create", "team-text")
    monkeypatch.setenv("CADENCE_DATABASE_URL", url)
    assert main(["keys", "list"]) == EXIT_OK
    out = capsys.readouterr().out
    assert "team-text" in out and "active" in out and "cad_" not in out  # ids and names, never tokens
