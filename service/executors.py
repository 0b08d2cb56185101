"""Cluster executors for ``CADENCE_EXECUTOR``: a Dask or Ray cluster behind the ``core.parallel`` interface.

``core`` must not import optional heavy packages, so the distributed backends live here and are registered with
:func:`core.parallel.register_backend` when the service needs an executor:

- ``dask://host:port`` (or ``tcp://host:port``) — a running ``dask.distributed`` scheduler; needs
  ``pip install "dask[distributed]"``.
- ``ray://host:port`` — a running Ray cluster (Ray client); needs ``pip install ray``.

Both preserve the order of ``items`` and ship ``fn`` by (cloud)pickle, so ``fn`` should be a module-level function
as for :class:`core.parallel.ProcessExecutor`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from typing import Any

from core.errors import ConfigurationError
from core.parallel import Executor, get_executor, register_backend

__all__ = ["DaskExecutor", "RayExecutor", "make_executor", "register_cluster_backends"]

log = logging.getLogger(__name__)


class DaskExecutor:
    """``map`` on a ``dask.distributed`` cluster.

    Parameters
    ----------
    address : str
        Scheduler address, ``tcp://host:port`` (a ``dask://`` prefix is accepted and rewritten).
    timeout : float
        Seconds to wait for the scheduler when connecting.
    """

    def __init__(self, address: str, *, timeout: float = 10.0) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise ConfigurationError(
                f"executor {address!r} needs dask.distributed: pip install 'dask[distributed]'"
            ) from None
        if address.startswith("dask://"):
            address = "tcp://" + address[len("dask://") :]
        self.address = address
        try:
            self._client = Client(address, timeout=timeout, set_as_default=False)
        except OSError as exc:
            raise ConfigurationError(f"cannot reach the Dask scheduler at {address}: {exc}") from None

    @property
    def max_workers(self) -> int:
        return max(1, sum(w.get("nthreads", 1) for w in self._client.scheduler_info()["workers"].values()))

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        batch = list(items)
        if not batch:
            return []
        futures = self._client.map(fn, batch, pure=False)
        return list(self._client.gather(futures))

    def shutdown(self) -> None:
        """Disconnect from the scheduler (the cluster itself keeps running)."""
        self._client.close()

    def __repr__(self) -> str:
        return f"DaskExecutor({self.address!r})"


class RayExecutor:
    """``map`` on a Ray cluster reached with ``ray.init(address)``."""

    def __init__(self, address: str) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigurationError(f"executor {address!r} needs Ray: pip install ray") from None
        self._ray = ray
        self.address = address
        if not ray.is_initialized():
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
        self._remote_cache: dict[Callable[[Any], Any], Any] = {}

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        batch = list(items)
        if not batch:
            return []
        remote = self._remote_cache.get(fn)
        if remote is None:
            remote = self._remote_cache[fn] = self._ray.remote(fn)
        return list(self._ray.get([remote.remote(item) for item in batch]))

    def shutdown(self) -> None:
        self._remote_cache.clear()

    def __repr__(self) -> str:
        return f"RayExecutor({self.address!r})"


def register_cluster_backends() -> None:
    """Register the ``dask``, ``tcp`` and ``ray`` schemes with :mod:`core.parallel` (idempotent)."""
    register_backend("dask", DaskExecutor)
    register_backend("tcp", DaskExecutor)
    register_backend("ray", RayExecutor)


def make_executor(spec: str | None) -> Executor:
    """The executor for a ``CADENCE_EXECUTOR`` spec, cluster schemes included."""
    register_cluster_backends()
    return get_executor(spec)
