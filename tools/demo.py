"""``cadence demo`` / ``make demo``: the main job on the bundled real data, end to end.

Stages (each prints what it found and writes its figure into the output folder):

1. front-end (Sec 2.2): the six hammering demonstrations → saliency and keyframes per demo (Fig. 2/10 style);
2. segmentation (Sec 2.3, 3.10): joint HSMM, the chosen N and the boundaries per demo (Fig. 11, Fig. 13);
3. skill (Sec 2.4): a ProMP skill with the tool's orientation (the demonstrations' full poses), generated to a
   new goal (Fig. 6 style);
4. planning and closed-loop check: the trajectory planned around an obstacle and executed in MuJoCo (the Panda
   on the full pose, around a sphere its IK joints would hit: a joint-space detour that holds the tool's
   orientation; the route, orientation RMSE, maximum angular deviation and goal pose reported, and a figure of
   the tool's orientation error and the arm's distance to the sphere, planned and in MuJoCo);
5. the service: the same story over HTTP against a server started on loopback.
"""

from __future__ import annotations

import ast
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


def _say(msg: str) -> None:
    print(msg, flush=True)


def _stage_frontend(out: Path) -> dict[str, Any]:
    from core.datasets import load_hammer
    from core.demos import prepare
    from core.features import fuse, kinematic_features, validate_weights
    from core.keyframes import extract_keyframes
    from core.plotting import plot_saliency

    demos = load_hammer()
    prepared = prepare(demos, min_demos=2)
    _say(f"[1] front-end: {len(prepared)} hammering demonstrations at {1 / prepared[0].dt:.1f} Hz "
         f"(samples: {', '.join(str(p.n_samples) for p in prepared)})")
    weights = validate_weights(np.full(4, 0.25))
    counts = []
    first = None
    for p in prepared:
        streams = kinematic_features(p.positions, p.dt)
        score = fuse(streams.normalised, weights)
        kf = extract_keyframes(score, p.positions)
        counts.append(len(kf))
        if first is None:
            first = (p, streams, score, kf)
    _say("    keyframes per demo: " + ", ".join(f"{p.name}: {c}" for p, c in zip(prepared, counts)))
    assert first is not None
    p, streams, score, kf = first
    fig = plot_saliency(out / "fig_saliency_keyframes.png", p.t, streams.normalised, streams.names, score, kf,
                        positions=p.positions, title=f"{p.name}: end-effector position and keyframes (dashed)")
    _say(f"    figure: {fig}")
    return {"keyframes_per_demo": counts, "figure_saliency": str(fig)}


def _stage_segmentation(out: Path) -> dict[str, Any]:
    from core.alignment import semantic_time
    from core.datasets import load_hammer
    from core.plotting import plot_selection, plot_semantic_alignment
    from core.segmentation import segment

    demos = load_hammer()
    seg = segment(demos, n_phases="auto", random_state=0)
    _say(f"[2] segmentation: joint HSMM over {len(demos)} demos, N* = {seg.n_phases} "
         f"(effective-sample BIC over N = {', '.join(str(int(n)) for n in seg.selection.n_values)}, "
         f"transitional and skipped phases refused)")
    dt = seg.inputs.dt
    for p, b in zip(seg.inputs.demos, seg.boundaries):
        _say(f"    {p.name}: boundaries at samples {b.tolist()}  (= {np.round(b * dt, 1).tolist()} s)")
    for k, d in enumerate(seg.durations):
        _say(f"    phase {k + 1}: {d.family} duration, mean {d.mean_s:.2f} s ± {d.std_s:.2f} s")
    times = [p.t for p in seg.inputs.demos]
    speeds = [np.linalg.norm(p.velocity, axis=1) for p in seg.inputs.demos]
    semantic = []
    for p, b in zip(seg.inputs.demos, seg.boundaries):
        phase, frac = semantic_time(p.n_samples, b)
        semantic.append(phase + frac)
    fig11 = plot_semantic_alignment(out / "fig_semantic_alignment.png", times, speeds, seg.boundaries, semantic)
    sel = seg.selection
    fig13 = plot_selection(out / "fig_model_selection.png", sel.n_values, sel.ae_norm, sel.bic_norm, sel.j, sel.best)
    _say(f"    figures: {fig11}, {fig13}")
    return {
        "n_phases": seg.n_phases,
        "boundaries": [b.tolist() for b in seg.boundaries],
        "figures": [str(fig11), str(fig13)],
    }


