"""The ground under a UAV plan (PlanRequest.ground): a bound of the optimiser and the detours, a check of the score."""

from __future__ import annotations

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
