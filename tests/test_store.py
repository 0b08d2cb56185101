"""service.store on SQLite, and on a real PostgreSQL server when CADENCE_TEST_POSTGRES_URL is set (.ci/run sets it)."""

from __future__ import annotations

import hashlib
import io
import os
import time

import numpy as np
import pytest
import sqlalchemy as sa

from core.demos import Demonstration
from service.store import (
    SCHEMA_VERSION,
    IdempotencyConflict,
    SchemaVersionError,
    Store,
    StoreError,
    UnknownSkillError,
    decode_array,
    encode_array,
    metadata,
    parse_token,
    token_digest,
)

POSTGRES_URL = os.environ.get("CADENCE_TEST_POSTGRES_URL")


@pytest.fixture(params=["sqlite", "postgresql"])
def store(request, tmp_path):
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path / 'store.sqlite'}"
    else:
        if not POSTGRES_URL:
            pytest.skip("CADENCE_TEST_POSTGRES_URL not set (.ci/run starts a PostgreSQL server and sets it)")
        url = POSTGRES_URL
        engine = sa.create_engine(url)
        metadata.drop_all(engine)
        engine.dispose()
    s = Store(url)
    s.init_schema()
    yield s
    if request.param == "postgresql":
        metadata.drop_all(s.engine)
    s.dispose()


def _demos():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(30, 3))
    a[5] = np.nan  # a gap marked by NaN survives storage
    b = rng.normal(size=(25, 3))
    ts = np.cumsum(rng.uniform(0.05, 0.15, size=25))
    return [
        Demonstration(a, dt=0.1, channels={"force": rng.normal(size=(30, 2))}, name="first"),
        Demonstration(b, timestamps=ts, name="second"),
    ]


def test_array_format_is_plain_npy_without_pickle():
    arr = np.arange(12.0).reshape(4, 3)
    data = encode_array(arr)
    assert data[:6] == b"\x93NUMPY"
    np.testing.assert_array_equal(np.load(io.BytesIO(data), allow_pickle=False), arr)
    np.testing.assert_array_equal(decode_array(data), arr)
    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError):
        decode_array(buf.getvalue())


def test_demonstrations_round_trip_exactly(store):
    demos = _demos()
    skill_id, job_id = store.create_skill("reach", {"n_phases": "auto", "seed": 1}, demos)
    back = store.load_demonstrations(skill_id)
    assert [d.name for d in back] == ["first", "second"]
    np.testing.assert_array_equal(back[0].positions, demos[0].positions)  # NaN in the same place
    assert back[0].dt == 0.1 and back[0].timestamps is None
    np.testing.assert_array_equal(back[0].channels["force"], demos[0].channels["force"])
    np.testing.assert_array_equal(back[1].timestamps, demos[1].timestamps)
    assert back[1].dt is None and back[1].channels == {}
    record = store.get_skill(skill_id)
    assert record.status == "queued" and record.n_demonstrations == 2 and record.n_dims == 3
    assert record.config == {"n_phases": "auto", "seed": 1}
    job = store.get_job(job_id)
    assert job.status == "queued" and job.attempt == 0 and job.skill_id == skill_id


def test_schema_version_is_recorded_and_checked(store):
    assert store.schema_version() == SCHEMA_VERSION
    store.init_schema()  # idempotent
    with store.engine.begin() as conn:
        conn.execute(sa.text("UPDATE cadence_meta SET value = '999' WHERE key = 'schema_version'"))
    with pytest.raises(SchemaVersionError, match="999"):
        Store(store.url).init_schema()


def test_attempts_guard_against_stale_workers(store):
    skill_id, job_id = store.create_skill("s", {}, _demos())
    claim = store.claim_next_job("w1", lease_s=30.0)
    assert (claim.job_id, claim.attempt, claim.skill_id, claim.taken_over) == (job_id, 1, skill_id, False)
    assert store.get_skill(skill_id).status == "training"
    assert store.claim_next_job("w2", lease_s=30.0) is None  # running under a live lease: nobody else gets it
    assert store.update_progress(job_id, 1, {"stage": "em", "em_iteration": 3})
    assert store.get_job(job_id).progress["em_iteration"] == 3
    # w1 stops renewing: once the lease has expired, w2 takes the job over as attempt 2
    _expire(store, job_id)
    claim2 = store.claim_next_job("w2", lease_s=30.0)
    assert (claim2.job_id, claim2.attempt, claim2.taken_over) == (job_id, 2, True)
    assert "taken over by w2" in store.get_skill(skill_id).status_reason
    # the old worker's writes are refused, and so is its heartbeat: it must stop
    assert not store.renew_lease(job_id, 1, "w1", 30.0)
    assert not store.update_progress(job_id, 1, {"stage": "stale"})
    assert not store.finish_job(job_id, 1, "{}", {"n_phases": 9}, {"stage": "done"})
    assert not store.fail_job(job_id, 1, "stale failure")
    assert store.renew_lease(job_id, 2, "w2", 30.0)
    assert not store.renew_lease(job_id, 2, "w1", 30.0)  # the attempt number alone is not enough: the holder too
    assert store.finish_job(job_id, 2, '{"k": 1}', {"n_phases": 3}, {"stage": "done"})
    record = store.get_skill(skill_id)
    assert record.status == "ready" and record.summary == {"n_phases": 3} and record.has_model
    assert record.skill_json is None and store.get_skill(skill_id, include_model=True).skill_json == '{"k": 1}'
    assert record.status_reason is None
    job = store.get_job(job_id)
    assert job.status == "done" and job.requeued == 1 and job.finished_at is not None
    history = store.attempts(job_id)
    assert [(a.attempt, a.worker, a.outcome) for a in history] == [(1, "w1", "lease expired"), (2, "w2", "done")]
    assert history[0].ended_at <= history[1].claimed_at  # the two attempts never overlap
    assert store.claim_next_job("w3", lease_s=30.0) is None  # nothing left


