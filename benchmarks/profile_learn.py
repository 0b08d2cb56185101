"""End to end: ``learn_skill(n_phases="auto")`` on a UAV-Sim-sized problem (M = 24, T ≈ 3000; the paper: 75 s).

``python -m benchmarks.profile_learn [--quick] [--repeats R]`` runs each repeat in a fresh process (so the peak
RSS is the run's own) and prints, per repeat, the wall time of ``core.segment(..., n_phases="auto")`` and of the
whole ``learn_skill``, N* against the true N, and the peak RSS; then the medians, the CPU model and the load
average.  The goal (issue: 10× the paper) is ≤ 7.5 s and ≤ 300 MB on the 2-core development machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.evaluation import cpu_model

PAPER = {"learn_s": 75.0}
GOAL = {"learn_s": 7.5, "peak_rss_mb": 300.0}

_CHILD = r"""
import json, resource, sys, time, warnings
warnings.filterwarnings("ignore")
from benchmarks.domains import uav
from core import learn_skill, segment
quick = sys.argv[1] == "1"
data = uav(n_subjects=2, demos_per_subject=3, seed=7) if quick else uav(seed=7)
demos = list(data.demos)
t0 = time.perf_counter(); seg = segment(demos, n_phases="auto"); t_seg = time.perf_counter() - t0
t0 = time.perf_counter(); skill = learn_skill(demos, n_phases="auto"); t_all = time.perf_counter() - t0
print(json.dumps(dict(segment_s=t_seg, learn_s=t_all, n_star=int(skill.n_phases), n_true=int(data.n_phases),
                      n_demos=len(demos), n_samples=int(sum(len(d.positions) for d in demos) / len(demos)),
                      peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)))
"""


def profile_learn(quick: bool = False, repeats: int = 3, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run ``repeats`` fresh-process repeats (``log`` gets one line per repeat) and return every run, the medians
    (``segment_s``, ``learn_s``, ``peak_rss_mb``), the goals, the paper's figure, the CPU model and the load
    average at the end."""
    root = Path(__file__).resolve().parents[1]
    runs = []
    for i in range(max(1, repeats)):
        out = subprocess.run([sys.executable, "-c", _CHILD, "1" if quick else "0"], cwd=root, check=True,
                             capture_output=True, text=True, env=dict(os.environ, PYTHONWARNINGS="ignore"))
        run = json.loads(out.stdout.strip().splitlines()[-1])
        runs.append(run)
        log(f"repeat {i + 1}: segment(auto) {run['segment_s']:.2f} s, learn_skill(auto) {run['learn_s']:.2f} s, "
            f"N* = {run['n_star']} (true {run['n_true']}), peak RSS {run['peak_rss_mb']:.0f} MB "
            f"(M = {run['n_demos']}, T ≈ {run['n_samples']})")
    med = {k: float(np.median([r[k] for r in runs])) for k in ("segment_s", "learn_s", "peak_rss_mb")}
    return {"runs": runs, "median": med, "goal": dict(GOAL), "paper": dict(PAPER), "cpu": cpu_model(),
            "load_average": list(os.getloadavg())}


def figures(quick: bool = False) -> dict[str, Any]:
    """The part's figures for ``cadence bench profile --out`` (:func:`profile_learn`, 3 repeats)."""
    return profile_learn(quick, log=lambda line: print(line, flush=True))


def print_table(res: dict[str, Any]) -> int:
    """Print the part's summary line from :func:`figures`' dict (the per-repeat lines are printed as they run); 0."""
    med = res["median"]
    print(f"median: segment(auto) {med['segment_s']:.2f} s, learn_skill(auto) {med['learn_s']:.2f} s "
          f"(goal ≤ {res['goal']['learn_s']:g} s; paper {res['paper']['learn_s']:g} s), peak RSS "
          f"{med['peak_rss_mb']:.0f} MB (goal ≤ {res['goal']['peak_rss_mb']:g} MB); "
          f"{res['cpu']}, load average {res['load_average'][0]:.1f}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="M = 6 instead of 24")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(list(argv) if argv is not None else None)
    return print_table(profile_learn(args.quick, args.repeats, log=lambda line: print(line, flush=True)))


if __name__ == "__main__":
    raise SystemExit(main())
