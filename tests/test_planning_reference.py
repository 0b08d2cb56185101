"""Request validation, obstacle geometry and reference wrapping (no Skill needed)."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import ConfigurationError
from planning.limits import Limits
from planning.reference import (
    Box,
    PlanRequest,
    Sphere,
    obstacle_from_dict,
    reference_from_arrays,
    validate_request,
)


def test_valid_request_passes() -> None:
    req = PlanRequest(
        start=[0, 0, 0],
        goal=[1, 2, 3],
        via_points=[{"phase": 1, "s": 0.2, "position": [1, 1, 1]}, {"t": 1.0, "position": [0, 1, 0]}],
        limits=Limits(velocity=1.0),
        obstacles=[Sphere([1, 1, 1], 0.2)],
        risk=[0.05, 0.01, 0.1],
    )
    validate_request(req, 3, n_phases=3, total_duration=5.0)


@pytest.mark.parametrize(
    ("request_kwargs", "message"),
    [
        ({"start": [0, 0]}, "start must have 3 entries"),
        ({"goal": [0, np.inf, 0]}, "goal must be finite"),
        ({"duration_scale": 0.0}, "duration_scale"),
        ({"via_points": [{"phase": 5, "position": [0, 0, 0]}]}, "phase must be an integer"),
        ({"via_points": [{"t": 9.0, "position": [0, 0, 0]}]}, "after the end"),
        ({"via_points": [{"position": [0, 0, 0]}]}, "needs 'phase'"),
        ({"via_points": [{"t": 1.0}]}, "must be a dict with 'position'"),
        ({"risk": 0.0}, "risk"),
        ({"risk": 0.6}, "below 0.5"),
        ({"robot": "boat"}, "robot must be one of"),
        ({"robot": "car"}, "2-D skill"),
        ({"planning_time": -1.0}, "planning_time"),
        ({"obstacles": [Sphere([0, 0], 1.0)]}, "2 coordinates"),
        ({"limits": Limits(jerk=[1.0, 2.0])}, "3 entries"),
        ({"dt": 0.0}, "dt must be"),
    ],
)
def test_invalid_requests_name_the_problem(request_kwargs, message) -> None:
    with pytest.raises(ConfigurationError, match=message):
        validate_request(PlanRequest(**request_kwargs), 3, n_phases=3, total_duration=5.0)


def test_all_problems_are_listed_at_once() -> None:
    with pytest.raises(ConfigurationError) as info:
        validate_request(PlanRequest(start=[0, 0], goal=[1], risk=2.0), 3)
    text = str(info.value)
    assert "start" in text and "goal" in text and "risk" in text


def test_obstacle_geometry() -> None:
    s = Sphere([0, 0, 0], 1.0)
    np.testing.assert_allclose(s.signed_distance(np.array([[2.0, 0, 0], [0, 0.5, 0]])), [1.0, -0.5])
    b = Box([0, 0, 0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(
        b.signed_distance(np.array([[2.0, 0, 0], [0, 0, 0], [2.0, 3.0, 0]])), [1.0, -1.0, np.sqrt(2.0)]
    )
    assert obstacle_from_dict(s.to_dict()) == s and obstacle_from_dict(b.to_dict()) == b
    with pytest.raises(ConfigurationError):
        Sphere([0, 0, 0], -1.0)
    with pytest.raises(ConfigurationError):
        Box([0, 0, 0], [1.0, 0.0, 1.0])


def test_reference_from_arrays_checks_and_differentiates() -> None:
    t = np.arange(0, 1.0 + 1e-9, 0.1)
    mean = np.column_stack([t**2, t])
    cov = np.tile(np.array([[1.0, 0.2], [0.0, 1.0]]), (t.size, 1, 1))
    ref = reference_from_arrays(t, mean, cov, phase=(t > 0.5).astype(int))
    np.testing.assert_allclose(ref.covariance[0], [[1.0, 0.1], [0.1, 1.0]])  # symmetrised
    np.testing.assert_allclose(ref.velocity[1:-1, 0], 2 * t[1:-1], atol=1e-9)
    np.testing.assert_allclose(ref.phase_times, [0.0, 0.6, 1.0])
    assert ref.dt == pytest.approx(0.1)
    with pytest.raises(ConfigurationError, match="uniformly"):
        reference_from_arrays(np.array([0.0, 0.1, 0.3, 0.4]), np.zeros((4, 2)), np.tile(np.eye(2), (4, 1, 1)))
    with pytest.raises(ConfigurationError, match="finite"):
        reference_from_arrays(t, np.full_like(mean, np.nan), cov)
