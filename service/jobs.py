"""Training jobs: run ``core.skill.learn_skill`` outside the request, in worker processes.

The request handler stores the demonstrations and a queued job (one transaction, :meth:`Store.create_skill`) and
only then hands the job id to the :class:`JobManager`, which submits :func:`run_training_job` to a
``ProcessPoolExecutor`` with the *spawn* start method.  The worker opens its own database connection, claims the job
(attempt + 1), loads the demonstrations from the database, trains, and writes progress and the result to the job
and skill rows; every write is conditioned on the claimed attempt, so a stale worker cannot overwrite a newer run.

- Heavy inner work (the N sweep, the CMA-ES population) goes through the ``core.parallel`` executor named by
  ``CADENCE_EXECUTOR`` (``local`` process pool, ``serial``, ``dask://…``, ``ray://…``; see :mod:`service.executors`).
- A job that raises is marked failed with the error text, which becomes the skill's failure reason; other jobs go
  on.  A worker process that dies (segfault, OOM kill) breaks the pool: the manager marks the job that was running
  as failed, builds a new pool and resubmits the jobs still queued.
- On start-up, jobs left queued or running by a previous process are re-queued (:meth:`Store.requeue_interrupted`).
- A worker whose parent (the server) has died stops at its next progress report without writing anything.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, TimeoutError
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np

from core.errors import CadenceError
from service.jsonable import to_jsonable
from service.store import Store

__all__ = ["JobManager", "run_training_job", "train", "skill_summary", "ping_worker", "ProgressRecorder"]

log = logging.getLogger(__name__)

_STORES: dict[str, Store] = {}


def _worker_store(url: str) -> Store:
    """One Store (engine) per database URL per worker process."""
    store = _STORES.get(url)
    if store is None:
        store = _STORES[url] = Store(url)
    return store


def ping_worker() -> int:
    """Trivial task proving a worker process answers; returns its pid."""
    return os.getpid()


class _Abandoned(Exception):
    """The job is no longer this worker's (server died, job re-queued elsewhere, or skill deleted)."""


class ProgressRecorder:
    """The ``progress(stage, **info)`` callback handed to ``learn_skill``; writes to the job record.

    Writes are throttled to one per ``min_interval`` seconds unless the stage changes.  Raises
    :class:`_Abandoned` when the parent process has gone or the job no longer belongs to this attempt.
    """

    def __init__(
        self,
        write: Callable[[dict[str, Any]], bool],
        *,
        parent_pid: int | None = None,
        min_interval: float = 0.25,
    ) -> None:
        self._write = write
        self._parent_pid = parent_pid
        self._min_interval = min_interval
        self._last_write = 0.0
        self.state: dict[str, Any] = {"stage": "starting", "em_iteration": None, "cma_generation": None}

    def __call__(self, stage: str, **info: Any) -> None:
        if self._parent_pid is not None and os.getppid() != self._parent_pid:
            raise _Abandoned("the server process that queued this job has exited")
        changed = stage != self.state.get("stage")
        self.state["stage"] = str(stage)
        lowered = str(stage).lower()
        iteration = info.get("iteration", info.get("iter"))
        if "em" in lowered.split("_") or lowered.startswith("em") or "hsmm" in lowered:
            if iteration is not None:
                self.state["em_iteration"] = int(iteration)
        if "cma" in lowered or "calibrat" in lowered or "weights" in lowered:
            generation = info.get("generation", iteration)
            if generation is not None:
                self.state["cma_generation"] = int(generation)
        for key in ("restart", "n_states", "done", "total", "log_likelihood", "best_j", "kind", "n_phases"):
            if key in info and np.isscalar(info[key]):
                self.state[key] = to_jsonable(info[key])
        now = time.monotonic()
        if changed or now - self._last_write >= self._min_interval:
            self._last_write = now
            self.state["updated_at"] = time.time()
            if not self._write(dict(self.state)):
                raise _Abandoned("the job was re-queued or its skill deleted")


