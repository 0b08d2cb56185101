"""Training workers: claim jobs from the database under a lease, train each in a child process, renew by heartbeat.

One :class:`Worker` has ``slots`` threads; each slot owns a one-process ``ProcessPoolExecutor`` (spawned once, kept
warm) and loops:

1. claim the oldest claimable job (:meth:`Store.claim_next_job`: queued, or running with an expired lease), or wait
   ``poll_s`` seconds (or until :meth:`Worker.wake`) when there is none;
2. run :func:`service.jobs.run_training_job` for that attempt in its child process;
3. every ``heartbeat_s`` seconds while the child trains, renew the lease (:meth:`Store.renew_lease`).  A renewal
   that fails — the skill was deleted, or the lease expired and another worker took the job over — terminates the
   child at once, so a DELETE stops training within one heartbeat;
4. a child that dies (segfault, out-of-memory kill) fails its job with that reason; the slot spawns a new child.

:meth:`Worker.stop` terminates the children and releases their jobs back to the queue (a clean stop loses no time);
a worker killed outright simply stops renewing, and its jobs are taken over once their leases expire.

``cadence worker`` runs one Worker as its own process; ``cadence serve`` runs one inside the API process unless
``CADENCE_SERVE_WORKER=false`` (the single-machine default keeps working unchanged).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool

from service.jobs import ping_worker, run_training_job, spawn_pool, terminate_pool
from service.store import Claim, Store

__all__ = ["Worker", "worker_id"]

log = logging.getLogger(__name__)


def worker_id() -> str:
    """``host:pid:random`` — unique per worker process, readable in the attempt history."""
    return f"{socket.gethostname()[:60]}:{os.getpid()}:{uuid.uuid4().hex[:6]}"


class _Slot:
    """One training child process and the job it is running."""

    def __init__(self) -> None:
        self.pool: ProcessPoolExecutor = spawn_pool(1)
        self.claim: Claim | None = None
        self.lock = threading.Lock()

    def pid(self) -> int | None:
        procs = list(getattr(self.pool, "_processes", {}).values())
        return procs[0].pid if procs else None

    def respawn(self) -> None:
        old, self.pool = self.pool, spawn_pool(1)
        terminate_pool(old)


class Worker:
    """Claims and trains jobs from ``store`` (see the module docstring).

    Parameters
    ----------
    store : Store
        The shared database.
    slots : int
        Jobs trained at once (one child process each).
    executor_spec : str
        ``CADENCE_EXECUTOR`` for the inner parallelism of training.
    lease_s, heartbeat_s : float
        Lease length and renewal period (``heartbeat_s`` well below ``lease_s``: a few missed heartbeats are
        tolerated before another worker may take the job over).
    poll_s : float, optional
        Idle wait between claims (default ``heartbeat_s``).
    name : str, optional
        Worker id in the lease and the attempt history (default :func:`worker_id`).
    """

    def __init__(
        self,
        store: Store,
        *,
        slots: int = 1,
        executor_spec: str = "local",
        lease_s: float = 20.0,
        heartbeat_s: float = 2.0,
        poll_s: float | None = None,
        name: str | None = None,
    ) -> None:
        if slots < 1:
            raise ValueError("a worker needs at least one slot")
        if not 0 < heartbeat_s < lease_s:
            raise ValueError(f"the heartbeat ({heartbeat_s} s) must be positive and below the lease ({lease_s} s)")
        self.store = store
        self.executor_spec = executor_spec
        self.lease_s = float(lease_s)
        self.heartbeat_s = float(heartbeat_s)
        self.poll_s = float(poll_s if poll_s is not None else heartbeat_s)
        self.name = name or worker_id()
        self._slots = [_Slot() for _ in range(slots)]
        self._threads: list[threading.Thread] = []
        self._wake = threading.Condition()
        self._woken = 0
        self._stopping = threading.Event()

    # ---------------------------------------------------------------------------------------------- control

    def start(self) -> Worker:
        """Warm the child processes up and start claiming."""
        for slot in self._slots:
            slot.pool.submit(ping_worker)
        for i, slot in enumerate(self._slots):
            t = threading.Thread(target=self._loop, args=(slot,), name=f"cadence-worker-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def wake(self) -> None:
        """Claim now instead of at the next poll (the API calls this after storing a job)."""
        with self._wake:
            self._woken += 1
            self._wake.notify_all()

    def stop(self, *, release: bool = True) -> None:
        """Stop claiming, terminate the training children and (``release``) put their jobs back in the queue."""
        self._stopping.set()
        self.wake()
        for slot in self._slots:
            with slot.lock:
                claim = slot.claim
                terminate_pool(slot.pool)
                if claim is not None and release:
                    try:
                        self.store.release_job(claim.job_id, claim.attempt, self.name)
                    except Exception:  # the lease expires and another worker takes the job over
                        log.warning("could not release job %s", claim.job_id, exc_info=True)
        for t in self._threads:
            t.join(timeout=10)

    def running(self) -> dict[str, int | None]:
        """Job id → pid of the child training it, for the jobs this worker trains now."""
        out: dict[str, int | None] = {}
        for slot in self._slots:
            claim = slot.claim
            if claim is not None:
                out[claim.job_id] = slot.pid()
        return out

    def alive(self, timeout: float = 10.0) -> bool:
        """True when every slot's thread runs and an idle child answers a ping within ``timeout`` seconds."""
        if self._stopping.is_set() or not self._threads or not all(t.is_alive() for t in self._threads):
            return False
        for slot in self._slots:
            if slot.claim is None:
                try:
                    slot.pool.submit(ping_worker).result(timeout=timeout)
                except Exception:
                    return False
                break
        return True

    # ---------------------------------------------------------------------------------------------- the loop

    def _loop(self, slot: _Slot) -> None:
        while not self._stopping.is_set():
            seen = self._woken  # read before claiming: a wake-up during the claim is not lost
            try:
                claim = self.store.claim_next_job(self.name, self.lease_s)
            except Exception:
                log.warning("worker %s cannot claim (database unreachable?); retrying", self.name, exc_info=True)
                self._stopping.wait(self.poll_s)
                continue
            if claim is None:
                self._idle(seen)
                continue
            with slot.lock:
                if self._stopping.is_set():
                    self.store.release_job(claim.job_id, claim.attempt, self.name)
                    return
                slot.claim = claim
            try:
                self._run(slot, claim)
            except Exception:
                log.error("worker %s: job %s", self.name, claim.job_id, exc_info=True)
            finally:
                slot.claim = None

    def _idle(self, seen: int) -> None:
        with self._wake:
            self._wake.wait_for(lambda: self._woken != seen or self._stopping.is_set(), timeout=self.poll_s)

    def _run(self, slot: _Slot, claim: Claim) -> None:
        log.info("worker %s: job %s attempt %d%s", self.name, claim.job_id, claim.attempt,
                 " (taken over)" if claim.taken_over else "")
        try:
            future: Future[str] = slot.pool.submit(
                run_training_job, self.store.url, claim.job_id, claim.attempt, self.executor_spec, os.getpid()
            )
        except BrokenProcessPool:
            slot.respawn()
            future = slot.pool.submit(
                run_training_job, self.store.url, claim.job_id, claim.attempt, self.executor_spec, os.getpid()
            )
        next_beat = time.monotonic() + self.heartbeat_s
        while True:
            try:
                future.result(timeout=max(0.0, next_beat - time.monotonic()))
                return
            except FutureTimeout:
                pass
            except BrokenProcessPool:
                if not self._stopping.is_set():
                    self.store.fail_job(
                        claim.job_id, claim.attempt, "the training worker process died (crash or out of memory)"
                    )
                    slot.respawn()
                return
            except Exception:  # a result that cannot be unpickled or similar: the child caught everything else
                if self._stopping.is_set():
                    # stop() terminated the child under it (the future then ends cancelled): stop() releases the
                    # job, so marking it failed here would race with that release
                    return
                log.error("job %s raised in its child", claim.job_id, exc_info=True)
                self.store.fail_job(claim.job_id, claim.attempt, "internal error while training (see the worker log)")
                return
            if self._stopping.is_set():
                return  # stop() terminates the child and releases the job
            next_beat = time.monotonic() + self.heartbeat_s
            try:
                renewed = self.store.renew_lease(claim.job_id, claim.attempt, self.name, self.lease_s)
            except Exception:  # the database is away: keep training, the lease may still be ours next beat
                log.warning("job %s: heartbeat failed", claim.job_id, exc_info=True)
                continue
            if not renewed:
                log.info("job %s attempt %d is no longer ours (deleted or taken over): stopping it",
                         claim.job_id, claim.attempt)
                with slot.lock:
                    if not self._stopping.is_set():
                        slot.respawn()
                return
