"""service.executors: a Ray cluster behind the core.parallel interface (a local head started by the test).

The fixture starts ``ray start --head --block`` as a subprocess on loopback (2 CPUs, no dashboard, its own temporary
folder and process group) and the tests reach it as ``ray://127.0.0.1:PORT`` through its Ray Client server, the way
``CADENCE_EXECUTOR=ray://...`` does.  Start-up takes about 5 s, the first connection about 2 s and the shutdown
about 2 s on the 2-core development machine.
"""

from __future__ import annotations

import json
import operator
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import pytest

from core.parallel import get_executor
from service.executors import RayExecutor, make_executor, register_cluster_backends
from service.server import free_port

ray = pytest.importorskip("ray", reason="ray is an optional extra: pip install 'ray[client]'")
pytest.importorskip("grpc", reason="ray:// needs the Ray Client: pip install 'ray[client]'")

ROOT = Path(__file__).resolve().parent.parent


def _ray_cli() -> str:
    beside = Path(sys.executable).with_name("ray")
    found = str(beside) if beside.exists() else shutil.which("ray")
    if not found:
        pytest.fail("the ray command line is not installed next to this Python")
    return found


def _wait_for_port(port: int, proc: subprocess.Popen[bytes], log: Path, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"ray start exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.2)
    pytest.fail(f"the Ray Client port {port} did not open within {timeout:.0f} s:\n{log.read_text()[-3000:]}")


@pytest.fixture(scope="module")
def ray_address():
    # Ray 2.61 turns token authentication on by default: the head and this client share a fresh random token
    # (RAY_AUTH_TOKEN, read by both ends), so the test also covers a cluster that requires one.
    token = secrets.token_hex(32)
    client_env = pytest.MonkeyPatch()
    client_env.setenv("RAY_AUTH_TOKEN", token)
    gcs_port, client_port = free_port(), free_port()
    temp_dir = Path(tempfile.mkdtemp(prefix="ray"))  # short: Ray's socket paths must stay below 108 characters
    log = temp_dir / "ray-start.log"
    env = {
        **os.environ,
        "RAY_USAGE_STATS_ENABLED": "0",
        "RAY_AUTH_TOKEN": token,
        # The Ray Client proxy forks a server per client; with gRPC's fork handlers on, that child can die of
        # SIGSEGV before it starts (seen with ray 2.61 / grpcio 1.86: ConnectionAbortedError after 30 s).
        "GRPC_ENABLE_FORK_SUPPORT": "0",
        "PYTHONPATH": str(ROOT) + (os.pathsep + os.environ["PYTHONPATH"] if os.environ.get("PYTHONPATH") else ""),
    }
    cmd = [
        _ray_cli(),
        "start",
        "--head",
        "--block",
        "--node-ip-address=127.0.0.1",
        f"--port={gcs_port}",
        f"--ray-client-server-port={client_port}",
        "--num-cpus=2",
        "--include-dashboard=false",
        "--disable-usage-stats",
        f"--temp-dir={temp_dir}",
    ]
    with log.open("wb") as out:
        proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        _wait_for_port(client_port, proc, log)
        yield f"ray://127.0.0.1:{client_port}"
    finally:
        if ray.is_initialized():
            ray.shutdown()
        # `ray start --block` stops the processes it started on SIGTERM (about 2 s); whatever is left of its own
        # process group (and only that) is killed.
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        if proc.poll() is None:
            proc.wait(timeout=30)
        shutil.rmtree(temp_dir, ignore_errors=True)
        client_env.undo()


def test_ray_spec_maps_in_order_on_the_cluster(ray_address):
    ex = make_executor(ray_address)
    try:
        assert isinstance(ex, RayExecutor)
        assert ex.map(partial(operator.mul, 3), range(10)) == [3 * i for i in range(10)]
        assert ex.map(abs, []) == []
        assert ex.max_workers == 2
        # the items ran in the cluster's worker processes, not in this one
        pids = ex.map(operator.call, [os.getpid] * 4)
        assert os.getpid() not in pids
    finally:
        ex.shutdown()


def test_ray_scheme_is_registered(ray_address):
    register_cluster_backends()
    ex = get_executor(ray_address)
    assert isinstance(ex, RayExecutor)
    assert ex.map(str, [1, 2]) == ["1", "2"]


def _train(tmp_path, name: str, spec: str, config: dict | None = None):
    from core.demos import demonstrations_from_dict
    from service.jobs import run_training_job
    from service.store import Store
    from tools.loadtest import synthetic_skill_body

    store = Store(f"sqlite:///{tmp_path / (name + '.sqlite')}")
    store.init_schema()
    demos = demonstrations_from_dict(synthetic_skill_body(name, n_demos=3))
    config = config or {"n_phases": 2, "learn_weights": True, "seed": 1}
    skill_id, job_id = store.create_skill(name, config, demos)
    try:
        attempt = store.claim_next_job("test", lease_s=600.0).attempt
        status = run_training_job(store.url, job_id, attempt, spec)
        record = store.get_skill(skill_id, include_model=True)
        assert status == "done", record.status_reason
        return record
    finally:
        store.dispose()


def test_training_job_runs_its_inner_work_on_the_ray_cluster(ray_address, tmp_path, monkeypatch):
    calls: list[int] = []
    original = RayExecutor.map

    def counting_map(self, fn, items):
        batch = list(items)
        calls.append(len(batch))
        return original(self, fn, batch)

    monkeypatch.setattr(RayExecutor, "map", counting_map)
    on_ray = _train(tmp_path, "ray", ray_address)
    serial = _train(tmp_path, "serial", "serial")
    # the CMA-ES population (cut into one chunk per cluster CPU) went through the cluster
    assert calls and max(calls) == 2
    assert on_ray.summary["n_phases"] == serial.summary["n_phases"] == 2
    assert on_ray.summary["weights"] == serial.summary["weights"]
    assert on_ray.summary["boundaries"] == serial.summary["boundaries"]
    # the learned skill is the same; only the optimiser's timing diagnostics differ
    assert _without_timings(json.loads(on_ray.skill_json)) == _without_timings(json.loads(serial.skill_json))


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if "time" not in k and "per_call" not in k}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def _record_ray_maps(monkeypatch) -> list[tuple[str, int]]:
    """(function name, batch size) of every ``RayExecutor.map`` call from now on; the maps still run."""
    calls: list[tuple[str, int]] = []
    original = RayExecutor.map

    def recording_map(self, fn, items):
        batch = list(items)
        calls.append((getattr(fn, "__name__", repr(fn)), len(batch)))
        return original(self, fn, batch)

    monkeypatch.setattr(RayExecutor, "map", recording_map)
    return calls


