"""The HSMM estimator: EM invariants, parameter recovery, decoding, online phase, BIC, conventions."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import ConfigurationError, DemonstrationError, NotFittedError
from core.hsmm import FAMILIES, HSMM
from core.hsmm.durations import DurationModel
from core.hsmm.reference import sample_left_to_right

SEED = 7


def _problem(n_states: int, n_demos: int, seed: int, scale: float = 1.0, noise: float = 0.6):
    rng = np.random.default_rng(seed)
    means = np.cumsum(rng.normal(0.0, 2.0, size=(n_states, 3)), axis=0) + 3.0 * np.eye(n_states, 3)
    stds = np.full((n_states, 3), noise)
    shape = rng.uniform(15.0, 30.0, size=n_states)
    mean_dur = rng.uniform(30.0, 60.0, size=n_states) * scale
    duration_scale = mean_dur / shape
    obs, bnd = sample_left_to_right(means, stds, shape, duration_scale, n_demos, rng)
    return obs, bnd, means, shape, duration_scale


@pytest.mark.parametrize(
    ("duration", "topology", "emission", "covariance"),
    [
        ("gamma", "left-to-right", "gaussian", "full"),
        ("nonparametric", "left-to-right", "gaussian", "diag"),
        ("gaussian", "ergodic", "gaussian", "full"),
        ("poisson", "left-to-right", "gmm", "diag"),
        ("geometric", "ergodic", "gmm", "full"),
    ],
)
def test_em_log_likelihood_never_decreases(
    duration: str, topology: str, emission: str, covariance: str
) -> None:
    obs, _, _, _, _ = _problem(3, 4, SEED)
    model = HSMM(
        3,
        topology=topology,
        duration=duration,
        emission=emission,
        covariance=covariance,
        max_duration=90,
        n_init=1,
        tol=0.0,
        max_iter=8,
        reg_covar=1e-6,
        random_state=SEED,
    ).fit(obs)
    history = np.array(model.log_likelihood_history_)
    assert history.size == model.n_iter_ == 8
    # exact M-steps: monotone up to rounding (the δI floor perturbs the covariance M-step by O(reg_covar))
    assert np.all(np.diff(history) >= -1e-7 * np.abs(history[1:])), f"seed {SEED}: {np.diff(history)}"
    np.testing.assert_allclose(model.score(obs), history[-1], rtol=1e-12)


@pytest.mark.parametrize("n", [3, 6])
def test_parameter_recovery_gamma_durations(n: int) -> None:
    obs, bnd, means, shape, scale = _problem(n, 12, SEED + n)
    model = HSMM(n, duration="gamma", n_init=2, random_state=SEED).fit(obs)
    assert model.converged_
    np.testing.assert_allclose(model.means_, means, atol=0.15)
    fitted_mean, fitted_std = model.duration_.moments()
    true_durations = np.array([np.diff(np.r_[0, b, X.shape[0]]) for X, b in zip(obs, bnd)])
    # the ML duration mean is the sample mean of the decoded durations: close to the realised one ...
    np.testing.assert_allclose(fitted_mean, true_durations.mean(axis=0), rtol=0.03)
    # ... and to the generating Gamma within four standard errors of a 12-sample mean
    std_err = np.sqrt(shape) * scale / np.sqrt(len(obs))
    assert np.all(np.abs(fitted_mean - shape * scale) <= 4 * std_err), f"seed {SEED + n}"
    np.testing.assert_allclose(fitted_std, np.sqrt(shape) * scale, rtol=0.5)
    for X, b in zip(obs, bnd):
        path = model.decode(X)
        assert np.abs(path.boundaries - b).max() <= 3
        assert np.array_equal(path.segment_states, np.arange(n))
        assert path.durations.sum() == X.shape[0]


@pytest.mark.parametrize("family", FAMILIES)
def test_duration_m_step_recovers_its_own_family(family: str) -> None:
    # expected counts equal to a family member's pmf give back that member (exact ML on the truncated support)
    truth = DurationModel.from_moments(family, np.array([12.0, 25.0]), np.array([3.0, 6.0]), 60)
    counts = 40.0 * np.exp(truth.log_pmf())
    start = DurationModel.from_moments(family, np.array([20.0, 15.0]), np.array([8.0, 4.0]), 60)
    fitted = start.m_step(counts)
    np.testing.assert_allclose(np.exp(fitted.log_pmf()), np.exp(truth.log_pmf()), atol=1e-8)


def test_gamma_m_step_matches_moments_of_the_counts() -> None:
    # moment matching: the fitted truncated pmf reproduces E[log d] and E[d] of the weighted counts
    rng = np.random.default_rng(SEED)
    eta = rng.gamma(2.0, 1.0, size=(1, 50)) * np.exp(-0.5 * ((np.arange(1, 51) - 20) / 6.0) ** 2)
    fitted = DurationModel.from_moments("gamma", np.array([10.0]), np.array([3.0]), 50).m_step(eta)
    d = np.arange(1, 51)
    p = np.exp(fitted.log_pmf()[0])
    w = eta[0] / eta[0].sum()
    np.testing.assert_allclose([p @ np.log(d), p @ d], [w @ np.log(d), w @ d], rtol=1e-9)


def test_decode_left_to_right_gives_exactly_n_ordered_segments_even_on_noise() -> None:
    obs, _, _, _, _ = _problem(4, 3, SEED + 2)
    model = HSMM(4, n_init=1, random_state=SEED).fit(obs)
    noise = np.random.default_rng(SEED).normal(size=(150, 3)) * 5.0
    path = model.decode(noise)
    assert path.boundaries.shape == (3,)
    assert np.array_equal(path.segment_states, np.arange(4))
    assert np.all(np.diff(path.states) >= 0) and path.states[0] == 0 and path.states[-1] == 3


def test_predict_proba_rows_are_distributions_and_agree_with_viterbi() -> None:
    obs, _, _, _, _ = _problem(3, 4, SEED + 3)
    model = HSMM(3, n_init=1, random_state=SEED).fit(obs)
    post = model.predict_proba(obs[0])
    assert post.shape == (obs[0].shape[0], 3)
    np.testing.assert_allclose(post.sum(axis=1), 1.0, atol=1e-9)
    assert np.mean(post.argmax(axis=1) == model.decode(obs[0]).states) > 0.97


def test_online_phase_on_a_partial_demonstration() -> None:
    obs, bnd, _, _, _ = _problem(4, 8, SEED + 4)
    model = HSMM(4, n_init=1, random_state=SEED).fit(obs)
    X, b = obs[0], bnd[0]
    cut = int(b[1] + 0.5 * (b[2] - b[1]))  # halfway through phase 3 (index 2)
    est = model.online_phase(X[:cut])
    phase, elapsed = est  # the contract's tuple form
    assert (phase, elapsed) == (est.phase, est.elapsed)
    assert est.phase == 2
    assert abs(est.elapsed - (cut - b[1])) <= 3
    np.testing.assert_allclose(est.phase_probabilities.sum(), 1.0)
    np.testing.assert_allclose(est.posterior.sum(), 1.0, atol=1e-9)
    # a partial decode may stop in any phase
    assert model.decode(X[:cut], partial=True).segment_states[-1] == 2


def test_decimation_for_long_phases_maps_boundaries_back() -> None:
    obs, bnd, _, _, _ = _problem(3, 4, SEED + 5, scale=12.0, noise=0.4)  # phases of ~360-720 samples
    model = HSMM(3, n_init=1, random_state=SEED, duration_budget=128).fit(obs)
    assert model.decimation_ > 1
    assert model.max_duration_ <= 128
    for X, b in zip(obs, bnd):
        path = model.decode(X)
        assert path.states.shape == (X.shape[0],)
        assert np.abs(path.boundaries - b).max() <= 2 * model.decimation_
    assert model.predict_proba(obs[0]).shape == (obs[0].shape[0], 3)
    durations = model.describe_durations(dt=0.01)
    assert durations[0]["step_samples"] == model.decimation_
    assert durations[0]["mean_samples"] == pytest.approx(np.diff(np.r_[0, bnd[0]])[0], rel=0.3)


def test_automatic_max_duration_covers_the_durations() -> None:
    obs, bnd, _, _, _ = _problem(3, 5, SEED + 6)
    model = HSMM(3, n_init=1, random_state=SEED).fit(obs)
    longest = max(np.diff(np.r_[0, b, X.shape[0]]).max() for X, b in zip(obs, bnd))
    assert model.max_duration_ >= longest
    assert np.exp(model.log_duration_[:, -10:]).sum() < 1e-4  # negligible mass at the truncation


def test_bic_counts_only_allowed_parameters() -> None:
    obs, _, _, _, _ = _problem(4, 3, SEED + 7)
    lr = HSMM(4, duration="gamma", covariance="full", n_init=1, max_iter=3).fit(obs)
    k = 3
    per_state = k + k * (k + 1) // 2 + 2  # mean, full covariance, two gamma parameters
    assert lr.n_parameters() == 4 * per_state
    erg = HSMM(4, topology="ergodic", duration="gamma", n_init=1, max_iter=3, max_duration=100).fit(obs)
    assert erg.n_parameters() == 4 * per_state + 3 + 4 * 2  # start (N − 1) + rows of N − 1 allowed entries
    n_obs = sum(X.shape[0] for X in obs)
    assert lr.bic(obs) == pytest.approx(-2 * lr.score(obs) + lr.n_parameters() * np.log(n_obs))
    gmm = HSMM(4, emission="gmm", n_mix=2, covariance="diag", duration="nonparametric", n_init=1, max_iter=2)
    gmm.fit(obs)
    assert gmm.n_parameters() == 4 * (2 * (k + k) + 1 + gmm.max_duration_ - 1)


def test_restarts_keep_the_best_and_are_seeded() -> None:
    obs, _, _, _, _ = _problem(3, 3, SEED + 8)
    a = HSMM(3, n_init=3, random_state=11, max_iter=5).fit(obs)
    b = HSMM(3, n_init=3, random_state=11, max_iter=5).fit(obs)
    assert a.log_likelihood_ == max(a.restart_log_likelihoods_)
    assert a.restart_log_likelihoods_ == b.restart_log_likelihoods_


def test_fit_does_not_mutate_inputs_and_calls_back() -> None:
    obs, bnd, _, _, _ = _problem(3, 3, SEED + 9)
    copies = [X.copy() for X in obs]
    init = [b.copy() for b in bnd]
    calls: list[tuple[str, dict]] = []
    HSMM(3, n_init=1, max_iter=4).fit(
        obs, init_boundaries=init, callback=lambda s, **kw: calls.append((s, kw))
    )
    assert all(np.array_equal(X, C) for X, C in zip(obs, copies))
    assert all(np.array_equal(b, c) for b, c in zip(init, bnd))
    assert calls[0][0] == "init" and calls[1][0] == "em" and calls[1][1]["iteration"] == 1
    assert "log_likelihood" in calls[-1][1]


def test_sample_follows_the_model() -> None:
    obs, _, _, _, _ = _problem(3, 6, SEED + 10)
    model = HSMM(3, n_init=1, random_state=SEED).fit(obs)
    X, states = model.sample(random_state=3)
    assert X.shape == (states.shape[0], 3)
    assert np.all(np.diff(states) >= 0) and set(states) == {0, 1, 2}
    for i in range(3):
        np.testing.assert_allclose(X[states == i].mean(axis=0), model.means_[i], atol=0.5)
    X2, _ = model.sample(random_state=3)
    np.testing.assert_array_equal(X, X2)


def test_errors_say_what_to_change() -> None:
    with pytest.raises(NotFittedError, match="fit"):
        HSMM(3).decode(np.zeros((10, 2)))
    with pytest.raises(ConfigurationError, match="topology"):
        HSMM(3, topology="circular").fit([np.zeros((10, 2))])
    with pytest.raises(ConfigurationError, match="duration"):
        HSMM(3, duration="weibull").fit([np.zeros((10, 2))])
    with pytest.raises(DemonstrationError, match="fewer phases"):
        HSMM(5).fit([np.random.default_rng(0).normal(size=(4, 2))])
    with pytest.raises(DemonstrationError, match="NaN"):
        HSMM(2).fit([np.full((10, 2), np.nan)])
    with pytest.raises(ConfigurationError, match="max_duration"):
        HSMM(2, max_duration=5).fit([np.random.default_rng(0).normal(size=(40, 2))])
    with pytest.raises(ConfigurationError, match="init_boundaries"):
        HSMM(3).fit([np.zeros((10, 2))], init_boundaries=[np.array([3])])
    obs, _, _, _, _ = _problem(2, 2, SEED)
    model = HSMM(2, n_init=1, max_iter=2).fit(obs)
    with pytest.raises(DemonstrationError, match="features"):
        model.decode(np.zeros((50, 5)))


def test_sklearn_conventions() -> None:
    from sklearn.base import clone

    model = HSMM(4, duration="poisson", n_init=2)
    assert model.get_params()["duration"] == "poisson"
    assert not hasattr(model, "emission_")
    obs, _, _, _, _ = _problem(4, 2, SEED)
    assert model.fit(obs, init_boundaries=None) is model
    cloned = clone(model)
    assert not hasattr(cloned, "emission_") and cloned.n_init == 2


def test_min_duration_forbids_short_phases() -> None:
    obs, _, _, _, _ = _problem(3, 3, SEED + 11)
    nonparametric = HSMM(3, duration="nonparametric", min_duration=25, n_init=1, max_iter=5).fit(obs)
    assert nonparametric.n_parameters() == 3 * (3 + 6 + nonparametric.max_duration_ - 25)
    model = HSMM(3, duration="gamma", min_duration=25, n_init=1, max_iter=5).fit(obs)
    assert np.all(np.exp(model.log_duration_[:, :24]) == 0.0)
    path = model.decode(np.random.default_rng(SEED).normal(size=(120, 3)) * 3.0)
    assert path.durations.min() >= 25
    with pytest.raises(ConfigurationError, match="min_duration"):
        HSMM(3, min_duration=50, n_init=1).fit([X[:120] for X in obs])
