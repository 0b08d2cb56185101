"""The ground under a UAV plan (PlanRequest.ground): a bound of the optimiser and the detours, a check of the score."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.errors import ConfigurationError
from planning import Box, Limits, PlanRequest
from planning.executable import plan_reference
from planning.reference import GROUND_TOLERANCE, reference_from_arrays


def _dipping_reference(depth: float = 0.05):
    """A 4 s flight at 0.5 m whose learned mean sinks to ``−depth`` half-way (z = 0.5 − (0.5 + depth)·sin²)."""
    t = np.linspace(0.0, 4.0, 81)
    s = np.sin(np.pi * t / 4.0) ** 2
    mean = np.column_stack([t, 0.0 * t, 0.5 - (0.5 + depth) * s])
    cov = np.tile(np.eye(3) * 1e-4, (t.size, 1, 1))
    return reference_from_arrays(t, mean, cov)


LIMITS = Limits(velocity=3.0, acceleration=6.0, jerk=60.0)


def test_without_ground_the_plan_dips_and_with_it_the_plan_keeps_above() -> None:
    ref = _dipping_reference(0.05)
    free = plan_reference(ref, PlanRequest(robot="uav", limits=LIMITS, ground=None))
    assert free.feasible and np.asarray(free.position)[:, 2].min() < -0.04  # the defect: under the ground, feasible
    kept = plan_reference(ref, PlanRequest(robot="uav", limits=LIMITS))  # ground = 0 by default
    assert kept.feasible, kept.reasons
    z = np.asarray(kept.position)[:, 2]
    assert z.min() >= -1e-9
    # the bound is active: the plan sits on the ground where the mean went below it, and follows the mean elsewhere
    assert z.min() < 5e-3
    # a raised ground is a higher floor (configurable height); other robots ignore it
    high = plan_reference(ref, PlanRequest(robot="uav", limits=LIMITS, ground=0.1))
    assert high.feasible and np.asarray(high.position)[:, 2].min() >= 0.1 - 1e-9
    other = plan_reference(ref, PlanRequest(robot=None, limits=LIMITS, ground=0.0))
    assert np.asarray(other.position)[:, 2].min() < -0.04


def test_a_detour_that_must_pass_under_the_ground_is_infeasible() -> None:
    ref = _dipping_reference(-0.3)  # a flight at 0.5 m dipping to 0.3 m; a wall from 0.1 m up blocks it
    wall = Box(center=(2.0, 0.0, 2.6), half_extents=(0.2, 5.0, 2.5))
    free = plan_reference(
        ref, PlanRequest(robot="uav", limits=LIMITS, obstacles=[wall], ground=None, planning_time=3.0)
    )
    assert free.feasible and np.asarray(free.position)[:, 2].min() < 0.0  # underneath the wall, below ground
    kept = plan_reference(ref, PlanRequest(robot="uav", limits=LIMITS, obstacles=[wall], planning_time=3.0))
    assert not kept.feasible
    if kept.position is not None and np.asarray(kept.position).size:
        assert any("ground" in r for r in kept.reasons) or np.asarray(kept.position)[:, 2].min() >= -1e-9
    # the reason names what binds: the limits, the clearance and the ground, not the limits alone
    assert any("PlanRequest.ground" in r and "clearance" in r for r in kept.reasons), kept.reasons


def test_the_score_reports_the_depth_and_ends_below_the_ground_are_rejected() -> None:
    from planning.scoring import score

    ref = _dipping_reference(0.05)
    req = PlanRequest(robot="uav", limits=LIMITS)
    s = score(ref, req, ref.t, ref.mean)
    assert any("below the ground" in r and "0.05 m" in r for r in s.reasons), s.reasons
    # the start 2 cm below the ground: rejected (1 cm of recording noise is tolerated)
    low = reference_from_arrays(ref.t, ref.mean - [0.0, 0.0, 0.52], ref.covariance)
    out = plan_reference(low, req)
    assert not out.feasible and any("below the ground" in r for r in out.reasons)
    # the start and goal half the tolerance below the ground (a recorded take-off): planned, never deeper than them
    noisy = reference_from_arrays(ref.t, ref.mean - [0.0, 0.0, 0.5 + 0.5 * GROUND_TOLERANCE], ref.covariance)
    planned = plan_reference(noisy, req)
    assert not any("lies" in r for r in planned.reasons), planned.reasons
    assert np.asarray(planned.position)[:, 2].min() >= -0.5 * GROUND_TOLERANCE - 1e-9
    with pytest.raises(ConfigurationError, match="ground"):
        plan_reference(ref, PlanRequest(robot="uav", ground=float("nan")))


def _cruise(altitude: float = 1.2):
    """A 6 s, 3 m minimum-jerk cruise at ``altitude`` with σ = 6.3 cm on every axis."""
    t = np.linspace(0.0, 6.0, 121)
    s = t / 6.0
    mean = np.column_stack([3.0 * (10 * s**3 - 15 * s**4 + 6 * s**5), 0.0 * t, altitude + 0.0 * t])
    return reference_from_arrays(t, mean, np.tile(np.eye(3) * 4e-3, (t.size, 1, 1)))


#: a wall across the cruise, 10 m wide and 5 m tall, its bottom 0.45 m above the ground: the way is underneath
WALL = Box(center=(1.5, 0.0, 0.45 + 2.5), half_extents=(0.2, 5.0, 2.5))


@pytest.mark.parametrize("seed", [0, 2])
@pytest.mark.parametrize("floor", ["ground", "position limit"])
def test_a_wall_with_room_underneath_is_passed_under_with_the_ground_or_a_lower_limit(floor: str, seed: int) -> None:
    """Regression: with the ground (or a lower position limit z ≥ 0) the plan came out infeasible ("primal
    infeasible"): OMPL's workspace spanned the whole wall, so the first detour went around its far end or over
    its top (10–14 m in 2 s), and a detour inside the z_{1−ε}σ strip above a lower limit gave half-spaces the
    tightened bound contradicted.  Both seeds failed before; without a floor they planned (below the ground)."""
    limits = LIMITS if floor == "ground" else Limits(velocity=3.0, acceleration=6.0, jerk=60.0,
                                                     position_lower=(-10.0, -10.0, 0.0))  # fmt: skip
    request = PlanRequest(robot="uav", limits=limits, obstacles=[WALL], seed=seed, planning_time=10.0,
                          ground=0.0 if floor == "ground" else None)  # fmt: skip
    out = plan_reference(_cruise(), request)
    assert out.feasible, out.reasons
    p = np.asarray(out.position)
    assert p[:, 2].min() >= -1e-9  # the floor holds
    assert np.all(WALL.signed_distance(p) > 0.0)  # clear of the wall
    under = np.abs(p[:, 0] - 1.5) <= 0.2
    assert under.any() and p[under, 2].max() < 0.45  # underneath it, not around its end (5 m away) or over it


def test_the_detour_searches_where_the_optimiser_can_put_the_stretch() -> None:
    """The detour's state space (stages._detour_box), hand-worked: the workspace cut to the lower limit as the
    optimiser has it (0 + z_{1−ε}σ, the tightest over the stretch), never excluding the stretch's ends; and the
    per-axis travel the velocity limit allows in the stretch's time (stages._max_travel): v_i·(t_b − t_a)."""
    from planning.executable import PlanOptions
    from planning.risk import z_quantile
    from planning.stages import PlanState, _detour_box, _max_travel, optimisation_grid

    limits = Limits(velocity=(3.0, 2.0, 1.0), acceleration=6.0, jerk=60.0, position_lower=(-10.0, -10.0, 0.0))
    state = optimisation_grid(PlanState.start(_cruise(), PlanRequest(robot="uav", limits=limits, ground=None),
                                              PlanOptions(), 0.0))  # fmt: skip
    g = state.grid
    assert g is not None
    a, b = 10, 20
    lo, hi = _detour_box(state, a, b, np.full(3, -50.0), np.full(3, 50.0))
    sigma = np.sqrt(np.diagonal(g.covariance[a : b + 1], axis1=1, axis2=2))
    tight = -10.0 + z_quantile(g.eps[a : b + 1])[:, None] * sigma
    np.testing.assert_allclose(lo[:2], tight[:, :2].max(axis=0))
    np.testing.assert_allclose(lo[2], float(tight[:, 2].max()) + 10.0)
    np.testing.assert_allclose(hi, 50.0)
    np.testing.assert_allclose(_max_travel(state, a, b), np.array([3.0, 2.0, 1.0]) * (g.t[b] - g.t[a]))
    # a lower limit above the stretch's ends still keeps them inside
    high = dataclasses.replace(limits, position_lower=(-10.0, -10.0, 1.19))
    state.request = dataclasses.replace(state.request, limits=high)
    lo, hi = _detour_box(state, a, b, np.full(3, -50.0), np.full(3, 50.0))
    assert lo[2] <= min(g.mean[a, 2], g.mean[b, 2]) and hi[2] >= max(g.mean[a, 2], g.mean[b, 2])
    state.request = dataclasses.replace(state.request, limits=Limits(acceleration=6.0))
    assert _max_travel(state, a, b) is None