def _expire(store, job_id):
    """Move a job's lease into the past (as if its holder had stopped renewing long ago)."""
    from service.store.schema import jobs_table

    with store.engine.begin() as conn:
        conn.execute(sa.update(jobs_table).where(jobs_table.c.id == job_id).values(lease_expires_at=0.0))


def test_leases_expire_in_the_database_clock(store):
    _, job_id = store.create_skill("s", {}, _demos())
    before = store.db_now()
    claim = store.claim_next_job("w1", lease_s=0.3)
    job = store.get_job(job_id)
    assert before <= job.started_at <= job.lease_expires_at - 0.3 + 1e-3
    assert store.claim_next_job("w2", lease_s=5.0) is None
    deadline = time.monotonic() + 10
    taken = None
    while taken is None and time.monotonic() < deadline:
        taken = store.claim_next_job("w2", lease_s=5.0)
        time.sleep(0.02)
    assert taken is not None and taken.attempt == claim.attempt + 1
    assert store.attempts(job_id)[1].claimed_at >= job.lease_expires_at  # never before the lease had expired


def test_claims_are_oldest_first_and_exclusive(store):
    jobs = [store.create_skill(f"s{i}", {}, _demos())[1] for i in range(4)]
    claims = [store.claim_next_job(f"w{i % 2}", lease_s=30.0) for i in range(5)]
    assert [c.job_id for c in claims[:4]] == jobs and claims[4] is None
    assert len({c.job_id for c in claims[:4]}) == 4