def _stage_skill(out: Path) -> tuple[Any, dict[str, Any]]:
    from core.alignment import warp_to_durations
    from core.datasets import load_hammer
    from core.plotting import plot_skill
    from core.skill import learn_skill

    demos = load_hammer()
    started = time.perf_counter()
    skill = learn_skill(demos, n_phases="auto", primitive="promp", learn_weights=True, random_state=0)
    took = time.perf_counter() - started
    w = ", ".join(f"{n}={x:.2f}" for n, x in zip(("v", "a", "κ", "DCR"), skill.weights))
    _say(f"[3] skill: ProMP per phase, N = {skill.n_phases}, learned weights w* = ({w}) in {took:.1f} s")
    env = skill.envelope(confidence=0.95)
    goal = env.mean[-1] + np.array([0.05, -0.04, 0.03])
    gen = skill.generate(goal=goal)
    reached = float(np.linalg.norm(gen.mean[-1] - goal))
    _say(f"    generated to a new goal {np.round(goal, 3).tolist()} m: {gen.t[-1]:.1f} s, "
         f"end error {reached * 1000:.2f} mm, max 2σ width {2 * float(gen.std.max()) * 1000:.0f} mm")
    aligned = [
        warp_to_durations(skill.prepare(d).positions, b, skill.phase_durations, skill.dt).positions
        for d, b in zip(demos, skill.boundaries)
    ]
    samples = list(skill.sample(8, goal=goal, random_state=0))
    fig6 = plot_skill(out / "fig_skill_promp.png", aligned, env, samples=samples, conditioned_mean=gen.mean,
                      conditioned_t=gen.t, goal=goal)
    skill_path = out / "hammer_skill.json"
    skill_path.write_text(skill.to_json())
    _say(f"    figure: {fig6}; skill saved to {skill_path}")
    return skill, {"n_phases": skill.n_phases, "weights": skill.weights.tolist(), "figure": str(fig6),
                   "skill": str(skill_path), "goal": goal.tolist()}


def _execute(out: Path, name: str, skill: Any, request: Any, push: tuple[float, tuple] | None = None) -> dict[str, Any]:
    """Plan ``request`` on ``skill``, execute it in MuJoCo, print and plot both; return the figures."""
    from planning import plan
    from planning.closed_loop import check
    from planning.executable import plot_plan
    from robots.simulation import SimulationOptions, plot_report

    started = time.perf_counter()
    trajectory = plan(skill, request)
    took = time.perf_counter() - started
    fig_plan = out / f"fig_plan_{name}.png"
    plot_plan(trajectory, limits=request.limits, path=str(fig_plan))
    # the plan itself, so that runs can be compared (a plan is a function of skill, request and seed)
    (out / f"plan_{name}.json").write_text(json.dumps(trajectory.to_dict()))
    result: dict[str, Any] = {"feasible": trajectory.feasible, "reasons": list(trajectory.reasons),
                              "plan_time_s": round(took, 3), "figure_plan": str(fig_plan)}
    if not trajectory.feasible:
        _say(f"    {name}: planning reports the request infeasible: {'; '.join(trajectory.reasons)}")
        return result
    risk = trajectory.risk
    _say(f"    {name}: planned {trajectory.t[-1]:.1f} s around {len(request.obstacles)} obstacle(s) in {took:.2f} s; "
         f"max Mahalanobis {risk.max_mahalanobis:.2f}, inside 2σ {100 * risk.fraction_inside_envelope:.0f} %")
    route = arm_route(trajectory.diagnostics)
    if route is not None:
        result["arm_route"] = route
        _say(f"    {name}: {describe_arm_route(route)}")
    options = SimulationOptions(seed=0)
    if push is not None:
        options = SimulationOptions(seed=0, push_time=push[0], push_force=push[1])
    report = check(trajectory, options=options)
    fig_sim = plot_report(report, out / f"fig_closed_loop_{name}.png", title=f"{name}: closed loop in MuJoCo")
    verdict = "success" if report.success else "FAILED: " + "; ".join(report.reasons)
    pushed = f" (push of {np.linalg.norm(push[1]):.0f} N at t={push[0]:.1f} s)" if push is not None else ""
    _say(
        f"    {name}: closed loop{pushed} {verdict}; tracking RMSE {report.tracking_rmse * 1000:.1f} mm, "
        f"max deviation {report.max_deviation * 1000:.1f} mm, inside 2σ {100 * report.inside_envelope:.0f} %, "
        f"collisions {report.collisions}, goal reached {report.goal_reached}, "
        f"controller fallbacks {report.controller_fallbacks}, {report.real_time_factor:.1f}× real time"
    )
    if route is not None and report.joints is not None and trajectory.orientations is not None:
        fig_pose = plot_pose_hold(trajectory, report, route, out / f"fig_pose_{name}.png",
                                  title=f"{name}: the tool's pose held around the sphere")  # fmt: skip
        result["figure_pose"] = str(fig_pose)
    if report.orientation_rmse_deg is not None:
        _say(f"    {name}: full pose: orientation RMSE {report.orientation_rmse_deg:.2f}°, max deviation "
             f"{report.max_orientation_deviation_deg:.2f}°, goal {report.goal_error * 1000:.1f} mm and "
             f"{report.goal_orientation_error_deg:.2f}° off")
    result.update({"closed_loop": report.to_dict(), "figure_closed_loop": str(fig_sim)})
    return result


