"""The calibration study's alternative carries (benchmarks.calibration_study): closed forms, and the measured dof
gain recovering Hotelling's one degree of freedom per draw on Gaussian data."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from benchmarks.calibration_study import geometric_quantile, measured_dof_quantile
from core.primitives.calibration import Q2, fit_scaled_f, hotelling_r2, joint_quantile

SEED = 11


def test_measured_dof_carry_closed_forms():
    for c, k, d, n in [(2.0, 1.3, 3, 5), (0.7, 8.0, 3, 9), (1.0, 4.0, 2, 12)]:
        # one dof per demonstration is the skill's carry
        assert measured_dof_quantile(c, k, d, n, n - 1, 1.0) == pytest.approx(joint_quantile(c, k, d, n, n - 1))
        # no dof gained: only the mean's (1 + 1/n) moves, the shape stays the fitted F_{d,k}
        expected = c * (1 + 1 / n) / (1 + 1 / (n - 1)) * stats.f.ppf(Q2, d, k)
        assert measured_dof_quantile(c, k, d, n, n - 1, 0.0) == pytest.approx(expected, rel=1e-9)
        # more dof gained, a smaller region
        assert measured_dof_quantile(c, k, d, n, n - 1, 3.0) < measured_dof_quantile(c, k, d, n, n - 1, 1.0)
    # Hotelling's sample covariance of n − 1 draws with β = 1: Hotelling's ellipsoid of n
    n, d = 8, 3
    c = (1 + 1 / (n - 1)) * d * (n - 2) / (n - 1 - d)
    assert measured_dof_quantile(c, n - 1 - d, d, n, n - 1, 1.0) == pytest.approx(hotelling_r2(n, d), rel=1e-10)


def test_geometric_quantile_by_hand():
    level_1 = np.arange(1.0, 101.0)  # quantile(q) = 1 + 99 q
    level_2 = 2 * level_1
    q1 = 1 + 99 * Q2
    assert geometric_quantile(level_1, level_2) == pytest.approx(q1 / 2)
    assert geometric_quantile(level_1, level_1 / 2) == pytest.approx(q1)  # never grows


def test_measured_dof_gain_is_one_per_draw_for_the_sample_covariance():
    """Leave-one-out distances of Gaussian draws against the sample mean and covariance of n_j others follow
    (1 + 1/n_j)·dν/k·F_{d,k} with k = n_j − d: the F fits at n_j = 6 and 5 (d = 2) differ by one dof."""
    rng = np.random.default_rng(SEED)
    d, reps = 2, 40_000
    ks = []
    for n_j in (6, 5):
        x = rng.normal(size=(reps, n_j + 1, d))
        train, new = x[:, :n_j], x[:, n_j]
        mean = train.mean(axis=1)
        dev = train - mean[:, None]
        cov = np.einsum("rni,rnj->rij", dev, dev) / (n_j - 1)
        e = new - mean
        m2 = np.einsum("ri,ri->r", e, np.linalg.solve(cov, e[..., None])[..., 0])
        c, k = fit_scaled_f(m2, d)
        assert k == pytest.approx(n_j - d, rel=0.08)
        assert c == pytest.approx((1 + 1 / n_j) * d * (n_j - 1) / (n_j - d), rel=0.08)
        ks.append(k)
    assert ks[0] - ks[1] == pytest.approx(1.0, abs=0.35)


def _row(folds: list[tuple[int, float, float]]) -> dict:
    return {"folds": [{"samples": n, "per_axis": a, "joint": j} for n, a, j in folds]}


def test_wide_pooling_and_the_spread_of_a_draw_of_suites():
    from benchmarks.calibration_study import draw_spread, pool
    from benchmarks.coverage_report import fold_standard_error, nominal_resolution

    rows = [_row([(100, 1.0, 1.0), (300, 0.9, 0.5)]), _row([(600, 0.8, 1.0)])]
    p = pool(rows)
    assert p["suites"] == 2 and p["folds"] == 3
    assert p["per_axis"] == pytest.approx((100 + 270 + 480) / 1000)
    assert p["joint"] == pytest.approx((100 + 150 + 600) / 1000)
    w = np.array([100.0, 300.0, 600.0])
    assert p["joint_se"] == pytest.approx(fold_standard_error(w, np.array([1.0, 0.5, 1.0])))
    assert p["resolution"] == pytest.approx(nominal_resolution(w, Q2))
    # three suites of 100 samples at 0.90, 0.95, 1.00: any two drawn pool to 0.925, 0.95 or 0.975
    suites = [_row([(100, 1.0, v)]) for v in (0.90, 0.95, 1.00)]
    spread = draw_spread(suites, 2, draws=3000, seed=SEED)
    assert spread["p05"] == pytest.approx(0.925) and spread["p95"] == pytest.approx(0.975)
    assert spread["median"] == pytest.approx(0.95)
    # all of them: one figure, the pooled one
    assert draw_spread(suites, 3, draws=50)["p05"] == pytest.approx(0.95)
    with pytest.raises(ValueError):
        draw_spread(suites, 4)
