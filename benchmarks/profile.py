"""``cadence bench profile``: every performance benchmark of the project, one after the other.

Each part is its own module with a ``main(argv)`` that prints its table (and can be run alone with
``python -m benchmarks.profile_<part>``):

- ``frontend``     saliency + keyframes on a 3-D trajectory of T = 2900 (paper Table 2: 34 ms; goal ≤ 3.4 ms);
- ``hsmm``         forward–backward per EM iteration, Viterbi, peak RSS, doubling slopes, gaussian-hsmm ratio;
- ``calibration``  time per CMA-ES objective call (paper 0.68 s; goal ≤ 0.07 s);
- ``learn``        learn_skill(n_phases="auto") end to end, M = 24, T ≈ 3000 (paper 75 s; goal ≤ 7.5 s, ≤ 300 MB);
- ``planning``     plan() latency without / with obstacles, one receding-horizon MPC step;
- ``simulation``   closed-loop real-time factors (UAV and car with MPC, Panda with computed torque).

Usage: ``cadence bench profile [--quick] [--only frontend,hsmm,...]``.
"""

from __future__ import annotations

import argparse
import importlib
import time
from collections.abc import Sequence

PARTS = ("frontend", "hsmm", "calibration", "learn", "planning", "simulation")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cadence bench profile", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smaller problems and fewer repeats")
    parser.add_argument("--only", default=",".join(PARTS), help=f"comma-separated subset of {', '.join(PARTS)}")
    args = parser.parse_args(list(argv) if argv is not None else None)
    parts = [p.strip() for p in args.only.split(",") if p.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        parser.error(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    code = 0
    for part in parts:
        module = importlib.import_module(f"benchmarks.profile_{part}")
        print(f"\n=== {part} ===", flush=True)
        started = time.perf_counter()
        rc = module.main(["--quick"] if args.quick and part != "frontend" else [])
        print(f"({part}: {time.perf_counter() - started:.1f} s)", flush=True)
        code = code or int(rc or 0)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