def skill_summary(skill: Any, demonstrations: Sequence[Any], selection: Any = None) -> dict[str, Any]:
    """What ``GET /v1/skills/{id}`` shows of a trained skill: N*, durations, boundaries, weights, selection.

    ``selection`` is the segmentation's ``SelectionResult`` (the N-curves) when N was chosen automatically.
    """
    from core.features import FEATURE_NAMES

    dt = float(skill.dt)
    durations = []
    for k, d in enumerate(skill.durations):
        entry = to_jsonable(d) if not isinstance(d, Mapping) else to_jsonable(dict(d))
        durations.append({**entry, "phase": k})
    boundaries = []
    for i, b in enumerate(skill.boundaries):
        samples = [int(x) for x in np.asarray(b).reshape(-1)]
        name = getattr(demonstrations[i], "name", f"demonstrations[{i}]") if i < len(demonstrations) else str(i)
        boundaries.append({"demonstration": i, "name": name, "samples": samples, "seconds": [s * dt for s in samples]})
    weights = [float(w) for w in np.asarray(skill.weights).reshape(-1)]
    curves = None
    if selection is not None:
        fields = ("n_values", "ae", "bic", "ae_norm", "bic_norm", "j", "best")
        curves = {
            f: to_jsonable(selection.get(f) if isinstance(selection, Mapping) else getattr(selection, f, None))
            for f in fields
        }
    return {
        "n_phases": int(skill.n_phases),
        "n_dims": int(skill.n_dims),
        "dt": dt,
        "primitive": str(getattr(skill, "primitive", "")),
        "durations": durations,
        "boundaries": boundaries,
        "weights": dict(zip(FEATURE_NAMES, weights)),
        "selection": curves,
    }


def train(
    demos: Sequence[Any], config: Mapping[str, Any], *, executor: Any, progress: Callable[..., Any] | None
) -> tuple[Any, dict[str, Any]]:
    """Segment, then learn the skill on that segmentation; returns ``(skill, summary)``.

    ``config`` holds ``n_phases``, ``primitive``, ``learn_weights``, ``refine_onsets`` and ``seed`` (the API's
    SkillConfig).
    """
    from core.segmentation import segment
    from core.skill import learn_skill

    n_phases = config.get("n_phases", "auto")
    learn_weights = bool(config.get("learn_weights", True))
    seed = int(config.get("seed", 0))
    seg = segment(
        demos,
        n_phases,
        learn_weights=learn_weights,
        random_state=seed,
        executor=executor,
        progress=progress,
        refine_onsets=bool(config.get("refine_onsets", False)),
    )
    skill = learn_skill(
        demos,
        n_phases=seg.n_phases,
        primitive=config.get("primitive", "promp"),
        learn_weights=learn_weights,
        random_state=seed,
        executor=executor,
        progress=progress,
        segmentation=seg,
    )
    return skill, skill_summary(skill, demos, getattr(seg, "selection", None))


def run_training_job(database_url: str, job_id: str, executor_spec: str, parent_pid: int | None = None) -> str:
    """Worker-process entry point: train the skill of ``job_id``.  Returns the job's final status.

    Never raises for a failure of the job itself: the error is stored on the job and the skill.
    """
    store = _worker_store(database_url)
    claimed = store.claim_job(job_id)
    if claimed is None:
        return "skipped"
    attempt, skill_id = claimed
    record = store.get_skill(skill_id)
    if record is None:
        return "skipped"
    recorder = ProgressRecorder(lambda state: store.update_progress(job_id, attempt, state), parent_pid=parent_pid)
    executor = None
    try:
        from service.executors import make_executor

        demos = store.load_demonstrations(skill_id)
        executor = make_executor(executor_spec)
        recorder("loading", n_demonstrations=len(demos))
        skill, summary = train(demos, record.config, executor=executor, progress=recorder)
        recorder.state["stage"] = "done"
        recorder.state["updated_at"] = time.time()
        ok = store.finish_job(job_id, attempt, skill.to_json(), summary, recorder.state)
        return "done" if ok else "skipped"
    except _Abandoned as exc:
        log.info("job %s abandoned: %s", job_id, exc)
        return "abandoned"
    except CadenceError as exc:
        store.fail_job(job_id, attempt, str(exc))
        return "failed"
    except Exception as exc:  # a bug or a numerical failure: stored as the reason, never lost
        log.error("job %s failed:\n%s", job_id, traceback.format_exc())
        store.fail_job(job_id, attempt, f"internal error while training: {type(exc).__name__}: {exc}")
        return "failed"
    finally:
        if executor is not None and hasattr(executor, "shutdown"):
            try:
                executor.shutdown()
            except Exception:  # the job's result is already stored
                log.warning("could not shut the executor down cleanly", exc_info=True)


