"""Latency profile of the planning stack.

Scenario (the issue's targets): a 6-phase UAV skill learned from synthetic demonstrations, asked for a 10 s
trajectory at 50 Hz

- without obstacles (target p95 ≤ 50 ms),
- with two spherical obstacles on the learned path (OMPL + optimisation + Ruckig; target p95 ≤ 300 ms),
- and one receding-horizon MPC step (horizon 25, target median ≤ 10 ms);
- the flagship arm case: the hammer skill (``make demo``'s, ProMP, learned weights) to the demo's goal, with one
  3 cm sphere placed on the conditioned mean at ``n`` positions evenly spread over the middle 80 % of its length
  (100 by default, 20 with ``--quick``): share of feasible plans (target ≥ 95 %), median and p95 planning time.

Cold calls (first use of a CasADi formulation, OMPL import) are reported separately from the warm medians/p95.
Smoothness: mean |jerk| (third differences at 50 Hz) of the default output (Ruckig-certified optimiser solution)
next to the optimiser's own solution and the chained Ruckig segments (``limit_stage="ruckig"``).
Usage: ``python -m benchmarks.profile_planning [--quick] [--skill skill.json]`` (a saved skill makes runs of
different code versions comparable).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from typing import Any

import numpy as np

from benchmarks.evaluation import cpu_model
from core.demos import Demonstration
from core.skill import learn_skill
from planning import Limits, PlanRequest, RecedingHorizonController, Sphere, plan
from planning.executable import PlanOptions
from planning.mpc import DoubleIntegrator
from planning.reference import build_reference

SEED = 7


def six_phase_demos(m: int = 10, dt: float = 0.05, seed: int = SEED) -> list[Demonstration]:
    """Six minimum-jerk legs through jittered waypoints (3-D), ~10 s per demonstration."""
    rng = np.random.default_rng(seed)
    way = np.array(
        [[0, 0, 0], [0, 0, 1.5], [2, 0.5, 1.5], [3, 2, 1.8], [5, 2, 1.5], [6, 0.5, 1.5], [6, 0.5, 0.2]]
    )
    base = np.array([1.5, 2.0, 1.5, 2.0, 1.5, 1.5])
    out = []
    for i in range(m):
        lens = np.maximum((base * rng.uniform(0.85, 1.15, 6) / dt).astype(int), 5)
        pts = way + rng.normal(0, 0.1, way.shape)
        segs = []
        for k in range(6):
            u = np.linspace(0, 1, lens[k], endpoint=False)
            segs.append(pts[k] + (10 * u**3 - 15 * u**4 + 6 * u**5)[:, None] * (pts[k + 1] - pts[k]))
        y = np.concatenate(segs + [pts[-1][None]])
        out.append(Demonstration(y + rng.normal(0, 0.003, y.shape), dt=dt, name=f"six[{i}]"))
    return out


def _stats(values: list[float]) -> dict[str, float]:
    arr = np.asarray(values) * 1e3
    return {
        "median_ms": float(np.median(arr)),
        "p95_ms": float(np.percentile(arr, 95)),
        "max_ms": float(arr.max()),
        "n": int(arr.size),
    }


def profile_planning(quick: bool = True, skill_json: str | None = None) -> dict[str, Any]:
    """Measure the three latencies and the output's smoothness; returns medians/p95 (ms), stage breakdowns."""
    repeats = 5 if quick else 20
    t0 = time.perf_counter()
    if skill_json is not None:
        from core.skill import Skill

        with open(skill_json, encoding="utf-8") as fh:
            skill = Skill.from_json(fh.read())
    else:
        skill = learn_skill(
            six_phase_demos(), n_phases=6, primitive="promp", learn_weights=False, random_state=SEED
        )
    learn_time = time.perf_counter() - t0
    scale = 10.0 / float(np.sum(skill.phase_durations))
    start, goal = [0.0, 0.0, 0.0], [6.2, 0.8, 0.2]
    limits = Limits(velocity=4.0, acceleration=8.0, jerk=80.0)
    free = PlanRequest(start=start, goal=goal, duration_scale=scale, dt=0.02, limits=limits)
    ref = build_reference(skill, free)
    T = ref.t.size
    obstacles = (Sphere(ref.mean[int(0.35 * T)], 0.25), Sphere(ref.mean[int(0.7 * T)], 0.25))
    blocked = PlanRequest(
        start=start,
        goal=goal,
        duration_scale=scale,
        dt=0.02,
        limits=limits,
        obstacles=obstacles,
        planning_time=0.2,
    )
    opts = PlanOptions()
    out: dict[str, Any] = {
        "skill": repr(skill),
        "learn_time_s": learn_time,
        "duration_s": float(ref.t[-1]),
        "samples": int(T),
    }

    def run(request, n):
        cold_t = time.perf_counter()
        cold = plan(skill, request, options=opts)
        cold_t = time.perf_counter() - cold_t
        times, stages, feasible = [], {}, [cold.feasible]
        for _ in range(n):
            s = time.perf_counter()
            tr = plan(skill, request, options=opts)
            times.append(time.perf_counter() - s)
            feasible.append(tr.feasible)
            for k, v in tr.diagnostics.items():
                if k.startswith("time_") and isinstance(v, float):
                    stages.setdefault(k, []).append(v)
        return {
            "cold_ms": cold_t * 1e3,
            **_stats(times),
            "feasible_fraction": float(np.mean(feasible)),
            "stages_median_ms": {k: float(np.median(v) * 1e3) for k, v in stages.items()},
        }

    out["plan_no_obstacles"] = run(free, repeats)
    out["plan_two_obstacles"] = run(blocked, max(3, repeats // 2))

    def mean_jerk(x) -> float:
        h = float(x.t[1] - x.t[0])
        return float(np.mean(np.abs(np.diff(x.position[:-1], n=3, axis=0))) / h**3)

    smooth: dict[str, Any] = {}
    for name, request in (("no_obstacles", free), ("two_obstacles", blocked)):
        row = {}
        for stage in ("certified", "optimiser", "ruckig"):
            x = plan(skill, request, options=dataclasses.replace(opts, limit_stage=stage))
            row[stage] = mean_jerk(x) if x.t.size > 3 else float("nan")
        smooth[name] = row
    out["mean_abs_jerk"] = smooth

    tr = plan(skill, free, options=opts)
    ctrl = RecedingHorizonController(
        tr.t,
        tr.position,
        tr.covariance,
        velocity=tr.velocity,
        model=DoubleIntegrator(3),
        horizon=25,
        dt=0.05,
        limits=limits,
    )
    A, B = DoubleIntegrator(3).matrices(0.02)
    x = np.concatenate([tr.position[0], tr.velocity[0]])
    walls = []
    n_steps = 100 if quick else 400
    for k in range(min(n_steps, tr.t.size - 1)):
        s = time.perf_counter()
        u = ctrl.control(tr.t[k], x)
        walls.append(time.perf_counter() - s)
        x = A @ x + B @ u
    out["mpc_step_h25"] = {
        **_stats(walls[1:]),
        "solver_median_ms": float(np.median(ctrl.stats.solve_times[1:]) * 1e3),
        "cold_ms": walls[0] * 1e3,
        "failures": ctrl.stats.failures,
    }
    out["targets"] = {
        "plan_no_obstacles_p95_ms": 50.0,
        "plan_two_obstacles_p95_ms": 300.0,
        "mpc_step_median_ms": 10.0,
    }
    return out


#: failure classes of the Panda sphere case, by the planner's first reason (first match wins)
PANDA_FAILURE_CLASSES = (
    ("start in collision", "start configuration"),
    ("IK tracking", "could not be followed"),
    ("arm collision", "collides with the arm"),
    ("arm collision", "comes within the arm's margin"),
    ("joint limits", "on the interpolation the controller follows"),
    ("tool clearance", "the tightened clearance is violated"),
    ("tool limits", "after the joint-space change"),
)


def panda_failure_class(reason: str) -> str:
    """The class of a failed Panda plan from its first reason (:data:`PANDA_FAILURE_CLASSES`, else "other")."""
    for name, key in PANDA_FAILURE_CLASSES:
        if key in reason:
            return name
    return "other"


def profile_panda_sphere(
    n_positions: int = 100, radius: float = 0.03, indices: list[int] | None = None
) -> dict[str, Any]:
    """The demo's Panda request with one sphere moved along the learned path; feasibility and planning time.

    ``indices`` plans only those of the ``n_positions`` positions (to iterate on a subset).  A request whose
    start configuration is inside the sphere's margin for every posture the arm planner tries is infeasible by
    definition: it is counted as a failure, and also reported separately (``success_rate_excluding_start``).
    """
    from core.datasets import load_hammer
    from tools.demo import panda_request

    demos = load_hammer(orientation="channel")
    skill = learn_skill(demos, n_phases="auto", primitive="promp", learn_weights=True, random_state=0)
    base = panda_request(skill)
    gen = skill.generate(start=base.start, goal=base.goal)
    mean = np.asarray(gen.mean, dtype=float)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(mean, axis=0), axis=1))])
    fractions = np.linspace(0.1, 0.9, int(n_positions))
    chosen = range(len(fractions)) if indices is None else sorted(set(int(i) for i in indices))
    times, cpu, feasible, routes, reasons, classes, rows = [], [], [], {}, [], {}, []
    load_before = os.getloadavg()[0]
    for i in chosen:
        f = fractions[i]
        # the point at arc-length fraction f of the conditioned mean (the motion dwells at its ends)
        centre = np.array([np.interp(f * arc[-1], arc, mean[:, j]) for j in range(mean.shape[1])])
        request = dataclasses.replace(base, obstacles=(Sphere(center=tuple(centre), radius=radius),))
        s, c = time.perf_counter(), time.process_time()
        tr = plan(skill, request)
        times.append(time.perf_counter() - s)
        cpu.append(time.process_time() - c)
        feasible.append(bool(tr.feasible))
        route = str(tr.diagnostics.get("arm_status", tr.diagnostics.get("stage")))
        routes[route] = routes.get(route, 0) + 1
        row = {"index": int(i), "fraction": float(f), "feasible": bool(tr.feasible), "time_s": times[-1],
               "cpu_s": cpu[-1], "route": route}  # fmt: skip
        if not tr.feasible:
            first = tr.reasons[0] if tr.reasons else "?"
            kind = panda_failure_class(first)
            classes[kind] = classes.get(kind, 0) + 1
            reasons.append(f"sphere at {f:.0%} of the path [{kind}]: {first}")
            row["reason"] = first
        rows.append(row)
    n_start = classes.get("start in collision", 0)
    n = len(feasible)
    return {
        "n_positions": int(n),
        "radius_m": radius,
        "success_rate": float(np.mean(feasible)) if n else float("nan"),
        "success_rate_excluding_start": float(np.sum(feasible) / (n - n_start)) if n > n_start else float("nan"),
        "start_in_collision": int(n_start),
        **_stats(times),
        # CPU time of the planning process (the tool-space OMPL workers not included): the figure to compare on a
        # shared machine, where the wall clock also counts waiting for a core
        "cpu_median_ms": float(np.median(cpu) * 1e3) if cpu else float("nan"),
        "cpu_p95_ms": float(np.percentile(cpu, 95) * 1e3) if cpu else float("nan"),
        "load_1min": [float(load_before), float(os.getloadavg()[0])],
        "routes": routes,
        "failure_classes": classes,
        "failures": reasons,
        "positions": rows,
    }


