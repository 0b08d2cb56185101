"""The continuous-time joint reference (robots.joint_spline) and the planner's limit repair (planning.joint_limits)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from core.errors import ConfigurationError
from planning.joint_limits import (
    CLEAR_BAND,
    CLEAR_TARGET,
    JOINT_LIMIT_SCALE,
    JOINT_VELOCITY_SCALE,
    REPAIR_TIME_CAP,
    check_joint_limits,
    repair_joint_limits,
)
from robots.joint_spline import JointSpline, spline_operators
from robots.kinematics import ArmKinematics


def test_spline_reproduces_a_cubic_and_its_extremes_exactly() -> None:
    # q(t) = t³ − 3t² on [0, 3] with the clamped ends q̇(0) = 0, q̇(3) = 9: a cubic spline reproduces a cubic
    t = np.linspace(0.0, 3.0, 7)
    q = (t**3 - 3 * t**2)[:, None]
    s = JointSpline(t, q, start_velocity=[0.0], end_velocity=[9.0])
    tq = np.linspace(0, 3, 101)
    p, v, a = s.evaluate(tq)
    assert np.allclose(p[:, 0], tq**3 - 3 * tq**2, atol=1e-12)
    assert np.allclose(v[:, 0], 3 * tq**2 - 6 * tq, atol=1e-11)
    assert np.allclose(a[:, 0], 6 * tq - 6, atol=1e-10)
    ex = s.limit_excess(np.array([1.0]), np.array([1.0]), np.array([1.0]), np.array([-4.0]), np.array([1.0]))
    # |q̇| peaks at t = 3 (9), |q̈| at t = 3 (12), the jerk is 6; q = −4 at its minimum t = 2, q(3) = 0
    assert ex.velocity == pytest.approx(9.0) and ex.velocity_time == pytest.approx(3.0)
    assert ex.acceleration == pytest.approx(12.0)
    assert ex.jerk == pytest.approx(6.0)
    assert ex.position == pytest.approx(0.0, abs=1e-12)
    # the velocity's interior extreme: |q̇| = 3 at t = 1, inside the segment [0.6, 1.5]
    tk = np.array([0.0, 0.6, 1.5])
    ex2 = JointSpline(tk, (tk**3 - 3 * tk**2)[:, None], [0.0], [3 * 1.5**2 - 6 * 1.5]).limit_excess(
        np.array([1.0]), np.array([100.0])
    )
    assert ex2.velocity == pytest.approx(3.0) and ex2.velocity_time == pytest.approx(1.0)
    # the position range: q dips to −4 at t = 2; a range [−3.5, 1] is left by 0.5
    ex3 = s.limit_excess(np.array([10.0]), np.array([20.0]), None, np.array([-3.5]), np.array([1.0]))
    assert ex3.position == pytest.approx(0.5)


def test_spline_operators_are_the_spline() -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.05, 0.15, 12))
    q = rng.normal(size=12)
    s = JointSpline(t, q[:, None])
    ops = spline_operators(t)
    inner = (t[:-1, None] + np.array([0.25, 0.5, 0.75]) * np.diff(t)[:, None]).reshape(-1)
    assert np.allclose(ops["velocity"] @ q, s.evaluate(t)[1][:, 0], atol=1e-9)
    assert np.allclose(ops["acceleration"] @ q, s.evaluate(t)[2][:, 0], atol=1e-7)
    assert np.allclose(ops["inner_position"] @ q, s.evaluate(inner)[0][:, 0], atol=1e-10)
    assert np.allclose(ops["inner_velocity"] @ q, s.evaluate(inner)[1][:, 0], atol=1e-9)
    # jerk: finite differences of the acceleration inside each segment
    h = 1e-6
    mid = 0.5 * (t[:-1] + t[1:])
    fd = (s.evaluate(mid + h)[2] - s.evaluate(mid - h)[2])[:, 0] / (2 * h)
    assert np.allclose(ops["jerk"] @ q, fd, rtol=1e-5, atol=1e-3)


def test_spline_rejects_bad_knots() -> None:
    with pytest.raises(ConfigurationError, match="increasing"):
        JointSpline(np.array([0.0, 0.0, 1.0]), np.zeros((3, 2)))
    with pytest.raises(ConfigurationError, match="shape"):
        JointSpline(np.array([0.0, 1.0]), np.zeros((3, 2)))
    with pytest.raises(ConfigurationError, match="finite"):
        JointSpline(np.array([0.0, 1.0]), np.array([[0.0], [np.nan]]))


def test_knots_within_finite_difference_limits_can_break_them_in_continuous_time() -> None:
    """The defect behind the README tour: a joint zig-zagging by 0.024 rad at 10 Hz against its position limit.
    Its finite differences stay inside the Panda's limits; the spline the controller follows does not."""
    arm = ArmKinematics.panda()
    t = np.arange(41) * 0.1
    q = np.tile(arm.home, (41, 1))
    q[10:30:2, 1] -= 0.024  # joint 2, every other knot
    fd_acc = np.abs(np.diff(q[:, 1], 2)) / 0.01
    assert fd_acc.max() < arm.acceleration_limit[1]  # 4.8 < 7.5 rad/s²
    ex = check_joint_limits(t, q, arm)
    assert ex.acceleration > 1.0 and ex.acceleration_joint == 1


