"""service.jobs and service.worker: progress recording, fenced attempts, failure isolation, leases and heartbeats."""

from __future__ import annotations

import os
import time
from types import SimpleNamespace

import numpy as np
import pytest
from _waiting import wait_until

from core.demos import Demonstration
from service.jobs import ProgressRecorder, _Abandoned, ping_worker, run_training_job, skill_summary
from service.store import Store
from service.worker import Worker


def _demos(n=3, T=40, d=2, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        s = np.linspace(0, 1, T)[:, None]
        out.append(Demonstration(np.hstack([s] * d) + rng.normal(0, 0.01, (T, d)), dt=0.05, name=f"d{i}"))
    return out


@pytest.fixture
def store(tmp_path):
    s = Store(f"sqlite:///{tmp_path / 'jobs.sqlite'}")
    s.init_schema()
    yield s
    s.dispose()


def test_progress_recorder_maps_stages_and_throttles():
    writes = []
    rec = ProgressRecorder(lambda state: writes.append(state) or True, min_interval=3600.0)
    rec("em", iteration=1, log_likelihood=-10.0)
    rec("em", iteration=2, log_likelihood=-9.0)  # same stage, inside the interval: not written
    rec("calibration", generation=4, best=0.5)
    assert [w["stage"] for w in writes] == ["em", "calibration"]
    assert writes[0]["em_iteration"] == 1 and writes[0]["log_likelihood"] == -10.0
    assert rec.state["em_iteration"] == 2  # kept in memory, written with the next write
    assert writes[1]["cma_generation"] == 4 and writes[1]["em_iteration"] == 2
    rec2 = ProgressRecorder(lambda state: writes.append(state) or True, min_interval=0.0)
    rec2("cma", iteration=7)
    assert writes[-1]["cma_generation"] == 7


def test_progress_recorder_abandons_when_superseded_or_orphaned():
    rec = ProgressRecorder(lambda state: False)
    with pytest.raises(_Abandoned):
        rec("em", iteration=1)
    orphan = ProgressRecorder(lambda state: True, parent_pid=os.getppid() + 1_000_000)
    with pytest.raises(_Abandoned, match="exited"):
        orphan("em")
    alive = ProgressRecorder(lambda state: True, parent_pid=os.getppid())
    alive("em")  # the real parent: no exception


def test_skill_summary_from_a_skill_like_object():
    skill = SimpleNamespace(
        n_phases=2,
        n_dims=3,
        dt=0.1,
        primitive="promp",
        durations=[{"family": "gamma", "params": [2.0, 1.0], "mean_s": 1.5, "std_s": 0.2}] * 2,
        boundaries=[np.array([12]), np.array([15])],
        weights=np.array([0.4, 0.3, 0.2, 0.1]),
    )
    selection = {"n_values": [2, 3], "ae": [0.1, np.nan], "bic": [1.0, 2.0], "j": [0.5, 1.0], "best": 2}
    out = skill_summary(skill, _demos(n=2), selection)
    assert out["n_phases"] == 2 and out["boundaries"][1] == {
        "demonstration": 1,
        "name": "d1",
        "samples": [15],
        "seconds": [1.5],
    }
    assert out["weights"] == {"velocity": 0.4, "acceleration": 0.3, "curvature": 0.2, "dcr": 0.1}
    assert out["selection"]["ae"] == [0.1, None]  # NaN is not JSON
    assert out["durations"][0]["phase"] == 0 and out["durations"][1]["mean_s"] == 1.5


def test_a_failing_job_stores_its_reason_and_leaves_others_alone(store):
    # 5 samples pass Demonstration() but are shorter than the smoothing window: learn_skill must refuse them.
    bad_demos = [Demonstration(np.zeros((5, 2)) + i, dt=0.1, name=f"short{i}") for i in range(2)]
    bad_skill, bad_job = store.create_skill("bad", {"n_phases": 2, "learn_weights": False}, bad_demos)
    other_skill, other_job = store.create_skill("other", {"n_phases": 2}, _demos())
    claim = store.claim_next_job("w", lease_s=60.0)
    assert claim.job_id == bad_job
    assert run_training_job(store.url, bad_job, claim.attempt, "serial") == "failed"
    record = store.get_skill(bad_skill)
    assert record.status == "failed" and record.status_reason
    assert "internal error" not in record.status_reason  # a CadenceError with a message, not a crash
    assert store.get_job(bad_job).error == record.status_reason
    assert store.get_skill(other_skill).status == "queued"  # untouched
    assert store.get_job(other_job).status == "queued"


def test_a_job_that_is_not_this_attempts_is_skipped(store):
    _, job_id = store.create_skill("s", {}, _demos())
    assert run_training_job(store.url, job_id, 1, "serial") == "skipped"  # queued: nobody claimed attempt 1
    claim = store.claim_next_job("w", lease_s=60.0)
    assert run_training_job(store.url, job_id, claim.attempt + 1, "serial") == "skipped"  # not the claimed attempt
    assert run_training_job(store.url, "no-such-job", 1, "serial") == "skipped"


def _slow_body():
    """A job that trains for several seconds (CMA-ES weights, automatic N) on the synthetic load-test skill."""
    from core.demos import demonstrations_from_dict
    from tools.loadtest import synthetic_skill_body

    body = synthetic_skill_body("slow", n_demos=4)
    return demonstrations_from_dict(body), {"n_phases": "auto", "learn_weights": True, "seed": 0}


def test_worker_trains_a_queued_job_and_records_its_attempt(store):
    skill_id, job_id = store.create_skill("s", {"n_phases": 2, "learn_weights": False}, _demos())
    worker = Worker(store, slots=1, executor_spec="serial", lease_s=5.0, heartbeat_s=0.5, name="w-test").start()
    try:
        worker.wake()
        wait_until(lambda: store.get_job(job_id).status == "done", 120, "the job to finish")
        assert store.get_skill(skill_id).status == "ready"
        history = store.attempts(job_id)
        assert [(a.attempt, a.worker, a.outcome) for a in history] == [(1, "w-test", "done")]
        assert worker.alive(timeout=30)
    finally:
        worker.stop()
    assert not worker.alive(timeout=1)


def test_delete_stops_a_running_job_within_one_heartbeat(store):
    demos, config = _slow_body()
    skill_id, job_id = store.create_skill("victim", config, demos)
    heartbeat = 0.5
    worker = Worker(store, slots=1, executor_spec="serial", lease_s=10.0, heartbeat_s=heartbeat).start()
    try:
        worker.wake()
        pid = wait_until(lambda: worker.running().get(job_id), 120, "the job to start training")
        wait_until(lambda: store.get_job(job_id).progress.get("stage") not in ("starting", "loading"), 60, "training")
        deleted_at = time.monotonic()
        assert store.delete_skill(skill_id)
        wait_until(lambda: not worker.running(), heartbeat + 5.0, "the worker to drop the job")
        stopped_after = time.monotonic() - deleted_at
        assert stopped_after <= heartbeat + 1.0, stopped_after  # one heartbeat, plus the terminate itself
        # Two correct ways to stop: the worker's heartbeat finds the lease gone and terminates the child, or the
        # child's own (throttled, 0.25 s) progress write is refused first and it returns "abandoned", staying on
        # as the slot's idle child.  Either way nothing trains on: no orphan, and a live child answers at once.
        if _pid_alive(pid):
            slot = worker._slots[0]
            assert slot.pid() == pid, "the old training child outlived its slot"
            assert slot.pool.submit(ping_worker).result(timeout=5) == pid  # idle, not still training
        assert store.count_rows("jobs") == 0 and store.count_rows("job_attempts") == 0
        # the slot (new child or the same idle one) goes on with the next job
        next_skill, next_job = store.create_skill("next", {"n_phases": 2, "learn_weights": False}, _demos())
        worker.wake()
        wait_until(lambda: store.get_job(next_job).status == "done", 120, "the next job")
    finally:
        worker.stop()


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie still answers kill(0): look at its state
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_stopped_worker_releases_its_job_and_another_finishes_it(store):
    demos, config = _slow_body()
    skill_id, job_id = store.create_skill("handover", config, demos)
    first = Worker(store, slots=1, executor_spec="serial", lease_s=30.0, heartbeat_s=0.5, name="first").start()
    try:
        first.wake()
        wait_until(lambda: first.running().get(job_id), 120, "the first worker to train")
    finally:
        first.stop(release=True)
    job = store.get_job(job_id)
    assert job.status == "queued" and job.requeued == 1  # at once, not after the 30 s lease
    second = Worker(store, slots=1, executor_spec="serial", lease_s=30.0, heartbeat_s=0.5, name="second").start()
    try:
        second.wake()
        wait_until(lambda: store.get_job(job_id).status == "done", 180, "the second worker to finish")
    finally:
        second.stop()
    assert [(a.worker, a.outcome) for a in store.attempts(job_id)] == [("first", "released"), ("second", "done")]
    assert store.get_skill(skill_id).status == "ready"


def test_cadence_worker_process_trains_and_releases_its_job_on_sigterm(store, tmp_path):
    """The `cadence worker` command: claims from the database, renews, and on SIGTERM puts its job back at once."""
    from service.server import WorkerProcess

    env = {"CADENCE_EXECUTOR": "serial", "CADENCE_JOB_LEASE_S": "30", "CADENCE_JOB_HEARTBEAT_S": "0.5"}
    demos, config = _slow_body()
    quick_skill, quick_job = store.create_skill("quick", {"n_phases": 2, "learn_weights": False}, _demos())
    slow_skill, slow_job = store.create_skill("slow", config, demos)
    proc = WorkerProcess(store.url, env=env, log_path=tmp_path / "worker.log").start()
    try:
        wait_until(lambda: store.get_job(quick_job).status == "done", 120, "the quick job")
        running = wait_until(
            lambda: store.get_job(slow_job).status == "running" and store.get_job(slow_job), 60, "slow"
        )
        assert running.lease_owner == proc.name and store.attempts(quick_job)[0].worker == proc.name
        first_expiry = running.lease_expires_at
        wait_until(lambda: store.get_job(slow_job).lease_expires_at > first_expiry, 10, "a heartbeat")
    finally:
        code = proc.stop()
    assert code == 0
    job = store.get_job(slow_job)
    assert job.status == "queued" and job.requeued == 1 and store.attempts(slow_job)[0].outcome == "released"
    assert "stopped" in (tmp_path / "worker.log").read_text()


def test_a_training_child_that_dies_fails_only_its_job_and_the_slot_recovers(store):
    import signal

    demos, config = _slow_body()
    victim_skill, victim_job = store.create_skill("victim", config, demos)
    # the job queued behind it is a quick one (it is refused before any EM): it shows that the new child runs jobs
    short = [Demonstration(np.linspace(0, 1, 9)[:, None] * [1.0, 0.5] + i, dt=0.1) for i in range(2)]
    next_skill, next_job = store.create_skill("next", {"n_phases": 12, "learn_weights": False}, short)
    worker = Worker(store, slots=1, executor_spec="serial", lease_s=10.0, heartbeat_s=0.5).start()
    try:
        worker.wake()
        pid = wait_until(lambda: worker.running().get(victim_job), 120, "the victim to train")
        os.kill(pid, signal.SIGKILL)  # an out-of-memory kill, say
        wait_until(lambda: store.get_job(next_job).status in ("done", "failed"), 180, "the next job")
        victim = store.get_skill(victim_skill)
        assert victim.status == "failed" and "worker process died" in victim.status_reason
        assert store.get_job(next_job).attempt == 1  # it ran once, in the new child
        assert "fewer than the 12 phases" in store.get_skill(next_skill).status_reason
    finally:
        worker.stop()


def test_train_passes_refine_onsets_to_the_segmentation():
    """config["refine_onsets"] (the API's SkillConfig field) reaches core.segmentation.segment."""
    from benchmarks.domains import manip
    from core.segmentation import segment
    from service.jobs import train

    data = manip(n_subjects=2, demos_per_subject=2, rate=50, seed=2)  # moves with pauses: the refinement acts
    demos, n = list(data.demos), data.n_phases
    config = {"n_phases": n, "learn_weights": False, "seed": 0}
    plain, _ = train(demos, config, executor=None, progress=None)
    refined, summary = train(demos, {**config, "refine_onsets": True}, executor=None, progress=None)
    expected = segment(demos, n, learn_weights=False, random_state=0, refine_onsets=True)
    for got, want in zip(refined.boundaries, expected.boundaries):
        np.testing.assert_array_equal(got, want)
    assert summary["n_phases"] == n
    assert any(not np.array_equal(a, b) for a, b in zip(plain.boundaries, refined.boundaries))
