"""Cluster executors for ``CADENCE_EXECUTOR``: a Dask or Ray cluster behind the ``core.parallel`` interface.

``core`` must not import optional heavy packages, so the distributed backends live here and are registered with
:func:`core.parallel.register_backend` when the service needs an executor:

- ``dask://host:port`` (or ``tcp://host:port``) — a running ``dask.distributed`` scheduler; needs
  ``pip install "dask[distributed]"``.
- ``ray://host:port`` — a running Ray cluster reached through its Ray Client server; needs
  ``pip install "ray[client]"`` (the ``client`` extra brings gRPC).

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


def _apply(fn: Callable[[Any], Any], item: Any) -> Any:
    """``fn(item)``: the one remote function :class:`RayExecutor` runs (``fn`` travels as an object reference)."""
    return fn(item)


class RayExecutor:
    """``map`` on a Ray cluster reached with ``ray.init(address)``.

    Parameters
    ----------
    address : str
        ``ray://host:port``: the cluster's Ray Client server (``ray start --head`` opens it on port 10001 by default).

    ``fn`` is shipped once per :meth:`map` (``ray.put``) and each item becomes one task of a single module-level
    remote function, so ``fn`` may be any picklable callable (a ``functools.partial`` too).  The cluster's workers
    must be able to import ``cadence`` (install it in the cluster's environment, as for Dask).  :attr:`max_workers` is
    the cluster's CPU count: ``core`` uses it to cut the CMA-ES population into one chunk per worker.

    Known problem (Ray 2.61 with grpcio 1.86): the head's Ray Client proxy forks a server per client from a
    multi-threaded gRPC process, and the child can die of SIGSEGV before it starts (the proxy logs "Other threads are
    currently calling into gRPC, skipping fork() handlers", then "SpecificServer startup failed"); the client then
    gets ``ConnectionAbortedError`` after about 30 s.  Starting the head with ``GRPC_ENABLE_FORK_SUPPORT=0`` in its
    environment avoids it.
    """

    def __init__(self, address: str) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigurationError(f"executor {address!r} needs Ray: pip install 'ray[client]'") from None
        self._ray = ray
        self.address = address
        if not ray.is_initialized():
            try:
                ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
            except (ConnectionError, TimeoutError) as exc:
                raise ConfigurationError(f"cannot reach the Ray cluster at {address}: {exc}") from None
        self._remote_apply: Any = ray.remote(_apply)

    @property
    def max_workers(self) -> int:
        return max(1, int(self._ray.cluster_resources().get("CPU", 1)))

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        batch = list(items)
        if not batch:
            return []
        fn_ref = self._ray.put(fn)
        return list(self._ray.get([self._remote_apply.remote(fn_ref, item) for item in batch]))

    def shutdown(self) -> None:
        """Nothing to release per map; the connection stays open for the next job of this process."""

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
