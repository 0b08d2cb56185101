"""The executor interface: order, equivalence of serial and process pools, spec parsing, clean shutdown."""

from __future__ import annotations

import functools
import math
import operator

import pytest

from core.errors import ConfigurationError
from core.parallel import (
    Executor,
    ProcessExecutor,
    SerialExecutor,
    executor_scope,
    get_executor,
    register_backend,
)


def test_serial_map_preserves_order() -> None:
    assert SerialExecutor().map(operator.neg, [3, 1, 2]) == [-3, -1, -2]


def test_process_pool_matches_serial_and_shuts_down() -> None:
    items = list(range(12))
    fn = functools.partial(pow, 3)  # a partial of a builtin: picklable under spawn
    with ProcessExecutor(max_workers=2) as ex:
        got = ex.map(fn, items)
        assert ex._pool is not None  # the pool was really used
        again = ex.map(math.factorial, items)  # the pool is reused
    assert ex._pool is None
    assert got == [pow(3, i) for i in items]
    assert again == [math.factorial(i) for i in items]


def test_process_pool_runs_trivial_batches_inline() -> None:
    ex = ProcessExecutor(max_workers=2)
    assert ex.map(operator.neg, [5]) == [-5]
    assert ex.map(operator.neg, []) == []
    assert ex._pool is None
    ex.shutdown()
    ex.shutdown()  # idempotent


@pytest.mark.parametrize(
    ("spec", "kind", "workers"),
    [(None, ProcessExecutor, None), ("local", ProcessExecutor, None), ("local:3", ProcessExecutor, 3),
     ("serial", SerialExecutor, 1), (" Serial ", SerialExecutor, 1)],
)
def test_get_executor_specs(spec: str | None, kind: type, workers: int | None) -> None:
    ex = get_executor(spec)
    assert isinstance(ex, kind)
    assert isinstance(ex, Executor)
    if workers is not None:
        assert ex.max_workers == workers  # type: ignore[attr-defined]


def test_get_executor_passes_instances_through() -> None:
    ex = SerialExecutor()
    assert get_executor(ex) is ex


@pytest.mark.parametrize("spec", ["ray://head:10001", "dask://scheduler:8786"])
def test_remote_schemes_without_backend_say_what_to_do(spec: str, monkeypatch: pytest.MonkeyPatch) -> None:
    import core.parallel

    # The registry is process-wide and the service registers its cluster backends in it: start from none.
    monkeypatch.setattr(core.parallel, "_BACKENDS", {})
    with pytest.raises(ConfigurationError, match="register_backend"):
        get_executor(spec)


@pytest.mark.parametrize("spec", ["threads", "local:0", "local:x", "ftp://x", 3])
def test_unknown_specs_raise(spec: object) -> None:
    with pytest.raises(ConfigurationError):
        get_executor(spec)  # type: ignore[arg-type]


def test_registered_backend_is_used() -> None:
    seen: list[str] = []

    def factory(spec: str) -> Executor:
        seen.append(spec)
        return SerialExecutor()

    from core import parallel

    register_backend("ray", factory)
    try:
        ex = get_executor("ray://head:10001")
        assert isinstance(ex, SerialExecutor)
        assert seen == ["ray://head:10001"]
    finally:
        parallel._BACKENDS.pop("ray", None)


def test_executor_scope_owns_only_what_it_built() -> None:
    mine = ProcessExecutor(max_workers=2)
    with executor_scope(mine) as ex:
        assert ex is mine
        ex.map(operator.neg, [1, 2, 3])
    assert mine._pool is not None  # the caller's executor keeps running
    mine.shutdown()
    with executor_scope("local:2") as built:
        built.map(operator.neg, [1, 2, 3])
        assert built._pool is not None  # type: ignore[attr-defined]
    assert built._pool is None  # type: ignore[attr-defined]


def test_bad_worker_counts() -> None:
    with pytest.raises(ConfigurationError):
        ProcessExecutor(max_workers=0)
    with pytest.raises(ConfigurationError):
        ProcessExecutor(chunksize=0)
