"""The whole-arm chance margin per link (planning.arm.collision): a point's deviation is ``A δx`` with
``A = J_p J_tool⁺`` (the IK following a tool deviation), zero on the base, the identity at the tool point, checked
against Pinocchio's Jacobians and by moving the tool with the IK; the margin bound over a capsule; the single and
batched checks applying one rule; a sphere by the base admitted where the old rule (the tool's margin on every
link) refused it, one by the hand still refused."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from planning.arm import ArmCollisionChecker
from planning.reference import Sphere
from robots.kinematics import arm_model

SEED = 3


def _configurations(arm, n: int) -> np.ndarray:
    """Seeded configurations around home, inside the joint limits (away from them: the IK moves freely)."""
    rng = np.random.default_rng(SEED)
    span = arm.upper - arm.lower
    Q = arm.home + rng.normal(0.0, 0.35, size=(n, arm.nq))
    return np.clip(Q, arm.lower + 0.1 * span, arm.upper - 0.1 * span)


def _skew(p: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def _point_map(checker: ArmCollisionChecker, q: np.ndarray, joint: int, p: np.ndarray) -> np.ndarray:
    """``A`` (3, 3) of world point ``p`` fixed to ``joint``'s body, from :meth:`deviation_maps`."""
    V, W = checker.deviation_maps(*checker.joint_poses(q[None]))
    return V[0, joint] - _skew(p) @ W[0, joint]


