"""Bounded load test of the trajectory endpoint on loopback.

    python -m tools.loadtest [--clients 32] [--duration 30] [--url http://127.0.0.1:8000 --skill-id ID]

Without ``--url`` it starts its own server (uvicorn subprocess, temporary SQLite database; API only, with the
training in a separate ``cadence worker`` process unless ``--worker in-process``), trains a small synthetic skill,
and then runs ``--clients`` concurrent clients, each posting trajectory requests with a randomised goal for
``--duration`` seconds.  It prints the request count, errors, throughput and latency
percentiles (goal: p95 ≤ 200 ms), and stops by itself: the loop is bounded in time, only loopback is targeted.

The clients run on the same machine as the server, so the figures depend on what else the machine is doing: the
summary also gives the 1-minute load average before and after the run and (on Linux, with its own server) the CPU
seconds used during the run by the server and its worker processes, by this client process, and by everything else
on the machine (``cpu.other_s``: other people's jobs competing for the same cores).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import httpx
import numpy as np

__all__ = ["LoadResult", "run_load", "synthetic_skill_body", "train_skill", "main"]

_LOOPBACK = {"127.0.0.1", "localhost", "::1"}


@dataclass
class LoadResult:
    clients: int
    duration_s: float
    latencies_ms: list[float] = field(default_factory=list)
    errors: dict[str, int] = field(default_factory=dict)
    load_average: dict[str, float | None] = field(default_factory=dict)
    cpu: dict[str, float] | None = None

    @property
    def requests(self) -> int:
        return len(self.latencies_ms) + sum(self.errors.values())

    @property
    def n_errors(self) -> int:
        return sum(self.errors.values())

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.latencies_ms, q)) if self.latencies_ms else float("nan")

    def summary(self) -> dict[str, Any]:
        return {
            "clients": self.clients,
            "duration_s": round(self.duration_s, 2),
            "requests": self.requests,
            "ok": len(self.latencies_ms),
            "errors": self.n_errors,
            "error_kinds": dict(self.errors),
            "throughput_rps": round(len(self.latencies_ms) / self.duration_s, 1) if self.duration_s else 0.0,
            "p50_ms": round(self.percentile(50), 1),
            "p95_ms": round(self.percentile(95), 1),
            "p99_ms": round(self.percentile(99), 1),
            "max_ms": round(max(self.latencies_ms), 1) if self.latencies_ms else float("nan"),
            "load_average": dict(self.load_average),
            "cpu": None if self.cpu is None else dict(self.cpu),
        }


# ------------------------------------------------------------------------------------------------ machine load


def _load_average() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads), from /proc; 0 if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return 0.0


def _descendants(root: int) -> list[int]:
    """``root`` and every process below it, from /proc (Linux)."""
    parents: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        parents.setdefault(ppid, []).append(int(entry))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(parents.get(pid, ()))
    return out


def _machine_busy_s() -> float:
    """CPU seconds all cores of the machine have spent busy (not idle, not waiting for I/O) since boot."""
    with open("/proc/stat") as f:
        values = [int(v) for v in f.readline().split()[1:]]
    return (sum(values) - values[3] - values[4]) / os.sysconf("SC_CLK_TCK")


class _CpuMeter:
    """CPU used during the run: the server's process tree, this process, and the rest of the machine."""

    def __init__(self, server_pid: int | None) -> None:
        self.server_pid = server_pid
        self._start: tuple[float, float, float, float, list[int]] | None = None

    def _sample(self, pids: list[int]) -> tuple[float, float, float, float]:
        times = os.times()
        api = _proc_cpu_s(self.server_pid) if self.server_pid is not None else 0.0
        return _machine_busy_s(), sum(_proc_cpu_s(p) for p in pids), times.user + times.system, api

    def start(self) -> None:
        if self.server_pid is None or not os.path.exists("/proc/stat"):
            return
        pids = _descendants(self.server_pid)
        self._start = (*self._sample(pids), pids)

    def stop(self) -> dict[str, float] | None:
        if self._start is None:
            return None
        busy0, server0, client0, api0, pids = self._start
        busy1, server1, client1, api1 = self._sample(pids)
        server, client = server1 - server0, client1 - client0
        return {
            "server_s": round(server, 2),
            "api_process_s": round(api1 - api0, 2),
            "workers_s": round(server - (api1 - api0), 2),
            "client_s": round(client, 2),
            "other_s": round(max(0.0, (busy1 - busy0) - server - client), 2),
            "machine_busy_s": round(busy1 - busy0, 2),
            "cores": float(os.cpu_count() or 1),
        }


