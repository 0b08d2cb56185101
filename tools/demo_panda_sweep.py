"""The demo's Panda request with its sphere moved below the path: where the arm must detour, and what it costs.

    python -m tools.demo_panda_sweep [--below 0.08 0.065 0.05 ...] [--closed-loop]

``make demo``'s stage 4 (:func:`tools.demo.panda_request`) puts a 3 cm sphere :data:`tools.demo.SPHERE_OFFSET`
below the tight point of the hammer skill's path, chosen where the arm on its IK joints comes inside its margin
of the sphere and a joint-space detour holding the tool's pose plans on the first attempt.  The place depends on
the learned skill: after a change to segmentation or learning, this sweep shows which offsets still do that.  It
learns the hammer skill as the demo does and plans the request once per offset (the sphere ``d`` m below the
tight point), printing one row each: feasible, the arm's route and its IK clearance (negative: a detour is
needed), the planned clearance, the joint-space planner's iterations, plan()'s clearance retry, the largest angle
between the tool's orientation on the planned joints and the planned one, the wall and CPU time of the plan and,
with ``--closed-loop``, the MuJoCo check (collisions, orientation RMSE / max, goal error).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from tools.demo import arm_route

DEFAULT_BELOW = (0.08, 0.07, 0.065, 0.06, 0.055, 0.052, 0.05, 0.048, 0.045, 0.04)


def sweep_row(skill: Any, below: float, *, closed_loop: bool = False) -> dict[str, Any]:
    """Plan the demo's request with the sphere ``below`` m under the tight point; the figures of one row."""
    from planning import plan
    from tools.demo import panda_request

    request = panda_request(skill, offset=(0.0, 0.0, -float(below)))
    wall, cpu = time.perf_counter(), time.process_time()
    tr = plan(skill, request)
    row: dict[str, Any] = {"below_m": float(below), "feasible": bool(tr.feasible), "plan_wall_s":
                           time.perf_counter() - wall, "plan_cpu_s": time.process_time() - cpu,
                           "route": arm_route(tr.diagnostics), "iterations": tr.diagnostics.get("arm_ompl_iterations"),
                           "reason": tr.reasons[0] if tr.reasons else None}  # fmt: skip
    if closed_loop and tr.feasible:
        from planning.closed_loop import check
        from robots.simulation import SimulationOptions

        r = check(tr, options=SimulationOptions(seed=0))
        row["closed_loop"] = {"success": bool(r.success), "collisions": int(r.collisions),
                              "orientation_rmse_deg": r.orientation_rmse_deg,
                              "max_orientation_deviation_deg": r.max_orientation_deviation_deg,
                              "goal_error_m": float(r.goal_error), "goal_orientation_error_deg":
                              r.goal_orientation_error_deg}  # fmt: skip
    return row


def format_row(row: dict[str, Any]) -> str:
    """One printed line for :func:`sweep_row`'s dict."""

    def mm(x: float | None) -> str:
        return "-" if x is None else f"{1000 * x:.1f} mm"

    route = row["route"] or {}
    retry = route.get("clearance_retry_m")
    ori = route.get("orientation_error_deg")
    iterations = "-" if row["iterations"] is None else str(row["iterations"])
    parts = [
        f"{100 * row['below_m']:5.1f} cm below: {'feasible' if row['feasible'] else 'INFEASIBLE'}",
        f"route '{route.get('status', '-')}'",
        f"IK clearance {mm(route.get('ik_clearance_m'))}",
        f"planned {mm(route.get('clearance_m'))}",
        f"iterations {iterations}",
        f"retry {'-' if retry is None else f'+{100 * retry:.0f} cm'}",
        f"orientation {'-' if ori is None else f'{ori:.2f}°'}",
        f"plan {row['plan_wall_s']:.1f} s wall / {row['plan_cpu_s']:.1f} s CPU",
    ]
    line = ", ".join(parts)
    loop = row.get("closed_loop")
    if loop is not None:
        line += (
            f"; MuJoCo {'success' if loop['success'] else 'FAILED'}, collisions {loop['collisions']}, orientation "
            f"RMSE {loop['orientation_rmse_deg']:.2f}° max {loop['max_orientation_deviation_deg']:.2f}°, goal "
            f"{1000 * loop['goal_error_m']:.1f} mm / {loop['goal_orientation_error_deg']:.2f}°"
        )
    if row["reason"]:
        line += f"; {row['reason']}"
    return line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--below", type=float, nargs="+", default=list(DEFAULT_BELOW),
                        help="distances (m) of the sphere below the tight point")  # fmt: skip
    parser.add_argument("--closed-loop", action="store_true", help="also run each feasible plan in MuJoCo")
    args = parser.parse_args(argv)
    if any(not (0.0 <= b < 1.0) for b in args.below):
        parser.error("--below takes distances in metres between 0 and 1")
    from core.datasets import load_hammer
    from core.skill import learn_skill
    from tools.demo import SPHERE_OFFSET

    skill = learn_skill(load_hammer(), n_phases="auto", primitive="promp", learn_weights=True, random_state=0)
    print(f"hammer skill: N = {skill.n_phases}; the demo's sphere: {100 * -SPHERE_OFFSET[2]:.1f} cm below", flush=True)
    for below in args.below:
        print(format_row(sweep_row(skill, below, closed_loop=args.closed_loop)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
