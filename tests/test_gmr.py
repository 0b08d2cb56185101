"""GMM/GMR (Eq 23): closed forms, a slow reference for the batched regression, analytic gradient, BIC, stitching."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _synthetic import phased_demos
from scipy import stats

from core.alignment import duration_statistics, time_grid
from core.errors import ConfigurationError, NotFittedError
from core.primitives import GMR, StitchedGMR

SEED = 99173


def _curve(rng: np.random.Generator, n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    x = rng.uniform(0, 1, n)
    y = np.stack([np.sin(2 * np.pi * x), x**2], axis=1) + rng.normal(0, 0.05, (n, 2))
    return x, y


def _reference(g: GMR, x: float) -> tuple[np.ndarray, np.ndarray]:
    """GMR at one input, written out with scipy densities and explicit inverses (the slow obvious version)."""
    p = g.n_inputs_
    h, means, covs = [], [], []
    for pi, mu, cov in zip(g.weights_, g.means_, g.covariances_):
        sxx, syx, syy = cov[:p, :p], cov[p:, :p], cov[p:, p:]
        h.append(pi * stats.multivariate_normal(mu[:p], sxx).pdf([x]))
        means.append(mu[p:] + syx @ np.linalg.inv(sxx) @ (np.array([x]) - mu[:p]))
        covs.append(syy - syx @ np.linalg.inv(sxx) @ syx.T)
    hw = np.array(h) / np.sum(h)
    mean = sum(w * m for w, m in zip(hw, means))
    cov = sum(w * (c + np.outer(m, m)) for w, c, m in zip(hw, covs, means)) - np.outer(mean, mean)
    return mean, cov


def test_single_component_is_gaussian_conditioning() -> None:
    rng = np.random.default_rng(SEED)
    x = rng.normal(size=500)
    y = np.stack([2 * x + 1, -x], axis=1) + rng.normal(0, 0.3, (500, 2))
    g = GMR(1).fit(x, y)
    data = np.column_stack([x, y])
    # EM with one component is the sample mean and the ML covariance (+ the floor in standardised units).
    np.testing.assert_allclose(g.means_[0], data.mean(axis=0), atol=1e-10)
    floor = 1e-4 * np.diag(data.std(axis=0) ** 2)
    np.testing.assert_allclose(g.covariances_[0], np.cov(data.T, bias=True) + floor, rtol=1e-6, atol=1e-10)
    c = g.covariances_[0]
    q = np.linspace(-2, 2, 7)
    pred = g.predict(q)
    gain = c[1:, :1] / c[0, 0]
    np.testing.assert_allclose(pred.mean, g.means_[0, 1:] + (q[:, None] - g.means_[0, 0]) * gain.T)
    np.testing.assert_allclose(pred.covariance, np.broadcast_to(c[1:, 1:] - gain @ c[:1, 1:], (7, 2, 2)), atol=1e-12)


def test_batched_regression_matches_the_slow_reference() -> None:
    rng = np.random.default_rng(SEED + 1)
    g = GMR(4, random_state=SEED).fit(*_curve(rng))
    q = np.array([-0.1, 0.0, 0.33, 0.5, 0.9, 1.05])
    pred = g.predict(q)
    for i, x in enumerate(q):
        mean, cov = _reference(g, float(x))
        np.testing.assert_allclose(pred.mean[i], mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(pred.covariance[i], cov, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(pred.responsibilities.sum(axis=1), 1.0)


def test_analytic_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(SEED + 2)
    g = GMR(5, random_state=SEED).fit(*_curve(rng))
    q = np.linspace(-0.05, 1.05, 41)
    h = 1e-6
    fd = (g.predict(q + h).mean - g.predict(q - h).mean) / (2 * h)
    np.testing.assert_allclose(g.predict(q, gradient=True).gradient[:, :, 0], fd, rtol=1e-5, atol=1e-6)


def test_bic_picks_one_component_for_a_gaussian_and_more_for_a_curve() -> None:
    rng = np.random.default_rng(SEED + 3)
    x = rng.normal(size=400)
    g1 = GMR("bic", max_components=5).fit(x, 0.5 * x[:, None] + rng.normal(0, 0.2, (400, 1)))
    assert g1.n_components_ == 1
    g2 = GMR("bic", max_components=8).fit(*_curve(rng))
    assert g2.n_components_ >= 3
    assert g2.bic_[g2.n_components_] == min(g2.bic_.values())


def test_covariance_floor_keeps_degenerate_data_usable() -> None:
    x = np.linspace(0, 1, 50)
    y = np.zeros((50, 2))  # no variance at all
    pred = GMR(2).fit(x, y).predict(np.array([0.5]))
    assert np.all(np.linalg.eigvalsh(pred.covariance[0]) >= 0)
    np.testing.assert_allclose(pred.mean, 0.0, atol=1e-12)


def test_round_trip_and_errors() -> None:
    rng = np.random.default_rng(SEED + 4)
    g = GMR(3, random_state=SEED).fit(*_curve(rng))
    copy = GMR.from_dict(json.loads(json.dumps(g.to_dict())))
    q = np.linspace(0, 1, 9)
    np.testing.assert_array_equal(g.predict(q).mean, copy.predict(q).mean)
    np.testing.assert_array_equal(g.predict(q).covariance, copy.predict(q).covariance)
    with pytest.raises(NotFittedError):
        GMR().predict(q)
    with pytest.raises(ConfigurationError):
        GMR(0).fit(*_curve(rng))
    with pytest.raises(ConfigurationError):
        g.predict(np.zeros((3, 2)))


def test_stitched_gmr_is_smooth_across_boundaries_and_passes_constraints() -> None:
    rng = np.random.default_rng(SEED + 5)
    pos, bnd = phased_demos(rng, m=8)
    dur = duration_statistics([p.shape[0] for p in pos], bnd, 0.01).mean
    model = StitchedGMR(4, random_state=SEED).fit(pos, bnd, dur)
    t, ph, s = time_grid(dur, 0.0005)
    out = model.generate(ph, s, dur)
    # The analytic velocity is the derivative of the mean everywhere, including the blending windows.
    np.testing.assert_allclose(out.velocity[1:-1], np.gradient(out.mean, t, axis=0)[1:-1], atol=2e-3)
    # The acceleration is continuous but the jerk jumps at the edges of the blending windows, where a finite
    # difference of the velocity is not the derivative: compare away from the window edges.
    half = 0.1 * np.minimum(dur[:-1], dur[1:])
    edges = np.concatenate([np.cumsum(dur)[:-1] - half, np.cumsum(dur)[:-1] + half])
    away = np.min(np.abs(t[:, None] - edges[None, :]), axis=1) > 0.002
    away[:2] = away[-2:] = False
    np.testing.assert_allclose(out.acceleration[away], np.gradient(out.velocity, t, axis=0)[away], rtol=0.01,
                               atol=0.02)
    # No jumps: the largest step of mean, velocity and covariance between neighbouring samples is O(dt).
    for arr, bound in ((out.mean, 0.01), (out.velocity, 0.05), (out.covariance, 1e-3)):
        assert np.abs(np.diff(arr, axis=0)).max() < bound
    # Without blending the two phase models disagree at the boundary (the test above is not vacuous).
    left = model.phases_[0].predict(np.array([1.0]), gradient=True)
    right = model.phases_[1].predict(np.array([0.0]), gradient=True)
    assert np.abs(left.gradient[0, :, 0] / dur[0] - right.gradient[0, :, 0] / dur[1]).max() > 1e-3
    # Position constraints are met exactly and the result stays smooth.
    from core.primitives import Constraint

    cons = [Constraint(0, 0.0, np.array([0.1, 0.4])), Constraint(1, 0.5, np.array([1.0, 0.2])),
            Constraint(2, 1.0, np.array([0.6, np.nan]))]
    c = model.generate(ph, s, dur, cons)
    assert np.allclose(c.mean[0], [0.1, 0.4]) and np.isclose(c.mean[-1, 0], 0.6)
    i_mid = int(np.argmin(np.abs(t - (dur[0] + 0.5 * dur[1]))))
    np.testing.assert_allclose(c.mean[i_mid], [1.0, 0.2], atol=1e-3)
    np.testing.assert_allclose(c.velocity[1:-1], np.gradient(c.mean, t, axis=0)[1:-1], atol=5e-3)
    copy = StitchedGMR.from_dict(json.loads(json.dumps(model.to_dict())))
    np.testing.assert_array_equal(copy.generate(ph, s, dur).mean, out.mean)