def arm_route(diagnostics: dict[str, Any]) -> dict[str, Any] | None:
    """How the arm planner got the Panda around the obstacles, from a plan's diagnostics (``None``: no arm plan).

    Returns ``{"status", "ik_clearance_m", "clearance_m", "windows_s", "orientation_error_deg",
    "clearance_retry_m"}``: the arm planner's route (``"joint-space detour"`` when it left the IK joints in a
    window), the least clearance of the arm on the IK joints (negative: inside the margin, a detour is needed) and
    on the planned joints, the detour windows (s), the largest angle between the tool's orientation on the planned
    joints and the planned one, and the extra tool clearance of plan()'s retry (``None``: the first attempt).
    """
    status = diagnostics.get("arm_status")
    if status is None:
        return None
    windows = diagnostics.get("arm_windows")
    parsed = [] if windows is None else [(float(a), float(b)) for a, b in ast.literal_eval(str(windows))]

    def number(key: str) -> float | None:
        value = diagnostics.get(key)
        return None if value is None else float(value)

    return {"status": str(status), "ik_clearance_m": number("arm_min_clearance_ik"),
            "clearance_m": number("arm_min_clearance"), "windows_s": parsed,
            "orientation_error_deg": number("arm_orientation_error_deg"),
            "clearance_retry_m": number("arm_clearance_retry")}  # fmt: skip


def describe_arm_route(route: dict[str, Any]) -> str:
    """One line for :func:`arm_route`'s dict."""
    parts = [f"arm route: {route['status']}"]
    if route["windows_s"]:
        parts.append("in t = " + ", ".join(f"{a:.1f}–{b:.1f} s" for a, b in route["windows_s"]))
    if route["ik_clearance_m"] is not None:
        ik = 1000 * route["ik_clearance_m"]
        parts.append(f"(on its IK joints the arm comes {-ik:.1f} mm inside its margin)" if ik < 0 else
                     f"(the IK joints clear the margin by {ik:.1f} mm)")
    line = " ".join(parts)
    if route["clearance_m"] is not None:
        line += f"; planned clearance {1000 * route['clearance_m']:.1f} mm"
    if route["orientation_error_deg"] is not None:
        line += f", tool orientation held within {route['orientation_error_deg']:.2f}° of the plan"
    if route["clearance_retry_m"] is not None:
        line += f", after a retry with the tool {100 * route['clearance_retry_m']:.0f} cm farther off"
    return line


