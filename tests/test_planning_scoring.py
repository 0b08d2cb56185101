"""One scoring function: `/risk` (service.compute.score_for) and `/trajectories` (planning.plan) judge the same
trajectory the same way, because both call planning.scoring.score."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.profile_planning import six_phase_demos
from core.skill import learn_skill
from planning import Limits, PlanRequest, Sphere, plan
from planning.reference import build_reference
from planning.scoring import score
from service.compute import score_for

SEED = 5


@pytest.fixture(scope="module")
def skill():
    return learn_skill(six_phase_demos(m=6, seed=SEED), n_phases=6, learn_weights=False, random_state=SEED)


def _request_json(skill, **extra):
    scale = 10.0 / float(np.sum(skill.phase_durations))
    return {"start": [0.0, 0.0, 0.0], "goal": [6.2, 0.8, 0.2], "duration_scale": scale, "dt": 0.05,
            "limits": {"velocity": 4.0, "acceleration": 8.0, "jerk": 80.0}, "robot": "uav", **extra}  # fmt: skip


def _risk_body(tr, request_json):
    return {"position": tr.position.tolist(), "t": tr.t.tolist(), "velocity": tr.velocity.tolist(),
            "acceleration": tr.acceleration.tolist(), "trajectory_request": request_json}  # fmt: skip


def test_risk_and_trajectories_agree_on_a_feasible_plan(skill):
    from service.compute import build_plan_request

    free = build_plan_request(_request_json(skill), None)
    ref = build_reference(skill, free)
    centre = ref.mean[int(0.5 * ref.t.size)].tolist()
    request_json = _request_json(skill, obstacles=[{"type": "sphere", "center": centre, "radius": 0.25}])
    tr = plan(skill, build_plan_request(request_json, None))
    assert tr.feasible, tr.reasons
    scored = score_for(skill, _risk_body(tr, request_json))
    assert scored["acceptable"] is True and scored["violations"] == []
    assert abs(scored["max_mahalanobis"] - tr.risk.max_mahalanobis) <= 1e-9
    # 95 % confidence ↔ k = 1.96 vs plan's 2σ: a different band, the same deviations
    assert abs(scored["mean_mahalanobis"] - tr.risk.mean_mahalanobis) <= 1e-9


def test_risk_names_the_violations_plans_scoring_finds(skill):
    """A plan scored against tighter limits: /risk's violations are planning.scoring.score's, check by check."""
    from service.compute import build_plan_request

    tr = plan(skill, build_plan_request(_request_json(skill), None))
    assert tr.feasible
    peak = float(np.abs(tr.velocity).max())
    tight_json = _request_json(skill, limits={"velocity": 0.8 * peak, "acceleration": 8.0, "jerk": 80.0})
    scored = score_for(skill, _risk_body(tr, tight_json))
    tight = build_plan_request(tight_json, None)
    own = score(build_reference(skill, tight), tight, tr.t, tr.position, tr.velocity, tr.acceleration)
    assert not scored["acceptable"] and not own.acceptable
    assert [v["constraint"] for v in scored["violations"]] == own.reasons
    assert any("velocity on axis" in r for r in own.reasons)


def test_a_trajectory_through_an_obstacle_is_rejected_by_both(skill):
    from service.compute import build_plan_request

    free_json = _request_json(skill)
    tr = plan(skill, build_plan_request(free_json, None))
    assert tr.feasible
    centre = tr.position[tr.t.size // 2].tolist()
    blocked_json = {**free_json, "obstacles": [{"type": "sphere", "center": centre, "radius": 0.2}]}
    scored = score_for(skill, _risk_body(tr, blocked_json))
    assert not scored["acceptable"]
    (v,) = scored["violations"]
    assert v["constraint"].startswith("obstacles[0]") and v["count"] > 0 and v["max_probability"] > 0.5
    request = build_plan_request(blocked_json, None)
    assert PlanRequest is type(request) and isinstance(request.obstacles[0], Sphere)
    assert isinstance(request.limits, Limits)


def test_per_axis_band_and_joint_ellipsoid_are_different_statements():
    """Hand-worked: Σ = I in 3-D, 2σ.  (1.9, 1.9, 1.9) is inside every per-axis band but outside the joint
    ellipsoid (r² = 10.83 > χ²₃(0.9545) = 8.02); (2.5, 0, 0) is outside the band but inside the ellipsoid."""
    from planning.scoring import score_trajectory

    t = np.arange(4.0)
    mean = np.zeros((4, 3))
    pos = np.array([[0.0, 0.0, 0.0], [1.9, 1.9, 1.9], [2.5, 0.0, 0.0], [0.5, 0.5, 0.5]])
    cov = np.tile(np.eye(3), (4, 1, 1))
    zero = np.zeros((4, 3))
    risk, reasons = score_trajectory(t, pos, zero, zero, mean, cov, np.zeros(4, int), np.full(4, 0.05), [],
                                     clearance=0.0, envelope_k=2.0, risk_level=0.05)  # fmt: skip
    assert reasons == []
    assert risk.fraction_inside_envelope == 0.75  # samples 0, 1, 3
    assert risk.fraction_inside_joint_region == 0.75  # samples 0, 2, 3


def test_where_the_plan_deviates_most_and_how_much_of_the_limits_the_reference_needs() -> None:
    """Hand-worked: the reference x(t) = t³ on [0, 1] s (v = 3t², a = 6t, jerk 6; dt = 0.1) against v ≤ 10,
    a ≤ 100, jerk ≤ 1.  Inside, the jerk is 6 (6×); at the goal the plan is at rest, so the acceleration steps
    from a(0.9) = 5.4 to 0: (0 − 5.4)/(2·0.1) = −27, i.e. 27× at t = 1 s.  The trajectory leaves the mean only
    at t = 0.4 s (by 3σ), which is where the largest Mahalanobis distance is reported."""
    from planning.reference import reference_from_arrays
    from planning.scoring import reference_limit_use

    t = np.round(np.linspace(0.0, 1.0, 11), 12)
    mean = (t**3)[:, None]
    ref = reference_from_arrays(t, mean, np.full((t.size, 1, 1), 1e-4), velocity=(3 * t**2)[:, None],
                                acceleration=(6 * t)[:, None])  # fmt: skip
    use, when = reference_limit_use(ref, Limits(velocity=10.0, acceleration=100.0, jerk=1.0))
    assert use == pytest.approx(27.0) and when == pytest.approx(1.0)
    use, when = reference_limit_use(ref, Limits(velocity=0.5, acceleration=100.0, jerk=1000.0))  # 3 m/s at 1 s
    assert use == pytest.approx(6.0) and when == pytest.approx(1.0)
    assert np.isnan(reference_limit_use(ref, None)[0])
    moved = mean.copy()
    moved[4] += 3 * 0.01
    s = score(ref, PlanRequest(limits=Limits(velocity=10.0, acceleration=100.0, jerk=1.0)), t, moved)
    assert s.risk.max_mahalanobis == pytest.approx(3.0, rel=1e-4)  # Σ + 1e-9·I
    assert s.risk.max_mahalanobis_t == pytest.approx(0.4)
    assert s.risk.reference_limit_use == pytest.approx(27.0)
    assert s.risk.to_dict()["reference_limit_use_t"] == pytest.approx(1.0)