def _zigzag() -> tuple[ArmKinematics, np.ndarray, np.ndarray, np.ndarray]:
    """41 knots 0.1 s apart at the Panda's home posture, joint 2 zig-zagging by 0.024 rad on knots 10–28 (a
    trajectory whose spline breaks the joint limits), and the tool positions they give."""
    arm = ArmKinematics.panda()
    t = np.arange(41) * 0.1
    q = np.tile(arm.home, (41, 1))
    q[10:30:2, 1] -= 0.024
    return arm, t, q, arm.tool_positions(q)


def test_repair_keeps_the_tool_and_brings_the_spline_inside_the_limits() -> None:
    # the tool at the zig-zagging knots is where those knots put it: the repair must keep it there (0.5 mm)
    arm, t, q, position = _zigzag()
    fix = repair_joint_limits(t, q, position, arm)
    assert fix.success and fix.changed, fix.status
    assert fix.after.within(JOINT_LIMIT_SCALE, velocity_scale=JOINT_VELOCITY_SCALE)
    assert np.abs(arm.tool_positions(fix.joints) - position).max() <= 7.5e-4
    assert np.array_equal(fix.joints[[0, -1]], q[[0, -1]])
    # idempotent: a trajectory within the limits is returned unchanged
    again = repair_joint_limits(t, fix.joints, arm.tool_positions(fix.joints), arm)
    assert again.success and not again.changed and again.joints is not None
    assert np.array_equal(again.joints, fix.joints)


def test_repair_gives_up_within_its_work_bound() -> None:
    """A repair that would have to move more knots than ``max_free`` stops at once and says so (no QP of the
    whole trajectory); the knots come back unchanged."""
    arm, t, q, position = _zigzag()
    fix = repair_joint_limits(t, q, position, arm, max_free=10)
    assert not fix.success and not fix.changed
    assert "at most 10" in fix.status
    np.testing.assert_array_equal(fix.joints, q)


def test_the_wall_clock_cap_is_reported_not_silent() -> None:
    """The repair's work is bounded by QP rounds and OSQP iterations; its wall-clock cap is only a safety net far
    above that (:data:`REPAIR_TIME_CAP`), and when it is what stops the repair the result says so."""
    arm, t, q, position = _zigzag()
    fix = repair_joint_limits(t, q, position, arm)
    assert fix.success and not fix.time_capped and REPAIR_TIME_CAP >= 100.0
    capped = repair_joint_limits(t, q, position, arm, time_cap=0.0)
    assert capped.time_capped and not capped.success and "time cap 0 s reached" in capped.status
    np.testing.assert_array_equal(capped.joints, q)


def test_keep_clear_holds_the_clearance_at_the_knots_and_quarter_points() -> None:
    """A clearance linear in joint 2 (``c(q) = q₂ − L``: its forward-difference gradient is exact): the repair
    without it leaves points of the spline 14 mm short of what they must keep; with ``keep_clear`` every knot and
    quarter point within :data:`CLEAR_BAND` keeps ``min(c₀, CLEAR_TARGET)`` (a point inside, ``0.2·CLEAR_TARGET``)
    up to the QP's tolerance, and the limits are still repaired."""
    arm, t, q, position = _zigzag()
    W = sp.vstack([sp.identity(41), spline_operators(t)["inner_position"]], format="csr")
    level = float((W @ q)[:, 1].min()) + 0.02

    def clearance(Q: np.ndarray, samples: np.ndarray) -> np.ndarray:
        assert samples.shape == (Q.shape[0],) and samples.min() >= 0 and samples.max() <= 40
        return Q[:, 1] - level

    c0 = (W @ q)[:, 1] - level
    near = c0 < CLEAR_BAND
    want = np.where(c0 >= 0.0, np.minimum(c0, CLEAR_TARGET), 0.2 * CLEAR_TARGET)
    plain = repair_joint_limits(t, q, position, arm)
    kept = repair_joint_limits(t, q, position, arm, keep_clear=clearance)
    assert plain.success and kept.success and kept.changed, kept.status
    assert (want - ((W @ plain.joints)[:, 1] - level))[near].max() > 0.01
    assert (want - ((W @ kept.joints)[:, 1] - level))[near].max() <= 1e-6
    assert kept.after.within(JOINT_LIMIT_SCALE, velocity_scale=JOINT_VELOCITY_SCALE)
