"""Tests of robots.simulation with controllers defined here (no planner): metrics, options, failure modes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.errors import ConfigurationError, InfeasibleRequestError
from robots.kinematics import ArmKinematics
from robots.models import make_robot
from robots.panda import JointTrackingController
from robots.simulation import Controller, Reference, SimulationOptions, plot_report, simulate
from robots.uav import GRAVITY


def _min_jerk(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _min_jerk_rate(s):
    return 30 * s**2 - 60 * s**3 + 30 * s**4


def uav_reference(duration=3.0, n=151, start=(0.0, 0.0, 1.0), goal=(2.0, 1.5, 1.8), std=0.05) -> Reference:
    t = np.linspace(0.0, duration, n)
    s = t / duration
    a, b = np.asarray(start), np.asarray(goal)
    P = a + _min_jerk(s)[:, None] * (b - a)
    V = _min_jerk_rate(s)[:, None] * (b - a) / duration
    return Reference(t=t, position=P, velocity=V, std=np.full_like(P, std))


class UAVPD:
    """Position PD + gravity compensation with a given (nominal) mass: thrust = m (a_ff + Kp e + Kd ė + g)."""

    def __init__(self, ref: Reference, mass: float = 1.0, kp: float = 36.0, kd: float = 12.0) -> None:
        self.ref, self.mass, self.kp, self.kd = ref, mass, kp, kd
        self.calls = 0

    def reset(self) -> None:
        self.calls = 0

    def control(self, t, state):
        self.calls += 1
        p = np.array([np.interp(t, self.ref.t, self.ref.position[:, i]) for i in range(3)])
        v = np.array([np.interp(t, self.ref.t, self.ref.velocity[:, i]) for i in range(3)])
        a = self.kp * (p - state[:3]) + self.kd * (v - state[3:])
        return self.mass * (a + np.array([0.0, 0.0, GRAVITY]))


def test_controllers_satisfy_the_protocol():
    ref = uav_reference()
    assert isinstance(UAVPD(ref), Controller)
    panda = ArmKinematics.panda()
    assert isinstance(JointTrackingController(ref.t, np.tile(panda.home, (ref.t.size, 1))), Controller)


def test_nominal_uav_execution_succeeds_and_reports_json():
    ref = uav_reference()
    ctl = UAVPD(ref)
    report = simulate("uav", ref, ctl, SimulationOptions(control_rate=50.0, settle_time=1.0))
    assert report.success, report.reasons
    assert report.collisions == 0 and report.first_collision_time is None
    assert report.inside_envelope >= 0.9
    assert report.goal_reached and report.goal_error < 0.1
    assert report.limit_violations == {"velocity": 0, "acceleration": 0, "torque": 0}
    # 4 s at 50 Hz: one controller call per control step, samples include the final state.
    assert ctl.calls == 200 and report.t.size == 201
    assert report.control_rate == pytest.approx(50.0)
    assert report.simulated_time == pytest.approx(4.0)
    assert report.real_time_factor > 0 and report.wall_time > 0
    # Deviation is the distance to the reference at the sample times, and rmse/max follow from it.
    np.testing.assert_allclose(
        report.deviation, np.linalg.norm(report.position - report.reference_position, axis=1)
    )
    span = report.t <= ref.t[-1]
    assert report.tracking_rmse == pytest.approx(np.sqrt(np.mean(report.deviation[span] ** 2)))
    payload = json.loads(json.dumps(report.to_dict()))
    assert payload["success"] is True and len(payload["states"]["t"]) == 201
    assert "states" not in report.to_dict(include_states=False)


def test_envelope_fraction_counts_samples_inside_k_sigma():
    ref = uav_reference(std=0.05)
    # A controller with a constant 0.3 m error in x (feedforward hover at the wrong place) is never inside 2σ.
    shifted = Reference(ref.t, ref.position + [0.3, 0.0, 0.0], ref.velocity, ref.std)
    report = simulate("uav", ref, UAVPD(shifted), SimulationOptions(settle_time=0.0))
    assert report.inside_envelope < 0.2
    assert not report.success and any("envelope" in r for r in report.reasons)
    # The same run judged with a 0.5 m envelope floor is inside almost everywhere.
    loose = simulate("uav", ref, UAVPD(shifted), SimulationOptions(settle_time=0.0, envelope_floor=0.5))
    assert loose.inside_envelope > 0.95


def test_push_disturbance_is_reported_and_recovered():
    ref = uav_reference()
    calm = simulate("uav", ref, UAVPD(ref))
    pushed = simulate(
        "uav",
        ref,
        UAVPD(ref),
        SimulationOptions(push_time=1.5, push_force=(8.0, 0.0, 0.0), push_duration=0.2),
    )
    assert calm.push_deviation is None
    assert pushed.push_deviation > calm.max_deviation + 0.02
    assert pushed.recovery_time is not None and pushed.recovery_time < 2.0
    assert pushed.goal_reached and pushed.collisions == 0
    # The push acted along +x: the deviation right after it is mostly in x.
    k = np.argmax(pushed.deviation)
    err = pushed.position[k] - pushed.reference_position[k]
    assert err[0] > 0 and abs(err[0]) > np.abs(err[1:]).max()


def test_mass_mismatch_degrades_tracking_monotonically():
    ref = uav_reference()
    errors = []
    for scale in (1.0, 1.1, 1.2):
        report = simulate("uav", ref, UAVPD(ref, mass=1.0), SimulationOptions(mass_scale=scale))
        assert report.mass_scale == scale
        errors.append(report.tracking_rmse)
    assert errors[0] < errors[1] < errors[2]
    # A heavier UAV with nominal gravity compensation sags: m̂ (Kp e + g) = m g  ⇒  e = (m − m̂) g / (m̂ Kp).
    heavy = simulate("uav", ref, UAVPD(ref, mass=1.0), SimulationOptions(mass_scale=1.2, settle_time=3.0))
    expected = 0.2 * GRAVITY / (1.0 * 36.0)
    assert heavy.reference_position[-1, 2] - heavy.position[-1, 2] == pytest.approx(expected, rel=1e-3)


def test_sensor_noise_is_seeded():
    ref = uav_reference()
    opts = SimulationOptions(position_noise=0.01, velocity_noise=0.05, seed=3)
    a = simulate("uav", ref, UAVPD(ref), opts)
    b = simulate("uav", ref, UAVPD(ref), opts)
    c = simulate("uav", ref, UAVPD(ref), SimulationOptions(position_noise=0.01, velocity_noise=0.05, seed=4))
    np.testing.assert_array_equal(a.position, b.position)
    assert not np.allclose(a.position, c.position)
    clean = simulate("uav", ref, UAVPD(ref))
    assert a.tracking_rmse > clean.tracking_rmse


def test_obstacle_on_the_goal_fails_with_a_collision():
    ref = uav_reference()
    obstacles = [{"center": ref.position[-1].tolist(), "radius": 0.3}]
    report = simulate("uav", ref, UAVPD(ref), obstacles=obstacles)
    assert not report.success
    assert report.collisions >= 1
    assert 0.0 < report.first_collision_time < ref.t[-1] + 1.0
    assert report.collision_time > 0
    assert any("collision" in r for r in report.reasons)


def test_actuator_saturation_is_counted():
    ref = uav_reference(duration=1.0, goal=(5.0, 0.0, 1.0))  # 5 m in 1 s: peak 29 m/s² > 22 available
    limited = simulate("uav", ref, UAVPD(ref, kp=400.0, kd=40.0))
    assert limited.limit_violations["torque"] > 0 and not limited.success
    assert any("saturated" in r for r in limited.reasons)


def test_velocity_limit_override_is_checked():
    ref = uav_reference()
    report = simulate("uav", ref, UAVPD(ref), SimulationOptions(velocity_limit=0.5))
    peak = np.abs(ref.velocity).max()
    assert peak > 0.5 and report.limit_violations["velocity"] > 0


class FailingController:
    def reset(self):
        pass

    def control(self, t, state):
        if t >= 1.0:
            raise InfeasibleRequestError("solver failed", ["solver failed"])
        return np.array([0.0, 0.0, GRAVITY])


def test_controller_failure_ends_the_run_as_a_failure():
    ref = uav_reference()
    report = simulate("uav", ref, FailingController())
    assert not report.success and report.controller_failures == 1
    assert report.t[-1] == pytest.approx(1.0, abs=0.021)
    assert any("controller failed" in r for r in report.reasons)


def test_options_and_inputs_are_validated():
    ref = uav_reference()
    with pytest.raises(ConfigurationError):
        SimulationOptions(control_rate=-1.0)
    with pytest.raises(ConfigurationError):
        SimulationOptions(push_time=1.0)
    with pytest.raises(ConfigurationError):
        SimulationOptions(position_noise=-0.1)
    with pytest.raises(ConfigurationError):
        simulate(make_robot("uav"), ref, UAVPD(ref), SimulationOptions(mass_scale=1.2))
    with pytest.raises(ConfigurationError):
        simulate("uav", {"t": [0.0, 1.0], "position": [[0, 0, 1]]}, UAVPD(ref))
    with pytest.raises(ConfigurationError):
        simulate(
            "car", Reference(ref.t, ref.position[:, :1], ref.velocity[:, :1], ref.std[:, :1]), UAVPD(ref)
        )


@pytest.fixture(scope="module")
def panda_reference():
    arm = ArmKinematics.panda()
    t = np.linspace(0.0, 2.0, 101)
    s = t / 2.0
    P = arm.tool_position(arm.home) + _min_jerk(s)[:, None] * np.array([0.1, 0.15, -0.1])
    jt = arm.cartesian_to_joint(t, P)
    assert jt.success
    return Reference(
        t=t,
        position=P,
        velocity=np.gradient(P, t, axis=0),
        std=np.full_like(P, 0.003),
        joints=jt.q,
        joint_velocities=jt.velocity,
    )


def test_panda_joint_controllers_track_the_reference(panda_reference):
    ref = panda_reference
    reports = {}
    for mode in ("computed_torque", "pd_gravity"):
        ctl = JointTrackingController(ref.t, ref.joints, ref.joint_velocities, mode=mode)
        reports[mode] = report = simulate("panda", ref, ctl, SimulationOptions(settle_time=0.5))
        assert report.success, (mode, report.reasons)
        assert report.joints.shape == (report.t.size, 7)
        assert report.goal_error < 1e-3
    # Computed torque (model-based feedforward) tracks within a millimetre; PD + gravity lags more.
    assert reports["computed_torque"].max_deviation < 1e-3
    assert reports["pd_gravity"].max_deviation < 5e-3
    assert reports["computed_torque"].tracking_rmse < reports["pd_gravity"].tracking_rmse


def test_panda_push_and_mass_mismatch(panda_reference):
    ref = panda_reference
    ctl = JointTrackingController(ref.t, ref.joints, ref.joint_velocities)
    nominal = simulate("panda", ref, ctl)
    heavy = simulate("panda", ref, ctl, SimulationOptions(mass_scale=1.2))
    assert heavy.tracking_rmse > nominal.tracking_rmse
    pushed = simulate(
        "panda", ref, ctl, SimulationOptions(push_time=1.0, push_force=(0.0, 0.0, -40.0), push_duration=0.1)
    )
    assert pushed.push_deviation > 2 * nominal.max_deviation
    assert pushed.recovery_time is not None and pushed.goal_reached


def test_panda_torque_saturation(panda_reference):
    ref = panda_reference
    weak = JointTrackingController(ref.t, ref.joints, ref.joint_velocities, torque_limit=np.full(7, 1e3))
    model = make_robot("panda")
    model.command_high = np.full(7, 5.0)  # far below gravity load of the shoulder
    model.command_low = -model.command_high
    report = simulate(model, ref, weak)
    assert report.limit_violations["torque"] > 0 and not report.success


def test_plot_report_writes_png(tmp_path):
    ref = uav_reference()
    report = simulate("uav", ref, UAVPD(ref))
    path = plot_report(report, tmp_path / "uav.png")
    assert path.exists() and path.read_bytes()[:4] == b"\x89PNG"
