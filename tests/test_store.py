"""service.store on SQLite, and on a real PostgreSQL server when CADENCE_TEST_POSTGRES_URL is set (.ci/run sets it)."""

from __future__ import annotations

import io
import os

import numpy as np
import pytest
import sqlalchemy as sa

from core.demos import Demonstration
from service.store import (
    SCHEMA_VERSION,
    SchemaVersionError,
    Store,
    StoreError,
    UnknownSkillError,
    decode_array,
    encode_array,
    metadata,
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
    attempt, claimed_skill = store.claim_job(job_id)
    assert attempt == 1 and claimed_skill == skill_id
    assert store.get_skill(skill_id).status == "training"
    assert store.claim_job(job_id) is None  # already running
    assert store.update_progress(job_id, attempt, {"stage": "em", "em_iteration": 3})
    assert store.get_job(job_id).progress["em_iteration"] == 3
    # the server restarts: the job is re-queued and claimed again by a new worker
    assert store.requeue_interrupted() == [job_id]
    assert store.get_skill(skill_id).status_reason.startswith("training was interrupted")
    attempt2, _ = store.claim_job(job_id)
    assert attempt2 == 2
    # the old worker's writes are refused
    assert not store.update_progress(job_id, attempt, {"stage": "stale"})
    assert not store.finish_job(job_id, attempt, "{}", {"n_phases": 9}, {"stage": "done"})
    assert store.finish_job(job_id, attempt2, '{"k": 1}', {"n_phases": 3}, {"stage": "done"})
    record = store.get_skill(skill_id)
    assert record.status == "ready" and record.summary == {"n_phases": 3} and record.has_model
    assert record.skill_json is None and store.get_skill(skill_id, include_model=True).skill_json == '{"k": 1}'
    assert record.status_reason is None
    job = store.get_job(job_id)
    assert job.status == "done" and job.requeued == 1 and job.finished_at is not None
    assert store.requeue_interrupted() == []  # nothing left to re-queue


def test_requeue_is_idempotent(store):
    _, job_id = store.create_skill("s", {}, _demos())
    store.claim_job(job_id)
    assert store.requeue_interrupted() == [job_id]
    assert store.requeue_interrupted() == [job_id]  # still queued: submitted again, claimed once
    assert store.get_job(job_id).requeued == 1
    assert store.claim_job(job_id)[0] == 2
    assert store.claim_job(job_id) is None


def test_failure_reason_reaches_the_skill(store):
    skill_id, job_id = store.create_skill("s", {}, _demos())
    attempt, _ = store.claim_job(job_id)
    assert store.fail_job(job_id, attempt, "demonstration 2 is too short")
    assert store.get_skill(skill_id).status == "failed"
    assert store.get_skill(skill_id).status_reason == "demonstration 2 is too short"
    assert store.get_job(job_id).error == "demonstration 2 is too short"
    assert not store.fail_job(job_id, attempt, "again")  # already final


def test_paging_results_and_delete(store):
    ids = [store.create_skill(f"s{i}", {}, _demos())[0] for i in range(5)]
    page, total = store.list_skills(offset=0, limit=2)
    assert total == 5 and len(page) == 2
    rest, _ = store.list_skills(offset=2, limit=10)
    assert len(rest) == 3
    assert {r.id for r in page + rest} == set(ids)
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
    assert store.count_rows("skills") == 4 and store.count_rows("demonstrations") == 8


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