def synthetic_skill_body(name: str = "load-reach", *, n_demos: int = 4, seed: int = 0) -> dict[str, Any]:
    """A small 2-D, two-phase skill (approach, then a slower final move)."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(n_demos):
        n = int(rng.integers(36, 44))
        s = np.linspace(0.0, 1.0, n)
        x = np.where(s < 0.6, s / 0.6 * 0.8, 0.8 + (s - 0.6) / 0.4 * 0.2) + rng.normal(0, 0.005, n)
        y = np.where(s < 0.6, 0.3 * np.sin(np.pi * s / 0.6), 0.0) + rng.normal(0, 0.005, n)
        demos.append({"positions": np.stack([x, y], axis=1).round(5).tolist()})
    return {
        "name": name,
        "dt": 0.05,
        "demonstrations": demos,
        "config": {"n_phases": 2, "learn_weights": False, "primitive": "promp", "seed": seed},
    }


def train_skill(client: httpx.Client, body: dict[str, Any], *, timeout: float = 300.0) -> dict[str, Any]:
    """Post a skill and poll until it is ready (raises if it fails or times out)."""
    r = client.post("/v1/skills", json=body)
    r.raise_for_status()
    skill_id = r.json()["skill_id"]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        skill = client.get(f"/v1/skills/{skill_id}").json()
        if skill["status"] == "ready":
            return skill
        if skill["status"] == "failed":
            raise RuntimeError(f"training failed: {skill.get('reason')}")
        time.sleep(0.25)
    raise TimeoutError(f"skill {skill_id} not ready after {timeout:.0f} s")


def run_load(
    base_url: str,
    skill_id: str,
    *,
    clients: int = 32,
    duration: float = 30.0,
    goal: list[float] | None = None,
    goal_jitter: float = 0.05,
    api_key: str | None = None,
    seed: int = 0,
    server_pid: int | None = None,
) -> LoadResult:
    """``clients`` threads posting trajectory requests for ``duration`` seconds; the latency of each 201.

    Closed loop: each client (its own connection) sends its next request as soon as the previous one is answered.
    With ``server_pid`` (a local server process) the CPU used by it and its workers is measured too.
    """
    host = urlparse(base_url).hostname
    if host not in _LOOPBACK:
        raise ValueError(f"the load test only targets loopback addresses, not {host!r}")
    result = LoadResult(clients=clients, duration_s=duration)
    lock = threading.Lock()
    stop_at = time.monotonic() + duration
    headers = {"X-API-Key": api_key} if api_key else {}

    def client_loop(index: int) -> None:
        rng = np.random.default_rng(seed + index)
        local_lat: list[float] = []
        local_err: dict[str, int] = {}
        with httpx.Client(base_url=base_url, timeout=60.0, headers=headers) as http:
            while time.monotonic() < stop_at:
                body: dict[str, Any] = {}
                if goal is not None:
                    body["goal"] = (np.asarray(goal) + rng.normal(0.0, goal_jitter, len(goal))).round(4).tolist()
                t0 = time.perf_counter()
                try:
                    r = http.post(f"/v1/skills/{skill_id}/trajectories", json=body)
                    elapsed = (time.perf_counter() - t0) * 1000.0
                    if r.status_code == 201:
                        local_lat.append(elapsed)
                    else:
                        key = f"HTTP {r.status_code}"
                        local_err[key] = local_err.get(key, 0) + 1
                except httpx.HTTPError as exc:
                    key = type(exc).__name__
                    local_err[key] = local_err.get(key, 0) + 1
        with lock:
            result.latencies_ms.extend(local_lat)
            for k, v in local_err.items():
                result.errors[k] = result.errors.get(k, 0) + v

    meter = _CpuMeter(server_pid)
    result.load_average["start_1min"] = _load_average()
    meter.start()
    started = time.monotonic()
    threads = [threading.Thread(target=client_loop, args=(i,), daemon=True) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=duration + 120.0)
    result.duration_s = time.monotonic() - started
    result.cpu = meter.stop()
    result.load_average["end_1min"] = _load_average()
    return result


def _final_mean(client: httpx.Client, skill_id: str) -> list[float]:
    env = client.get(f"/v1/skills/{skill_id}/risk").json()
    return [float(v) for v in env["mean"][-1]]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tools.loadtest", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--clients", type=int, default=32)
    parser.add_argument("--duration", type=float, default=30.0, help="seconds of load (bounded)")
    parser.add_argument("--url", help="an already running server on loopback (else one is started)")
    parser.add_argument("--skill-id", help="a ready skill on --url")
    parser.add_argument("--api-key")
    parser.add_argument("--compute-workers", type=int, default=2)
    parser.add_argument(
        "--worker",
        choices=["separate", "in-process"],
        default="separate",
        help="train the skill in a `cadence worker` process beside an API-only server (default), or in the server",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if not 1 <= args.clients <= 256 or not 0 < args.duration <= 600:
        parser.error("--clients must be in 1..256 and --duration in (0, 600]")

    from service.server import ServerProcess, WorkerProcess

    server = None
    worker = None
    tmp = tempfile.TemporaryDirectory(prefix="cadence-load-")
    try:
        if args.url:
            base = args.url
            if not args.skill_id:
                parser.error("--url needs --skill-id")
        else:
            database = f"sqlite:///{Path(tmp.name) / 'load.sqlite'}"
            env = {"CADENCE_EXECUTOR": "serial", "CADENCE_COMPUTE_WORKERS": str(args.compute_workers)}
            if args.worker == "separate":
                env["CADENCE_SERVE_WORKER"] = "false"
                worker = WorkerProcess(database, env=env, log_path=Path(tmp.name) / "worker.log").start()
            server = ServerProcess(database, env=env, log_path=Path(tmp.name) / "server.log").start()
            base = server.url
        headers = {"X-API-Key": args.api_key} if args.api_key else {}
        with httpx.Client(base_url=base, timeout=120.0, headers=headers) as client:
            skill_id = args.skill_id or train_skill(client, synthetic_skill_body())["skill_id"]
            goal = _final_mean(client, skill_id)
            warm = client.post(f"/v1/skills/{skill_id}/trajectories", json={"goal": goal})
            if warm.status_code != 201:
                sys.stderr.write(f"warm-up request failed: {warm.status_code} {warm.text[:300]}\n")
                return 1
        result = run_load(
            base,
            skill_id,
            clients=args.clients,
            duration=args.duration,
            goal=goal,
            api_key=args.api_key,
            server_pid=server.proc.pid if server is not None and server.proc is not None else None,
        )
    finally:
        if server is not None:
            server.stop()
        if worker is not None:
            worker.stop()
        tmp.cleanup()
    summary = result.summary()
    if args.json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    else:
        sys.stdout.write(
            f"{summary['clients']} clients, {summary['duration_s']} s: {summary['requests']} requests, "
            f"{summary['errors']} errors {summary['error_kinds'] or ''}\n"
            f"throughput {summary['throughput_rps']} req/s; latency p50 {summary['p50_ms']} ms, "
            f"p95 {summary['p95_ms']} ms (goal <= 200 ms), p99 {summary['p99_ms']} ms, max {summary['max_ms']} ms\n"
            f"load average (1 min) {summary['load_average'].get('start_1min')} before, "
            f"{summary['load_average'].get('end_1min')} after\n"
        )
        cpu = summary["cpu"]
        if cpu is not None:
            ok = max(1, summary["ok"])
            per = {k: 1000 * cpu[k] / ok for k in ("server_s", "api_process_s", "workers_s", "client_s")}
            sys.stdout.write(
                f"CPU during the run: server and workers {cpu['server_s']} s ({per['server_s']:.2f} ms per request: "
                f"API process {per['api_process_s']:.2f} ms, compute workers {per['workers_s']:.2f} ms), "
                f"clients {cpu['client_s']} s ({per['client_s']:.2f} ms per request), other processes on the "
                f"machine {cpu['other_s']} s, of {cpu['cores'] * summary['duration_s']:.0f} core-seconds\n"
            )
    return 0 if result.n_errors == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
