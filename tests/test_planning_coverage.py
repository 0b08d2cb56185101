"""The small-sample region calibrations (core.primitives.calibration, planning.coverage) against Monte Carlo and
closed forms, the skill's stored calibration, and the leave-one-out coverage report's bookkeeping."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from core.errors import ConfigurationError
from core.primitives import predictive_inflation
from core.primitives.calibration import (
    MAX_FOLDS,
    Q2,
    RegionCalibration,
    _f_loglik,
    calibrate,
    cross_validated_calibration,
    fit_scaled_f,
    fold_assignment,
    hotelling_r2,
    joint_quantile,
    normalised_errors,
    student_t_band,
    student_t_calibration,
)
from core.skill.envelopes import Target, calibrate_target
from planning.coverage import CALIBRATIONS, loo_coverage, region_quantiles
from tests._synthetic import phased_demos

SEED = 3


def _draws(rng: np.random.Generator, reps: int, n: int, d: int, t: int = 1) -> np.ndarray:
    """reps × (n + 1) demonstrations of t independent samples each of one fixed N(μ, Σ) in d dimensions."""
    chol = np.tril(rng.normal(size=(d, d))) + 2 * np.eye(d)
    return rng.normal(size=(reps, n + 1, t, d)) @ chol.T + rng.normal(size=d)


def _mean_cov(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample mean and unbiased covariance over axis 1 (demonstrations), per repeat and sample."""
    mean = x.mean(axis=1)
    dev = x - mean[:, None]
    return mean, np.einsum("rnti,rntj->rtij", dev, dev) / (x.shape[1] - 1)


@pytest.mark.parametrize("n, d", [(5, 1), (8, 3), (12, 2)])
def test_student_t_regions_cover_a_new_gaussian_draw_at_the_nominal_rate(n, d):
    """Hotelling's prediction ellipsoid and the Student-t band, for n draws of N(μ, Σ): a new draw is inside with
    probability q = 95.45 % (Monte Carlo, 40 000 repeats, ±0.4 % at 4σ of the binomial error)."""
    rng = np.random.default_rng(SEED)
    reps = 40_000
    x = _draws(rng, reps, n, d)[:, :, 0]
    a, r2 = region_quantiles("student-t", n, d)
    mean = x[:, :n].mean(axis=1)
    dev = x[:, :n] - mean[:, None]
    cov = np.einsum("rni,rnj->rij", dev, dev) / (n - 1)
    e = x[:, n] - mean
    za, m2 = normalised_errors(e, cov)
    tol = 4 * np.sqrt(Q2 * (1 - Q2) / reps)
    assert abs(float(np.mean(m2 <= r2)) - Q2) <= tol
    assert abs(float(np.mean(za <= a)) - Q2) <= tol


