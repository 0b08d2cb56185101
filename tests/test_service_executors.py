"""service.executors: a Dask cluster behind the core.parallel interface (LocalCluster started by the test)."""

from __future__ import annotations

import operator
from functools import partial

import pytest

from core.errors import ConfigurationError
from core.parallel import get_executor
from service.executors import DaskExecutor, make_executor, register_cluster_backends

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=2,
        processes=False,
        protocol="tcp",
        dashboard_address=None,
        host="127.0.0.1",
    ) as c:
        yield c


def test_dask_spec_maps_in_order_on_the_cluster(cluster):
    address = cluster.scheduler_address
    assert address.startswith("tcp://127.0.0.1:")
    ex = make_executor("dask://" + address[len("tcp://") :])
    try:
        assert isinstance(ex, DaskExecutor)
        assert ex.map(partial(operator.mul, 3), range(10)) == [3 * i for i in range(10)]
        assert ex.map(abs, []) == []
        assert ex.max_workers >= 1
    finally:
        ex.shutdown()


def test_tcp_spec_and_registry(cluster):
    register_cluster_backends()
    ex = get_executor(cluster.scheduler_address)
    try:
        assert ex.map(str, [1, 2]) == ["1", "2"]
    finally:
        ex.shutdown()


def test_unreachable_scheduler_is_a_configuration_error():
    with pytest.raises(ConfigurationError, match="Dask scheduler"):
        DaskExecutor("tcp://127.0.0.1:9", timeout=1.0)


def test_training_job_runs_its_inner_work_on_the_dask_cluster(cluster, tmp_path):
    from core.demos import demonstrations_from_dict
    from service.jobs import run_training_job
    from service.store import Store
    from tools.loadtest import synthetic_skill_body

    store = Store(f"sqlite:///{tmp_path / 'dask.sqlite'}")
    store.init_schema()
    demos = demonstrations_from_dict(synthetic_skill_body("dask", n_demos=3))
    skill_id, job_id = store.create_skill("dask", {"n_phases": 2, "learn_weights": True, "seed": 1}, demos)
    from distributed.diagnostics.plugin import SchedulerPlugin

    class Counter(SchedulerPlugin):
        name = "cadence-task-counter"

        def __init__(self):
            self.done = 0

        def transition(self, key, start, finish, *args, **kwargs):
            if finish == "memory":
                self.done += 1

    counter = Counter()
    cluster.scheduler.add_plugin(counter)
    spec = "dask://" + cluster.scheduler_address[len("tcp://") :]
    attempt = store.claim_next_job("test", lease_s=600.0).attempt
    assert run_training_job(store.url, job_id, attempt, spec) == "done", store.get_skill(skill_id).status_reason
    record = store.get_skill(skill_id)
    assert record.status == "ready" and record.summary["n_phases"] == 2
    assert record.summary["weights"] and abs(sum(record.summary["weights"].values()) - 1) < 1e-9
    # the CMA-ES population was evaluated by the cluster's workers
    assert counter.done > 0

    store.dispose()
