"""`make demo`'s Panda stage (tools.demo.panda_request): the hammer skill on the full pose around a sphere the
arm's IK joints would hit — a joint-space detour that holds the tool's orientation, collision-free in MuJoCo, the
goal pose reached — and the route line the demo prints from a plan's diagnostics."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tools.demo import arm_route, describe_arm_route


@pytest.fixture(scope="module")
def hammer_skill():  # type: ignore[no-untyped-def]
    from core.datasets import load_hammer
    from core.skill import learn_skill

    return learn_skill(load_hammer(), n_phases="auto", primitive="promp", learn_weights=True, random_state=0)


@pytest.fixture(scope="module")
def demo_plan(hammer_skill):  # type: ignore[no-untyped-def]
    from planning import plan
    from tools.demo import panda_request

    request = panda_request(hammer_skill)
    return request, plan(hammer_skill, request)


def test_the_demo_request_needs_a_detour_and_the_plan_takes_one(demo_plan) -> None:  # type: ignore[no-untyped-def]
    """The sphere is where the IK joints (the tool on its path, no detour) come inside the arm's margin, and the
    plan is a joint-space detour that clears it; no work budget's wall-clock safety cap was hit."""
    request, tr = demo_plan
    assert tr.feasible, tr.reasons
    d = tr.diagnostics
    assert not d.get("ompl_time_capped") and not d.get("arm_ompl_time_capped") and not d.get("arm_time_capped")
    route = arm_route(d)
    assert route is not None and route["status"] == "joint-space detour", d.get("arm_status")
    assert route["ik_clearance_m"] is not None and route["ik_clearance_m"] < -0.005  # the IK route would not do
    assert route["clearance_m"] is not None and route["clearance_m"] > 0.0
    assert len(route["windows_s"]) >= 1
    a, b = route["windows_s"][0]
    centre = np.asarray(request.obstacles[0].center)
    closest = int(np.argmin(np.linalg.norm(np.asarray(tr.position) - centre, axis=1)))
    # the detour window is where the tool passes the sphere: the arm's links, not the tool, come near it (the sphere
    # is 5 cm below the path), so the window may end a little before the tool's own closest approach
    assert a - 1.0 <= tr.t[closest] <= b + 1.0
    assert b - a < 0.5 * (tr.t[-1] - tr.t[0])  # a detour around the sphere, not a re-plan of the whole motion


def test_the_detour_holds_the_tool_pose_and_clears_the_arm(demo_plan) -> None:  # type: ignore[no-untyped-def]
    """Independently of the planner's own figures: the tool's orientation on the planned joints (Pinocchio FK)
    against the planned orientations, within the request's tolerance; the whole arm re-checked finer than the
    planner's resolution with the obstacle's margin."""
    from planning.arm import ArmCollisionChecker
    from robots.kinematics import ArmKinematics

    request, tr = demo_plan
    kin = ArmKinematics.panda()
    on_joints = Rotation.from_matrix(np.array([kin.fk(q).rotation for q in tr.joints]))
    angle = np.degrees((on_joints.inv() * Rotation.from_quat(tr.orientations)).magnitude())
    assert float(angle.max()) <= request.orientation_tolerance
    assert float(angle.max()) == pytest.approx(tr.diagnostics["arm_orientation_error_deg"], abs=1e-6)
    assert float(angle.max()) > 0.2  # the detour did turn the joints: the IK route holds the pose to 0.05°
    fine = ArmCollisionChecker(tuple(request.obstacles), resolution=0.002)
    assert fine.check_trajectory(tr.joints, 0.01).collision_free


@pytest.fixture(scope="module")
def demo_report(demo_plan):  # type: ignore[no-untyped-def]
    from planning.closed_loop import check
    from robots.simulation import SimulationOptions

    return check(demo_plan[1], options=SimulationOptions(seed=0))


def test_the_demo_plan_runs_collision_free_in_mujoco_with_the_goal_pose_reached(demo_report) -> None:  # type: ignore[no-untyped-def]
    """The figures the demo prints: orientation RMSE and maximum angular deviation reported, no collision, the
    goal pose within 1 cm and 2°."""
    report = demo_report
    assert report.collisions == 0 and report.success, report.reasons
    assert report.orientation_rmse_deg is not None and report.max_orientation_deviation_deg is not None
    assert 0.0 <= report.orientation_rmse_deg <= report.max_orientation_deviation_deg <= 5.0
    assert report.goal_error < 0.01 and report.goal_orientation_error_deg < 2.0


