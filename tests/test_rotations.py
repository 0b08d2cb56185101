"""Orientation: quaternion validation and sign continuity, SO(3) maps, angular features, orientations in demos."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from core.datasets import load_hammer
from core.demos import Demonstration, demonstrations_from_dict, prepare, preprocess
from core.errors import DemonstrationError
from core.features import angular_change, angular_velocity
from core.rotations import (
    karcher_mean,
    normalise_quaternions,
    right_jacobian,
    right_jacobian_inverse,
    sign_continuous,
)

SEED = 20261217


def _smooth_rotations(n: int, seed: int = SEED) -> np.ndarray:
    """Quaternions (n, 4) of a smooth random rotation path (angle steps of a few degrees)."""
    rng = np.random.default_rng(seed)
    rates = np.cumsum(rng.normal(scale=0.02, size=(n, 3)), axis=0)
    rot = Rotation.from_rotvec(rng.normal(size=3))
    out = [rot.as_quat()]
    for w in rates[1:]:
        rot = Rotation.from_rotvec(w) * rot
        out.append(rot.as_quat())
    return np.array(out)


def test_zero_norm_partial_nan_and_shape_are_errors_naming_the_sample() -> None:
    q = _smooth_rotations(10)
    bad = q.copy()
    bad[3] = 0.0
    with pytest.raises(DemonstrationError, match="sample 3 has norm"):
        normalise_quaternions(bad)
    part = q.copy()
    part[5, 1] = np.nan
    with pytest.raises(DemonstrationError, match="sample 5 is partly missing"):
        normalise_quaternions(part)
    with pytest.raises(DemonstrationError, match=r"shape \(T, 4\)"):
        normalise_quaternions(q[:, :3])
    with pytest.raises(DemonstrationError, match="demo-x: orientations: the quaternion at sample 3"):
        Demonstration(np.zeros((10, 3)), dt=0.1, orientations=bad, name="demo-x")
    with pytest.raises(DemonstrationError, match="orientations have 9 samples"):
        Demonstration(np.zeros((10, 3)), dt=0.1, orientations=q[:9])


def test_normalisation_is_exact_and_idempotent() -> None:
    q = _smooth_rotations(40)
    once = normalise_quaternions(3.0 * q)
    np.testing.assert_allclose(np.linalg.norm(once, axis=1), 1.0, atol=1e-15)
    assert np.array_equal(normalise_quaternions(once), once)
    np.testing.assert_allclose(once, q, atol=1e-15)


def test_sign_continuity_undoes_any_sign_pattern() -> None:
    rng = np.random.default_rng(SEED)
    q = _smooth_rotations(60)
    flips = rng.choice([-1.0, 1.0], size=60)
    a, b = sign_continuous(q), sign_continuous(q * flips[:, None])
    assert np.array_equal(a, b)
    assert np.all(np.einsum("ij,ij->i", a[1:], a[:-1]) >= 0)
    assert a[0, 3] > 0
    gap = q.copy()
    gap[10:13] = np.nan
    out = sign_continuous(gap * flips[:, None])
    assert np.isnan(out[10:13]).all() and np.array_equal(out[13:], a[13:])


def test_right_jacobian_by_finite_differences_and_its_inverse() -> None:
    rng = np.random.default_rng(SEED)
    for phi in [rng.normal(size=3) * s for s in (1e-6, 0.3, 1.0, 2.5)]:
        jr = right_jacobian(phi)
        np.testing.assert_allclose(right_jacobian_inverse(phi) @ jr, np.eye(3), atol=1e-9)
        base = Rotation.from_rotvec(phi)
        for i in range(3):
            eps = np.zeros(3)
            eps[i] = 1e-6
            # exp(φ + ε) ≈ exp(φ) · exp(J_r(φ) ε)
            delta = (base.inv() * Rotation.from_rotvec(phi + eps)).as_rotvec() / 1e-6
            np.testing.assert_allclose(delta, jr[:, i], atol=1e-6)


def test_karcher_mean_of_symmetric_spread_is_the_centre_whatever_the_signs() -> None:
    centre = Rotation.from_rotvec([0.4, -1.1, 0.7])
    offsets = np.array([[0.3, 0, 0], [-0.3, 0, 0], [0, 0.2, 0], [0, -0.2, 0], [0, 0, 0.5], [0, 0, -0.5]])
    q = (centre * Rotation.from_rotvec(offsets)).as_quat()
    q[::2] *= -1
    mean = karcher_mean(q)
    assert Rotation.from_quat(mean).inv().__mul__(centre).magnitude() < 1e-10
    assert mean[3] > 0


def test_angular_velocity_of_constant_rate_rotation_is_exact() -> None:
    omega = np.array([0.3, -0.2, 0.5])
    dt = 0.05
    t = np.arange(40) * dt
    r0 = Rotation.from_rotvec([1.0, 0.2, -0.4])
    q = (Rotation.from_rotvec(t[:, None] * omega) * r0).as_quat()  # R(t) = exp(t ω) R0: world-frame ω
    q[1::2] *= -1
    np.testing.assert_allclose(angular_velocity(q, dt), np.tile(omega, (40, 1)), atol=1e-12)
    np.testing.assert_allclose(angular_change(q)[1:], np.linalg.norm(omega) * dt, atol=1e-12)
    assert angular_change(q)[0] == 0.0


def test_orientations_preprocessed_sign_invariant_unit_and_on_the_slerp_arc() -> None:
    rng = np.random.default_rng(SEED)
    n = 80
    q = _smooth_rotations(n)
    ts = np.cumsum(rng.uniform(0.08, 0.12, size=n))
    pos = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    flips = rng.choice([-1.0, 1.0], size=n)[:, None]
    a = preprocess(Demonstration(pos, timestamps=ts, orientations=q), dt=0.1)
    b = preprocess(Demonstration(pos, timestamps=ts, orientations=q * flips), dt=0.1)
    assert a.orientations is not None and b.orientations is not None
    assert np.array_equal(a.orientations, b.orientations) and np.array_equal(a.positions, b.positions)
    np.testing.assert_allclose(np.linalg.norm(a.orientations, axis=1), 1.0, atol=1e-15)
    grid = ts[0] + a.t
    ref = Slerp(ts, Rotation.from_quat(q))(grid)
    # nlerp and slerp agree to second order in the step angle (steps here are a few degrees)
    assert (ref.inv() * Rotation.from_quat(a.orientations)).magnitude().max() < 1e-3


def test_orientations_json_round_trip_and_mixed_sets_rejected() -> None:
    q = _smooth_rotations(30)
    demo = Demonstration(np.zeros((30, 3)), dt=0.1, orientations=q, name="a")
    back = demonstrations_from_dict(json.loads(json.dumps({"demonstrations": [demo.to_dict()]})))[0]
    assert back.orientations is not None and np.array_equal(back.orientations, demo.orientations)
    other = Demonstration(np.zeros((30, 3)), dt=0.1, name="b")
    with pytest.raises(DemonstrationError, match="missing in b"):
        prepare([demo, other])


def test_hammer_as_pose() -> None:
    prepared = prepare(load_hammer(orientation="pose"))
    assert all(p.orientations is not None and p.orientations.shape == (p.n_samples, 4) for p in prepared)
    assert not any(p.channels for p in prepared)
    steps = [np.degrees(angular_change(p.orientations)).max() for p in prepared]  # type: ignore[arg-type]
    assert max(steps) < 10.0  # ~10 Hz recordings: a few degrees per sample, no sign jumps