def test_closed_forms_by_hand():
    # n = 5, d = 3: t_4(0.97725) = 2.8693..., Hotelling 3·4·6/(5·2) = 7.2 times F_{3,2}(q)
    assert student_t_band(5) == pytest.approx(stats.t.ppf(0.5 + 0.5 * Q2, 4) * np.sqrt(1.2), rel=1e-12)
    assert hotelling_r2(5, 3) == pytest.approx(7.2 * stats.f.ppf(Q2, 3, 2), rel=1e-12)
    # d = 1: Hotelling's ellipsoid is the Student-t interval squared
    assert hotelling_r2(7, 1) == pytest.approx(student_t_band(7) ** 2, rel=1e-10)
    cal = student_t_calibration(6, 3)
    assert cal.variance_factor == pytest.approx(predictive_inflation(6), rel=1e-12)  # κ is the old c(M)
    assert cal.variance_factor * cal.joint_r2 == pytest.approx(hotelling_r2(6, 3), rel=1e-12)
    assert cal.joint_r2_at(Q2) == cal.joint_r2
    # at another confidence the joint region keeps Hotelling's F_{3,3} shape (ν = n − 1 = 5): κ·r²(c) is
    # Hotelling's ellipsoid at c; a calibration stored without its dof falls back on the χ² shape
    assert cal.joint_dof == 5.0
    assert cal.variance_factor * cal.joint_r2_at(0.5) == pytest.approx(hotelling_r2(6, 3, 0.5), rel=1e-10)
    assert cal.variance_factor * cal.joint_r2_at(0.99) == pytest.approx(hotelling_r2(6, 3, 0.99), rel=1e-10)
    old = RegionCalibration.from_dict({k: v for k, v in cal.to_dict().items() if k != "joint_dof"})
    assert old.joint_dof is None
    assert old.joint_r2_at(0.5) == pytest.approx(cal.joint_r2 * stats.chi2.ppf(0.5, 3) / stats.chi2.ppf(Q2, 3))
    # the previous statement: Student-t κ, Gaussian χ² radius
    a, r2 = region_quantiles("previous", 6, 3)
    assert a == pytest.approx(2 * np.sqrt(predictive_inflation(6)))
    assert r2 == pytest.approx(stats.chi2.ppf(Q2, 3) * predictive_inflation(6))
    assert region_quantiles("plug-in", 6, 3) == pytest.approx((2.0, stats.chi2.ppf(Q2, 3)))
    # few demonstrations: n ≤ d has no Hotelling region (χ² in Σ instead), n < 2 no spread at all
    assert student_t_calibration(3, 3).joint_r2 == pytest.approx(stats.chi2.ppf(Q2, 3))
    assert student_t_calibration(1, 2).variance_factor == 1.0
    with pytest.raises(ConfigurationError):
        hotelling_r2(3, 3)
    with pytest.raises(ConfigurationError):
        region_quantiles("cross-validated", 5, 3)  # needs the demonstrations: loo_coverage
    with pytest.raises(ConfigurationError):
        student_t_band(5, confidence=1.0)
    with pytest.raises(ConfigurationError):
        calibrate("bogus", 5, 3)


