"""Profile of the weight self-calibration objective (Sec 2.2.4; Table 2's "CMA-ES t_J × E" column).

The paper reports 0.68 s per objective call × 24 calls for UAV-Sim (M = 24 demonstrations, T = 2900 samples,
N = 6 phases); our goal is ≤ 0.07 s per call on the same problem size.  This script builds a synthetic problem of
that size (3-D point-to-point moves through jittered waypoints, random phase durations, 100 Hz), times one
objective call and its stages, and runs a short calibration:

- ``stages``: saliency fusion, keyframes, HSMM fit (the objective's options), Viterbi, resampling + SOD — medians
  over ``repeats`` calls at different weights;
- ``per_call``: median wall time of a whole J(w) evaluation (:func:`core.segmentation.calibration.sod_objective`);
- ``calibration``: ``calibrate_weights`` with the default budget (25 calls) — calls, time per call, wall time.

Usage::

    python -m benchmarks.profile_calibration            # full size (M=24, T=2900, N=6)
    python -m benchmarks.profile_calibration --quick    # M=6, T=600, N=4, for CI
    python -m benchmarks.profile_calibration --executor local:2 --json out.json

Timings depend on the machine and its load; BLAS is limited to one thread per process (as in the paper).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

from core.demos import Demonstration  # noqa: E402

PAPER_SECONDS_PER_CALL = 0.68
PAPER_CALLS = 24
GOAL_SECONDS_PER_CALL = 0.07
FULL = {"m": 24, "n_samples": 2900, "n_phases": 6, "dims": 3}
QUICK = {"m": 6, "n_samples": 600, "n_phases": 4, "dims": 3}


def synthetic_problem(m: int, n_samples: int, n_phases: int, dims: int = 3, *, seed: int = 0,
                      dt: float = 0.01) -> list[Demonstration]:
    """M demonstrations of ``n_samples`` samples: minimum-jerk moves between N + 1 jittered waypoints."""
    rng = np.random.default_rng(seed)
    way = rng.normal(0.0, 1.0, size=(n_phases + 1, dims))
    demos = []
    for i in range(m):
        lens = np.maximum((rng.dirichlet(np.full(n_phases, 20.0)) * n_samples).astype(int), 10)
        lens[-1] = n_samples - lens[:-1].sum()
        pts = way + rng.normal(0.0, 0.05, way.shape)
        pieces = []
        for k in range(n_phases):
            u = np.linspace(0.0, 1.0, lens[k], endpoint=False)
            q = 10 * u**3 - 15 * u**4 + 6 * u**5
            pieces.append(pts[k] + q[:, None] * (pts[k + 1] - pts[k]))
        y = np.concatenate(pieces) + rng.normal(0.0, 0.002, (n_samples, dims))
        demos.append(Demonstration(y, dt=dt, name=f"synthetic[{i}]"))
    return demos


def _stage_times(inputs: Any, weights: np.ndarray, n_phases: int, hsmm_options: dict[str, Any]) -> dict[str, float]:
    from core.alignment import resample_on_semantic_nodes
    from core.hsmm import HSMM
    from core.keyframes import extract_keyframes
    from core.metrics import structural_dispersion
    from core.segmentation import keyframe_boundaries

    out: dict[str, float] = {}
    t0 = time.perf_counter()
    scores = inputs.saliency(weights)
    out["saliency"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    keyframes = [extract_keyframes(s, d.positions) for s, d in zip(scores, inputs.demos)]
    d_min = int(hsmm_options.get("min_duration", 1))
    init = [  # the least-squares rule of core.segmentation.align
        keyframe_boundaries(k.indices, X.shape[0], n_phases, X, d_min)
        for k, X in zip(keyframes, inputs.base_observations)
    ]
    out["keyframes"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    obs = inputs.observations(weights, scores=scores)
    model = HSMM(n_phases, **hsmm_options).fit(obs, init_boundaries=init)
    out["hsmm_fit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    bnd = [model.decode(X).boundaries for X in obs]
    out["viterbi"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    structural_dispersion([resample_on_semantic_nodes(d.positions, b, 50) for d, b in zip(inputs.demos, bnd)])
    out["sod"] = time.perf_counter() - t0
    return out


def profile_calibration(quick: bool = False, *, repeats: int | None = None, executor: str | None = None,
                        seed: int = 0, calibrate: bool = True) -> dict[str, Any]:
    """Time the calibration objective and a short calibration; returns a JSON-ready dict of figures.

    Parameters
    ----------
    quick : bool
        Small problem (M=6, T=600, N=4) instead of the paper's UAV-Sim size (M=24, T=2900, N=6).
    repeats : int, optional
        Objective calls timed for the medians (default 3 quick, 5 full).
    executor : str, optional
        Executor spec of the calibration run (default: in process).
    calibrate : bool
        Also run ``calibrate_weights`` with its default budget.
    """
    from core.segmentation import build_inputs
    from core.segmentation.calibration import DEFAULT_OBJECTIVE_HSMM_OPTIONS, calibrate_weights, sod_objective, softmax

    size = QUICK if quick else FULL
    reps = repeats if repeats is not None else (3 if quick else 5)
    demos = synthetic_problem(size["m"], size["n_samples"], size["n_phases"], size["dims"], seed=seed)
    t0 = time.perf_counter()
    inputs = build_inputs(demos)
    build_time = time.perf_counter() - t0
    hsmm_options = dict(DEFAULT_OBJECTIVE_HSMM_OPTIONS, random_state=seed)
    rng = np.random.default_rng(seed)
    weights = [np.full(4, 0.25)] + [softmax(rng.normal(size=4)) for _ in range(reps)]
    # Warm-up (numba kernels loaded from cache, lazy imports) — not timed.
    sod_objective(inputs, weights[0], size["n_phases"], hsmm_options=hsmm_options)
    calls, stages = [], []
    for w in weights[1:]:
        t0 = time.perf_counter()
        sod_objective(inputs, w, size["n_phases"], hsmm_options=hsmm_options)
        calls.append(time.perf_counter() - t0)
        stages.append(_stage_times(inputs, w, size["n_phases"], hsmm_options))
    result: dict[str, Any] = {
        "problem": dict(size, dt=0.01, seed=seed),
        "objective_hsmm_options": hsmm_options,
        "build_inputs_s": build_time,
        "per_call_s": {"median": statistics.median(calls), "min": min(calls), "max": max(calls), "n": len(calls)},
        "stages_s": {k: statistics.median(s[k] for s in stages) for k in stages[0]},
        "paper_s_per_call": PAPER_SECONDS_PER_CALL,
        "goal_s_per_call": GOAL_SECONDS_PER_CALL,
        "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    if calibrate:
        cal = calibrate_weights(inputs, size["n_phases"], random_state=seed, executor=executor)
        result["calibration"] = {
            "n_calls": cal.n_calls, "time_per_call_s": cal.time_per_call, "wall_time_s": cal.wall_time,
            "wall_per_call_s": cal.wall_time / max(cal.n_calls, 1), "weights": cal.weights.tolist(),
            "sod_equal_weights": cal.initial_sod, "sod_learned": cal.sod, "stop_reasons": cal.stop_reasons,
            "executor": executor or "in-process",
        }
    return result


def _format(res: dict[str, Any]) -> str:
    p = res["problem"]
    lines = [
        f"calibration objective profile: M={p['m']} T={p['n_samples']} N={p['n_phases']} d={p['dims']} "
        f"(cpu_count={res['cpu_count']}, load={res['load_average']})",
        f"  build_inputs (once, features cached): {res['build_inputs_s']:.3f} s",
        f"  J(w) per call: median {res['per_call_s']['median']:.3f} s "
        f"[{res['per_call_s']['min']:.3f}, {res['per_call_s']['max']:.3f}] over {res['per_call_s']['n']} calls "
        f"(paper {res['paper_s_per_call']} s, goal ≤ {res['goal_s_per_call']} s)",
        "  stages (median s): " + ", ".join(f"{k} {v:.3f}" for k, v in res["stages_s"].items()),
    ]
    if "calibration" in res:
        c = res["calibration"]
        lines.append(
            f"  calibrate_weights ({c['executor']}): {c['n_calls']} calls, {c['time_per_call_s']:.3f} s per call, "
            f"wall {c['wall_time_s']:.2f} s ({c['wall_per_call_s']:.3f} s per call), SOD {c['sod_equal_weights']:.4f}"
            f" → {c['sod_learned']:.4f}, w* = {np.round(c['weights'], 3).tolist()}, stop {c['stop_reasons']}"
        )
    return "\n".join(lines)


def figures(quick: bool = False) -> dict[str, Any]:
    """The part's figures for ``cadence bench profile --out`` (:func:`profile_calibration`, default options)."""
    return profile_calibration(quick)


def print_table(res: dict[str, Any]) -> int:
    """Print the part's table from :func:`figures`' dict; 0."""
    print(_format(res))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small problem (M=6, T=600, N=4)")
    parser.add_argument("--repeats", type=int, default=None, help="objective calls timed")
    parser.add_argument("--executor", default=None, help="executor spec for the calibration run, e.g. local:2")
    parser.add_argument("--no-calibrate", action="store_true", help="only time single objective calls")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args(argv)
    res = profile_calibration(args.quick, repeats=args.repeats, executor=args.executor, seed=args.seed,
                              calibrate=not args.no_calibrate)
    print_table(res)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
