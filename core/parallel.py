"""One executor interface for embarrassingly parallel work (CMA-ES populations, leave-one-out folds).

Everything in Cadence that evaluates many independent items goes through :class:`Executor`: an object with
``map(fn, items) -> list`` that returns results in the order of ``items``.  Two implementations ship here:

- :class:`SerialExecutor` — evaluates in the calling process (deterministic, no pickling; the test default);
- :class:`ProcessExecutor` — a ``concurrent.futures.ProcessPoolExecutor`` with the ``spawn`` start method, so it
  behaves the same on Linux, macOS and Windows and never forks a process holding BLAS threads or locks.

``fn`` must be picklable for :class:`ProcessExecutor`: a module-level function, or a ``functools.partial`` of one
(never a lambda or a closure).  Items are pickled once per task.

:func:`get_executor` turns a user-facing *spec* into an executor::

    None, "local"         -> ProcessExecutor()  (one worker per available core)
    "local:4"             -> ProcessExecutor(max_workers=4)
    "serial"              -> SerialExecutor()
    "ray://host:port"     -> registered backend (see below)
    "dask://host:port"    -> registered backend (see below)

Extension point: a distributed backend registers a factory for its URL scheme with
:func:`register_backend` (``register_backend("ray", make_ray_executor)``); the factory receives the full spec
string and returns an object satisfying :class:`Executor`.  Until a backend is registered its scheme raises
:class:`~core.errors.ConfigurationError` naming what to install or register.

An :class:`Executor` instance passed where a spec is accepted is used as is (and not shut down by the callee).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Protocol, TypeVar, runtime_checkable

from core.errors import ConfigurationError

__all__ = [
    "Executor",
    "SerialExecutor",
    "ProcessExecutor",
    "get_executor",
    "register_backend",
    "available_workers",
    "executor_scope",
    "KNOWN_REMOTE_SCHEMES",
]

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

#: URL schemes reserved for distributed backends that a later package implements.
KNOWN_REMOTE_SCHEMES = ("ray", "dask")

_BACKENDS: dict[str, Callable[[str], Executor]] = {}


@runtime_checkable
class Executor(Protocol):
    """Anything with an order-preserving ``map``."""

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        """Return ``[fn(item) for item in items]``, in the order of ``items``."""
        ...


class SerialExecutor:
    """Evaluate in the calling process, one item after the other."""

    max_workers = 1

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> list[R]:
        return [fn(item) for item in items]

    def shutdown(self) -> None:
        """Nothing to release (present so every executor can be shut down the same way)."""

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    def __repr__(self) -> str:
        return "SerialExecutor()"


def available_workers() -> int:
    """Cores this process may run on (``os.sched_getaffinity`` where available, else ``os.cpu_count``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS / Windows
        return max(1, os.cpu_count() or 1)


class ProcessExecutor:
    """A spawn-based process pool behind the :class:`Executor` interface.

    The pool is created lazily on the first :meth:`map` with more than one item and reused afterwards; call
    :meth:`shutdown` (or use the executor as a context manager) to release the workers.  A ``map`` over zero or
    one item runs in the calling process, which saves a process start for trivial work.

    Parameters
    ----------
    max_workers : int, optional
        Number of worker processes; defaults to :func:`available_workers`.
    chunksize : int
        Items sent to a worker per round trip (``ProcessPoolExecutor.map``'s ``chunksize``).
    """

    def __init__(self, max_workers: int | None = None, *, chunksize: int = 1) -> None:
        if max_workers is not None and (int(max_workers) != max_workers or max_workers < 1):
            raise ConfigurationError(f"max_workers must be a positive integer, got {max_workers!r}")
        if int(chunksize) != chunksize or chunksize < 1:
            raise ConfigurationError(f"chunksize must be a positive integer, got {chunksize!r}")
        self.max_workers = int(max_workers) if max_workers is not None else available_workers()
        self.chunksize = int(chunksize)
        self._pool: ProcessPoolExecutor | None = None

    def _ensure_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            ctx = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(max_workers=self.max_workers, mp_context=ctx)
            log.debug("started a process pool with %d workers", self.max_workers)
        return self._pool

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> list[R]:
        batch = list(items)
        if len(batch) <= 1 or self.max_workers == 1:
            return [fn(item) for item in batch]
        return list(self._ensure_pool().map(fn, batch, chunksize=self.chunksize))

    def shutdown(self) -> None:
        """Stop the workers (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> ProcessExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    def __del__(self) -> None:  # best effort; explicit shutdown is the supported path
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def __repr__(self) -> str:
        return f"ProcessExecutor(max_workers={self.max_workers})"


def register_backend(scheme: str, factory: Callable[[str], Executor]) -> None:
    """Make ``get_executor("<scheme>://...")`` call ``factory(spec)``.

    Parameters
    ----------
    scheme : str
        URL scheme without ``://`` (e.g. ``"ray"``, ``"dask"``).
    factory : callable
        ``factory(spec: str) -> Executor``.
    """
    key = str(scheme).lower()
    if not key.isidentifier():
        raise ConfigurationError(f"backend scheme must be a plain name like 'ray', got {scheme!r}")
    _BACKENDS[key] = factory


def get_executor(spec: str | Executor | None = None) -> Executor:
    """Resolve an executor spec (see the module docstring).

    Parameters
    ----------
    spec : None, str or Executor
        ``None``/``"local"``/``"local:<n>"`` → :class:`ProcessExecutor`; ``"serial"`` → :class:`SerialExecutor`;
        ``"<scheme>://..."`` → a backend registered with :func:`register_backend`; an executor → itself.

    Raises
    ------
    ConfigurationError
        An unknown spec, or a remote scheme with no registered backend.
    """
    if spec is None:
        return ProcessExecutor()
    if not isinstance(spec, str):
        if isinstance(spec, Executor):
            return spec
        raise ConfigurationError(
            f"executor must be None, 'local', 'local:<n>', 'serial', '<scheme>://...' or an object with "
            f"map(fn, items); got {type(spec).__name__}"
        )
    text = spec.strip()
    low = text.lower()
    if low == "serial":
        return SerialExecutor()
    if low == "local":
        return ProcessExecutor()
    if low.startswith("local:"):
        count = low.split(":", 1)[1]
        if not count.isdigit() or int(count) < 1:
            raise ConfigurationError(f"executor 'local:<n>' needs a positive worker count, got {spec!r}")
        return ProcessExecutor(max_workers=int(count))
    if "://" in low:
        scheme = low.split("://", 1)[0]
        factory = _BACKENDS.get(scheme)
        if factory is not None:
            return factory(text)
        if scheme in KNOWN_REMOTE_SCHEMES:
            raise ConfigurationError(
                f"executor {spec!r}: no {scheme} backend is registered; install the {scheme} integration and call "
                f"core.parallel.register_backend({scheme!r}, factory), or use 'local' or 'serial'"
            )
        raise ConfigurationError(
            f"executor {spec!r}: unknown scheme {scheme!r}; use 'local', 'serial' or a registered backend "
            f"({', '.join(sorted(_BACKENDS)) or 'none registered'})"
        )
    raise ConfigurationError(
        f"unknown executor {spec!r}; use None or 'local' (process pool), 'local:<n>', 'serial', or '<scheme>://...'"
    )


class _Scope:
    """Context manager behind :func:`executor_scope`."""

    def __init__(self, spec: str | Executor | None) -> None:
        self._owned = not (spec is not None and not isinstance(spec, str))
        self.executor = get_executor(spec)

    def __enter__(self) -> Executor:
        return self.executor

    def __exit__(self, *exc: object) -> None:
        if self._owned:
            shutdown = getattr(self.executor, "shutdown", None)
            if callable(shutdown):
                shutdown()


def executor_scope(spec: str | Executor | None) -> _Scope:
    """``with executor_scope(spec) as ex:`` — an executor that is shut down on exit only if it was built here.

    An :class:`Executor` instance passed in belongs to the caller and is left running.
    """
    return _Scope(spec)
