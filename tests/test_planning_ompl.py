"""OMPL detours: validity with margins, dense re-check, Mahalanobis objective, re-timing, worker process."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.errors import ConfigurationError
from planning.ompl_planner import (
    DetourProblem,
    blocked_windows,
    detour_executor,
    deviation_to_reference,
    retime_detour,
    solve_detour,
    submit_detour,
)
from planning.reference import Box, Sphere
from planning.risk import regularised_precision

SEED = 11


def _problem(**overrides) -> DetourProblem:
    s = np.linspace(0, 1, 21)
    ref = np.column_stack([2 * s, 0 * s, 0 * s + 1])
    cov = np.tile(0.01 * np.eye(3), (21, 1, 1))
    base = DetourProblem(
        start=ref[0],
        goal=ref[-1],
        reference=ref,
        covariance=cov,
        obstacles=(Sphere([1.0, 0.0, 1.0], 0.3).to_dict(),),
        margins=np.array([0.15]),
        lower=np.array([-0.5, -1.5, -0.5]),
        upper=np.array([2.5, 1.5, 2.5]),
        planning_time=30.0,  # a safety cap only: the work budget ends every search here
        planner="BITstar",
        check_resolution=0.01,
        seed=SEED,
    )
    return dataclasses.replace(base, **overrides)


def test_detour_avoids_inflated_obstacle_and_connects_ends() -> None:
    pb = _problem()
    res = solve_detour(pb)
    assert res.success, res.status
    np.testing.assert_allclose(res.path[0], pb.start)
    np.testing.assert_allclose(res.path[-1], pb.goal)
    # the returned (interpolated) path is clear by the margin everywhere, not just at OMPL's vertices
    d = np.linalg.norm(res.path - np.array([1.0, 0.0, 1.0]), axis=1)
    assert d.min() > 0.3 + 0.15
    assert np.max(np.linalg.norm(np.diff(res.path, axis=0), axis=1)) <= pb.check_resolution + 1e-9
    assert np.all(res.path >= pb.lower) and np.all(res.path <= pb.upper)
    assert res.length >= 2.0 and res.solve_time > 0 and res.iterations > 0
    assert np.isfinite(res.cost) and res.cost >= res.length


def test_box_obstacle_and_rrtstar() -> None:
    pb = _problem(obstacles=(Box([1.0, 0.0, 1.0], [0.2, 0.5, 0.5]).to_dict(),), planner="RRTstar",
                  max_iterations=500)  # RRT* refines until its budget: a work budget, not the clock
    res = solve_detour(pb)
    assert res.success, res.status
    assert np.all(Box([1.0, 0.0, 1.0], [0.2, 0.5, 0.5]).signed_distance(res.path) > 0.15)


def test_blocked_start_and_bad_planner_are_reported() -> None:
    res = solve_detour(_problem(start=np.array([1.0, 0.0, 1.0])))
    assert not res.success and "start" in res.reasons[0]
    with pytest.raises(ConfigurationError, match="PRM"):
        solve_detour(_problem(planner="PRMstar"))


def test_deviation_is_min_mahalanobis_to_the_reference() -> None:
    rng = np.random.default_rng(SEED)
    ref = rng.normal(size=(6, 3))
    cov = np.array([np.diag(rng.uniform(0.01, 0.2, 3)) for _ in range(6)])
    P = regularised_precision(cov, 0.0)
    pts = rng.normal(size=(4, 3))
    slow = [min(np.sqrt((p - m) @ np.linalg.inv(c) @ (p - m)) for m, c in zip(ref, cov)) for p in pts]
    np.testing.assert_allclose(deviation_to_reference(pts, ref, P), slow, rtol=1e-10)
    np.testing.assert_allclose(deviation_to_reference(ref, ref, P), 0.0, atol=1e-12)


def test_retime_keeps_the_reference_timing() -> None:
    ref = np.column_stack([np.linspace(0, 1, 11) ** 2, np.zeros(11)])  # accelerating along x
    path = np.array([[0.0, 0.0], [0.5, 0.5], [1.0, 0.0]])
    out = retime_detour(path, ref)
    np.testing.assert_allclose(out[0], path[0])
    np.testing.assert_allclose(out[-1], path[-1])
    # each sample sits on the path at the reference's arc-length fraction (the path has a corner at x = 0.5)
    leg = np.sqrt(0.5)
    arc = np.where(
        out[:, 0] <= 0.5, np.linalg.norm(out - path[0], axis=1), leg + np.linalg.norm(out - path[1], axis=1)
    )
    frac_ref = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(ref, axis=0), axis=1))])
    np.testing.assert_allclose(arc / (2 * leg), frac_ref / frac_ref[-1], atol=1e-9)
    np.testing.assert_allclose(np.abs(out[:, 1]), np.minimum(out[:, 0], 1 - out[:, 0]), atol=1e-12)


def test_blocked_windows_end_clear_of_every_obstacle() -> None:
    t = np.linspace(0, 1, 101)
    mean = np.column_stack([4 * t, np.zeros_like(t), np.ones_like(t)])
    obstacles = [Sphere([1.0, 0.0, 1.0], 0.2), Sphere([3.0, 0.0, 1.0], 0.2)]
    margins = np.full((2, 101), 0.1)
    windows = blocked_windows(mean, obstacles, margins, pad=2)
    assert len(windows) == 2
    for a, b in windows:
        for ob in obstacles:
            assert ob.signed_distance(mean[[a, b]]).min() > 0.1
    assert windows[0][1] < windows[1][0]
    assert blocked_windows(mean, [Sphere([1.0, 2.0, 1.0], 0.2)], margins[:1]) == []


def test_worker_process_gives_a_valid_detour() -> None:
    """The spawn-safe process-pool path used by the service (OMPL holds the GIL in-process)."""
    with detour_executor(1) as pool:
        res = submit_detour(pool, _problem()).result(timeout=120)
    assert res.success, res.status
    assert np.linalg.norm(res.path - np.array([1.0, 0.0, 1.0]), axis=1).min() > 0.45


def test_simplifying_the_found_detour_never_costs_more_and_is_reproducible() -> None:
    """The cost-aware simplifier (seeded with the solve) only keeps a path that passes the dense re-check and is
    no costlier than the planner's own; the same problem and seed give the same path."""
    # the work budget (stall rule) ends the search, not the wall clock: a 0.3 s cap was hit under load
    pb = _problem(obstacles=(Box([1.0, 0.0, 1.0], [0.2, 1.0, 0.6]).to_dict(),), stall_iterations=300,
                  planning_time=30.0)
    raw = solve_detour(dataclasses.replace(pb, simplify=False))
    short = solve_detour(pb)
    assert raw.success and short.success
    assert short.cost <= raw.cost + 1e-12 and short.length <= raw.length * (1 + 1e-9)
    assert np.all(Box([1.0, 0.0, 1.0], [0.2, 1.0, 0.6]).signed_distance(short.path) > 0.15)
    np.testing.assert_array_equal(solve_detour(pb).path, short.path)


def test_a_detour_too_long_to_fly_is_not_accepted_as_stalled() -> None:
    """max_travel: the stall rule ends the search only on a path whose per-axis travel Σ|Δx_i| fits; otherwise
    the planner searches on for the whole iteration budget and still returns its best path."""
    pb = _problem(stall_iterations=50, max_iterations=1500, planning_time=30.0, simplify=False)
    free = solve_detour(pb)
    assert free.success and free.iterations < pb.max_iterations
    travel = np.abs(np.diff(free.path, axis=0)).sum(axis=0)  # of the dense path, which cuts OMPL's corners a bit
    same = solve_detour(dataclasses.replace(pb, max_travel=1.01 * travel))  # the stalled path fits: no change
    np.testing.assert_array_equal(same.path, free.path)
    tight = solve_detour(dataclasses.replace(pb, max_travel=np.full(3, 1.0)))  # 2 m along x never fits in 1 m
    assert tight.success and tight.iterations == pb.max_iterations + 1 and tight.cost <= free.cost + 1e-9