def test_the_n_sweep_of_a_training_job_runs_on_the_ray_cluster(ray_address, tmp_path, monkeypatch):
    """n_phases="auto": the candidate HSMMs (one per N) are fitted by the cluster, with the serial run's result."""
    calls = _record_ray_maps(monkeypatch)
    config = {"n_phases": "auto", "learn_weights": False, "seed": 1}
    on_ray = _train(tmp_path, "ray-auto", ray_address, config)
    serial = _train(tmp_path, "serial-auto", "serial", config)
    n_values = serial.summary["selection"]["n_values"]
    assert ("fit_candidate", len(n_values)) in calls  # one map over all candidate N, sent to the cluster
    assert on_ray.summary["selection"] == serial.summary["selection"]
    assert on_ray.summary["n_phases"] == serial.summary["n_phases"] == serial.summary["selection"]["best"]


def test_leave_one_out_folds_run_on_the_ray_cluster(ray_address, monkeypatch):
    """core.skill.leave_one_out(fold_executor=ray://…): the folds are mapped on the cluster, same report as serial."""
    from core.demos import demonstrations_from_dict
    from core.skill import leave_one_out
    from tools.loadtest import synthetic_skill_body

    calls = _record_ray_maps(monkeypatch)
    demos = demonstrations_from_dict(synthetic_skill_body("loo", n_demos=4))
    kw = {"n_phases": 2, "random_state": 1, "n_init": 1}
    serial = leave_one_out(demos, ("linear", "gmr", "promp"), **kw)
    ex = make_executor(ray_address)
    try:
        on_ray = leave_one_out(demos, ("linear", "gmr", "promp"), fold_executor=ex, **kw)
        refit_serial = leave_one_out(demos, ("promp",), mode="refit", **kw)
        refit_ray = leave_one_out(demos, ("promp",), mode="refit", fold_executor=ex, **kw)
    finally:
        ex.shutdown()
    assert calls.count(("_run_fold", 4)) == 2  # one map over the 4 folds per report
    assert json.dumps(on_ray.to_dict(), sort_keys=True) == json.dumps(serial.to_dict(), sort_keys=True)
    assert json.dumps(refit_ray.to_dict(), sort_keys=True) == json.dumps(refit_serial.to_dict(), sort_keys=True)
    assert [b.tolist() for b in refit_ray.boundaries] == [b.tolist() for b in refit_serial.boundaries]
