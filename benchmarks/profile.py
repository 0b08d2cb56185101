"""``cadence bench profile``: every performance benchmark of the project, one after the other.

Each part is its own module with a ``main(argv)`` that prints its table (and can be run alone with
``python -m benchmarks.profile_<part>``):

- ``frontend``     saliency + keyframes on a 3-D trajectory of T = 2900 (paper Table 2: 34 ms; goal ≤ 3.4 ms);
- ``hsmm``         forward–backward per EM iteration, Viterbi, peak RSS, doubling slopes, gaussian-hsmm ratio;
- ``calibration``  time per CMA-ES objective call (paper 0.68 s; goal ≤ 0.07 s);
- ``learn``        learn_skill(n_phases="auto") end to end, M = 24, T ≈ 3000 (paper 75 s; goal ≤ 7.5 s, ≤ 300 MB);
- ``planning``     plan() latency without / with obstacles, one receding-horizon MPC step;
- ``simulation``   closed-loop real-time factors (UAV and car with MPC, Panda with computed torque);
- ``service``      ``tools.loadtest``: 32 clients for 30 s on loopback, three runs (p95 goal ≤ 200 ms).

Each module also has ``figures(quick) -> dict`` (what its table shows) and ``print_table(dict)``.

Usage: ``cadence bench profile [--quick] [--only frontend,hsmm,...] [--panda-positions N] [--out F.json]``: ``--out``
writes every figure as JSON, with the CPU model, the Python version, the date and the load average before and
after each part.  ``cadence bench profile --readme README.md [--out docs/performance.json]`` runs nothing and
rewrites the README's block between ``<!-- performance:begin -->`` and ``<!-- performance:end -->`` from the JSON
(:func:`benchmarks.profile_readme.readme_block`; ``tests/test_readme.py`` fails when the two disagree).
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import json
import os
import platform
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

PARTS = ("frontend", "hsmm", "calibration", "learn", "planning", "simulation", "service")


def _jsonable(value: Any) -> Any:
    """``json.dumps`` fallback for numpy scalars and arrays."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _now() -> str:
    return dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def run(parts: Sequence[str], quick: bool = False, out: Path | None = None,
        panda_positions: int | None = None) -> tuple[int, dict[str, Any]]:
    """Run ``parts`` one after the other, printing each table; the exit code and the report (written to ``out``
    after every part, so an interrupted run keeps what it measured).  ``panda_positions`` is passed to the
    planning part (sphere positions of its Panda case; ``None``: its default, 0: skip it)."""
    from benchmarks.evaluation import cpu_model

    report: dict[str, Any] = {
        "cpu": cpu_model(), "cpu_count": os.cpu_count(), "python": platform.python_version(),
        "machine": platform.machine(), "quick": bool(quick), "panda_positions": panda_positions, "started": _now(),
        "finished": None, "parts": {},
    }
    code = 0
    for part in parts:
        module = importlib.import_module(f"benchmarks.profile_{part}")
        print(f"\n=== {part} ===", flush=True)
        entry: dict[str, Any] = {"started": _now(), "load_average_before": _load()}
        started = time.perf_counter()
        options = {"panda_positions": panda_positions} if part == "planning" else {}
        figures = module.figures(quick=quick, **options)
        entry["seconds"] = round(time.perf_counter() - started, 1)
        entry["load_average_after"] = _load()
        entry["figures"] = figures
        rc = module.print_table(figures)
        print(f"({part}: {entry['seconds']:.1f} s; load average {entry['load_average_before'][0]:.2f} before, "
              f"{entry['load_average_after'][0]:.2f} after)", flush=True)
        code = code or int(rc or 0)
        report["parts"][part] = entry
        report["finished"] = _now()
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(report, indent=1, default=_jsonable) + "\n")
    return code, report


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cadence bench profile", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smaller problems and fewer repeats")
    parser.add_argument("--only", default=",".join(PARTS), help=f"comma-separated subset of {', '.join(PARTS)}")
    parser.add_argument("--out", type=Path, default=None, help="write every figure to this JSON file")
    parser.add_argument("--readme", type=Path, default=None,
                        help="run nothing: rewrite this README's performance block from --out "
                             "(default docs/performance.json)")
    parser.add_argument("--panda-positions", type=int, default=None,
                        help="sphere positions of the planning part's Panda case (default 20 quick / 100; 0 skips it)")
    args = parser.parse_args(list(argv) if argv is not None else None)
    if args.readme is not None:
        from benchmarks.profile_readme import rewrite_readme

        rewrite_readme(args.readme, args.out or Path("docs/performance.json"))
        return 0
    parts = [p.strip() for p in args.only.split(",") if p.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        parser.error(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    return run(parts, quick=args.quick, out=args.out, panda_positions=args.panda_positions)[0]


if __name__ == "__main__":
    raise SystemExit(main())
