"""service.jobs: progress recording, ownership of jobs by attempt, failure isolation, the worker pool."""

from __future__ import annotations

import os
import time
from types import SimpleNamespace

import numpy as np
import pytest

from core.demos import Demonstration
from service.jobs import JobManager, ProgressRecorder, _Abandoned, run_training_job, skill_summary
from service.store import Store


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
    assert run_training_job(store.url, bad_job, "serial") == "failed"
    record = store.get_skill(bad_skill)
    assert record.status == "failed" and record.status_reason
    assert "internal error" not in record.status_reason  # a CadenceError with a message, not a crash
    assert store.get_job(bad_job).error == record.status_reason
    assert store.get_skill(other_skill).status == "queued"  # untouched
    assert store.get_job(other_job).status == "queued"


def test_a_job_that_is_not_queued_is_skipped(store):
    _, job_id = store.create_skill("s", {}, _demos())
    store.claim_job(job_id)
    assert run_training_job(store.url, job_id, "serial") == "skipped"
    assert run_training_job(store.url, "no-such-job", "serial") == "skipped"


def test_job_manager_pool_answers_and_shuts_down(store):
    manager = JobManager(store, workers=1, executor_spec="serial")
    try:
        assert manager.alive(timeout=60)
        # a job id that does not exist is skipped by the worker, through the real process pool
        future = manager.submit("0" * 32)
        assert future.result(timeout=60) == "skipped"
        deadline = time.monotonic() + 10
        while manager._futures and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not manager._futures
    finally:
        manager.shutdown()
    assert not manager.alive(timeout=1)
    with pytest.raises(RuntimeError):
        manager.submit("x")


def test_a_worker_that_dies_fails_only_its_job_and_the_pool_recovers(store):
    import signal

    from core.demos import demonstrations_from_dict
    from service.loadtest import synthetic_skill_body

    demos = demonstrations_from_dict(synthetic_skill_body("victim", n_demos=3))
    victim_skill, victim_job = store.create_skill("victim", {"n_phases": "auto", "learn_weights": True}, demos)
    # the job queued behind it is a quick one (it is refused before any EM): it shows that the rebuilt pool runs jobs
    short = [Demonstration(np.linspace(0, 1, 9)[:, None] * [1.0, 0.5] + i, dt=0.1) for i in range(2)]
    next_skill, next_job = store.create_skill("next", {"n_phases": 12, "learn_weights": False}, short)
    manager = JobManager(store, workers=1, executor_spec="serial")
    try:
        manager.submit(victim_job)
        manager.submit(next_job)  # queued behind the victim in the same pool
        deadline = time.monotonic() + 120
        while store.get_job(victim_job).status != "running" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert store.get_job(victim_job).status == "running"
        pids = [p.pid for p in manager._pool._processes.values()]
        assert len(pids) == 1
        os.kill(pids[0], signal.SIGKILL)  # an out-of-memory kill, say
        deadline = time.monotonic() + 180
        while store.get_job(next_job).status not in ("done", "failed") and time.monotonic() < deadline:
            time.sleep(0.1)
        victim = store.get_skill(victim_skill)
        assert victim.status == "failed" and "worker process died" in victim.status_reason
        assert store.get_job(next_job).attempt == 1  # it ran once, in the new pool
        assert "fewer than the 12 phases" in store.get_skill(next_skill).status_reason
    finally:
        manager.shutdown()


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