@pytest.mark.parametrize("holds_orientation", [False, True])
def test_the_map_is_the_point_jacobian_times_the_tool_pseudoinverse(arm, holds_orientation):
    """Independently of the checker's cumulative sums: Pinocchio's joint Jacobian gives the point's, its tool
    Jacobian (with the IK's orientation weight when the orientation is held) the pseudoinverse."""
    from planning.arm.collision import IK_ORIENTATION_WEIGHT

    checker = ArmCollisionChecker((), holds_orientation=holds_orientation)
    model, _ = arm_model("panda", collision=True)
    data = model.createData()
    rng = np.random.default_rng(SEED)
    for q in _configurations(arm, 6):
        J_tool = arm.jacobian(q)
        task = np.vstack([J_tool[:3], IK_ORIENTATION_WEIGHT * J_tool[3:]]) if holds_orientation else J_tool[:3]
        gain = np.linalg.pinv(task)[:, :3]  # δq per unit δp, the orientation held when the task has it
        pin.computeJointJacobians(model, data, q)
        for joint in (1, 3, 5, 7):
            Jj = pin.getJointJacobian(model, data, joint, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            o = data.oMi[joint].translation
            p = o + data.oMi[joint].rotation @ rng.normal(0.0, 0.1, 3)  # a point of the body
            J_p = Jj[:3] - _skew(p - o) @ Jj[3:]  # v + ω × (p − o)
            np.testing.assert_allclose(_point_map(checker, q, joint, p), J_p @ gain, atol=1e-5)


@pytest.mark.parametrize("holds_orientation", [False, True])
def test_zero_on_the_base_identity_at_the_tool_point(arm, holds_orientation):
    checker = ArmCollisionChecker((), holds_orientation=holds_orientation)
    Q = _configurations(arm, 8)
    V, W = checker.deviation_maps(*checker.joint_poses(Q))
    assert np.all(V[:, 0] == 0.0) and np.all(W[:, 0] == 0.0)  # the fixed base cannot follow the tool
    for q in Q:  # the tool point moves by exactly the tool's deviation: the margin there is the tool's
        np.testing.assert_allclose(_point_map(checker, q, 7, arm.tool_position(q)), np.eye(3), atol=1e-6)


@pytest.mark.parametrize("holds_orientation", [False, True])
def test_moving_the_tool_with_the_ik_moves_a_link_point_by_a_delta(arm, holds_orientation):
    """Finite difference: the IK to the tool moved by δ (1e-4 m; the orientation kept when held) moves a point
    of links 3, 5 and 7 by ``A δ`` up to second order."""
    checker = ArmCollisionChecker((), holds_orientation=holds_orientation)
    model, _ = arm_model("panda", collision=True)
    data = model.createData()
    rng = np.random.default_rng(SEED + 1)
    for q in _configurations(arm, 4):
        pose = arm.fk(q)
        delta = 1e-4 * rng.normal(size=3) / np.sqrt(3.0)
        res = arm.ik(pose.translation + delta, pose.rotation if holds_orientation else None, q0=q, tol=1e-12,
                     rot_tol=1e-12, restarts=0)  # fmt: skip
        np.testing.assert_allclose(arm.tool_position(res.q), pose.translation + delta, atol=1e-11)
        pin.forwardKinematics(model, data, q)
        before = [pin.SE3(data.oMi[j]) for j in range(model.njoints)]
        pin.forwardKinematics(model, data, res.q)
        for joint in (3, 5, 7):
            local = np.array([0.03, -0.05, 0.08])
            p0 = before[joint].act(local)
            moved = data.oMi[joint].act(local) - p0
            predicted = _point_map(checker, q, joint, p0) @ delta
            assert np.linalg.norm(moved - predicted) <= 2e-3 * np.linalg.norm(delta), (joint, moved, predicted)


def test_the_capsule_bound_covers_every_point_of_its_axis(arm):
    """The margin of a capsule is the larger of its ends' (``A(s)`` affine in ``s``, the margin convex): no
    point in between needs more, and the bound is attained at an end."""
    sphere = Sphere(center=(0.45, 0.1, 0.45), radius=0.03)
    checker = ArmCollisionChecker((sphere,), holds_orientation=True)
    rng = np.random.default_rng(SEED)
    L = rng.normal(size=(3, 3))
    S = 1e-3 * L @ L.T
    for q in _configurations(arm, 3):
        a, b = checker.segments(q[None])
        dist, nrm = checker._segment_distances(a, b, normals=True)
        bound = dist[0, :, 0] - checker.tightened(q, S)[0, :, 0]
        for g in range(len(checker.capsules.names)):
            joint, n = int(checker.capsules.joint[g]), nrm[0, g, 0]
            points = a[0, g] + np.linspace(0.0, 1.0, 11)[:, None] * (b[0, g] - a[0, g])
            along = [np.sqrt(n @ A @ S @ A.T @ n) for A in (_point_map(checker, q, joint, p) for p in points)]
            assert max(along) <= bound[g] + 1e-12
            assert max(along[0], along[-1]) == pytest.approx(bound[g], rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("holds_orientation", [False, True])
def test_the_validity_check_and_the_dense_check_apply_one_rule(arm, holds_orientation):
    rng = np.random.default_rng(SEED)
    checker = ArmCollisionChecker((Sphere(center=(0.4, 0.05, 0.5), radius=0.05), Sphere(center=(0.1, 0.3, 0.4),
                                   radius=0.04)), holds_orientation=holds_orientation)  # fmt: skip
    Q = _configurations(arm, 10)
    L = rng.normal(size=(10, 3, 3))
    S = 4e-4 * L @ np.swapaxes(L, 1, 2)
    batched = checker.clearance(Q, 0.01, S)
    for k, q in enumerate(Q):
        assert checker.clearance_one(q, 0.01, S[k]) == pytest.approx(batched[k], abs=1e-12)
        one = checker.check_trajectory(q[None], 0.01, S[k : k + 1])
        assert one.clearance[0] == pytest.approx(batched[k] - 0.5 * checker.resolution, abs=1e-12)
    np.testing.assert_array_equal(batched, checker.tightened(Q, S).min(axis=(1, 2)) - 0.01)
    # a zero spread is the geometric distance
    np.testing.assert_allclose(checker.clearance(Q, 0.0, np.zeros((10, 3, 3))), checker.clearance(Q), atol=1e-15)


def test_a_sphere_by_the_base_is_admitted_one_by_the_hand_still_refused(arm):
    """Hand-built: at home, a tool spread of 10 cm in every direction (``S = 0.1² I``) and 1 cm deterministic
    clearance.  A sphere 4 cm from link 0 was refused by the old rule (every link tightened by the tool's 10 cm:
    4 − 10 − 1 < 0) and is admitted now (link 0 cannot move, link 1 only turns about its own axis); a sphere 9.5 cm
    below the tool point (5.6 cm from the fingertips) is still refused (the hand moves with the tool)."""
    q, S, clearance = arm.home, 0.1**2 * np.eye(3), 0.01
    by_base = ArmCollisionChecker((Sphere(center=(-0.25, 0.0, 0.05), radius=0.03),))
    dist = by_base.distances(q)[0, :, 0]
    nearest = int(np.argmin(dist))
    assert by_base.capsules.names[nearest].startswith("panda_link0") and dist.min() == pytest.approx(0.0403, abs=1e-3)
    old_rule = dist.min() - 0.1 - clearance  # the isotropic spread's margin is 10 cm in every direction
    assert old_rule < -0.05
    admitted = by_base.clearance_one(q, clearance, S)
    assert admitted == pytest.approx(dist.min() - clearance, abs=1e-12) and admitted > 0.02
    tight = by_base.tightened(q, S)[0, :, 0]
    near_base = by_base.capsules.joint <= 1
    np.testing.assert_array_equal(tight[by_base.capsules.joint == 0], dist[by_base.capsules.joint == 0])
    assert np.all(dist[near_base] - tight[near_base] < 1e-12)  # link 1's axis capsule only turns about itself
    tip = arm.tool_position(q)
    by_hand = ArmCollisionChecker((Sphere(center=tuple(tip - [0.0, 0.0, 0.015 + 0.05 + 0.03]), radius=0.03),))
    dist_hand = by_hand.distances(q)[0, :, 0]
    assert dist_hand.min() == pytest.approx(0.056, abs=1e-3)  # from the fingertips, 3.5 cm off the tool axis
    assert by_hand.clearance_one(q, clearance, S) < -0.03  # the fingers keep (about) the tool's 10 cm
    hand = int(np.argmin(by_hand.tightened(q, S)[0, :, 0]))
    assert by_hand.capsules.joint[hand] == 7
