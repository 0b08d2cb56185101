"""Crash recovery: SIGKILL the server (and its workers) during training, restart it, the job is taken over once its
lease has expired and finishes; a second replica starting meanwhile re-queues nothing."""

from __future__ import annotations

import time

import httpx

from core.datasets import load_hammer
from service.server import ServerProcess
from service.store import Store

_ENV = {"CADENCE_EXECUTOR": "serial", "CADENCE_COMPUTE_WORKERS": "1"}


def _hammer_body():
    return {
        "name": "hammer",
        "demonstrations": [d.to_dict() for d in load_hammer(orientation="channel")],
        "config": {"n_phases": 3, "learn_weights": True, "seed": 0},
    }


def test_sigkill_during_training_loses_nothing_and_the_job_finishes_after_restart(tmp_path):
    url = f"sqlite:///{tmp_path / 'crash.sqlite'}"
    env = {**_ENV, "CADENCE_JOB_LEASE_S": "3", "CADENCE_JOB_HEARTBEAT_S": "0.5"}
    body = _hammer_body()
    server = ServerProcess(url, env=env, log_path=tmp_path / "server1.log").start()
    try:
        with httpx.Client(base_url=server.url, timeout=60) as client:
            created = client.post("/v1/skills", json=body)
            assert created.status_code == 202, created.text
            sid = created.json()["skill_id"]
            deadline = time.monotonic() + 120
            status = None
            while time.monotonic() < deadline:
                status = client.get(f"/v1/skills/{sid}").json()
                if status["status"] == "training" and status["progress"]["stage"] in ("calibration", "init", "em"):
                    break  # mid-way: the CMA-ES weight calibration or the final EM is running
                assert status["status"] in ("queued", "training"), status
                time.sleep(0.05)
            assert status is not None and status["status"] == "training", status
            if status["progress"]["stage"] == "calibration":
                assert status["progress"]["cma_generation"] is not None
            else:
                assert status["progress"]["em_iteration"] is not None or status["progress"]["stage"] == "init"
    finally:
        server.kill()  # SIGKILL to the server and its worker processes: a crash, no shutdown code runs

    store = Store(url)
    record = store.get_skill(sid)
    assert record.status == "training"  # as the crash left it
    demos = store.load_demonstrations(sid)
    assert len(demos) == len(body["demonstrations"])
    for got, sent in zip(demos, load_hammer(orientation="channel")):
        assert got.positions.shape == sent.positions.shape
        assert (got.positions == sent.positions).all() and (got.timestamps == sent.timestamps).all()
        assert (got.channels["orientation"] == sent.channels["orientation"]).all()
    store.dispose()

    server = ServerProcess(url, env=env, log_path=tmp_path / "server2.log").start()
    try:
        with httpx.Client(base_url=server.url, timeout=60) as client:
            first = client.get(f"/v1/skills/{sid}").json()
            assert first["status"] in ("training", "ready")
            if first["status"] == "training" and first["requeued"] == 1:
                assert "taken over" in first["reason"]
            deadline = time.monotonic() + 240
            skill = first
            while skill["status"] not in ("ready", "failed") and time.monotonic() < deadline:
                time.sleep(0.25)
                skill = client.get(f"/v1/skills/{sid}").json()
            assert skill["status"] == "ready", skill
            assert skill["n_demonstrations"] == len(body["demonstrations"]) and skill["n_phases"] == 3
            assert skill["reason"] is None and skill["progress"]["stage"] == "done"
            job = client.get(f"/v1/jobs/{skill['job_id']}").json()
            assert job["status"] == "done" and job["attempt"] == 2 and job["requeued"] == 1
            assert [a["outcome"] for a in job["attempts"]] == ["lease expired", "done"]
            first_attempt, second_attempt = job["attempts"]
            assert second_attempt["claimed_at"] >= first_attempt["heartbeat_at"] + 3.0  # only once the lease expired
    finally:
        server.stop()


def test_a_replica_starting_while_another_trains_requeues_nothing(tmp_path):
    url = f"sqlite:///{tmp_path / 'replicas.sqlite'}"
    env = {**_ENV, "CADENCE_JOB_LEASE_S": "5", "CADENCE_JOB_HEARTBEAT_S": "0.5"}
    first = ServerProcess(url, env=env, log_path=tmp_path / "first.log").start()
    try:
        with httpx.Client(base_url=first.url, timeout=60) as client:
            sid = client.post("/v1/skills", json=_hammer_body()).json()["skill_id"]
            deadline = time.monotonic() + 120
            while client.get(f"/v1/skills/{sid}").json()["status"] != "training" and time.monotonic() < deadline:
                time.sleep(0.05)
            with ServerProcess(url, env=env, log_path=tmp_path / "second.log") as second:  # a second replica
                with httpx.Client(base_url=second.url, timeout=60) as other:
                    seen = other.get(f"/v1/skills/{sid}").json()
                    assert seen["status"] in ("training", "ready") and seen["requeued"] == 0, seen
                    while seen["status"] not in ("ready", "failed") and time.monotonic() < deadline + 120:
                        time.sleep(0.25)
                        seen = other.get(f"/v1/skills/{sid}").json()
            assert seen["status"] == "ready", seen
            job = client.get(f"/v1/jobs/{seen['job_id']}").json()
            assert job["attempt"] == 1 and job["requeued"] == 0  # trained once, by the first replica's worker
            assert [a["outcome"] for a in job["attempts"]] == ["done"]
    finally:
        first.stop()
