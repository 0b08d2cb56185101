"""The split-and-merge restart of :func:`core.segmentation.align`
(:func:`core.segmentation.alignment.split_merge_fit`) and its two cheap kernels."""

from __future__ import annotations

import numpy as np
from _synthetic import four_state_observations

from core.hsmm import HSMM
from core.segmentation import alignment
from core.segmentation.alignment import split_merge_fit

SEED = 11


def test_best_split_matches_brute_force() -> None:
    rng = np.random.default_rng(SEED)
    X = np.vstack([rng.normal(0.0, 1.0, (30, 3)), rng.normal([2.0, -1.0, 0.5], 1.0, (25, 3))])
    start, stop, shortest = 4, 51, 5
    seg = X[start:stop] / X[start:stop].std(axis=0)

    def sse(a: np.ndarray) -> float:
        return float(((a - a.mean(axis=0)) ** 2).sum())

    costs = {s: sse(seg[: s - start]) + sse(seg[s - start:]) for s in range(start + shortest, stop - shortest + 1)}
    assert alignment._best_split(X, start, stop, shortest) == min(costs, key=costs.__getitem__)
    assert alignment._best_split(X, 0, 9, 5) is None  # 9 samples cannot hold two pieces of 5


def test_segment_cost_is_the_gaussian_negative_log_likelihood_at_its_own_fit() -> None:
    """count/2 · log det Σ̂ differs from −Σ log N(x; μ̂, Σ̂) by count · k/2 · (1 + log 2π) (the MLE's closed form)."""
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(SEED)
    X = rng.normal(size=(40, 2)) @ np.array([[1.0, 0.3], [0.0, 0.5]])
    mean, cov = X.mean(axis=0), np.cov(X.T, bias=True)
    nll = -multivariate_normal(mean, cov).logpdf(X).sum()
    cost = alignment._gaussian_cost(40.0, X.sum(axis=0), X.T @ X, 0.0)
    assert np.isclose(cost + 40 * (1 + np.log(2 * np.pi)), nll)


def test_needs_three_phases() -> None:
    obs, truth = four_state_observations(SEED, 4)
    options = dict(n_init=1, decimation=1, min_duration=5)
    model = HSMM(2, **options).fit(obs)
    assert split_merge_fit(obs, model, 2, options) is None


def test_undoes_a_split_phase_and_a_merged_pair() -> None:
    """The given model spends two states on the first phase and one on the second and third together (a short
    EM from such a start); the restart merges the first two, cuts the merged pair, and aligns every
    demonstration to within a few samples of its truth with a higher likelihood."""
    obs, truth = four_state_observations(SEED, 6)
    options = dict(n_init=1, decimation=1, min_duration=5)
    wrong = [np.array([b[0] // 2, b[0], b[2]], dtype=np.int64) for b in truth]
    stuck = HSMM(4, **dict(options, max_iter=2)).fit(obs, init_boundaries=wrong)
    assert any(np.max(np.abs(stuck.decode(X).boundaries - b)) > 10 for X, b in zip(obs, truth))
    fit = split_merge_fit(obs, stuck, 4, options)
    assert fit is not None
    assert fit.log_likelihood_ > stuck.log_likelihood_
    for X, b in zip(obs, truth):
        assert np.max(np.abs(fit.decode(X).boundaries - np.asarray(b))) <= 4


def test_keeps_a_fit_that_is_already_right() -> None:
    """From the true boundaries nothing likelier is found without squeezing a phase: no replacement."""
    obs, truth = four_state_observations(SEED, 6)
    options = dict(n_init=1, decimation=1, min_duration=5)
    right = HSMM(4, **options).fit(obs, init_boundaries=[np.asarray(b, dtype=np.int64) for b in truth])
    assert split_merge_fit(obs, right, 4, options) is None


def test_given_paths_are_the_models_own_decoding() -> None:
    """Passing the model's Viterbi paths (what align does, to decode once) gives the same fit as decoding here."""
    obs, truth = four_state_observations(SEED, 5)
    options = dict(n_init=1, decimation=1, min_duration=5)
    wrong = [np.array([b[0] // 2, b[0], b[2]], dtype=np.int64) for b in truth]
    stuck = HSMM(4, **dict(options, max_iter=2)).fit(obs, init_boundaries=wrong)
    a = split_merge_fit(obs, stuck, 4, options)
    b = split_merge_fit(obs, stuck, 4, options, paths=[stuck.decode(X) for X in obs])
    assert a is not None and b is not None and a.log_likelihood_ == b.log_likelihood_


def test_refuses_a_likelier_fit_that_squeezes_more_demonstrations(monkeypatch) -> None:
    obs, truth = four_state_observations(SEED, 6)
    options = dict(n_init=1, decimation=1, min_duration=5)
    wrong = [np.array([b[0] // 2, b[0], b[2]], dtype=np.int64) for b in truth]
    stuck = HSMM(4, **dict(options, max_iter=2)).fit(obs, init_boundaries=wrong)
    calls = []

    given = [stuck.decode(X) for X in obs]

    def squeezed(paths, shortest):  # the given model's paths squeeze none, every other fit's squeeze all
        calls.append(paths)
        return 0 if paths is given else len(paths)

    monkeypatch.setattr(alignment, "_squeezed", squeezed)
    assert split_merge_fit(obs, stuck, 4, options, paths=given) is None
    assert len(calls) == 2 and calls[0] is given


def test_deterministic() -> None:
    obs, truth = four_state_observations(SEED, 5)
    options = dict(n_init=1, decimation=1, min_duration=5)
    wrong = [np.array([b[0] // 2, b[0], b[2]], dtype=np.int64) for b in truth]
    stuck = HSMM(4, **dict(options, max_iter=2)).fit(obs, init_boundaries=wrong)
    a, b = split_merge_fit(obs, stuck, 4, options), split_merge_fit(obs, stuck, 4, options)
    assert a is not None and b is not None
    assert a.log_likelihood_ == b.log_likelihood_
    assert all(np.array_equal(a.decode(X).boundaries, b.decode(X).boundaries) for X in obs)
