"""Service load profile: ``python -m tools.loadtest`` (its own server on loopback) run several times, medians.

Each run starts a fresh API server, a ``cadence worker`` and a temporary SQLite database (``tools/loadtest.py``),
trains the small synthetic skill and lets 32 closed-loop clients post trajectory requests for 30 s; it reports
errors, throughput, latency percentiles and the CPU seconds per request of the server (API process and compute
workers) and of the clients.  The goal is p95 ≤ 200 ms.  ``--quick``: one 10 s run.

Run: ``python -m benchmarks.profile_service [--quick] [--runs R] [--duration S] [--clients C]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["GOAL", "profile_service", "figures", "print_table", "main"]

GOAL = {"p95_ms": 200.0}


def _one_run(clients: int, duration: float) -> dict[str, Any]:
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, "-m", "tools.loadtest", "--json", "--clients", str(clients), "--duration", str(duration)],
        cwd=root, capture_output=True, text=True, env=dict(os.environ, PYTHONWARNINGS="ignore"), check=False,
    )
    try:  # exit code 1 means some requests failed; the summary is still printed
        summary: dict[str, Any] = json.loads(proc.stdout[proc.stdout.index("{"):])
    except ValueError as exc:
        raise RuntimeError(f"tools.loadtest gave no summary (exit {proc.returncode}):\n{proc.stderr[-2000:]}") from exc
    return summary


def _per_request_ms(run: dict[str, Any], key: str) -> float | None:
    cpu = run.get("cpu")
    return None if cpu is None else 1000.0 * float(cpu[key]) / max(1, int(run["ok"]))


def profile_service(runs: int = 3, clients: int = 32, duration: float = 30.0) -> dict[str, Any]:
    """``runs`` load-test runs; every run's summary and the medians over runs."""
    if runs < 1 or clients < 1 or duration <= 0:
        raise ValueError(f"runs and clients must be ≥ 1 and duration > 0, not {runs}, {clients}, {duration}")
    summaries = [_one_run(clients, duration) for _ in range(runs)]
    kinds = ("server", "api_process", "workers", "client")
    for s in summaries:
        s["cpu_per_request_ms"] = {k: _per_request_ms(s, f"{k}_s") for k in kinds}

    def med(values: list[float | None]) -> float | None:
        vals = [v for v in values if v is not None]
        return float(np.median(vals)) if vals else None

    return {
        "clients": clients,
        "duration_s": duration,
        "runs": summaries,
        "errors": int(sum(s["errors"] for s in summaries)),
        "median": {
            "throughput_rps": med([s["throughput_rps"] for s in summaries]),
            "p50_ms": med([s["p50_ms"] for s in summaries]),
            "p95_ms": med([s["p95_ms"] for s in summaries]),
            **{f"{k}_cpu_ms_per_request": med([s["cpu_per_request_ms"][k] for s in summaries])
               for k in kinds},
        },
        "goal": dict(GOAL),
    }


def figures(quick: bool = False) -> dict[str, Any]:
    """The part's figures for ``cadence bench profile --out``: 3 runs of 30 s (quick: one of 10 s), 32 clients."""
    return profile_service(runs=1, duration=10.0) if quick else profile_service()


def print_table(res: dict[str, Any]) -> int:
    """Print one line per run and the medians; 0 when no request failed."""
    for i, s in enumerate(res["runs"], 1):
        per = s["cpu_per_request_ms"]
        cpu = "" if per["server"] is None else (
            f"; CPU per request: server {per['server']:.2f} ms (API {per['api_process']:.2f}, workers "
            f"{per['workers']:.2f}), clients {per['client']:.2f} ms, other processes {s['cpu']['other_s']} s")
        print(f"run {i}: {s['clients']} clients, {s['duration_s']} s: {s['requests']} requests, {s['errors']} errors, "
              f"{s['throughput_rps']} req/s, p50 {s['p50_ms']} ms, p95 {s['p95_ms']} ms, p99 {s['p99_ms']} ms; "
              f"load average {s['load_average'].get('start_1min')} → {s['load_average'].get('end_1min')}{cpu}")
    m = res["median"]
    verdict = "meets" if m["p95_ms"] <= GOAL["p95_ms"] else "MISSES"
    print(f"median of {len(res['runs'])}: {m['throughput_rps']} req/s, p50 {m['p50_ms']} ms, p95 {m['p95_ms']} ms "
          f"— {verdict} the p95 ≤ {GOAL['p95_ms']:g} ms goal; {res['errors']} errors in all")
    return 0 if res["errors"] == 0 else 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one 10 s run")
    parser.add_argument("--runs", type=int, default=None)
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--clients", type=int, default=32)
    args = parser.parse_args(list(argv) if argv is not None else None)
    runs = args.runs if args.runs is not None else (1 if args.quick else 3)
    duration = args.duration if args.duration is not None else (10.0 if args.quick else 30.0)
    return print_table(profile_service(runs, args.clients, duration))


if __name__ == "__main__":
    raise SystemExit(main())
