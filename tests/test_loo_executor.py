"""Leave-one-out folds through an executor (core.parallel): a process pool gives exactly the serial report."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_skill import SEED, synthetic_demos

from core.parallel import ProcessExecutor, SerialExecutor
from core.skill import leave_one_out


def _same(a, b) -> None:  # type: ignore[no-untyped-def]
    assert json.dumps(a.to_dict(), sort_keys=True) == json.dumps(b.to_dict(), sort_keys=True)
    assert len(a.boundaries) == len(b.boundaries)
    for x, y in zip(a.boundaries, b.boundaries):
        np.testing.assert_array_equal(x, y)


@pytest.fixture(scope="module")
def pool():  # type: ignore[no-untyped-def]
    with ProcessExecutor(max_workers=2) as ex:
        yield ex


def test_shared_folds_in_a_process_pool_equal_the_serial_folds(pool) -> None:  # type: ignore[no-untyped-def]
    demos = synthetic_demos(m=5, seed=SEED + 7)
    methods = ("linear", "dmp", "gmr", "promp")
    kw = {"n_phases": 3, "random_state": SEED, "n_init": 1, "primitive_options": {"dmp": {"n_samples": 8}}}
    events: list[tuple] = []
    serial = leave_one_out(demos, methods, progress=lambda stage, **i: events.append((stage, i.get("fold"),
                                                                                      i.get("method"))), **kw)
    parallel_events: list[tuple] = []
    parallel = leave_one_out(demos, methods, fold_executor=pool,
                             progress=lambda stage, **i: parallel_events.append((stage, i.get("fold"),
                                                                                 i.get("method"))), **kw)
    _same(serial, parallel)
    assert [e for e in events if e[0] == "loo"] == [e for e in parallel_events if e[0] == "loo"]
    assert len([e for e in events if e[0] == "loo"]) == 5 * 4
    # the folds really differ from each other (the comparison is not between constants)
    gre = [f.gre for f in serial.methods["promp"].folds]
    assert len(set(gre)) == 5 and [f.index for f in parallel.methods["dmp"].folds] == [0, 1, 2, 3, 4]


def test_refit_folds_through_an_executor_object_and_a_spec(pool) -> None:  # type: ignore[no-untyped-def]
    demos = synthetic_demos(m=4, seed=SEED + 4)
    kw = {"n_phases": 3, "mode": "refit", "random_state": SEED, "n_init": 1}
    serial = leave_one_out(demos, ("promp",), **kw)
    _same(serial, leave_one_out(demos, ("promp",), fold_executor=pool, **kw))
    _same(serial, leave_one_out(demos, ("promp",), fold_executor=SerialExecutor(), **kw))
    _same(serial, leave_one_out(demos, ("promp",), fold_executor="serial", **kw))