def pose_hold_series(trajectory: Any, report: Any) -> dict[str, np.ndarray]:
    """What the pose-hold figure shows, per time: the angle (°) between the tool's orientation and the planned
    one, on the planned joints (Pinocchio FK) and on the joints MuJoCo executed (the plan's orientation slerped to
    the simulator's times), and the least distance (m) from the arm's collision capsules to the obstacles'
    surfaces along both (no margin).

    Returns ``{"t", "planned_angle_deg", "planned_distance_m", "sim_t", "sim_angle_deg", "sim_distance_m"}``.
    """
    from scipy.spatial.transform import Rotation, Slerp

    from planning.arm import ArmCollisionChecker
    from robots.kinematics import ArmKinematics

    kin = ArmKinematics.panda()
    t, Q = np.asarray(trajectory.t, dtype=float), np.asarray(trajectory.joints, dtype=float)
    planned = Rotation.from_quat(np.asarray(trajectory.orientations, dtype=float))
    sim_t, sim_Q = np.asarray(report.t, dtype=float), np.asarray(report.joints, dtype=float)

    def angle(joints: np.ndarray, reference: Any) -> np.ndarray:
        on_joints = Rotation.from_matrix(np.array([kin.fk(q).rotation for q in joints]))
        return np.degrees((on_joints.inv() * reference).magnitude())

    at_sim = Slerp(t, planned)(np.clip(sim_t, t[0], t[-1]))
    checker = ArmCollisionChecker(tuple(trajectory.obstacles))
    return {
        "t": t, "planned_angle_deg": angle(Q, planned), "planned_distance_m": checker.clearance(Q),
        "sim_t": sim_t, "sim_angle_deg": angle(sim_Q, at_sim), "sim_distance_m": checker.clearance(sim_Q),
    }  # fmt: skip


def plot_pose_hold(trajectory: Any, report: Any, route: dict[str, Any], path: Path, *, title: str) -> Path:
    """Save a PNG of :func:`pose_hold_series`: the tool's angle from the planned orientation (top) and the arm's
    distance to the obstacles (bottom), planned and executed in MuJoCo, the detour windows shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = pose_hold_series(trajectory, report)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for ax in (top, bottom):
        for k, (a, b) in enumerate(route["windows_s"]):
            ax.axvspan(a, b, color="tab:green", alpha=0.12, label="joint-space detour" if k == 0 else None)
    top.plot(s["t"], s["planned_angle_deg"], color="tab:blue", label="planned joints")
    top.plot(s["sim_t"], s["sim_angle_deg"], "--", color="tab:orange", lw=1, label="MuJoCo")
    top.set_ylabel("tool orientation error [°]")
    top.legend(fontsize=8, loc="upper left")
    bottom.plot(s["t"], 1000 * s["planned_distance_m"], color="tab:blue", label="planned joints")
    bottom.plot(s["sim_t"], 1000 * s["sim_distance_m"], "--", color="tab:orange", lw=1, label="MuJoCo")
    bottom.set_ylabel("arm to sphere [mm]")
    bottom.set_xlabel("t [s]")
    bottom.set_ylim(bottom=0.0)
    bottom.legend(fontsize=8, loc="upper left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def _tight_point(skill: Any, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Where to put the demo's obstacle: on the conditioned mean, in the middle 60 % of the motion, at the sample
    where the demonstrations agree most (smallest covariance trace) — the place an obstacle on the learned path
    matters most and the chance-constraint margin is smallest."""
    gen = skill.generate(start=start, goal=goal)
    n = len(gen.t)
    lo, hi = int(0.2 * n), max(int(0.8 * n), int(0.2 * n) + 1)
    spread = np.trace(gen.covariance[lo:hi], axis1=1, axis2=2)
    return np.asarray(gen.mean[lo + int(np.argmin(spread))], dtype=float)


#: where the demo's sphere sits relative to the tight point of the path (m): 5 cm below it.  The hammer skill
#: carries the tool's orientation and the Panda holds it (the full pose); with the pose held, the hand and the
#: wrist (link 7) cannot get around a sphere on the tool path itself — planning reports that infeasible, naming
#: the link — so the demo's sphere is beside the path, where the whole arm is checked against it.  At 5 cm the
#: arm on its IK joints would come 17.6 mm inside its margin of the sphere, so the plan takes a joint-space detour
#: that holds the tool's pose (``arm_status`` in the diagnostics); at 7–8 cm no detour is needed.  5 cm was
#: chosen with ``python -m tools.demo_panda_sweep`` (its neighbours plan the same way; the table is in issue 14's
#: notes) — re-run it when the hammer skill changes.
SPHERE_OFFSET = (0.0, 0.0, -0.05)


