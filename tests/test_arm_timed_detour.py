"""The time-aware joint-space detour (planning.arm.timed_detour) and its place in the detour stage: each state keeps
the margin of its own time, motions run forward in time within the speed bound, the ends are searched by each
sample's own margin and widened when a search fails."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _arm import WRIST_OBSTACLE, random_spreads_and_directions

import planning.arm.detour as detour
import planning.arm.pipeline as pipeline
from planning.arm import ArmCollisionChecker, bounding_spread, joint_limit_violations, plan_arm_trajectory
from planning.arm.timed_detour import (
    TimedSearch,
    _Validity,
    blended,
    local_spreads,
    shortcut,
    solve_timed_detour,
    timed_window,
)
from planning.ompl_budget import WorkBudget

SEED = 0
Z2 = 1.6448536269514722**2  # z_{0.95}²


def _growing_spread(t: np.ndarray, top: float) -> np.ndarray:
    """``S_k = z²σ_k²I`` with σ growing linearly from 2 mm at the start to ``2 mm + top`` at the end."""
    sigma = 0.002 + top * t / t[-1]
    return Z2 * sigma[:, None, None] ** 2 * np.eye(3)


def test_local_spreads_bound_each_sample_and_its_neighbours():
    S, n = random_spreads_and_directions(SEED, 12, 400)
    loc = local_spreads(S)
    quad = np.einsum("ni,kij,nj->nk", n, S, n)  # (directions, samples)
    bound = np.einsum("ni,kij,nj->nk", n, loc, n)
    for k in range(12):
        neighbours = quad[:, max(k - 1, 0) : k + 2].max(axis=1)
        assert np.all(bound[:, k] >= neighbours - 1e-15)
    # equal spreads: the bound is the spread itself (tight)
    same = np.tile(np.diag([1.0, 2.0, 3.0]), (4, 1, 1))
    np.testing.assert_allclose(local_spreads(same), same, rtol=1e-8)


def test_shortcut_keeps_the_ends_and_only_valid_motions():
    # a 2-D path around a wall x ∈ [0.4, 0.6], y < 0.5: a straight motion is valid when it misses the wall
    def valid(x1, x2):
        s = np.linspace(0.0, 1.0, 201)[:, None]
        p = x1 + s * (x2 - x1)
        return not np.any((p[:, 0] >= 0.4) & (p[:, 0] <= 0.6) & (p[:, 1] < 0.5))

    path = np.array([[0.0, 0.0], [0.1, 0.2], [0.2, 0.5], [0.3, 0.7], [0.5, 0.8], [0.7, 0.7], [0.8, 0.4], [1.0, 0.0]])
    assert all(valid(path[i], path[i + 1]) for i in range(len(path) - 1))
    short = shortcut(path, valid)
    np.testing.assert_array_equal(short[0], path[0])
    np.testing.assert_array_equal(short[-1], path[-1])
    assert len(short) < len(path)
    assert all(valid(short[i], short[i + 1]) for i in range(len(short) - 1))
    rows = [int(np.flatnonzero((path == s).all(axis=1))[0]) for s in short]
    assert rows == sorted(rows)  # a sub-sequence, in order
    # nothing in the way: the two ends
    assert len(shortcut(path, lambda a, b: True)) == 2


def test_the_sampling_box_is_what_the_speed_bound_can_reach(arm):
    q_a, q_b = arm.home.copy(), arm.home.copy()
    q_b[0] += 0.4
    times = np.linspace(0.0, 2.0, 41)
    checker = ArmCollisionChecker(())
    search = TimedSearch(checker, times, q_a, q_b, 0.02, np.zeros((41, 3, 3)), arm.lower, arm.upper,
                         arm.velocity_limit, speed_fraction=0.5)  # fmt: skip
    lo, hi = search.sampling_box()
    # joint 1: v̄ = 0.5·2.175 rad/s over D = 2 s from q_a to q_a + 0.4: (2q_a + 0.4 ∓ 2.175) / 2
    assert lo[0] == pytest.approx(q_a[0] + 0.2 - 1.0875)
    assert hi[0] == pytest.approx(q_a[0] + 0.2 + 1.0875)
    # every point of the box's interior beyond it is unreachable: |q − q_a| ≤ v̄τ and |q − q_b| ≤ v̄(D − τ)
    assert np.all(lo >= arm.lower) and np.all(hi <= arm.upper)
    assert np.all(lo <= np.minimum(q_a, q_b)) and np.all(hi >= np.maximum(q_a, q_b))


def test_a_blended_corner_is_the_hand_worked_parabola_within_the_acceleration_limit():
    # one joint: up at 1 rad/s for 1 s, then still; ā = 2 rad/s²: h = |0 − 1| / (2·2) = 0.25 s
    Q = np.array([[0.0], [1.0], [1.0]])
    tau = np.array([0.0, 1.0, 2.0])
    at = np.linspace(0.0, 2.0, 2001)
    q = blended(Q, tau, at, np.array([2.0]))[:, 0]
    # on the lines outside [0.75, 1.25], the parabola inside: q(1) = 1 + (0 − 1)·0.25² / (4·0.25) = 0.9375
    np.testing.assert_allclose(q[at <= 0.75], at[at <= 0.75], atol=1e-12)
    np.testing.assert_allclose(q[at >= 1.25], 1.0, atol=1e-12)
    assert q[1000] == pytest.approx(0.9375, abs=1e-12)
    # C¹ with constant acceleration −2 inside (finite differences of the dense samples)
    dt = at[1] - at[0]
    v = np.diff(q) / dt
    acc = np.diff(v) / dt
    inside = (at[1:-1] > 0.76) & (at[1:-1] < 1.24)
    np.testing.assert_allclose(acc[inside], -2.0, rtol=1e-6)
    assert np.abs(np.diff(v)).max() <= 2.0 * dt + 1e-9  # no velocity jump anywhere
    assert np.abs(v).max() <= 1.0 + 1e-9  # never faster than the faster segment
    # no limit: the linear path
    np.testing.assert_allclose(blended(Q, tau, at, None)[:, 0], np.interp(at, tau, Q[:, 0]))
    # a short segment caps the blend at half of it (the acceleration then exceeds ā, the caller's check decides)
    short = blended(np.array([[0.0], [0.1], [0.1]]), np.array([0.0, 0.1, 1.0]), at, np.array([0.01]))[:, 0]
    assert short[at >= 0.15].min() == pytest.approx(0.1)


def test_motions_run_forward_in_time_within_the_speed_bound(arm):
    times = np.linspace(0.0, 2.0, 41)
    search = TimedSearch(ArmCollisionChecker(()), times, arm.home, arm.home, 0.02, np.zeros((41, 3, 3)),
                         arm.lower, arm.upper, arm.velocity_limit, speed_fraction=0.5)  # fmt: skip
    check = _Validity(search)
    c = check.c
    x1 = np.concatenate([arm.home, [0.5 * c]])
    step = np.zeros(8)
    step[0] = 0.5 * 0.5 * arm.velocity_limit[0] * 0.99  # 99 % of the bound over 0.5 s
    step[7] = 0.5 * c
    assert check.motion(x1, x1 + step)
    assert not check.motion(x1 + step, x1)  # backward in time
    fast = step.copy()
    fast[0] *= 1.05 / 0.99  # 105 % of the bound
    assert not check.motion(x1, fast + x1)
    assert not check.motion(x1, x1)  # no time passes
    assert check.state(x1) and not check.state(np.concatenate([arm.home, [2.5 * c]]))  # past the window's end
    # the nearest sample of a time
    np.testing.assert_array_equal(check.nearest(np.array([0.0, 0.024, 0.026, 2.0])), [0, 0, 1, 40])


def test_a_window_whose_start_the_time_free_search_cannot_use_is_solved_in_time(arm, sweep):
    """The tool's margin grows along the sweep (2 mm at the start, 10 cm at the end): at a sample a few before the
    collision the arm keeps its own margin, but not the colliding samples' largest one, which the time-free search
    would demand of every state.  The time-aware search starts there; its joints keep every sample's own margin
    in the dense check, the velocity bound it was given, and both ends."""
    t, _, joints = sweep
    S = _growing_spread(t, 0.08)
    checker = ArmCollisionChecker((WRIST_OBSTACLE,))
    report = checker.check_trajectory(joints, 0.01, S)
    bad = np.flatnonzero(report.clearance < 0.0)
    S_bar = bounding_spread(S[bad])
    loc = local_spreads(S)
    before = np.arange(bad[0])
    own = np.array([checker.clearance_one(joints[k], 0.025, loc[k]) > 0.0 for k in before])
    bar = np.array([checker.clearance_one(joints[k], 0.025, S_bar) > 0.0 for k in before])
    a = int(before[own][-1])
    assert not bar[a]  # the time-free search could not start at a ...
    b = int(bad[-1]) + 4
    assert checker.clearance_one(joints[b], 0.025, loc[b]) > 0.0
    fraction = 0.5
    search = TimedSearch(checker, t[a : b + 1], joints[a], joints[b], 0.02, S[a : b + 1], arm.lower, arm.upper,
                         arm.velocity_limit, speed_fraction=fraction, motion_resolution=0.02)  # fmt: skip
    target, status, outcome = solve_timed_detour(
        search, budget=WorkBudget(max_iterations=4000, stall_iterations=None), seed=SEED
    )
    assert target is not None, status  # ... the time-aware one can
    np.testing.assert_array_equal(target[0], joints[a])
    np.testing.assert_array_equal(target[-1], joints[b])
    # every sample (and the motions between them, densely) keeps its own margin
    dense = checker.check_trajectory(target, 0.01, S[a : b + 1])
    assert dense.collision_free, dense.min_clearance
    # within the speed bound (finite differences of the sampled joints)
    v = np.abs(np.diff(target, axis=0)) / np.diff(t[a : b + 1])[:, None]
    assert np.all(v <= fraction * arm.velocity_limit * (1.0 + 1e-9))
    # the same search again gives the same joints (seeded, work-bounded)
    again, _, _ = solve_timed_detour(search, budget=WorkBudget(max_iterations=4000, stall_iterations=None), seed=SEED)
    np.testing.assert_array_equal(again, target)


def test_the_ends_search_moves_out_to_samples_that_keep_their_own_margin():
    bad = np.zeros(40, dtype=bool)
    bad[18:22] = True
    ok = np.ones(40, dtype=bool)
    ok[8:26] = False  # the arm is near its margin from sample 8 to 25
    win = timed_window(bad, lambda k: bool(ok[k]), [0, 39], 0, 39, 3)
    assert win == [7, 26]  # padded to [15, 25], then moved out to the first valid samples
    assert timed_window(bad, lambda k: bool(ok[k]), [0, 39], 10, 39, 3) is None  # nothing valid from 10 on
    # widening further out keeps valid ends
    assert timed_window(bad, lambda k: bool(ok[k]), [0, 39], 0, 39, 15) == [3, 36]  # 18 − 15, 21 + 15
    assert timed_window(np.zeros(40, dtype=bool), lambda k: True, [0, 39], 0, 39, 3) is None


def test_the_detour_stage_falls_back_to_the_time_aware_search(arm, sweep, monkeypatch):
    """When every time-free search fails (forced here), the stage plans the window in time: the plan succeeds,
    its joints keep the joint limits and every sample's own margin, and the diagnostics say which window and
    speed bound it took (the plan's duration is unchanged)."""
    t, tool, joints = sweep
    cov = np.tile(1e-4 * np.eye(3), (t.size, 1, 1))
    monkeypatch.setattr(detour, "_detour", lambda *args: (None, None, "forced failure"))

    def unusable(stage):  # the posture stages run but clear nothing: the detours start from the IK joints
        def run(problem, state):
            state = stage(problem, state)
            state.result = None
            if state.sweep is not None:
                state.sweep = dataclasses.replace(state.sweep, within_limits=False)
            if state.posture is not None:
                state.posture = dataclasses.replace(state.posture, usable=False, success=False)
            return state

        return run

    stages = tuple(unusable(s) if s.__name__ in ("sweep_nullspace", "optimise_posture_stage") else s
                   for s in pipeline.ARM_STAGES)  # fmt: skip
    monkeypatch.setattr(pipeline, "ARM_STAGES", stages)
    res = plan_arm_trajectory(t, tool, joints, (WRIST_OBSTACLE,), reference_mean=tool, covariance=cov, seed=SEED)
    assert res.success, res.reasons
    assert res.diagnostics["arm_status"] == "joint-space detour"
    assert "time-aware" in res.diagnostics["arm_ompl_status"]
    (timed,) = res.diagnostics["arm_timed_detours"]
    assert timed["speed_fraction"] in (0.5, 0.4, 0.3)
    (window,) = res.windows
    assert (float(t[window[0]]), float(t[window[1]])) == timed["window_s"]
    # the seconds of the window before and after the colliding samples of the IK joints
    report = ArmCollisionChecker((WRIST_OBSTACLE,)).check_trajectory(joints, 0.01, Z2 * cov)
    hit = np.flatnonzero(report.clearance < 0.0)
    before, after = timed["around_collision_s"]
    assert before == pytest.approx(t[hit[0]] - t[window[0]]) and after == pytest.approx(t[window[1]] - t[hit[-1]])
    assert before >= 3 * 0.05 - 1e-9 and after >= 3 * 0.05 - 1e-9  # at least the pad
    fine = ArmCollisionChecker((WRIST_OBSTACLE,), resolution=0.002)
    assert fine.check_trajectory(res.joints, 0.01, Z2 * cov).collision_free
    ve, ae = joint_limit_violations(t, res.joints, arm.velocity_limit, arm.acceleration_limit)
    assert ve <= 1e-6 and ae <= 1e-6
    assert res.joints.shape == joints.shape  # no time added