def test_concurrent_claimers_never_share_a_job(store):
    """Eight threads race to claim 40 jobs: each job is claimed exactly once (SKIP LOCKED / SQLite's writer lock)."""
    import threading

    ids = {store.create_skill(f"s{i}", {}, _demos()[:1] * 2)[1] for i in range(40)}
    got: list[tuple[str, str]] = []
    lock = threading.Lock()

    def claimer(name):
        while True:
            claim = store.claim_next_job(name, lease_s=60.0)
            if claim is None:
                return
            with lock:
                got.append((claim.job_id, name))

    threads = [threading.Thread(target=claimer, args=(f"w{i}",)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(j for j, _ in got) == sorted(ids)
    assert all(store.get_job(j).attempt == 1 for j in ids)


def test_release_puts_the_job_back_at_once(store):
    skill_id, job_id = store.create_skill("s", {}, _demos())
    claim = store.claim_next_job("w1", lease_s=30.0)
    assert not store.release_job(job_id, claim.attempt, "w2")  # only the holder can release
    assert store.release_job(job_id, claim.attempt, "w1")
    assert store.get_job(job_id).status == "queued" and store.get_job(job_id).requeued == 1
    assert "re-queued" in store.get_skill(skill_id).status_reason
    again = store.claim_next_job("w2", lease_s=30.0)
    assert again.attempt == 2 and not again.taken_over
    assert [a.outcome for a in store.attempts(job_id)] == ["released", None]


def test_failure_reason_reaches_the_skill(store):
    skill_id, job_id = store.create_skill("s", {}, _demos())
    attempt = store.claim_next_job("w", lease_s=30.0).attempt
    assert store.fail_job(job_id, attempt, "demonstration 2 is too short")
    assert store.get_skill(skill_id).status == "failed"
    assert store.get_skill(skill_id).status_reason == "demonstration 2 is too short"
    assert store.get_job(job_id).error == "demonstration 2 is too short"
    assert not store.fail_job(job_id, attempt, "again")  # already final
    assert store.attempts(job_id)[0].outcome == "failed"


def test_idempotent_create_makes_one_skill(store):
    a = store.create_skill_idempotent("s", {}, _demos(), owner="k1", key="abc", body_sha256="h1")
    b = store.create_skill_idempotent("s", {}, _demos(), owner="k1", key="abc", body_sha256="h1")
    assert a[:2] == b[:2] and (a[2], b[2]) == (False, True)
    other = store.create_skill_idempotent("s", {}, _demos(), owner="k2", key="abc", body_sha256="h1")
    assert other[0] != a[0]  # keys are per owner
    with pytest.raises(IdempotencyConflict):
        store.create_skill_idempotent("s", {}, _demos(), owner="k1", key="abc", body_sha256="h2")
    assert store.count_rows("skills") == 2
    assert store.delete_skill(a[0])  # the key goes with its skill
    assert store.create_skill_idempotent("s", {}, _demos(), owner="k1", key="abc", body_sha256="h2")[2] is False


def test_api_keys_are_stored_hashed_and_revocable(store):
    assert not store.has_api_keys()
    record, token = store.create_api_key("team-a")
    assert parse_token(token) == record.id and store.has_api_keys()
    stored = store.get_api_key(record.id)
    assert stored.secret_sha256 == token_digest(token) == hashlib.sha256(token.encode()).hexdigest()
    with store.engine.connect() as conn:  # the token itself is nowhere in the table
        rows = [tuple(str(v) for v in r) for r in conn.execute(sa.text("SELECT * FROM api_keys")).all()]
    assert rows and not any(token in v or token.split("_")[-1] in v for r in rows for v in r)
    assert store.revoke_api_key(record.id) and not store.revoke_api_key(record.id)
    assert store.get_api_key(record.id).revoked and store.has_api_keys()
    assert [k.id for k in store.list_api_keys()] == [record.id]
    with pytest.raises(ValueError):
        store.create_api_key("  ")


def test_paging_results_and_delete(store):
    ids = [store.create_skill(f"s{i}", {}, _demos())[0] for i in range(5)]
    store.create_skill("someone else's", {}, _demos(), owner="k2")
    page, total, cursor = store.list_skills(limit=2)
    assert total == 5 and [r.id for r in page] == ids[::-1][:2] and cursor == (page[-1].created_at, page[-1].id)
    store.create_skill("newer", {}, _demos())  # created between pages: neither repeats nor shifts the next page
    rest, _, end = store.list_skills(after=cursor, limit=10)
    assert [r.id for r in rest] == ids[::-1][2:] and end is None
    assert store.list_skills(owner="k2")[1] == 1
    traj_id, created = store.save_trajectory(ids[0], {"goal": [1, 2, 3]}, {"t": [0.0, 0.1], "feasible": True})
    text_id, _ = store.save_trajectory(ids[0], {}, '{"t": [0.0], "feasible": false}')
    assert created > 0 and store.get_trajectory(text_id).result == {"t": [0.0], "feasible": False}
    sim_id = store.save_simulation(ids[0], traj_id, {"robot": "uav"}, {"success": True})
    assert store.get_trajectory(traj_id).result["feasible"] is True
    assert store.get_simulation(sim_id).trajectory_id == traj_id
    assert store.delete_skill(ids[0])
    assert not store.delete_skill(ids[0])
    assert store.get_skill(ids[0]) is None and store.get_trajectory(traj_id) is None
    assert store.get_simulation(sim_id) is None and store.load_demonstrations(ids[0]) == []
    assert store.count_rows("skills") == 6 and store.count_rows("demonstrations") == 12


def test_results_of_a_deleted_skill_are_refused_not_orphaned(store):
    """Both result tables go through one insert that turns the foreign-key violation into UnknownSkillError."""
    skill_id = store.create_skill("gone", {}, _demos())[0]
    traj_id, _ = store.save_trajectory(skill_id, {}, {"t": [0.0]})
    assert store.delete_skill(skill_id)
    with pytest.raises(UnknownSkillError, match="trajectory"):
        store.save_trajectory(skill_id, {}, {"t": [0.0]})
    with pytest.raises(UnknownSkillError, match="simulation"):
        store.save_simulation(skill_id, None, {"robot": "uav"}, {"success": True})
    assert store.count_rows("trajectories") == 0 and store.count_rows("simulations") == 0
    assert store.get_trajectory(traj_id) is None


def test_unusable_url_is_a_store_error(tmp_path):
    with pytest.raises(StoreError):
        Store("notadb://x")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises((StoreError, OSError)):
        Store(f"sqlite:///{blocker}/sub/db.sqlite").init_schema()


def test_several_processes_may_create_the_schema_at_once(store):
    """Four stores (own engines, like four processes) starting together on a fresh database all come up."""
    import threading

    metadata.drop_all(store.engine)
    errors: list[BaseException] = []
    barrier = threading.Barrier(4)

    def start():
        s = Store(store.url)
        try:
            barrier.wait()
            s.init_schema()
        except BaseException as exc:  # collected and reported below
            errors.append(exc)
        finally:
            s.dispose()

    threads = [threading.Thread(target=start) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == [] and store.schema_version() == SCHEMA_VERSION
    assert store.count_rows("cadence_meta") == 1