def test_normalised_errors_match_a_direct_solve_and_reject_bad_covariances():
    rng = np.random.default_rng(SEED)
    a = rng.normal(size=(4, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(3)
    e = rng.normal(size=(4, 3))
    za, m2 = normalised_errors(e, cov)
    np.testing.assert_allclose(m2, [e[t] @ np.linalg.solve(cov[t], e[t]) for t in range(4)], rtol=1e-10)
    np.testing.assert_allclose(za, np.abs(e) / np.sqrt(np.diagonal(cov, axis1=1, axis2=2)), rtol=1e-12)
    with pytest.raises(ConfigurationError):
        normalised_errors(e, -cov)
    with pytest.raises(ConfigurationError):
        normalised_errors(e[:, :2], cov)


def test_cross_validated_factors_recover_the_student_t_ones_on_gaussian_draws():
    """Demonstrations of T independent Gaussian samples, the 'model' their per-sample mean and covariance: the
    leave-one-out quantiles of a model on n − 1 are a_t(n − 1) (per axis) and Hotelling(n − 1) (joint), so the
    carried per-axis factor is the Student-t κ(n), the fitted joint law is Hotelling's of n − 1 draws (ν = n − 2)
    and its carry Hotelling's ellipsoid of n, and new draws are covered at the nominal rate both ways."""
    rng = np.random.default_rng(SEED + 1)
    n, d, t, reps = 7, 2, 400, 30
    x = _draws(rng, reps, n, d, t)
    kappas, thresholds, dofs, inside_axis, inside_joint = [], [], [], [], []
    for r in range(reps):
        demos = x[r, :n]
        errors = []
        for j in range(n):
            others = np.delete(demos, j, axis=0)[None]
            mean, cov = _mean_cov(others)
            errors.append((demos[j] - mean[0], cov[0], n - 1))
        cal = cross_validated_calibration(errors, n)
        assert cal.method == "cross-validated" and cal.n_demos == n and cal.n_dims == d
        kappas.append(cal.variance_factor)
        thresholds.append(cal.variance_factor * cal.joint_r2)
        dofs.append(cal.joint_dof)
        mean, cov = _mean_cov(demos[None])
        za, m2 = normalised_errors(x[r, n] - mean[0], cov[0])
        inside_axis.append(np.mean(za <= 2 * np.sqrt(cal.variance_factor)))
        inside_joint.append(np.mean(m2 <= cal.variance_factor * cal.joint_r2))
    assert np.median(kappas) == pytest.approx(student_t_calibration(n, d).variance_factor, rel=0.05)
    assert np.median(dofs) == pytest.approx(n - 1, rel=0.1)  # the fit's ν (n − 2) carried by one draw
    assert np.median(thresholds) == pytest.approx(hotelling_r2(n, d), rel=0.1)
    # 30 × 400 samples, but each repeat's 400 share one estimated covariance: ±1.5 % is ~3 standard errors
    assert abs(float(np.mean(inside_axis)) - Q2) < 0.015
    assert abs(float(np.mean(inside_joint)) - Q2) < 0.015


@pytest.mark.parametrize("n, d", [(5, 1), (5, 3), (6, 2), (8, 3), (12, 3)])
def test_cross_validated_joint_region_of_a_sample_covariance_model_covers_at_the_nominal_rate(n, d):
    """The reference for the joint calibration: n Gaussian draws of a known N(μ, Σ) per sample, the model their
    sample mean and covariance (ν = n − 1).  The cross-validated threshold κ·r² — the inner leave-one-out's
    distances fitted with c·F_{d,k} and carried from n − 1 to n by one dof — is Hotelling's prediction radius²
    of n draws (within 2 %, from 60 × 100 samples), and a new draw of the same Gaussian falls inside it at the
    nominal 95.45 % (Monte Carlo over 60 repeats of 100 independent samples each; the tolerance is 4 standard
    errors of the repeats’ spread, ±0.9–1.3 %).  n = 5, d = 3 is the hammer's regime: inner models of 4 draws in
    3-D (k = 1, the heaviest tail) and a carry from ``F_{3,1}`` to ``F_{3,2}``."""
    rng = np.random.default_rng(SEED + 11)
    reps, t = 60, 100
    x = _draws(rng, reps, n, d, t)
    inside, thresholds = [], []
    for r in range(reps):
        demos = x[r, :n]
        errors = []
        for j in range(n):
            mean, cov = _mean_cov(np.delete(demos, j, axis=0)[None])
            errors.append((demos[j] - mean[0], cov[0], n - 1))
        cal = cross_validated_calibration(errors, n)
        threshold = cal.variance_factor * cal.joint_r2
        mean, cov = _mean_cov(demos[None])
        _, m2 = normalised_errors(x[r, n] - mean[0], cov[0])
        inside.append(float(np.mean(m2 <= threshold)))
        thresholds.append(threshold)
    assert np.median(thresholds) == pytest.approx(hotelling_r2(n, d), rel=0.02)
    coverage, se = float(np.mean(inside)), float(np.std(inside, ddof=1) / np.sqrt(reps))
    assert abs(coverage - Q2) <= 4 * se, (coverage, se)
    assert se < 0.004  # the check has the resolution it claims (4 se ≤ 1.6 %)


@pytest.mark.parametrize("d, k", [(1, 3.0), (3, 2.0), (3, 10.0)])
def test_scaled_f_fit_recovers_scale_and_degrees_of_freedom(d, k):
    """Maximum likelihood on 20 000 seeded draws of c·F_{d,k}: c and k within a few %; the analytic gradient
    of the log-likelihood matches central differences."""
    rng = np.random.default_rng(SEED + 5)
    c = 2.5
    x = c * stats.f.rvs(d, k, size=20_000, random_state=rng)
    c_hat, k_hat = fit_scaled_f(x, d)
    assert c_hat == pytest.approx(c, rel=0.05)
    assert k_hat == pytest.approx(k, rel=0.1)
    theta = np.array([0.4, np.log(k) + 0.3])
    ll, grad = _f_loglik(theta, x, d)
    assert ll == pytest.approx(float(np.mean(stats.f.logpdf(x / np.exp(0.4), d, np.exp(theta[1])) - 0.4)))
    for i in range(2):
        step = np.zeros(2)
        step[i] = 1e-6
        fd = (_f_loglik(theta + step, x, d)[0] - _f_loglik(theta - step, x, d)[0]) / 2e-6
        assert grad[i] == pytest.approx(fd, rel=1e-5, abs=1e-8)
    # a Gaussian shape: k runs to its upper end and c·F_{d,k} is χ²_d/d scaled
    c_g, k_g = fit_scaled_f(c * stats.chi2.rvs(d, size=20_000, random_state=rng) / d, d)
    assert k_g > 50 and c_g == pytest.approx(c, rel=0.05)
    with pytest.raises(ConfigurationError):
        fit_scaled_f(np.zeros(10), d)
    with pytest.raises(ConfigurationError):
        fit_scaled_f(np.array([1.0, -1.0, 2.0]), d)


def test_joint_quantile_carries_hotellings_region_by_one_draw():
    """For the sample covariance of n_j draws (ν = n_j − 1, k = n_j − d, c = (1 + 1/n_j)·dν/k) the carried
    quantile is Hotelling's ellipsoid of n draws, exactly; with n = n_j the fitted law's own quantile."""
    for n, d in [(5, 3), (8, 3), (12, 2), (6, 1)]:
        for n_j in (n - 1, n - 2):
            if n_j <= d:
                continue
            nu, k = n_j - 1, n_j - d
            c = (1 + 1 / n_j) * d * nu / k
            assert joint_quantile(c, k, d, n, n_j) == pytest.approx(hotelling_r2(n, d), rel=1e-10)
            assert joint_quantile(c, k, d, n_j, n_j) == pytest.approx(hotelling_r2(n_j, d), rel=1e-10)
            assert joint_quantile(c, k, d, n, n_j, 0.5) == pytest.approx(hotelling_r2(n, d, 0.5), rel=1e-10)
    # a Gaussian shape (k → ∞) carries only the mean's (1 + 1/n)
    assert joint_quantile(1.0, 1e12, 3, 10, 9) == pytest.approx(stats.chi2.ppf(Q2, 3) / 3 * (1.1 / (1 + 1 / 9)),
                                                               rel=1e-6)
    with pytest.raises(ConfigurationError):
        joint_quantile(1.0, 3.0, 3, 5, 6)


def test_region_calibration_round_trip_and_calibrate_dispatch():
    cal = RegionCalibration("cross-validated", 6, 3, Q2, 1.9, 28.0)
    assert RegionCalibration.from_dict(json.loads(json.dumps(cal.to_dict()))) == cal
    cal_dof = RegionCalibration("cross-validated", 6, 3, Q2, 1.9, 28.0, 7.5)
    assert RegionCalibration.from_dict(json.loads(json.dumps(cal_dof.to_dict()))) == cal_dof
    assert cal.joint_radius == pytest.approx(np.sqrt(28.0))
    # below 3 demonstrations the cross-validated method has no spread to learn from: the Student-t one
    assert calibrate("cross-validated", 2, 3).method == "student-t"
    with pytest.raises(ConfigurationError):
        calibrate("cross-validated", 5, 3)
    with pytest.raises(ConfigurationError):
        cross_validated_calibration([(np.zeros((2, 3)), np.tile(np.eye(3), (2, 1, 1)), 5)], 5)  # n_j must be < n
    # K = min(n, MAX_FOLDS) interleaved folds, every demonstration held out once; n ≤ MAX_FOLDS: leave-one-out
    assert fold_assignment(4) == [[0], [1], [2], [3]]
    folds = fold_assignment(2 * MAX_FOLDS + 2)
    assert len(folds) == MAX_FOLDS and sorted(sum(folds, [])) == list(range(2 * MAX_FOLDS + 2))
    assert folds[0] == [0, MAX_FOLDS, 2 * MAX_FOLDS] and folds[-1] == [MAX_FOLDS - 1, 2 * MAX_FOLDS - 1]
    seen = []
    calibrate("cross-validated", MAX_FOLDS + 3, 2, lambda train, held: seen.append((train, held)) or [
        (np.ones((3, 2)), np.tile(np.eye(2), (3, 1, 1))) for _ in held])
    assert len(seen) == MAX_FOLDS and all(not set(tr) & set(h) for tr, h in seen)


def _target(m: int = 6) -> Target:
    pos, bnd = phased_demos(np.random.default_rng(SEED + 2), m)
    return Target("position", "promp", pos, bnd, 0.01, 0)


def test_calibrate_target_uses_only_the_given_demonstrations():
    tgt = _target(9)
    cal = calibrate_target(tgt, [0, 1, 2, 3, 4])
    assert cal.n_demos == 5 and cal.method == "cross-validated"
    # a leave-one-out over the five (n ≤ MAX_FOLDS); no fit saw demonstration 5 or later
    assert sorted(tgt.cache) == sorted(tuple(j for j in range(5) if j != i) for i in range(5))
    # with more demonstrations than folds: one fit per fold, each without its fold
    tgt.cache.clear()
    calibrate_target(tgt, [0, 1, 2, 3, 4, 5, 6, 7], max_folds=3)
    assert sorted(tgt.cache) == [(0, 1, 3, 4, 6, 7), (0, 2, 3, 5, 6), (1, 2, 4, 5, 7)]
    tgt.cache.clear()
    cal = calibrate_target(tgt, [0, 1, 2, 3, 4])
    # the memo gives the same factors without refitting
    n_fits = len(tgt.cache)
    assert calibrate_target(tgt, [0, 1, 2, 3, 4]) == cal and len(tgt.cache) == n_fits
    assert calibrate_target(tgt, [0, 1, 2], "student-t") == student_t_calibration(3, 2)


def test_loo_coverage_report_bookkeeping():
    pos, bnd = phased_demos(np.random.default_rng(SEED + 4), 6)

    class _Seg:  # the shared segmentation the report reads: prepared demos, boundaries, dt, N
        n_phases = 3

        class inputs:  # noqa: N801
            dt = 0.01
            demos = [type("P", (), {"positions": p, "orientations": None, "name": f"d{i}"})()
                     for i, p in enumerate(pos)]

        boundaries = bnd

    rep = loo_coverage([], segmentation=_Seg(), primitive="promp")
    assert set(rep.per_axis) == set(CALIBRATIONS) == set(rep.joint)
    assert rep.n_demos == 6 and rep.n_dims == 2 and len(rep.folds) == 6
    for f in rep.folds:
        assert f["student-t"]["variance_factor"] == pytest.approx(predictive_inflation(5))
        assert f["plug-in"]["variance_factor"] == 1.0
        assert f["previous"]["variance_factor"] * f["previous"]["joint_r2"] == pytest.approx(
            stats.chi2.ppf(Q2, 2) * predictive_inflation(5))
    # the plug-in band is the narrowest: it covers least
    assert rep.per_axis["plug-in"] <= min(rep.per_axis["student-t"], rep.per_axis["previous"]) + 1e-12
    assert all(0.0 <= v <= 1.0 for v in [*rep.per_axis.values(), *rep.joint.values()])
    json.dumps(rep.to_dict())
    assert "cross-validated" in rep.table()
    with pytest.raises(ConfigurationError):
        loo_coverage([], segmentation=_Seg(), target="orientation")
    with pytest.raises(ConfigurationError):
        loo_coverage([], segmentation=_Seg(), calibrations=("bogus",))
