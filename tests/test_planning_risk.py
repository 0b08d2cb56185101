"""Risk arithmetic: envelopes, Mahalanobis deviations, exit probabilities and chance-constraint tightening."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from core.errors import ConfigurationError
from planning.risk import (
    box_halfspaces,
    deviation_summary,
    envelope,
    halfspace_violation_probability,
    linear_margin,
    mahalanobis,
    probability_outside_box,
    probability_outside_ellipsoid,
    regularised_precision,
    risk_per_sample,
    sigma_multiplier,
    sphere_halfspaces,
    tighten_linear,
    z_quantile,
)

SEED = 20261213


def _random_spd(rng: np.random.Generator, T: int, d: int) -> np.ndarray:
    A = rng.normal(size=(T, d, d))
    return A @ np.swapaxes(A, 1, 2) * 0.1 + 0.01 * np.eye(d)


def test_multipliers_match_tables() -> None:
    assert sigma_multiplier(0.95) == pytest.approx(1.959964, abs=1e-6)
    assert sigma_multiplier(0.6827, kind="per_dimension") == pytest.approx(1.0, abs=1e-3)
    assert sigma_multiplier(0.95, 3, kind="ellipsoidal") == pytest.approx(np.sqrt(7.814728), abs=1e-6)
    assert z_quantile(0.05) == pytest.approx(1.644854, abs=1e-6)
    with pytest.raises(ConfigurationError):
        sigma_multiplier(1.0)
    with pytest.raises(ConfigurationError):
        z_quantile(0.0)


def test_envelope_bounds_and_containment() -> None:
    rng = np.random.default_rng(SEED)
    mean = rng.normal(size=(20, 3))
    cov = _random_spd(rng, 20, 3)
    env = envelope(mean, cov, 0.95)
    std = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    np.testing.assert_allclose(env.upper - env.mean, 1.959964 * std, rtol=1e-6)
    np.testing.assert_allclose(env.mean - env.lower, 1.959964 * std, rtol=1e-6)
    assert env.contains(mean).all()
    assert not env.contains(mean + 3.0 * std).any()
    # ellipsoidal: a point at 0.99 × the radius along a principal axis is inside, 1.01 × outside
    w, V = np.linalg.eigh(cov[0])
    for f, inside in ((0.99, True), (1.01, False)):
        p = mean.copy()
        p[0] = mean[0] + f * env.k_ellipsoidal * np.sqrt(w[0]) * V[:, 0]
        assert env.contains(p, kind="ellipsoidal")[0] == inside


def test_envelope_takes_a_calibrated_joint_radius() -> None:
    rng = np.random.default_rng(SEED + 7)
    mean = rng.normal(size=(10, 3))
    cov = _random_spd(rng, 10, 3)
    gaussian = envelope(mean, cov, 0.95)
    wide = envelope(mean, cov, 0.95, joint_radius=2.5 * gaussian.k_ellipsoidal)
    assert wide.k_ellipsoidal == pytest.approx(2.5 * gaussian.k_ellipsoidal)
    np.testing.assert_array_equal(wide.lower, gaussian.lower)  # the per-axis band is not touched
    w, V = np.linalg.eigh(cov[0])
    p = mean.copy()
    p[0] = mean[0] + 2.0 * gaussian.k_ellipsoidal * np.sqrt(w[-1]) * V[:, -1]
    assert not gaussian.contains(p, kind="ellipsoidal")[0] and wide.contains(p, kind="ellipsoidal")[0]
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ConfigurationError):
            envelope(mean, cov, 0.95, joint_radius=bad)


def test_mahalanobis_matches_explicit_inverse() -> None:
    rng = np.random.default_rng(SEED + 1)
    mean = rng.normal(size=(15, 4))
    cov = _random_spd(rng, 15, 4)
    x = mean + rng.normal(size=mean.shape)
    slow = np.array([np.sqrt((x[k] - mean[k]) @ np.linalg.inv(cov[k]) @ (x[k] - mean[k])) for k in range(15)])
    np.testing.assert_allclose(mahalanobis(x, mean, cov, regularisation=0.0), slow, rtol=1e-10)
    phase = np.repeat([0, 1, 2], 5)
    summary = deviation_summary(x, mean, cov, phase, regularisation=0.0)
    assert summary.max == pytest.approx(slow.max())
    assert summary.per_phase_max[1] == pytest.approx(slow[5:10].max())
    assert summary.rms == pytest.approx(np.sqrt(np.mean(slow**2)))
    P = regularised_precision(cov, 0.0)
    np.testing.assert_allclose(P @ cov, np.broadcast_to(np.eye(4), cov.shape), atol=1e-9)


def test_probability_outside_ellipsoid_closed_form_and_monte_carlo() -> None:
    rng = np.random.default_rng(SEED + 2)
    mean = np.zeros((2, 3))
    cov = _random_spd(rng, 2, 3)
    # at the mean the exit probability is 1 − confidence
    np.testing.assert_allclose(probability_outside_ellipsoid(mean, mean, cov, 0.9), 0.1, atol=1e-12)
    # off the mean: non-central χ² against Monte Carlo (4 standard errors)
    x = mean + np.array([[0.3, -0.2, 0.1], [0.0, 0.5, 0.0]])
    p = probability_outside_ellipsoid(x, mean, cov, 0.9)
    n = 200_000
    for k in range(2):
        y = rng.multivariate_normal(x[k], cov[k], size=n)
        m2 = np.einsum("ni,ij,nj->n", y - mean[k], np.linalg.inv(cov[k]), y - mean[k])
        mc = np.mean(m2 > stats.chi2.ppf(0.9, 3))
        assert abs(mc - p[k]) < 4 * np.sqrt(p[k] * (1 - p[k]) / n)
    assert np.all(p > 0.1)


def test_probability_outside_box_exact_in_one_dimension() -> None:
    x = np.array([[0.2]])
    cov = np.array([[[0.25]]])
    p = probability_outside_box(x, cov, np.array([[-1.0]]), np.array([[1.0]]))
    exact = stats.norm.cdf((-1 - 0.2) / 0.5) + stats.norm.sf((1 - 0.2) / 0.5)
    assert p[0] == pytest.approx(exact, rel=1e-12)


def test_linear_tightening_gives_risk_level_monte_carlo() -> None:
    rng = np.random.default_rng(SEED + 3)
    cov = _random_spd(rng, 1, 3)[0]
    a = np.array([1.0, -2.0, 0.5])
    b, eps = 1.0, 0.05
    bound = tighten_linear(a, b, cov[None], eps)[0]
    assert bound == pytest.approx(b - stats.norm.isf(eps) * np.sqrt(a @ cov @ a), rel=1e-12)
    # a mean exactly on the tightened bound violates aᵀx ≤ b with probability ε
    mu = a * bound / (a @ a)
    y = rng.multivariate_normal(mu, cov, size=200_000)
    viol = np.mean(y @ a > b)
    assert abs(viol - eps) < 4 * np.sqrt(eps * (1 - eps) / 200_000)


def test_tightening_grows_with_covariance_and_shrinks_with_risk() -> None:
    rng = np.random.default_rng(SEED + 4)
    cov = _random_spd(rng, 1, 3)
    a = rng.normal(size=3)
    margins = [linear_margin(a, s * cov, 0.05)[0] for s in (0.5, 1.0, 2.0, 4.0)]
    assert np.all(np.diff(margins) > 0)
    np.testing.assert_allclose(margins[3] / margins[1], 2.0)  # √4
    risks = [linear_margin(a, cov, e)[0] for e in (0.2, 0.05, 0.01)]
    assert np.all(np.diff(risks) > 0)


def test_sphere_halfspace_is_conservative_and_tangent() -> None:
    rng = np.random.default_rng(SEED + 5)
    T = 40
    cov = _random_spd(rng, T, 3)
    c, r = np.array([0.5, 0.0, 1.0]), 0.4
    pts = c + rng.normal(size=(T, 3))
    n, h, m = sphere_halfspaces(pts, cov, c, r, 0.05)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    np.testing.assert_allclose(m, stats.norm.isf(0.05) * np.sqrt(np.einsum("ti,tij,tj->t", n, cov, n)))
    # the tangent point of the inflated sphere lies on the half-space boundary
    tangent = c + n * (r + m)[:, None]
    np.testing.assert_allclose(np.einsum("ti,ti->t", n, tangent), h)
    # every sample satisfying the half-space is outside the sphere by at least the margin
    for k in range(T):
        y = c + rng.normal(size=(2000, 3)) * 2
        ok = y @ n[k] >= h[k]
        assert np.all(np.linalg.norm(y[ok] - c, axis=1) >= r + m[k] - 1e-12)
    # at the tightened boundary the linearised crossing probability equals ε
    on_boundary = c + n * (r + m)[:, None]
    p = halfspace_violation_probability(on_boundary, cov, n, n @ c + r)
    np.testing.assert_allclose(p, 0.05, rtol=1e-9)


def test_box_halfspace_supports_the_box() -> None:
    rng = np.random.default_rng(SEED + 6)
    c, half = np.array([0.0, 0.0, 0.0]), np.array([0.5, 0.2, 0.3])
    pts = rng.uniform(-2, 2, size=(50, 3))
    cov = np.tile(0.01 * np.eye(3), (50, 1, 1))
    n, h, m = box_halfspaces(pts, cov, c, half, 0.1)
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * half + c
    # all corners (hence the box) lie on the other side of each half-space by at least the margin
    assert np.all(corners @ n.T <= (h - m)[None, :] + 1e-12)


def test_per_phase_risk_expansion() -> None:
    phase = np.array([0, 0, 1, 1, 2])
    np.testing.assert_allclose(risk_per_sample([0.1, 0.05, 0.01], phase, 5), [0.1, 0.1, 0.05, 0.05, 0.01])
    np.testing.assert_allclose(risk_per_sample(0.05, None, 3), 0.05)
    with pytest.raises(ConfigurationError, match="one risk per phase"):
        risk_per_sample([0.1, 0.05], phase, 5)
    # per-phase risk → per-phase margins
    cov = np.tile(np.eye(2), (5, 1, 1))
    m = linear_margin(np.array([1.0, 0.0]), cov, risk_per_sample([0.1, 0.05, 0.01], phase, 5))
    assert m[0] < m[2] < m[4]