def test_arm_route_reads_the_diagnostics_and_the_line_says_it() -> None:
    diagnostics = {"arm_status": "joint-space detour", "arm_min_clearance_ik": -0.0176, "arm_min_clearance": 0.0069,
                   "arm_windows": "[(17.05, 23.15), (25.0, 26.5)]", "arm_orientation_error_deg": 1.95,
                   "arm_clearance_retry": 0.02, "time_arm_check": 0.1}  # fmt: skip
    route = arm_route(diagnostics)
    assert route == {"status": "joint-space detour", "ik_clearance_m": -0.0176, "clearance_m": 0.0069,
                     "windows_s": [(17.05, 23.15), (25.0, 26.5)], "orientation_error_deg": 1.95,
                     "clearance_retry_m": 0.02}  # fmt: skip
    line = describe_arm_route(route)
    assert line == ("arm route: joint-space detour in t = 17.1–23.1 s, 25.0–26.5 s (on its IK joints the arm comes "
                    "17.6 mm inside its margin); planned clearance 6.9 mm, tool orientation held within 1.95° of "
                    "the plan, after a retry with the tool 2 cm farther off")  # fmt: skip
    ik_only = arm_route({"arm_status": "IK joint trajectory collision-free", "arm_min_clearance_ik": 0.0093})
    assert ik_only is not None and ik_only["windows_s"] == [] and ik_only["clearance_retry_m"] is None
    assert describe_arm_route(ik_only) == ("arm route: IK joint trajectory collision-free (the IK joints clear the "
                                           "margin by 9.3 mm)")  # fmt: skip
    assert arm_route({"stage": "done"}) is None  # a UAV's plan has no arm route


def test_the_pose_hold_figure_shows_the_planned_and_the_executed_pose(demo_plan, demo_report, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The series behind fig_pose_panda_hammer.png agree with the planner's and the simulator's own figures: the
    largest angle on the planned joints is the plan's ``arm_orientation_error_deg``, the largest in MuJoCo is the
    report's maximum deviation, and the arm stays off the sphere's surface, planned and executed."""
    from tools.demo import plot_pose_hold, pose_hold_series

    _, tr = demo_plan
    s = pose_hold_series(tr, demo_report)
    assert float(s["planned_angle_deg"].max()) == pytest.approx(tr.diagnostics["arm_orientation_error_deg"], abs=1e-6)
    assert float(s["sim_angle_deg"].max()) == pytest.approx(demo_report.max_orientation_deviation_deg, abs=0.05)
    assert s["sim_t"].shape == s["sim_angle_deg"].shape == s["sim_distance_m"].shape
    assert float(s["planned_distance_m"].min()) > 0.01 and float(s["sim_distance_m"].min()) > 0.01
    path = plot_pose_hold(tr, demo_report, arm_route(tr.diagnostics), tmp_path / "pose.png", title="pose")
    assert path.stat().st_size > 10_000


def test_the_sweep_moves_only_the_sphere(hammer_skill) -> None:  # type: ignore[no-untyped-def]
    """tools.demo_panda_sweep's requests are the demo's with the sphere elsewhere: same start, goal, limits and
    seed; the centre moved by exactly the difference of the offsets."""
    from tools.demo import SPHERE_OFFSET, panda_request

    demo = panda_request(hammer_skill)
    other = panda_request(hammer_skill, offset=(0.0, 0.0, -0.08))
    np.testing.assert_allclose(np.subtract(other.obstacles[0].center, demo.obstacles[0].center),
                               [0.0, 0.0, -0.08 - SPHERE_OFFSET[2]], atol=1e-15)  # fmt: skip
    assert other.obstacles[0].radius == demo.obstacles[0].radius == 0.03
    for name in ("start", "goal", "limits", "seed", "robot", "dt", "planning_time"):
        a, b = getattr(other, name), getattr(demo, name)
        assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), name


def test_the_sweep_rows_read_as_lines_and_bad_distances_are_refused() -> None:
    from tools.demo_panda_sweep import format_row, main

    route = {"status": "joint-space detour", "ik_clearance_m": -0.0176, "clearance_m": 0.0069, "windows_s": [],
             "orientation_error_deg": 1.95, "clearance_retry_m": None}  # fmt: skip
    row = {"below_m": 0.05, "feasible": True, "plan_wall_s": 8.04, "plan_cpu_s": 7.61, "route": route,
           "iterations": 2292, "reason": None,
           "closed_loop": {"success": True, "collisions": 0, "orientation_rmse_deg": 0.42,
                           "max_orientation_deviation_deg": 1.93, "goal_error_m": 0.00004,
                           "goal_orientation_error_deg": 0.01}}  # fmt: skip
    assert format_row(row) == (
        "  5.0 cm below: feasible, route 'joint-space detour', IK clearance -17.6 mm, planned 6.9 mm, iterations "
        "2292, retry -, orientation 1.95°, plan 8.0 s wall / 7.6 s CPU; MuJoCo success, collisions 0, orientation "
        "RMSE 0.42° max 1.93°, goal 0.0 mm / 0.01°"
    )
    failed = {"below_m": 0.06, "feasible": False, "plan_wall_s": 8.3, "plan_cpu_s": 6.3, "route": None,
              "iterations": None, "reason": "obstacle 0 collides with the arm (panda_link0_0)"}  # fmt: skip
    assert format_row(failed) == (
        "  6.0 cm below: INFEASIBLE, route '-', IK clearance -, planned -, iterations -, retry -, orientation -, "
        "plan 8.3 s wall / 6.3 s CPU; obstacle 0 collides with the arm (panda_link0_0)"
    )
    with pytest.raises(SystemExit) as exc:
        main(["--below", "2.0"])
    assert exc.value.code == 2
