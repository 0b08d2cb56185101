"""What a training job does: segment and learn the skill of a claimed job, in a child process of a worker.

:class:`service.worker.Worker` claims a job (with a lease) and runs :func:`run_training_job` in a child process;
the child opens its own database connection, loads the demonstrations, trains (:func:`train`: ``core.segmentation``
then ``core.skill.learn_skill``), and writes progress and the result to the job and skill rows, every write
conditioned on the claimed attempt so a stale run cannot overwrite a newer one.

- Heavy inner work (the N sweep, the CMA-ES population) goes through the ``core.parallel`` executor named by
  ``CADENCE_EXECUTOR`` (``local`` process pool, ``serial``, ``dask://…``, ``ray://…``; see :mod:`service.executors`).
- A job that raises is marked failed with the error text, which becomes the skill's failure reason.
- A child whose worker process has died stops at its next progress report without writing anything.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from core.errors import CadenceError
from service.jsonable import to_jsonable
from service.tasks import worker_store

__all__ = [
    "run_training_job",
    "train",
    "skill_summary",
    "ping_worker",
    "ProgressRecorder",
    "spawn_pool",
    "terminate_pool",
]

log = logging.getLogger(__name__)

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
        "has_orientation": bool(getattr(skill, "orientation", None) is not None),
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
    learn_weights = bool(config.get("learn_weights", False))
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


def run_training_job(
    database_url: str, job_id: str, attempt: int, executor_spec: str, parent_pid: int | None = None
) -> str:
    """Child-process entry point: train the skill of ``job_id`` as ``attempt`` (claimed by the calling worker).

    Returns the job's final status.  Never raises for a failure of the job itself: the error is stored on the job
    and the skill.  Every write is fenced by ``attempt``: when the job was taken over or deleted meanwhile nothing is
    written and the result is ``"abandoned"`` or ``"skipped"``.
    """
    store = worker_store(database_url)
    job = store.get_job(job_id)
    if job is None or job.attempt != attempt or job.status != "running":
        return "skipped"
    record = store.get_skill(job.skill_id)
    if record is None:
        return "skipped"
    recorder = ProgressRecorder(lambda state: store.update_progress(job_id, attempt, state), parent_pid=parent_pid)
    executor = None
    try:
        from service.executors import make_executor

        demos = store.load_demonstrations(job.skill_id)
        executor = make_executor(executor_spec)
        recorder("loading", n_demonstrations=len(demos))
        skill, summary = train(demos, record.config, executor=executor, progress=recorder)
        recorder.state["stage"] = "done"
        recorder.state["updated_at"] = time.time()
        ok = store.finish_job(job_id, attempt, skill.to_json(), summary, recorder.state)
        return "done" if ok else "abandoned"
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


def spawn_pool(workers: int) -> ProcessPoolExecutor:
    """A process pool with the *spawn* start method (no fork of a threaded server)."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def terminate_pool(pool: ProcessPoolExecutor) -> None:
    """Shut a pool down now: cancel what is pending and terminate the worker processes.

    ``ProcessPoolExecutor.shutdown`` cannot interrupt a running task, and a training run can take minutes; the job
    of a terminated training child is released or taken over under the lease rules, so terminating is safe.
    """
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        if proc.is_alive():
            proc.terminate()
    for proc in processes:
        proc.join(timeout=5)
        if proc.is_alive():  # SIGTERM not honoured within 5 s (seen once on a loaded machine): SIGKILL
            proc.kill()
            proc.join(timeout=5)