def figures(
    quick: bool = False,
    skill_json: str | None = None,
    panda_positions: int | None = None,
    panda_only: bool = False,
    panda_indices: list[int] | None = None,
) -> dict[str, Any]:
    """The part's figures for ``cadence bench profile --out``: :func:`profile_planning`, the Panda sphere case
    (``panda_positions``, default 20 quick / 100 full; 0 skips it; ``panda_indices`` a subset of them;
    ``panda_only`` skips the UAV part) and the CPU model."""
    res: dict[str, Any] = {} if panda_only else profile_planning(quick=quick, skill_json=skill_json)
    n_pos = panda_positions if panda_positions is not None else (20 if quick else 100)
    # 0: skip the Panda case
    res["panda_sphere"] = profile_panda_sphere(n_pos, indices=panda_indices) if n_pos > 0 else None
    res["cpu"] = cpu_model()
    return res


def print_table(res: dict[str, Any]) -> int:
    """Print the part's table from :func:`figures`' dict; 0."""
    print(f"CPU: {res['cpu']}")
    if "skill" not in res:  # --panda-only
        return _print_panda(res["panda_sphere"])
    print(
        f"skill: {res['skill']} (learned in {res['learn_time_s']:.1f} s); "
        f"{res['duration_s']:.2f} s at 50 Hz, "
        f"{res['samples']} samples"
    )
    for key, target in (("plan_no_obstacles", 50.0), ("plan_two_obstacles", 300.0)):
        r = res[key]
        print(
            f"{key:20s} median {r['median_ms']:7.1f} ms  p95 {r['p95_ms']:7.1f} ms  "
            f"(target p95 ≤ {target:.0f})"
            f"  cold {r['cold_ms']:.0f} ms  feasible {r['feasible_fraction']:.0%}"
        )
        print("    stages: " + ", ".join(f"{k[5:]} {v:.1f}" for k, v in r["stages_median_ms"].items()))
    for key, row in res["mean_abs_jerk"].items():
        print(
            f"mean |jerk| {key:14s} default (certified) {row['certified']:6.2f}  optimiser {row['optimiser']:6.2f}"
            f"  chained Ruckig {row['ruckig']:6.2f} m/s³"
        )
    m = res["mpc_step_h25"]
    print(
        f"{'mpc_step_h25':20s} median {m['median_ms']:7.2f} ms  p95 {m['p95_ms']:7.2f} ms  "
        "(target median ≤ 10)"
        f"  solver {m['solver_median_ms']:.2f} ms  failures {m['failures']}"
    )
    return _print_panda(res["panda_sphere"])


