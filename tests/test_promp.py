"""ProMP (Eq 24–25) and the stitched ProMP: basis derivatives, closed forms, via-points, C¹, calibration factor."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from core.alignment import duration_statistics, semantic_time, time_grid
from core.errors import ConfigurationError, NotFittedError
from core.primitives import Constraint, ProMP, StitchedProMP, condition_gaussian, gaussian_basis, predictive_inflation

SEED = 7321


def _model_demos(rng: np.random.Generator, m: int = 12, n_basis: int = 8, noise: float = 0.0):
    """Demonstrations drawn exactly from a 2-D ProMP with correlated dimensions."""
    mu = rng.normal(size=2 * n_basis)
    a = rng.normal(size=(2 * n_basis, 3)) * 0.3
    s_list, y_list, w_list = [], [], []
    for _ in range(m):
        w = mu + a @ rng.normal(size=3)
        s = np.linspace(0, 1, int(rng.integers(40, 80)))
        (phi,) = gaussian_basis(s, n_basis)
        y = np.stack([phi @ w[:n_basis], phi @ w[n_basis:]], axis=1) + noise * rng.normal(size=(s.size, 2))
        s_list.append(s)
        y_list.append(y)
        w_list.append(w)
    return s_list, y_list, np.stack(w_list)


def _phased_demos(rng: np.random.Generator, m: int = 8, dt: float = 0.01):
    """2-D demos on 3 phases with random durations, amplitude and offset (semantic path u = k + s)."""
    pos, bnd = [], []
    for _ in range(m):
        durs = np.array([0.6, 0.9, 0.5]) * rng.uniform(0.8, 1.2, 3)
        t = np.arange(0, durs.sum(), dt)
        b = np.searchsorted(t, np.cumsum(durs)[:-1])
        ph, s = semantic_time(t.size, b)
        u = ph + s
        amp, off = rng.normal(1, 0.1), rng.normal(0, 0.05, 2)
        y = np.stack([np.sin(1.3 * u) * amp, 0.5 * np.cos(u) + 0.1 * u * amp], 1) + off
        pos.append(y + rng.normal(0, 0.002, y.shape))
        bnd.append(b)
    return pos, bnd


def test_basis_is_a_partition_of_unity_with_correct_derivatives() -> None:
    s = np.linspace(-0.2, 1.2, 57)
    phi, d1, d2 = gaussian_basis(s, 9, 1.3, derivatives=2)
    np.testing.assert_allclose(phi.sum(axis=1), 1.0)
    np.testing.assert_allclose(d1.sum(axis=1), 0.0, atol=1e-10)
    h = 1e-6
    (p_hi,), (p_lo,) = gaussian_basis(s + h, 9, 1.3), gaussian_basis(s - h, 9, 1.3)
    np.testing.assert_allclose(d1, (p_hi - p_lo) / (2 * h), atol=1e-6)
    _, d1_hi = gaussian_basis(s + h, 9, 1.3, derivatives=1)
    _, d1_lo = gaussian_basis(s - h, 9, 1.3, derivatives=1)
    np.testing.assert_allclose(d2, (d1_hi - d1_lo) / (2 * h), atol=1e-4)


def test_fit_recovers_the_weight_distribution_of_model_data() -> None:
    rng = np.random.default_rng(SEED)
    s_list, y_list, w_true = _model_demos(rng, m=40)
    s_copy = [s.copy() for s in s_list]
    pro = ProMP(8, ridge=1e-10, cov_reg=1e-8).fit(s_list, y_list)
    for a, b in zip(s_list, s_copy):
        np.testing.assert_array_equal(a, b)  # the caller's time arrays are untouched
    np.testing.assert_allclose(pro.weights_, w_true, atol=1e-5)
    np.testing.assert_allclose(pro.mean_w_, w_true.mean(axis=0), atol=1e-5)
    np.testing.assert_allclose(pro.cov_w_, np.cov(w_true, rowvar=False), atol=1e-5)
    # Noise-free data: Σ_y sits at its floor.
    assert np.all(np.diag(pro.noise_) < 1e-8)


def test_predictive_mean_and_covariance_closed_form() -> None:
    rng = np.random.default_rng(SEED + 1)
    s_list, y_list, _ = _model_demos(rng, noise=0.01)
    pro = ProMP(8).fit(s_list, y_list)
    s = np.array([0.0, 0.37, 1.0])
    psi = pro.features(s)
    np.testing.assert_allclose(pro.mean(s), np.einsum("nij,j->ni", psi, pro.mean_w_))
    expected = np.stack([p @ pro.cov_w_ @ p.T + pro.noise_ for p in psi])
    np.testing.assert_allclose(pro.covariance(s), expected)
    np.testing.assert_allclose(pro.covariance(s, predictive=True), expected * predictive_inflation(12))
    # Cross-dimension covariance is carried: the two dimensions share latent factors.
    corr = expected[:, 0, 1] / np.sqrt(expected[:, 0, 0] * expected[:, 1, 1])
    assert np.max(np.abs(corr)) > 0.3


def test_condition_gaussian_matches_the_joint_gaussian_formula() -> None:
    rng = np.random.default_rng(SEED + 2)
    a = rng.normal(size=(5, 5))
    cov = a @ a.T + np.eye(5)
    mean = rng.normal(size=5)
    h = rng.normal(size=(2, 5))
    r = np.diag([0.1, 0.2])
    y = rng.normal(size=2)
    # Reference: condition the joint Gaussian of (w, hw + e) by the textbook block formula.
    s_ww, s_wy, s_yy = cov, cov @ h.T, h @ cov @ h.T + r
    ref_mean = mean + s_wy @ np.linalg.solve(s_yy, y - h @ mean)
    ref_cov = s_ww - s_wy @ np.linalg.solve(s_yy, s_wy.T)
    got_mean, got_cov = condition_gaussian(mean, cov, h, y, r)
    np.testing.assert_allclose(got_mean, ref_mean)
    np.testing.assert_allclose(got_cov, ref_cov, atol=1e-12)


@pytest.mark.parametrize("s_via", [0.0, 0.42, 1.0])
def test_conditioned_promp_passes_its_via_point_and_is_a_new_object(s_via: float) -> None:
    rng = np.random.default_rng(SEED + 3)
    s_list, y_list, _ = _model_demos(rng, noise=0.01)
    pro = ProMP(8).fit(s_list, y_list)
    before = (pro.mean_w_.copy(), pro.cov_w_.copy())
    target = pro.mean(np.array([s_via]))[0] + np.array([0.5, -0.3])
    noise = 1e-6
    new = pro.condition(s_via, target, noise=noise)
    assert new is not pro
    np.testing.assert_array_equal(pro.mean_w_, before[0])
    np.testing.assert_array_equal(pro.cov_w_, before[1])
    at = new.mean(np.array([s_via]))[0]
    # Residual of Eq 25: R (ΨΣΨᵀ + R)⁻¹ (g − Ψμ), bounded by noise/var_min · |g − Ψμ|.
    prior_var = np.linalg.eigvalsh(pro.covariance(np.array([s_via]), noise=False)[0]).min()
    assert np.all(np.abs(at - target) <= noise / prior_var * 0.6 + 1e-9)
    # Posterior variance at the via-point ≈ the observation noise.
    assert np.all(np.diag(new.covariance(np.array([s_via]), noise=False)[0]) <= 1.01 * noise)


def test_velocity_and_partial_conditioning() -> None:
    rng = np.random.default_rng(SEED + 4)
    s_list, y_list, _ = _model_demos(rng, noise=0.01)
    pro = ProMP(8).fit(s_list, y_list)
    new = pro.condition(0.3, np.array([2.0, -1.0]), derivative=1)
    np.testing.assert_allclose(new.mean(np.array([0.3]), derivative=1)[0], [2.0, -1.0], atol=1e-6)
    only_x = pro.condition(0.8, np.array([1.5]), dims=[0])
    assert only_x.mean(np.array([0.8]))[0, 0] == pytest.approx(1.5, abs=1e-6)
    # The correlated second dimension moves with it (cross-dimension covariance).
    assert only_x.mean(np.array([0.8]))[0, 1] != pytest.approx(pro.mean(np.array([0.8]))[0, 1], abs=1e-6)


def test_samples_match_the_predictive_moments() -> None:
    rng = np.random.default_rng(SEED + 5)
    s_list, y_list, _ = _model_demos(rng, noise=0.01)
    pro = ProMP(8).fit(s_list, y_list)
    s = np.array([0.1, 0.5, 0.9])
    draws = pro.sample(s, 20000, random_state=SEED)
    np.testing.assert_allclose(draws.mean(axis=0), pro.mean(s), atol=0.02)
    emp = np.einsum("mni,mnj->nij", draws - draws.mean(0), draws - draws.mean(0)) / (draws.shape[0] - 1)
    np.testing.assert_allclose(emp, pro.covariance(s, noise=False), atol=0.02)
    np.testing.assert_array_equal(draws, pro.sample(s, 20000, random_state=SEED))  # seeded


def test_predictive_inflation_gives_nominal_coverage_for_new_draws() -> None:
    rng = np.random.default_rng(SEED + 6)
    for m in (3, 6, 24):
        x = rng.normal(size=(40000, m + 1))
        train, new = x[:, :m], x[:, m]
        mu, sd = train.mean(axis=1), train.std(axis=1, ddof=1)
        inside = np.abs(new - mu) <= 2 * np.sqrt(predictive_inflation(m)) * sd
        assert inside.mean() == pytest.approx(stats.norm.cdf(2) * 2 - 1, abs=0.006), m
    assert predictive_inflation(1) == 1.0
    assert predictive_inflation(6) > predictive_inflation(24) > predictive_inflation(1000) > 1.0


def test_promp_errors() -> None:
    with pytest.raises(NotFittedError):
        ProMP().mean(np.array([0.5]))
    with pytest.raises(ConfigurationError):
        gaussian_basis(np.array([0.5]), 1)
    with pytest.raises(ConfigurationError):
        ProMP(4).fit([np.linspace(0, 1, 5)], [np.zeros((6, 2))])


# ------------------------------------------------------------------------------------------------ stitched
def _stitched(rng: np.random.Generator) -> tuple[StitchedProMP, np.ndarray, list, list]:
    pos, bnd = _phased_demos(rng)
    dur = duration_statistics([p.shape[0] for p in pos], bnd, 0.01).mean
    return StitchedProMP(10).fit(pos, bnd, dur), dur, pos, bnd


def _limits(model: StitchedProMP, k: int, dur: np.ndarray, constraints=()):  # type: ignore[no-untyped-def]
    left = model.generate(np.array([k]), np.array([1.0]), dur, constraints)
    right = model.generate(np.array([k + 1]), np.array([0.0]), dur, constraints)
    return left, right


def test_stitched_promp_is_c1_with_continuous_covariance_also_after_conditioning() -> None:
    rng = np.random.default_rng(SEED + 7)
    model, dur, _, _ = _stitched(rng)
    via = [Constraint(1, 0.5, np.array([0.3, 0.2])), Constraint(0, 0.0, np.array([0.0, 0.6])),
           Constraint(2, 1.0, np.array([0.9, np.nan]))]
    for cons in ((), via):
        for k in (0, 1):
            left, right = _limits(model, k, dur, cons)
            np.testing.assert_allclose(left.mean, right.mean, atol=1e-8)
            np.testing.assert_allclose(left.velocity, right.velocity, atol=1e-7)
            np.testing.assert_allclose(left.covariance, right.covariance, atol=1e-9)
    # Without the constraints the independent per-phase fits do jump: the test above is not vacuous.
    free = StitchedProMP(10, continuity="none").fit(*_phased_demos(np.random.default_rng(SEED + 7)), dur)
    left, right = _limits(free, 0, dur)
    assert np.abs(left.velocity - right.velocity).max() > 1e-3


def test_stitched_promp_via_points_and_velocity_consistency() -> None:
    rng = np.random.default_rng(SEED + 8)
    model, dur, _, _ = _stitched(rng)
    via = [Constraint(1, 0.5, np.array([0.3, 0.2])), Constraint(0, 0.0, np.array([0.0, 0.6]))]
    out = model.generate(np.array([1, 0]), np.array([0.5, 0.0]), dur, via)
    np.testing.assert_allclose(out.mean, [[0.3, 0.2], [0.0, 0.6]], atol=1e-6)
    # Time velocity conditioning (derivative 1 is d/dt on the timeline of ``dur``).
    vel = model.generate(np.array([2]), np.array([0.3]), dur, [Constraint(2, 0.3, np.array([1.0, -2.0]), 1)])
    np.testing.assert_allclose(vel.velocity[0], [1.0, -2.0], atol=1e-5)
    # The analytic velocity and acceleration are the time derivatives of the mean (finite differences).
    t, ph, s = time_grid(dur, 0.001)
    full = model.generate(ph, s, dur, via)
    inner = slice(2, -2)
    np.testing.assert_allclose(full.velocity[inner], np.gradient(full.mean, t, axis=0)[inner], atol=2e-3)
    # Acceleration is not constrained at the boundaries (C¹ stitching): compare away from them.
    change = np.flatnonzero(np.diff(ph)) + 1
    away = np.ones(t.size, dtype=bool)
    away[:2] = away[-2:] = False
    for c in change:
        away[c - 2 : c + 2] = False
    np.testing.assert_allclose(full.acceleration[away], np.gradient(full.velocity, t, axis=0)[away], atol=0.05)
    # The model itself is unchanged by generate(constraints=...).
    again = model.generate(np.array([1]), np.array([0.5]), dur)
    assert np.abs(again.mean - [[0.3, 0.2]]).max() > 1e-3


def test_stitched_promp_serialises_exactly() -> None:
    import json

    rng = np.random.default_rng(SEED + 9)
    model, dur, _, _ = _stitched(rng)
    copy = StitchedProMP.from_dict(json.loads(json.dumps(model.to_dict())))
    t, ph, s = time_grid(dur, 0.05)
    a, b = model.generate(ph, s, dur), copy.generate(ph, s, dur)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.covariance, b.covariance)


@pytest.mark.parametrize("continuity", ["c1", "c0", "none"])
def test_stitched_weights_equal_the_dense_null_space_solve(continuity: str) -> None:
    """The block-wise KKT solve of StitchedProMP.fit against the obvious reference: the dense reduced system
    W = N (Nᵀ G N + λ I)⁻¹ Nᵀ b with λ = ridge · mean diag(Nᵀ G N), N = null_space(A)."""
    from scipy import linalg

    from core.alignment import sample_phase
    from core.primitives.stitching import _phase_nodes

    pos, bnd = _phased_demos(np.random.default_rng(SEED + 3))
    dur = duration_statistics([p.shape[0] for p in pos], bnd, 0.01).mean
    model = StitchedProMP(8, continuity=continuity).fit(pos, bnd, dur)
    n_phases, d, b = model.n_phases_, model.n_dims_, 8
    rows = model._continuity_rows()
    null = np.eye(n_phases * d * b) if rows is None else linalg.null_space(rows)
    for m, (p, bb) in enumerate(zip(pos, bnd)):
        gram = np.zeros((n_phases * d * b,) * 2)
        rhs = np.zeros(n_phases * d * b)
        for k in range(n_phases):
            s = _phase_nodes(p.shape[0], np.asarray(bb), k, 0.0, model.max_nodes)
            y = sample_phase(p, bb, k, s)
            (phi,) = gaussian_basis(s, b, model.width)
            for j in range(d):
                sl = slice(k * d * b + j * b, k * d * b + (j + 1) * b)
                gram[sl, sl] += phi.T @ phi
                rhs[sl] += phi.T @ y[:, j]
        reduced = null.T @ gram @ null
        lam = model.ridge * np.mean(np.diag(reduced))
        expected = null @ np.linalg.solve(reduced + lam * np.eye(reduced.shape[0]), null.T @ rhs)
        np.testing.assert_allclose(model.weights_[m], expected, rtol=1e-7, atol=1e-9)
        if rows is not None:
            np.testing.assert_allclose(rows @ model.weights_[m], 0.0, atol=1e-9)