def panda_request(hammer_skill: Any, offset: tuple[float, float, float] = SPHERE_OFFSET) -> Any:
    """The demo's Panda request: the hammer skill to a goal 7 cm off the learned one, a 3 cm sphere ``offset``
    from the path where the demonstrations agree most (default :data:`SPHERE_OFFSET`, 5 cm below; tested in
    tests/test_demo_panda.py; ``python -m tools.demo_panda_sweep`` tries other offsets).  The skill's orientation
    comes with the plan (the full pose), and the arm must detour to hold it."""
    from planning import Limits, PlanRequest, Sphere

    env = hammer_skill.envelope()
    arm_goal = env.mean[-1] + np.array([0.05, -0.04, 0.03])
    centre = _tight_point(hammer_skill, env.mean[0], arm_goal) + np.asarray(offset, dtype=float)
    return PlanRequest(
        start=env.mean[0], goal=arm_goal, obstacles=(Sphere(center=tuple(centre), radius=0.03),),
        limits=Limits(velocity=0.5, acceleration=2.0, jerk=20.0), robot="panda", dt=0.05, planning_time=2.0,
        seed=0,
    )


def _middle_point(skill: Any, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The middle sample of the conditioned mean: for the synthetic flights, mid-cruise.  (Their tightest point is
    the top of the vertical climb, where a planned detour is feasible but its closed loop in MuJoCo collides.)"""
    gen = skill.generate(start=start, goal=goal)
    return np.asarray(gen.mean[len(gen.t) // 2], dtype=float)


def _stage_execution(out: Path, hammer_skill: Any) -> dict[str, Any]:
    from core.demos import demonstrations_from_dict
    from core.skill import learn_skill
    from planning import Limits, PlanRequest, Sphere
    from tools.demo_client import uav_demonstrations

    _say("[4] planning and closed-loop checks in MuJoCo")
    results = {"panda": _execute(out, "panda_hammer", hammer_skill, panda_request(hammer_skill))}

    flights = demonstrations_from_dict({"dt": 0.02, "demonstrations": uav_demonstrations(9, dt=0.02, seed=0)})
    uav_skill = learn_skill(flights, n_phases="auto", learn_weights=False, random_state=0)
    uenv = uav_skill.envelope()
    uav_goal = uenv.mean[-1] + np.array([0.5, -0.3, 0.0])
    uav_request = PlanRequest(
        start=uenv.mean[0], goal=uav_goal,
        obstacles=(Sphere(center=tuple(_middle_point(uav_skill, uenv.mean[0], uav_goal)), radius=0.3),),
        limits=Limits(velocity=4.0, acceleration=6.0, jerk=30.0), robot="uav", dt=0.05,
    )
    _say(f"    UAV skill: {len(flights)} synthetic flights (climb, cruise, land), N = {uav_skill.n_phases}")
    results["uav"] = _execute(out, "uav", uav_skill, uav_request)
    push = (0.4 * float(uenv.t[-1]), (6.0, 0.0, 0.0))
    results["uav_push"] = _execute(out, "uav_push", uav_skill, uav_request, push=push)
    return results


def run_demo(out_dir: str | Path = "demo-output") -> int:
    """Run every stage that is available; return a process exit code."""
    logging.basicConfig(level=logging.WARNING)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {}
    started = time.perf_counter()
    summary["frontend"] = _stage_frontend(out)
    summary["segmentation"] = _stage_segmentation(out)
    skill, summary["skill"] = _stage_skill(out)
    summary["execution"] = _stage_execution(out, skill)
    from tools.demo_client import run_demo_client

    _say("[5] the service: the same story over HTTP against a server started on loopback")
    code = run_demo_client(out / "service", say=lambda line: _say("    " + line))
    summary["service"] = {"exit_code": code, "folder": str(out / "service")}
    summary["wall_time_s"] = round(time.perf_counter() - started, 2)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    _say(f"done in {summary['wall_time_s']} s; outputs in {out.resolve()}")
    return code


if __name__ == "__main__":
    sys.exit(run_demo(sys.argv[1] if len(sys.argv) > 1 else "demo-output"))