def _print_panda(pa: dict[str, Any] | None) -> int:
    if pa is None:
        print(f"{'panda_sphere':20s} skipped (--panda-positions 0)")
        return 0
    print(
        f"{'panda_sphere':20s} median {pa['median_ms']:7.1f} ms  p95 {pa['p95_ms']:7.1f} ms  "
        f"feasible {pa['success_rate']:.0%} of {pa['n_positions']} sphere positions (target ≥ 95 %)"
    )
    if "cpu_median_ms" in pa:
        print(f"    CPU time (planning process): median {pa['cpu_median_ms']:.1f} ms  p95 {pa['cpu_p95_ms']:.1f} ms; "
              f"1-minute load average {pa['load_1min'][0]:.1f} before, {pa['load_1min'][1]:.1f} after")  # fmt: skip
    print(
        f"    start in collision (infeasible by definition): {pa['start_in_collision']}; "
        f"feasible among the others {pa['success_rate_excluding_start']:.0%}"
    )
    print("    routes: " + ", ".join(f"{k}: {v}" for k, v in pa["routes"].items()))
    print("    failures: " + (", ".join(f"{k}: {v}" for k, v in pa["failure_classes"].items()) or "none"))
    for line in pa["failures"]:
        print(f"    infeasible: {line}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--json", action="store_true", help="print the raw dict as JSON")
    parser.add_argument("--skill", default=None, help="a saved Skill JSON instead of learning one")
    parser.add_argument("--panda-positions", type=int, default=None, help="Panda case sphere positions (0: skip)")
    parser.add_argument("--panda-only", action="store_true", help="only the Panda sphere case")
    parser.add_argument(
        "--panda-indices", default=None, help="comma-separated indices of the Panda positions to plan (a subset)"
    )
    args = parser.parse_args(argv)
    indices = [int(x) for x in args.panda_indices.split(",")] if args.panda_indices else None
    res = figures(quick=args.quick, skill_json=args.skill, panda_positions=args.panda_positions,
                  panda_only=args.panda_only, panda_indices=indices)  # fmt: skip
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    return print_table(res)


if __name__ == "__main__":
    raise SystemExit(main())