def _spawn_pool(workers: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def terminate_pool(pool: ProcessPoolExecutor) -> None:
    """Shut a pool down now: cancel what is pending and terminate the worker processes.

    ``ProcessPoolExecutor.shutdown`` cannot interrupt a running task, and a training run can take minutes; an
    interrupted job is simply re-queued at the next start-up, so terminating is safe.
    """
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        if proc.is_alive():
            proc.terminate()
    for proc in processes:
        proc.join(timeout=5)


class JobManager:
    """Owns the training worker pool; built in the app's lifespan and shut down with it."""

    def __init__(self, store: Store, *, workers: int = 1, executor_spec: str = "local") -> None:
        self.store = store
        self.workers = workers
        self.executor_spec = executor_spec
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = _spawn_pool(workers)
        self._futures: dict[str, Future[str]] = {}
        self._closed = False

    def start(self) -> list[str]:
        """Re-queue and submit the jobs interrupted by a previous stop; returns their ids."""
        job_ids = self.store.requeue_interrupted()
        for job_id in job_ids:
            self.submit(job_id)
        if job_ids:
            log.info("re-queued %d interrupted training job(s)", len(job_ids))
        return job_ids

    def warm_up(self) -> None:
        """Start the worker processes now (in the background) rather than on the first job."""
        with self._lock:
            pool = self._pool
        if pool is not None and not self._closed:
            for _ in range(self.workers):
                pool.submit(ping_worker)

    def submit(self, job_id: str) -> Future[str]:
        args = (run_training_job, self.store.url, job_id, self.executor_spec, os.getpid())
        with self._lock:
            if self._closed or self._pool is None:
                raise RuntimeError("the job manager is shut down")
            try:
                future = self._pool.submit(*args)
            except BrokenProcessPool:  # a worker died earlier: the job is stored, so rebuild and submit again
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = _spawn_pool(self.workers)
                future = self._pool.submit(*args)
            pool = self._pool
            self._futures[job_id] = future
        future.add_done_callback(lambda f, job_id=job_id, pool=pool: self._done(job_id, f, pool))
        return future

    def wait(self, job_id: str, timeout: float) -> str | None:
        """Wait for a submitted job; its final status, or None on timeout."""
        future = self._futures.get(job_id)
        if future is None:
            return None
        try:
            return future.result(timeout=timeout)
        except TimeoutError:
            return None
        except BrokenProcessPool:
            return "failed"

    def _done(self, job_id: str, future: Future[str], pool: ProcessPoolExecutor) -> None:
        with self._lock:
            if self._futures.get(job_id) is future:
                del self._futures[job_id]
        if future.cancelled() or self._closed:
            return  # a job interrupted by shutdown stays "running" and is re-queued at the next start
        exc = future.exception()
        if exc is None:
            return
        if isinstance(exc, BrokenProcessPool):
            self._recover(job_id, pool)
        else:  # the worker catches everything; this is an unpicklable result or similar
            log.error("training job %s raised in the pool: %r", job_id, exc)
            self.store.fail_job(job_id, None, f"internal error while training: {exc!r}")

    def _recover(self, job_id: str, broken: ProcessPoolExecutor) -> None:
        """A worker of ``broken`` died: fail the job it was running, rebuild the pool, resubmit what was queued."""
        job = self.store.get_job(job_id)
        if job is not None and job.status == "running":
            self.store.fail_job(job_id, None, "the training worker process died (crash or out of memory)")
        with self._lock:
            if self._closed:
                return
            if self._pool is broken:  # the first callback of the broken pool replaces it; later ones reuse that
                self._pool = _spawn_pool(self.workers)
        broken.shutdown(wait=False, cancel_futures=True)
        job = self.store.get_job(job_id)
        if job is not None and job.status == "queued":
            self.submit(job_id)

    def alive(self, timeout: float = 10.0) -> bool:
        """True when a worker process answers a ping within ``timeout`` seconds (or all are busy training)."""
        with self._lock:
            pool = self._pool
            busy = len(self._futures)
        if pool is None or self._closed:
            return False
        if busy >= self.workers:
            return True  # every worker is training; the pool is up
        try:
            pool.submit(ping_worker).result(timeout=timeout)
            return True
        except Exception:
            return False

    def shutdown(self) -> None:
        with self._lock:
            self._closed = True
            pool, self._pool = self._pool, None
        if pool is not None:
            terminate_pool(pool)
