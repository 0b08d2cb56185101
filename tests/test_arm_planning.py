"""Whole-arm collision checks and joint-space detours for the Panda (planning.arm)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from _arm import WRIST_OBSTACLE, arm_work, random_spreads_and_directions

from planning import PlanRequest
from planning.arm import (
    ArmCollisionChecker,
    bounding_spread,
    joint_limit_violations,
    refine_arm_trajectory,
)
from planning.closed_loop import check
from planning.executable import plan_reference
from planning.reference import Box, Sphere, reference_from_arrays
from robots.kinematics import arm_model
from robots.panda import PandaModel

SEED = 0




def test_batched_fk_matches_pinocchio(arm):
    checker = ArmCollisionChecker(())
    rng = np.random.default_rng(SEED)
    Q = rng.uniform(arm.lower, arm.upper, size=(20, arm.nq))
    rot, trans = checker.joint_poses(Q)
    model, _ = arm_model("panda", collision=True)
    data = model.createData()
    for k, q in enumerate(Q):
        pin.forwardKinematics(model, data, q)
        for j in range(model.njoints):
            np.testing.assert_allclose(rot[k, j], data.oMi[j].rotation, atol=1e-12)
            np.testing.assert_allclose(trans[k, j], data.oMi[j].translation, atol=1e-12)


def test_hand_worked_distances():
    # q = 0: the sphere panda_link1_2 (radius 0.09, at z = −0.333 in joint 1's frame, which sits at z = 0.333)
    # is centred on the world origin
    q = np.zeros(7)
    sphere = Sphere(center=(0.5, 0.0, 0.0), radius=0.1)
    box = Box(center=(0.5, 0.0, 0.0), half_extents=(0.1, 0.1, 0.1))
    checker = ArmCollisionChecker((sphere, box))
    g = checker.capsules.names.index("panda_link1_2")
    dist = checker.distances(q)[0, g]
    np.testing.assert_allclose(dist, [0.5 - 0.09 - 0.1, 0.4 - 0.09], atol=1e-6)


def test_sphere_at_a_link_collides_far_one_does_not(arm):
    model, _ = arm_model("panda", collision=True)
    data = model.createData()
    pin.forwardKinematics(model, data, arm.home)
    elbow = np.asarray(data.oMi[4].translation)
    at_link = ArmCollisionChecker((Sphere(center=tuple(elbow), radius=0.02),))
    far = ArmCollisionChecker((Sphere(center=(2.0, 2.0, 2.0), radius=0.1),))
    assert at_link.clearance(arm.home)[0] < -0.05
    assert far.clearance(arm.home)[0] > 2.0
    # the single-configuration fast path agrees
    assert at_link.clearance_one(arm.home) == pytest.approx(at_link.clearance(arm.home)[0], abs=1e-12)


def test_checker_agrees_with_mujoco(arm):
    """Contact in the MuJoCo Panda (cylinders + spheres) implies a negative capsule distance here, and vice versa
    beyond 2 mm (capsules contain the cylinders)."""
    rng = np.random.default_rng(SEED)
    checked = 0
    for _ in range(40):
        q = rng.uniform(arm.lower, arm.upper)
        c = arm.tool_positions(q[None])[0] + rng.normal(0.0, 0.15, 3)
        c[2] = max(c[2], 0.05)
        ob = Sphere(center=tuple(c), radius=0.05)
        dist = ArmCollisionChecker((ob,)).clearance(q)[0]
        plant = PandaModel(obstacles=(ob,))
        plant.reset(None, joints=q)
        mujoco.mj_forward(plant.model, plant.data)
        contact = plant.collision_count() > 0
        if contact:
            assert dist < 1e-6
        elif dist < -2e-3:
            pytest.fail(f"capsule distance {dist:.4f} m but no MuJoCo contact")
        checked += int(contact)
    assert checked > 0  # the sample really exercised contacts


def test_dense_check_catches_a_collision_between_samples(arm):
    qa, qb = arm.home.copy(), arm.home.copy()
    qa[0], qb[0] = -1.2, 1.2
    checker = ArmCollisionChecker((WRIST_OBSTACLE,))
    Q = np.array([qa, qb])
    assert np.all(checker.clearance(Q) > 0.05)  # both samples clear
    report = checker.check_trajectory(Q)
    assert not report.collision_free and report.clearance[1] < 0.0
    assert report.n_checked > 50


def test_bounding_spread_dominates_every_sample():
    S, n = random_spreads_and_directions(SEED, 30, 500)
    bar = bounding_spread(S)
    worst = np.einsum("ni,kij,nj->nk", n, S, n).max(axis=1)
    assert np.all(np.einsum("ni,ij,nj->n", n, bar, n) >= worst - 1e-15)


def test_joint_detour_around_an_obstacle_touching_the_arm_not_the_tool(arm, sweep):
    t, tool, joints = sweep
    T = t.size
    assert WRIST_OBSTACLE.signed_distance(tool).min() > 0.2  # the tool path is far from it
    checker = ArmCollisionChecker((WRIST_OBSTACLE,))
    assert not checker.check_trajectory(joints).collision_free  # ... but the arm hits it
    cov = np.tile(1e-4 * np.eye(3), (T, 1, 1))
    res = refine_arm_trajectory(
        t, tool, joints, (WRIST_OBSTACLE,), reference_mean=tool, covariance=cov, planning_time=2.0, seed=SEED
    )
    assert res.success and res.changed, res.reasons
    # independent dense re-check (finer than the planner's) of the returned joints with the margin
    fine = ArmCollisionChecker((WRIST_OBSTACLE,), resolution=0.002)
    report = fine.check_trajectory(res.joints, 0.01)
    assert report.collision_free and report.distance.min() > 0.01
    # joint limits by finite differences; ends unchanged
    ve, ae = joint_limit_violations(t, res.joints, arm.velocity_limit, arm.acceleration_limit)
    assert ve <= 1e-6 and ae <= 1e-6
    assert arm.within_limits(res.joints)
    np.testing.assert_allclose(res.joints[0], joints[0])  # the start posture is kept (it is clear)
    # the tool returned is fk(joints), and it still ends at the goal (the null-space posture may differ there)
    np.testing.assert_allclose(res.position, arm.tool_positions(res.joints), atol=2e-3)
    np.testing.assert_allclose(res.position[-1], tool[-1], atol=1e-3)


def test_plan_around_an_arm_obstacle_is_collision_free_in_mujoco(sweep):
    t, tool, _ = sweep
    cov = np.tile(1e-4 * np.eye(3), (t.size, 1, 1))
    ref = reference_from_arrays(t, tool, cov)
    tr = plan_reference(ref, PlanRequest(obstacles=(WRIST_OBSTACLE,), robot="panda", planning_time=2.0))
    assert tr.feasible, tr.reasons
    assert tr.diagnostics["arm_status"] in (
        "joint-space detour",
        "null-space posture: collision-free with the tool on its path",
    )
    report = ArmCollisionChecker((WRIST_OBSTACLE,), resolution=0.002).check_trajectory(tr.joints)
    assert report.collision_free
    sim = check(tr)
    assert sim.collisions == 0, sim.reasons


def test_blocked_arm_is_reported_not_guessed(arm, sweep):
    t, tool, joints = sweep
    # an obstacle engulfing the fixed base: no configuration is collision-free
    base = Sphere(center=(0.0, 0.0, 0.05), radius=0.05)
    res = refine_arm_trajectory(t, tool, joints, (base,))
    assert not res.success and not res.changed
    assert res.reasons and "obstacle 0" in res.reasons[0] and "t = " in res.reasons[0]
    np.testing.assert_array_equal(res.joints, joints)


def test_hammer_reproduction_never_feasible_and_colliding():
    """The issue's reproduction: a plan reported feasible must not collide in MuJoCo."""
    from core.datasets import load_hammer
    from core.skill import learn_skill
    from planning import Limits, plan

    sk = learn_skill(load_hammer(orientation="none"), n_phases="auto", learn_weights=False, random_state=SEED)
    env = sk.envelope()
    c = env.mean[len(env.t) // 2]
    goal = env.mean[-1] + np.array([0.05, -0.04, 0.03])
    tr = plan(
        sk,
        PlanRequest(
            start=env.mean[0],
            goal=goal,
            obstacles=(Sphere(center=tuple(c), radius=0.04),),
            # Cartesian limits the hammer motion can meet after a joint-space detour (with jerk 5 m/s³ a detour's
            # tool path alone can exceed it, and the test would then be about the limit, not the obstacle)
            limits=Limits(velocity=0.5, acceleration=2.0, jerk=20.0),
            robot="panda",
            dt=0.05,
        ),
    )
    if tr.feasible:
        assert check(tr).collisions == 0
    else:
        assert any("obstacle 0" in r and "t = " in r for r in tr.reasons), tr.reasons


def test_nullspace_sweep_keeps_the_tool_and_the_rate_bounds_and_clears_the_arm(arm, sweep):
    """The self-motion moves the links, not the tool: fk(q) stays on the path (≤ 1e-4 m), every step keeps the
    velocity/acceleration bounds it was given (backward differences), the arm ends at rest, the wrist clears."""
    from planning.arm import nullspace_clearance_sweep

    t, tool, joints = sweep
    T = t.size
    checker = ArmCollisionChecker((WRIST_OBSTACLE,))
    margin, spread = np.full(T, 0.01), np.zeros((T, 3, 3))
    before = checker.check_trajectory(joints, margin, spread)
    assert not before.collision_free
    Q = nullspace_clearance_sweep(t, tool, joints, checker, margin, spread, arm, target=0.015)
    assert np.linalg.norm(arm.tool_positions(Q) - tool, axis=1).max() <= 1e-4
    v = np.diff(Q, axis=0) / np.diff(t)[:, None]
    a = np.diff(v, axis=0) / np.diff(t)[1:, None]
    assert np.all(np.abs(v) <= 0.9 * arm.velocity_limit + 1e-9)
    assert np.all(np.abs(a) <= 0.8 * arm.acceleration_limit + 1e-6)
    assert arm.within_limits(Q)
    after = checker.check_trajectory(Q, margin, spread)
    assert after.collision_free and after.min_clearance > before.min_clearance
    np.testing.assert_allclose(Q[0], joints[0])  # nothing near at the start: the original posture


def test_arm_plan_is_the_same_in_a_second_process_with_the_cpu_busy(tmp_path):
    """The arm planner's stages are bounded by work (QP rounds, planner and solver iterations), not by the wall
    clock: computed here, and again in a fresh process while two others keep both cores busy, the whole-arm plan
    (null-space sweep, posture optimisation, knot repair) and a joint-space OMPL search are bit-identical, and no
    safety cap was hit."""
    here = arm_work(SEED)
    assert bool(here["success"]) and str(here["status"]).startswith("posture optimisation"), here["status"]
    assert not bool(here["capped"]) and not bool(here["search_capped"])
    out = tmp_path / "arm.npz"
    child = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import numpy as np
        from _arm import arm_work
        np.savez({str(out)!r}, **arm_work({SEED}))
        """
    )
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        subprocess.run([sys.executable, "-c", child], check=True, timeout=600, capture_output=True)
    finally:
        for b in burners:
            b.kill()
            b.wait()
    there = np.load(out)
    assert set(there.files) == set(here)
    for key, value in here.items():
        np.testing.assert_array_equal(there[key], value, err_msg=key)


def test_a_safety_cap_that_stops_a_search_is_reported(arm, sweep):
    """The wall clock only caps a joint-space search as a safety net (checked every 64 iterations); when it is
    what stopped the search, the outcome says so."""
    from planning.arm.ompl_detour import solve_joint_detour
    from planning.ompl_budget import WorkBudget

    t, tool, joints = sweep
    checker = ArmCollisionChecker((WRIST_OBSTACLE,))
    bad = np.flatnonzero(checker.clearance(joints, 0.01) < 0.0)
    a, b = int(bad[0]) - 5, int(bad[-1]) + 5
    cov = np.tile(1e-4 * np.eye(3), (b - a + 1, 1, 1))
    args = (checker, joints[a], joints[b], 0.02, np.zeros((3, 3)), arm.lower, arm.upper, tool[a : b + 1], cov)
    kw = dict(planner="BITstar", deviation_weight=1.0, regularisation=1e-4, seed=SEED, motion_resolution=0.02)
    _, _, capped = solve_joint_detour(*args, budget=WorkBudget(2000, 300, time_cap=1e-9), **kw)
    assert capped.time_capped and capped.stopped_by == "time cap" and capped.iterations == 64
    _, _, free = solve_joint_detour(*args, budget=WorkBudget(2000, 300), **kw)
    assert not free.time_capped and free.stopped_by in ("stall", "iterations")
