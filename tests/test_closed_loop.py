"""Closed-loop checks with the receding-horizon MPC (UAV, car) and the Panda joint controller."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from planning.closed_loop import ThrustAdapter, build_controller, check
from planning.reference import Sphere
from robots.kinematics import ArmKinematics
from robots.models import make_robot
from robots.simulation import Reference, SimulationOptions
from robots.uav import GRAVITY


def _min_jerk(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


@dataclass
class Planned:
    """Stand-in for planning.ExecutableTrajectory (the attributes check() reads)."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    std: np.ndarray
    covariance: np.ndarray | None = None
    joints: np.ndarray | None = None
    joint_velocities: np.ndarray | None = None
    feasible: bool = True
    reasons: list = field(default_factory=list)
    obstacles: tuple = ()
    robot: str | None = None


def uav_plan(obstacles=(), duration=3.0):
    """A flight from (0, 0, 1) to (3, 0, 1.5) bending out to y = 0.6 half way (no planner involved)."""
    t = np.linspace(0.0, duration, 151)
    s = _min_jerk(t / duration)
    P = np.stack([3.0 * s, 0.6 * np.sin(np.pi * s), 1.0 + 0.5 * s], axis=1)
    std = np.full_like(P, 0.03) + 0.05 * np.sin(np.pi * t / duration)[:, None]
    return Planned(
        t=t, position=P, velocity=np.gradient(P, t, axis=0), std=std, obstacles=tuple(obstacles), robot="uav"
    )


#: Beside the learned straight flight (0.55 m off it): the plan keeps its tightened clearance without a detour,
#: which keeps the plan deterministic (an OMPL detour depends on the planner's sampling).
OBSTACLE = Sphere(center=(1.5, 0.55, 1.25), radius=0.2)


def _planned_uav(obstacles):
    """Plan (planning.executable) from a learned-looking straight flight (0, 0, 1) → (3, 0, 1.5)."""
    from planning.executable import plan_reference
    from planning.limits import Limits
    from planning.reference import PlanRequest, reference_from_arrays

    duration = 4.0
    t = np.linspace(0.0, duration, 81)
    P = np.array([0.0, 0.0, 1.0]) + _min_jerk(t / duration)[:, None] * np.array([3.0, 0.0, 0.5])
    sd = 0.03 + 0.1 * np.sin(np.pi * t / duration)
    ref = reference_from_arrays(t, P, np.einsum("t,ij->tij", sd**2, np.eye(3)))
    request = PlanRequest(
        obstacles=tuple(obstacles),
        robot="uav",
        limits=Limits(velocity=3.0, acceleration=6.0),
        planning_time=0.5,
    )
    return plan_reference(ref, request)


@pytest.fixture(scope="module")
def planned_uav():
    """A planned flight around OBSTACLE and its nominal closed-loop report (shared: each MPC run costs ~2 s)."""
    trajectory = _planned_uav([OBSTACLE])
    assert trajectory.feasible, trajectory.reasons
    return trajectory, check(trajectory)


def test_planner_output_executes_in_closed_loop(planned_uav):
    trajectory, report = planned_uav
    assert report.success, report.reasons
    assert report.collisions == 0 and report.goal_reached
    assert report.inside_envelope >= 0.9
    assert all(v == 0 for v in report.limit_violations.values())
    assert report.control_rate == pytest.approx(20.0)
    # The executed path keeps its distance from the sphere (centre distance > radius + body radius).
    clearance = np.linalg.norm(report.position - np.asarray(OBSTACLE.center), axis=1).min()
    assert clearance > OBSTACLE.radius + 0.1


def test_uav_thrust_uses_the_nominal_mass(planned_uav):
    trajectory, nominal = planned_uav
    model = make_robot("uav", mass_scale=1.2)
    ctl = build_controller(trajectory, model)
    assert isinstance(ctl, ThrustAdapter) and ctl.nominal_mass == 1.0
    ctl.reset()
    force = ctl.control(0.0, np.concatenate([trajectory.position[0], np.zeros(3)]))
    accel = ctl.mpc.last_result.u[0]
    np.testing.assert_allclose(force, 1.0 * (accel + [0.0, 0.0, GRAVITY]))
    heavy = check(trajectory, options=SimulationOptions(mass_scale=1.2))
    assert heavy.tracking_rmse > nominal.tracking_rmse
    assert heavy.goal_reached and heavy.collisions == 0


def test_uav_mpc_recovers_from_a_push(planned_uav):
    trajectory, nominal = planned_uav
    options = SimulationOptions(push_time=2.5, push_force=(0.0, 6.0, 0.0), push_duration=0.3)
    report = check(trajectory, options=options)
    assert report.push_deviation > nominal.max_deviation + 0.05
    assert report.recovery_time is not None and report.recovery_time < 1.5
    assert report.goal_reached and report.collisions == 0
    d = report.to_dict(include_states=False)
    assert d["push_deviation"] == pytest.approx(report.push_deviation)


