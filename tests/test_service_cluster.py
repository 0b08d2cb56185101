"""Several processes on one PostgreSQL: two API replicas and two training workers, one worker SIGKILLed mid-training.

Runs only with a real PostgreSQL server (``CADENCE_TEST_POSTGRES_URL``; ``.ci/run`` starts one).  30 skills are
posted round-robin to the two APIs; the first one is slow (CMA-ES weights, automatic N) so that a worker is surely
training it when it is killed, the others are tiny.  The worker that claimed the slow job is SIGKILLed (with its
training children: a machine failing).  Then every skill must end ``ready``, nothing posted may be lost, the attempt
history of every job must show attempts that never overlap (no job trained by two live workers at once), and the
killed worker's job must have been taken over after its lease expired and no later than the survivor's first free
claim after that.
"""

from __future__ import annotations

import os

import httpx
import numpy as np
import pytest
import sqlalchemy as sa
from _waiting import wait_until

from service.server import ServerProcess, WorkerProcess
from service.store import Store, metadata
from tools.loadtest import synthetic_skill_body

POSTGRES_URL = os.environ.get("CADENCE_TEST_POSTGRES_URL")

LEASE_S = 3.0
HEARTBEAT_S = 0.5
N_SKILLS = 30

pytestmark = pytest.mark.skipif(
    not POSTGRES_URL, reason="CADENCE_TEST_POSTGRES_URL not set (.ci/run starts a PostgreSQL server and sets it)"
)


def _bodies() -> list[dict]:
    slow = synthetic_skill_body("slow", n_demos=4, seed=100)
    slow["config"].update({"n_phases": "auto", "learn_weights": True})
    tiny = [synthetic_skill_body(f"tiny-{i}", n_demos=2, seed=i) for i in range(N_SKILLS - 1)]
    return [slow, *tiny]


@pytest.fixture
def database():
    engine = sa.create_engine(POSTGRES_URL)
    metadata.drop_all(engine)
    engine.dispose()
    store = Store(POSTGRES_URL)
    store.init_schema()
    yield store
    metadata.drop_all(store.engine)
    store.dispose()


def test_two_apis_two_workers_one_killed_mid_training(database, tmp_path):
    store = database
    env = {
        "CADENCE_EXECUTOR": "serial",
        "CADENCE_COMPUTE_WORKERS": "1",
        "CADENCE_SERVE_WORKER": "false",
        "CADENCE_JOB_LEASE_S": str(LEASE_S),
        "CADENCE_JOB_HEARTBEAT_S": str(HEARTBEAT_S),
    }
    workers = [WorkerProcess(POSTGRES_URL, env=env, log_path=tmp_path / f"worker{i}.log", slots=1) for i in range(2)]
    apis = [ServerProcess(POSTGRES_URL, env=env, log_path=tmp_path / f"api{i}.log") for i in range(2)]
    try:
        for proc in (*workers, *apis):
            proc.start()
        names = {w.name: w for w in workers}
        assert len(names) == 2 and all(names)
        clients = [httpx.Client(base_url=a.url, timeout=60) for a in apis]
        assert all(c.get("/readyz").json()["training_workers"] is None for c in clients)  # API replicas only
        bodies = _bodies()
        posted: list[tuple[str, dict]] = []
        for i, body in enumerate(bodies):
            r = clients[i % 2].post("/v1/skills", json=body)
            assert r.status_code == 202, r.text
            posted.append((r.json()["skill_id"], body))
        slow_id = posted[0][0]

        # the worker that trains the slow skill is killed a moment into its training
        def slow_running():
            job = store.latest_job(slow_id)
            return job if job.status == "running" and job.progress.get("stage") not in ("starting", "loading") else None

        slow_job = wait_until(slow_running, 120, "the slow skill to train")
        victim = names[slow_job.lease_owner]
        survivor = next(w for w in workers if w is not victim)
        victim.kill()
        killed_at = store.db_now()

        # every skill ends ready, each readable through both APIs
        def all_ready():
            page = clients[0].get("/v1/skills", params={"limit": 100}).json()
            statuses = [s["status"] for s in page["items"]]
            assert "failed" not in statuses, [s for s in page["items"] if s["status"] == "failed"]
            return page if page["total"] == N_SKILLS and statuses.count("ready") == N_SKILLS else None

        wait_until(all_ready, 240, "all skills to be ready")
        assert clients[1].get("/v1/skills", params={"limit": 100}).json()["total"] == N_SKILLS

        # nothing posted was lost
        for skill_id, body in posted:
            demos = store.load_demonstrations(skill_id)
            assert len(demos) == len(body["demonstrations"])
            for got, sent in zip(demos, body["demonstrations"]):
                np.testing.assert_array_equal(got.positions, np.asarray(sent["positions"], dtype=float))

        # the attempt history: one attempt per job except the killed worker's, never two at once
        histories = {}
        for skill_id, _ in posted:
            job = store.latest_job(skill_id)
            history = store.attempts(job.id)
            histories[skill_id] = history
            assert job.status == "done" and job.attempt == len(history) and history[-1].outcome == "done"
            for before, after in zip(history, history[1:]):
                assert before.ended_at is not None and before.ended_at <= after.claimed_at
                assert before.outcome == "lease expired" and before.worker == victim.name
                assert after.claimed_at >= before.heartbeat_at + LEASE_S  # taken over only once the lease expired
            assert all(a.worker in names for a in history)
        taken_over = {sid: h for sid, h in histories.items() if len(h) > 1}
        assert slow_id in taken_over and all(len(h) == 2 for h in taken_over.values())
        first, second = taken_over[slow_id]
        assert second.worker == survivor.name
        expired_at = first.heartbeat_at + LEASE_S
        delay = second.claimed_at - killed_at
        # the survivor's claims after the lease had expired: the taken-over job came first (oldest claimable) ...
        survivor_attempts = [a for h in histories.values() for a in h if a.worker == survivor.name]
        later_claims = sorted(a.claimed_at for a in survivor_attempts if a.claimed_at > expired_at)
        assert later_claims[0] == second.claimed_at
        # ... and it came within lease + heartbeat of the kill when the survivor had a free slot; a slot busy with a
        # tiny job at the moment of expiry adds at most that job's remaining time
        busy = [a for a in survivor_attempts if a.claimed_at <= expired_at < (a.ended_at or 0.0)]
        allowance = LEASE_S + HEARTBEAT_S + sum((a.ended_at or 0.0) - expired_at for a in busy) + 0.5
        print(f"takeover {delay:.2f} s after the kill (lease {LEASE_S} s, heartbeat {HEARTBEAT_S} s, "
              f"{len(busy)} survivor slot(s) busy at expiry)")
        assert delay <= allowance, (delay, allowance)
        total_attempts = sum(len(h) for h in histories.values())
        assert total_attempts == N_SKILLS + len(taken_over)
        for c in clients:
            c.close()
    finally:
        for proc in (*apis, *workers):
            proc.stop()
