"""DMP (Eq 21–22): exact discretisation against the closed form, reproduction, new start/goal, chained C¹, MC band."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _synthetic import phased_demos

from core.alignment import duration_statistics, time_grid
from core.errors import NotFittedError
from core.primitives import DMP, Constraint, StitchedDMP

SEED = 5150


def _target(n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    s = np.linspace(0, 1, n)
    return s, np.stack([np.sin(3 * s) + s, 0.5 * np.cos(2 * s), 0.2 + 0.05 * s**2], axis=1)


def test_unforced_rollout_matches_the_critically_damped_closed_form() -> None:
    s, y = _target()
    dmp = DMP(10, alpha_z=20.0).fit(y, s)
    x0, g, v0 = np.array([1.0, -0.5, 0.2]), np.array([0.3, 0.4, 0.2]), np.array([2.0, 0.0, -1.0])
    roll = dmp.rollout(s, start=x0, goal=g, start_velocity=v0, weights=np.zeros_like(dmp.weights_))
    w = 10.0  # α_z / 2: the double root of r² + α_z r + α_z β_z with β_z = α_z / 4
    e0 = x0 - g
    expected = g + (e0 + (v0 + w * e0) * s[:, None]) * np.exp(-w * s[:, None])
    np.testing.assert_allclose(roll.position[0], expected, atol=1e-10)
    d_expected = ((v0 + w * e0) - w * (e0 + (v0 + w * e0) * s[:, None])) * np.exp(-w * s[:, None])
    np.testing.assert_allclose(roll.velocity[0], d_expected, atol=1e-9)


def test_fit_reproduces_the_target_and_generalises_to_a_new_start_and_goal() -> None:
    s, y = _target()
    y0 = y.copy()
    dmp = DMP(25).fit(y, s)
    np.testing.assert_array_equal(y, y0)
    roll = dmp.rollout(s)
    span = y.max(axis=0) - y.min(axis=0)
    assert np.all(np.abs(roll.position[0] - y).max(axis=0) < 2e-3 * span + 1e-4)
    start, goal = y[0] + 0.1, y[-1] - 0.2
    new = dmp.rollout(s, start=start, goal=goal).position[0]
    np.testing.assert_allclose(new[0], start, atol=1e-12)
    np.testing.assert_allclose(new[-1], goal, atol=5e-3)
    # Acceleration is the Eq 21 right-hand side and agrees with differentiating the velocity.
    fine = np.linspace(0, 1, 2001)
    r = dmp.rollout(fine)
    np.testing.assert_allclose(r.acceleration[0][5:-5], np.gradient(r.velocity[0], fine, axis=0)[5:-5], atol=0.05)
    # Batched rollouts equal one-by-one rollouts.
    batch = dmp.rollout(s, start=np.stack([y[0], start]), goal=np.stack([y[-1], goal])).position
    np.testing.assert_allclose(batch[1], new, atol=1e-12)
    np.testing.assert_allclose(batch[0], roll.position[0], atol=1e-12)


def test_amplitude_fallback_for_flat_dimensions() -> None:
    s = np.linspace(0, 1, 100)
    y = np.stack([s, 0.3 + 0.1 * np.sin(2 * np.pi * s)], axis=1)  # dim 1 starts and ends at the same value
    dmp = DMP(20).fit(y, s)
    assert dmp.scaled_.tolist() == [True, False]
    moved = dmp.rollout(s, start=y[0] + [0.0, 1.0], goal=y[-1] + [0.0, 1.0]).position[0]
    np.testing.assert_allclose(moved[:, 1] - 1.0, dmp.rollout(s).position[0][:, 1], atol=1e-6)


def test_chained_dmp_is_c1_and_its_monte_carlo_band_respects_the_constraints() -> None:
    rng = np.random.default_rng(SEED)
    pos, bnd = phased_demos(rng, m=6)
    dur = duration_statistics([p.shape[0] for p in pos], bnd, 0.01).mean
    model = StitchedDMP(15, n_samples=32, random_state=SEED).fit(pos, bnd, dur)
    for scale in (1.0, 1.7):
        d = dur * scale
        for k in (0, 1):
            left = model.generate(np.array([k]), np.array([1.0]), d)
            right = model.generate(np.array([k + 1]), np.array([0.0]), d)
            np.testing.assert_allclose(left.mean, right.mean, atol=1e-12)
            np.testing.assert_allclose(left.velocity, right.velocity, atol=1e-9)
    t, ph, s = time_grid(dur, 0.002)
    out = model.generate(ph, s, dur)
    np.testing.assert_allclose(out.velocity[1:-1], np.gradient(out.mean, t, axis=0)[1:-1], rtol=0.02, atol=0.02)
    start, goal = np.array([0.05, 0.45]), np.array([0.9, 0.0])
    via = Constraint(1, 0.5, np.array([1.0, 0.3]))
    c = model.generate(ph, s, dur, [Constraint(0, 0.0, start), Constraint(2, 1.0, goal), via])
    np.testing.assert_allclose(c.mean[0], start, atol=1e-9)
    np.testing.assert_allclose(c.mean[-1], goal, atol=1e-9)
    i_mid = int(np.argmin(np.abs(t - (dur[0] + 0.5 * dur[1]))))
    np.testing.assert_allclose(c.mean[i_mid], via.value, atol=2e-3)
    std = np.sqrt(np.diagonal(c.covariance, axis1=1, axis2=2))
    assert np.all(std[0] < 1e-6)  # the start is fixed in every Monte-Carlo draw
    assert np.all(std[len(t) // 2] > 1e-4)
    np.testing.assert_array_equal(model.generate(ph, s, dur).covariance, out.covariance)  # seeded MC
    copy = StitchedDMP.from_dict(json.loads(json.dumps(model.to_dict())))
    np.testing.assert_array_equal(copy.generate(ph, s, dur).mean, out.mean)


def test_not_fitted() -> None:
    with pytest.raises(NotFittedError):
        DMP().rollout(np.linspace(0, 1, 5))