def test_rejected_plan_is_reported_without_simulation():
    trajectory = _planned_uav([Sphere(center=(3.0, 0.0, 1.5), radius=0.3)])
    assert not trajectory.feasible
    report = check(trajectory)
    assert not report.success and report.simulated_time == 0.0
    assert report.reasons[0].startswith("planner rejected the request")
    assert report.to_dict()["tracking_rmse"] is None


class _TrackingPD:
    """Cheap stand-in controller (thrust from a PD on the plan) for checks that do not need the MPC."""

    def __init__(self, plan):
        self.plan = plan

    def reset(self):
        pass

    def control(self, t, state):
        p = np.array([np.interp(t, self.plan.t, self.plan.position[:, i]) for i in range(3)])
        v = np.array([np.interp(t, self.plan.t, self.plan.velocity[:, i]) for i in range(3)])
        return 36.0 * (p - state[:3]) + 12.0 * (v - state[3:]) + np.array([0.0, 0.0, GRAVITY])


def test_obstacle_on_the_goal_is_never_a_success():
    # Bypass the planner's own rejection: the simulation alone must fail this one.
    plan = uav_plan([Sphere(center=(3.0, 0.0, 1.5), radius=0.3)], duration=2.0)
    report = check(plan, options=SimulationOptions(settle_time=0.5))
    assert not report.success
    assert report.collisions > 0 or not report.goal_reached
    # Planner verdicts are kept too: an infeasible plan fails even if the simulation went well.
    clean = uav_plan(duration=2.0)
    clean.feasible = False
    clean.reasons = ["goal inside an obstacle"]
    flagged = check(clean, controller=_TrackingPD(clean))
    assert not flagged.success and "planner marked the trajectory infeasible" in flagged.reasons[0]
    assert flagged.collisions == 0 and flagged.goal_reached  # the execution itself went fine


def test_car_mpc_executes_a_planned_drive_past_a_parked_box():
    from planning.executable import plan_reference
    from planning.limits import Limits
    from planning.reference import Box, PlanRequest, reference_from_arrays

    duration = 8.0
    t = np.linspace(0.0, duration, 161)
    s = _min_jerk(t / duration)
    P = np.stack([30.0 * s, 2.0 * np.sin(np.pi * s)], axis=1)
    sd = 0.2 + 0.3 * np.sin(np.pi * t / duration)
    ref = reference_from_arrays(t, P, np.einsum("t,ij->tij", sd**2, np.eye(2)))
    box = Box(center=(15.0, -1.0), half_extents=(1.0, 1.0))
    request = PlanRequest(
        obstacles=(box,), robot="car", limits=Limits(velocity=12.0, acceleration=3.5), planning_time=0.5
    )
    trajectory = plan_reference(ref, request)
    assert trajectory.feasible, trajectory.reasons
    report = check(trajectory)
    assert report.success, report.reasons
    assert report.max_deviation < 0.2 and report.inside_envelope >= 0.9
    assert report.collisions == 0 and report.goal_reached


def test_panda_executes_a_planned_joint_trajectory():
    from planning.executable import plan_reference
    from planning.reference import PlanRequest, reference_from_arrays

    arm = ArmKinematics.panda()
    t = np.linspace(0.0, 3.0, 61)
    P = arm.tool_position(arm.home) + _min_jerk(t / 3.0)[:, None] * np.array([0.1, 0.25, -0.15])
    sd = 0.005 + 0.02 * np.sin(np.pi * t / 3.0)
    ref = reference_from_arrays(t, P, np.einsum("t,ij->tij", sd**2, np.eye(3)))
    request = PlanRequest(obstacles=(Sphere(center=(0.45, 0.3, 0.2), radius=0.05),), robot="panda")
    trajectory = plan_reference(ref, request)
    assert trajectory.feasible and trajectory.joints is not None, trajectory.reasons
    report = check(trajectory)
    assert report.success, report.reasons
    assert report.max_deviation < 1e-3 and report.collisions == 0
    assert report.limit_violations == {"velocity": 0, "acceleration": 0, "torque": 0}


def test_panda_check_solves_ik_when_the_plan_has_no_joints():
    arm = ArmKinematics.panda()
    t = np.linspace(0.0, 2.0, 101)
    P = arm.tool_position(arm.home) + _min_jerk(t / 2.0)[:, None] * np.array([0.05, -0.15, 0.05])
    plan = Planned(
        t=t,
        position=P,
        velocity=np.gradient(P, t, axis=0),
        std=np.full_like(P, 0.003),
        robot="panda",
        obstacles=(Sphere(center=(0.3, 0.3, 0.8), radius=0.05),),
    )
    report = check(plan)
    assert report.success, report.reasons
    assert report.max_deviation < 1e-3 and report.collisions == 0
    assert report.real_time_factor > 1.0


def test_reference_accepts_planned_objects():
    plan = uav_plan([OBSTACLE])
    ref = Reference.from_any(plan)
    assert ref.obstacles == (OBSTACLE,)
    np.testing.assert_array_equal(ref.position, plan.position)
    assert ref.position is not plan.position  # copied, the caller's arrays are never touched
