"""Tests of the MuJoCo plants: Panda vs Pinocchio, UAV and car physics vs their planning models, obstacles."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from core.errors import ConfigurationError
from robots.car import CAR_MASS, CarModel
from robots.models import make_robot, normalize_obstacles
from robots.panda import PandaModel
from robots.uav import GRAVITY, UAVModel

SEED = 7


@pytest.fixture(scope="module")
def panda() -> PandaModel:
    return PandaModel()


def test_panda_kinematics_and_dynamics_match_pinocchio(panda):
    rng = np.random.default_rng(SEED)
    kin = panda.kinematics
    data = kin.model.createData()
    for _ in range(10):
        q = rng.uniform(kin.lower, kin.upper)
        v = rng.normal(scale=1.0, size=7)
        panda.data.qpos[:] = q
        panda.data.qvel[:] = v
        mujoco.mj_forward(panda.model, panda.data)
        np.testing.assert_allclose(panda.task_position(), kin.tool_position(q), atol=1e-10)
        M = pin.crba(kin.model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(panda.mass_matrix(), M, atol=1e-10, err_msg=f"seed {SEED}")
        np.testing.assert_allclose(
            panda.data.qfrc_bias, pin.nonLinearEffects(kin.model, data, q, v), atol=1e-9
        )
        # Forward dynamics agree too: MuJoCo's qacc under a torque equals Pinocchio's ABA.
        tau = rng.uniform(-5, 5, size=7)
        panda.data.ctrl[:] = tau
        mujoco.mj_forward(panda.model, panda.data)
        np.testing.assert_allclose(panda.data.qacc, pin.aba(kin.model, data, q, v, tau), atol=1e-7)
        panda.data.ctrl[:] = 0


def test_panda_limits_come_from_the_robot_data(panda):
    np.testing.assert_allclose(panda.model.jnt_range[:, 0], panda.kinematics.lower)
    np.testing.assert_allclose(panda.model.jnt_range[:, 1], panda.kinematics.upper)
    np.testing.assert_allclose(panda.model.actuator_ctrlrange[:, 1], [87] * 4 + [12] * 3)
    assert panda.model.nu == 7 and panda.model.nv == 7
    # Torques beyond the limits are clipped and flagged.
    sat = panda.apply(np.array([100.0, 0, 0, 0, 0, 0, -20.0]))
    assert sat
    np.testing.assert_allclose(panda.data.ctrl[[0, 6]], [87.0, -12.0])
    assert not panda.apply(np.zeros(7))


def test_uav_free_fall_and_hover():
    uav = UAVModel(drag=0.0)
    uav.reset([0.0, 0.0, 5.0])
    uav.apply(np.zeros(3))
    uav.step(500)  # 1 s
    # Semi-implicit Euler of p̈ = −g: z(t) = z0 − g t (t + Δt) / 2.
    t, dt = uav.time, uav.timestep
    assert uav.state()[2] == pytest.approx(5.0 - 0.5 * GRAVITY * t * (t + dt), abs=1e-9)
    uav.reset([1.0, 2.0, 3.0])
    uav.apply(np.array([0.0, 0.0, uav.nominal_mass * GRAVITY]))
    uav.step(1000)
    np.testing.assert_allclose(uav.state(), [1, 2, 3, 0, 0, 0], atol=1e-9)


def test_uav_thrust_limits_and_mass_mismatch():
    uav = UAVModel()
    f, sat = uav.clip_command(np.array([0.0, 0.0, -5.0]))
    assert sat and f[2] == 0.0  # cannot push down
    f, sat = uav.clip_command(np.array([30.0, 0.0, 20.0]))
    assert sat and np.linalg.norm(f) == pytest.approx(uav.max_thrust) and f[2] == pytest.approx(20.0)
    f, sat = uav.clip_command(np.array([1.0, -1.0, 10.0]))
    assert not sat and np.allclose(f, [1, -1, 10])
    heavy = UAVModel(mass_scale=1.2, drag=0.0)
    assert heavy.nominal_mass == 1.0
    heavy.reset([0, 0, 0])
    heavy.apply(np.array([6.0, 0.0, 1.2 * GRAVITY]))  # hover thrust for the real mass + 6 N sideways
    heavy.step(500)
    assert heavy.state()[3] == pytest.approx(6.0 / 1.2 * heavy.time, rel=1e-6)
    assert heavy.state()[2] == pytest.approx(0.0, abs=1e-9)


def _bicycle(x, u, dt, L):
    return x + dt * np.array([x[3] * np.cos(x[2]), x[3] * np.sin(x[2]), x[3] * np.tan(u[1]) / L, u[0]])


def test_car_longitudinal_motion_is_exact():
    car = CarModel()
    car.reset([0.0, 0.0, 0.3])
    car.apply(np.array([CAR_MASS * 2.0, 0.0]))
    car.step(500)
    assert car.speed() == pytest.approx(2.0 * car.time, rel=1e-3)
    np.testing.assert_allclose(car.state()[2], 0.3, atol=1e-9)
    direction = car.task_position() / np.linalg.norm(car.task_position())
    np.testing.assert_allclose(direction, [np.cos(0.3), np.sin(0.3)], atol=1e-9)


def test_car_follows_the_kinematic_bicycle():
    rng = np.random.default_rng(SEED)
    car = CarModel()
    L = car.wheelbase
    car.reset([0.0, 0.0, 0.0], [4.0, 0.0])
    x = np.array([0.0, 0.0, 0.0, 4.0])
    dt = car.timestep
    for k in range(2500):  # 5 s of random smooth commands
        if k % 250 == 0:
            u = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-0.3, 0.3)])
        car.apply(np.array([CAR_MASS * u[0], u[1]]))
        car.step()
        x = _bicycle(x, np.array([u[0], car.steering_angle()]), dt, L)
    # ~20 m driven: the finite tyre stiffness (c = 300/s) lags each steering change slightly.
    np.testing.assert_allclose(car.state()[:2], x[:2], atol=0.1, err_msg=f"seed {SEED}")
    assert abs(car.state()[2] - x[2]) < 0.02  # rad
    assert car.state()[3] == pytest.approx(x[3], abs=0.05)  # m/s (the 5 kg wheel sits off the axle)
    # Steady turn: yaw rate v tan δ / L.
    car.apply(np.array([0.0, 0.2]))
    car.step(1000)
    # (lateral slip v ω / c at the rear axle makes it ~1 % higher)
    assert car.data.qvel[2] == pytest.approx(car.speed() * np.tan(0.2) / L, rel=0.015)


def test_car_steering_is_limited():
    car = CarModel()
    _, sat = car.clip_command(np.array([0.0, 0.8]))
    assert sat
    car.reset([0, 0, 0], [3.0, 0.0])
    car.apply(np.array([0.0, 0.8]))
    car.step(500)
    assert abs(car.steering_angle()) <= car.max_steer + 1e-3


def test_obstacles_normalisation_and_errors():
    class Sphere:
        center = (1.0, 2.0, 3.0)
        radius = 0.5

    shapes = normalize_obstacles([Sphere(), {"center": [0, 0], "half_extents": [1, 2]}], ground_z=0.5)
    assert shapes[0].kind == "sphere" and shapes[0].size.tolist() == [0.5]
    assert shapes[1].kind == "box" and shapes[1].center.tolist() == [0, 0, 0.5]
    assert shapes[1].size.tolist() == [1, 2, 1]
    for bad in (
        {"center": [0, 0, 0]},
        {"radius": 1.0},
        {"center": [0, 0, 0], "radius": -1},
        {"center": [0, 0, np.nan], "radius": 1},
        {"center": [0, 0, 0], "half_extents": [1, 0, 1]},
    ):
        with pytest.raises(ConfigurationError):
            normalize_obstacles([bad])
    with pytest.raises(ConfigurationError):
        make_robot("boat")


def test_collisions_are_detected_from_contacts():
    uav = UAVModel(obstacles=[{"center": [1.0, 0.0, 1.0], "radius": 0.3}])
    uav.reset([0.0, 0.0, 1.0])
    assert uav.collision_count() == 0
    uav.reset([0.65, 0.0, 1.0])  # 0.35 from the centre < 0.3 + 0.1 body radius
    assert uav.collision_count() > 0
    car = CarModel(obstacles=[{"center": [6.0, 0.0], "half_extents": [0.5, 0.5]}])
    car.reset([0.0, 0.0, 0.0])
    assert car.collision_count() == 0
    car.reset([2.5, 0.0, 0.0])  # chassis front reaches 1.35 + 2.1 = 3.45 + 2.5 > 5.5
    assert car.collision_count() > 0
    kin_tcp = PandaModel().kinematics.tool_position(PandaModel().kinematics.home)
    arm = PandaModel(obstacles=[{"center": kin_tcp, "half_extents": [0.05, 0.05, 0.05]}])
    arm.reset(None, joints=arm.kinematics.home)
    assert arm.collision_count() > 0
    free = PandaModel(obstacles=[{"center": [0.0, 0.6, 0.2], "radius": 0.05}])
    free.reset(None, joints=free.kinematics.home)
    assert free.collision_count() == 0  # the robot's own links never count
