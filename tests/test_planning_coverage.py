"""The small-sample region quantiles of planning.coverage against Monte Carlo, and the LOO report's bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import ConfigurationError
from planning.coverage import Q2, region_quantiles

SEED = 3


@pytest.mark.parametrize("n, d", [(5, 1), (8, 3), (12, 2)])
def test_predictive_regions_cover_a_new_gaussian_draw_at_the_nominal_rate(n, d):
    """Hotelling's prediction ellipsoid and the Student-t band, for n draws of N(μ, Σ): a new draw is inside with
    probability q = 95.45 % (Monte Carlo, 40 000 repeats, ±0.4 % at 4σ of the binomial error)."""
    rng = np.random.default_rng(SEED)
    a, r2, plug_in = region_quantiles("predictive", n, d)
    assert plug_in
    L = np.tril(rng.normal(size=(d, d))) + 2 * np.eye(d)
    reps = 40_000
    x = rng.normal(size=(reps, n + 1, d)) @ L.T + rng.normal(size=d)
    train, new = x[:, :n], x[:, n]
    mean = train.mean(axis=1)
    dev = train - mean[:, None]
    cov = np.einsum("rni,rnj->rij", dev, dev) / (n - 1)
    e = new - mean
    m2 = np.einsum("ri,ri->r", e, np.linalg.solve(cov, e[..., None])[..., 0])
    std = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    joint = float(np.mean(m2 <= r2))
    axis = float(np.mean(np.abs(e) <= a * std))
    tol = 4 * np.sqrt(Q2 * (1 - Q2) / reps)
    assert abs(joint - Q2) <= tol, (joint, Q2)
    assert abs(axis - Q2) <= tol, (axis, Q2)


def test_skill_and_plug_in_quantiles_are_the_gaussian_ones():
    a, r2, plug_in = region_quantiles("skill", 5, 3)
    assert not plug_in and abs(a - 2.0) < 1e-12
    from scipy import stats

    assert abs(r2 - stats.chi2.ppf(Q2, 3)) < 1e-12
    assert region_quantiles("plug-in", 5, 3)[2]
    with pytest.raises(ConfigurationError):
        region_quantiles("predictive", 3, 3)  # Hotelling needs n > d
    with pytest.raises(ConfigurationError):
        region_quantiles("cross-validated", 5, 3)  # only inside loo_coverage (it needs the demonstrations)
