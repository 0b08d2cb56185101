"""The HSMM kernels (Eq 13–16, Viterbi) against brute-force enumeration, a literal Eq (13) and hmmlearn."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from core.hsmm import kernels
from core.hsmm.durations import FAMILIES, DurationModel
from core.hsmm.reference import brute_force, enumerate_segmentations, forward_reference

SEED = 20261213


def _structure(topology: str, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if topology == "left-to-right":
        log_start = np.full(n, -np.inf)
        log_start[0] = 0.0
        log_trans = np.full((n, n), -np.inf)
        for i in range(n - 1):
            log_trans[i, i + 1] = 0.0
        log_end = np.full(n, -np.inf)
        log_end[-1] = 0.0
        return log_start, log_trans, log_end
    log_start = np.log(rng.dirichlet(np.ones(n)))
    log_trans = np.full((n, n), -np.inf)
    for i in range(n):
        others = [j for j in range(n) if j != i]
        log_trans[i, others] = np.log(rng.dirichlet(np.ones(n - 1)))
    return log_start, log_trans, np.zeros(n)


def _durations(family: str, n: int, d_max: int, rng: np.random.Generator) -> np.ndarray:
    means = rng.uniform(1.5, d_max - 1.0, size=n)
    stds = rng.uniform(0.8, 2.5, size=n)
    return DurationModel.from_moments(family, means, stds, d_max).log_pmf()


def _survival(log_dur: np.ndarray) -> np.ndarray:
    return np.minimum(np.logaddexp.accumulate(log_dur[:, ::-1], axis=1)[:, ::-1], 0.0)


def _run_all(log_start, log_trans, log_dur, log_dur_last, log_end, log_emission):  # type: ignore[no-untyped-def]
    cum = kernels.cumulative_log_emissions(log_emission)
    alpha, v, ll_f = kernels.forward(log_start, log_trans, log_dur, log_dur_last, log_end, cum)
    beta, bstar, ll_b = kernels.backward(log_start, log_trans, log_dur, log_dur_last, log_end, cum)
    gamma, eta, xi, start = kernels.posteriors(
        log_trans, log_dur, log_dur_last, cum, alpha, v, beta, bstar, ll_f
    )
    best, seg_states, seg_ends = kernels.viterbi(log_start, log_trans, log_dur, log_dur_last, log_end, cum)
    return ll_f, ll_b, gamma, eta, xi, start, best, seg_states, seg_ends, alpha


def _path(seg_states: np.ndarray, seg_ends: np.ndarray) -> list[tuple[int, int]]:
    return [(int(s), int(d)) for s, d in zip(seg_states, np.diff(np.concatenate([[0], seg_ends])))]


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("topology", ["left-to-right", "ergodic"])
@pytest.mark.parametrize("partial", [False, True])
def test_kernels_match_brute_force_enumeration(family: str, topology: str, partial: bool) -> None:
    rng = np.random.default_rng([SEED, FAMILIES.index(family), topology == "ergodic", partial])
    n, d_max = 3, 6
    n_t = 12 if topology == "left-to-right" else 8
    log_start, log_trans, log_end = _structure(topology, n, rng)
    if partial:
        log_end = np.zeros(n)
    log_dur = _durations(family, n, d_max, rng)
    log_dur_last = _survival(log_dur) if partial else log_dur
    log_emission = rng.normal(-1.0, 1.5, size=(n_t, n))
    ref = brute_force(log_start, log_trans, log_dur, log_end, log_emission, log_dur_last=log_dur_last)
    assert ref.n_paths > 10
    ll_f, ll_b, gamma, eta, xi, start, best, seg_states, seg_ends, _ = _run_all(
        log_start, log_trans, log_dur, log_dur_last, log_end, log_emission
    )
    np.testing.assert_allclose(ll_f, ref.log_likelihood, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ll_b, ref.log_likelihood, rtol=0, atol=1e-10)
    np.testing.assert_allclose(gamma, ref.gamma, atol=1e-10)
    np.testing.assert_allclose(eta, ref.eta, atol=1e-10)
    np.testing.assert_allclose(gamma.sum(axis=1), 1.0, atol=1e-10)
    # every segment but the first is entered by exactly one transition
    np.testing.assert_allclose(xi.sum() + start.sum(), eta.sum(), atol=1e-10)
    np.testing.assert_allclose(start.sum(), 1.0, atol=1e-12)
    assert _path(seg_states, seg_ends) == ref.best_path
    np.testing.assert_allclose(best, ref.best_log_prob, atol=1e-10)


def test_enumeration_counts_compositions() -> None:
    # left-to-right with N = 3 and no duration limit: C(T - 1, 2) compositions of T into 3 parts
    log_start = np.array([0.0, -np.inf, -np.inf])
    log_trans = np.full((3, 3), -np.inf)
    log_trans[0, 1] = log_trans[1, 2] = 0.0
    paths = [p for p in enumerate_segmentations(10, log_start, log_trans, 10) if p[-1][0] == 2]
    assert len(paths) == 36


def test_forward_matches_literal_equation_13_on_longer_sequences() -> None:
    rng = np.random.default_rng(SEED + 1)
    n, d_max, n_t = 3, 15, 40
    log_start, log_trans, log_end = _structure("ergodic", n, rng)
    log_dur = _durations("gamma", n, d_max, rng)
    log_emission = rng.normal(-2.0, 3.0, size=(n_t, n))
    alpha_ref, ll_ref = forward_reference(log_start, log_trans, log_dur, log_end, log_emission)
    cum = kernels.cumulative_log_emissions(log_emission)
    alpha, _, ll = kernels.forward(log_start, log_trans, log_dur, log_dur, log_end, cum)
    np.testing.assert_allclose(alpha.T[1:], alpha_ref[1:], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(ll, ll_ref, rtol=1e-13)


def test_pruning_is_exact_for_widely_separated_terms() -> None:
    # emissions spanning hundreds of nats exercise the pruned log-sum-exp; compare with the literal recursion
    rng = np.random.default_rng(SEED + 2)
    n, d_max, n_t = 3, 10, 30
    log_start, log_trans, log_end = _structure("ergodic", n, rng)
    log_dur = _durations("nonparametric", n, d_max, rng)
    log_emission = rng.normal(0.0, 40.0, size=(n_t, n))
    _, ll_ref = forward_reference(log_start, log_trans, log_dur, log_end, log_emission)
    cum = kernels.cumulative_log_emissions(log_emission)
    _, _, ll = kernels.forward(log_start, log_trans, log_dur, log_dur, log_end, cum)
    _, _, ll_b = kernels.backward(log_start, log_trans, log_dur, log_dur, log_end, cum)
    np.testing.assert_allclose([ll, ll_b], [ll_ref, ll_ref], rtol=1e-13)


def test_infeasible_sequence_has_minus_infinite_likelihood() -> None:
    # left-to-right, N = 3, D_max = 2 cannot cover 7 samples
    rng = np.random.default_rng(SEED + 3)
    log_start, log_trans, log_end = _structure("left-to-right", 3, rng)
    log_dur = np.log(np.full((3, 2), 0.5))
    cum = kernels.cumulative_log_emissions(rng.normal(size=(7, 3)))
    _, _, ll = kernels.forward(log_start, log_trans, log_dur, log_dur, log_end, cum)
    best, states, _ = kernels.viterbi(log_start, log_trans, log_dur, log_dur, log_end, cum)
    assert ll == -np.inf and best == -np.inf and states.size == 0


def test_geometric_durations_reproduce_hmmlearn_left_to_right_hmm() -> None:
    """With geometric dwell (1 − p) p^(d−1) and D_max ≫ T the HSMM likelihood is the HMM's.

    hmmlearn's left-to-right HMM has self-transition p_i, moves i → i + 1 with 1 − p_i, the last state
    absorbs,
    and a sequence may stop in any state: that is the HSMM with a right-censored last segment (survival
    p^(d−1),
    1 for the absorbing state).
    """
    hmm = pytest.importorskip("hmmlearn.hmm")
    rng = np.random.default_rng(SEED + 4)
    n, k, n_t, d_max = 3, 2, 60, 400
    p = np.array([0.8, 0.9, 0.85])
    means = rng.normal(0.0, 1.0, size=(n, k))
    covars = rng.uniform(0.5, 1.5, size=(n, k))
    X = rng.normal(0.0, 1.2, size=(n_t, k))

    model = hmm.GaussianHMM(n_components=n, covariance_type="diag", init_params="", params="")
    model.startprob_ = np.array([1.0, 0.0, 0.0])
    trans = np.zeros((n, n))
    for i in range(n - 1):
        trans[i, i], trans[i, i + 1] = p[i], 1.0 - p[i]
    trans[-1, -1] = 1.0
    model.transmat_ = trans
    model.means_ = means
    model.covars_ = covars
    ll_hmm = model.score(X)

    d = np.arange(1, d_max + 1)
    log_dur = np.log(1.0 - p)[:, None] + (d - 1)[None, :] * np.log(p)[:, None]
    log_surv = (d - 1)[None, :] * np.log(p)[:, None]
    log_surv[-1] = 0.0  # the absorbing state never leaves
    log_start, log_trans, _ = _structure("left-to-right", n, rng)
    log_emission = np.column_stack(
        [multivariate_normal(means[i], np.diag(covars[i])).logpdf(X) for i in range(n)]
    )
    cum = kernels.cumulative_log_emissions(log_emission)
    _, _, ll = kernels.forward(log_start, log_trans, log_dur, log_surv, np.zeros(n), cum)
    np.testing.assert_allclose(ll, ll_hmm, rtol=1e-10)
    # and the posteriors agree with hmmlearn's
    alpha, v, _ = kernels.forward(log_start, log_trans, log_dur, log_surv, np.zeros(n), cum)
    beta, bstar, _ = kernels.backward(log_start, log_trans, log_dur, log_surv, np.zeros(n), cum)
    gamma = kernels.posteriors(log_trans, log_dur, log_surv, cum, alpha, v, beta, bstar, ll)[0]
    np.testing.assert_allclose(gamma, model.predict_proba(X), atol=1e-8)


def test_polynomial_exponential_is_accurate_to_double_precision() -> None:
    y = np.concatenate([np.linspace(-kernels.PRUNE, 0.0, 20001), [-1e-300, -np.inf]])
    got = np.array([kernels._exp_clamped(v) for v in y])
    want = np.exp(np.maximum(y, -kernels.PRUNE))
    np.testing.assert_allclose(got, want, rtol=3e-14, atol=0)  # 64 squarings amplify rounding 64x


def test_transition_step_matches_the_exact_log_sum_exp() -> None:
    rng = np.random.default_rng(SEED + 5)
    n = 4
    log_trans = np.log(rng.dirichlet(np.ones(n), size=n))
    log_trans[0, 1] = -np.inf
    x = np.array([0.0, -700.0, -3.0, -np.inf])  # includes a row that needs the exact fallback
    for incoming in (True, False):
        out = np.empty(n)
        kernels._mix(x, np.exp(log_trans), log_trans, incoming, np.empty(n), out)
        lt = log_trans.T if incoming else log_trans
        want = [np.logaddexp.reduce(x + lt[i]) for i in range(n)]
        np.testing.assert_allclose(out, want, rtol=1e-14)


def _numpy_forward_backward_viterbi(log_start, log_trans, log_dur, log_end, log_emission):  # type: ignore[no-untyped-def]
    """Eq (13), Eq (14) and the max-product recursion with plain numpy/scipy, no pruning or skipping."""
    from scipy.special import logsumexp

    n_t, n = log_emission.shape
    d_max = log_dur.shape[1]
    cum = np.vstack([np.zeros(n), np.cumsum(log_emission, axis=0)])  # (T + 1, N)
    alpha = np.full((n_t + 1, n), -np.inf)
    delta = np.full((n_t + 1, n), -np.inf)
    u = np.full((n_t + 1, n), -np.inf)
    w = np.full((n_t + 1, n), -np.inf)
    u[0] = w[0] = log_start
    for t in range(1, n_t + 1):
        d = np.arange(1, min(d_max, t) + 1)
        for i in range(n):
            terms = u[t - d, i] + log_dur[i, d - 1] + cum[t, i] - cum[t - d, i]
            alpha[t, i] = logsumexp(terms)
            delta[t, i] = np.max(w[t - d, i] + log_dur[i, d - 1] + cum[t, i] - cum[t - d, i])
        if t < n_t:
            u[t] = logsumexp(alpha[t][:, None] + log_trans, axis=0)
            w[t] = np.max(delta[t][:, None] + log_trans, axis=0)
    beta = np.full((n_t + 1, n), -np.inf)
    beta[n_t] = log_end
    bstar0 = None
    for t in range(n_t - 1, -1, -1):
        d = np.arange(1, min(d_max, n_t - t) + 1)
        bstar = np.array(
            [logsumexp(log_dur[j, d - 1] + cum[t + d, j] - cum[t, j] + beta[t + d, j]) for j in range(n)]
        )
        if t > 0:
            beta[t] = logsumexp(log_trans + bstar[None, :], axis=1)
        else:
            bstar0 = bstar
    return (
        alpha,
        beta,
        logsumexp(alpha[n_t] + log_end),
        logsumexp(log_start + bstar0),
        np.max(delta[n_t] + log_end),
    )


@pytest.mark.parametrize("topology", ["left-to-right", "ergodic"])
def test_kernels_on_long_windows_match_a_plain_numpy_recursion(topology: str) -> None:
    # D_max = 70 > 4 blocks of 16 and T ≫ D_max exercise the bounded block skipping of every kernel
    rng = np.random.default_rng([SEED + 6, topology == "ergodic"])
    n, d_max, n_t = 3, 70, 260
    log_start, log_trans, log_end = _structure(topology, n, rng)
    log_dur = _durations("gamma", n, d_max, rng)
    if topology == "left-to-right":  # three phases must cover the sequence: 3 x 70 >= 200
        n_t = 200
        log_dur = DurationModel.from_moments("gamma", np.full(n, 62.0), np.full(n, 15.0), d_max).log_pmf()
    states = np.repeat(rng.integers(0, n, size=n_t // 20 + 1), 20)[:n_t]
    log_emission = (
        -0.5 * (rng.normal(size=(n_t, n)) * 2.0 + 6.0 * (np.arange(n)[None, :] != states[:, None])) ** 2
    )
    alpha_ref, beta_ref, ll_ref, ll_b_ref, best_ref = _numpy_forward_backward_viterbi(
        log_start, log_trans, log_dur, log_end, log_emission
    )
    cum = kernels.cumulative_log_emissions(log_emission)
    alpha, _, ll = kernels.forward(log_start, log_trans, log_dur, log_dur, log_end, cum)
    beta, _, ll_b = kernels.backward(log_start, log_trans, log_dur, log_dur, log_end, cum)
    best, _, _ = kernels.viterbi(log_start, log_trans, log_dur, log_dur, log_end, cum)
    finite = np.isfinite(alpha_ref[1:])
    np.testing.assert_array_equal(np.isfinite(alpha.T[1:]), finite)
    np.testing.assert_allclose(alpha.T[1:][finite], alpha_ref[1:][finite], rtol=1e-12, atol=1e-8)
    fb = np.isfinite(beta_ref[1:])
    np.testing.assert_allclose(beta.T[1:][fb], beta_ref[1:][fb], rtol=1e-12, atol=1e-8)
    np.testing.assert_allclose([ll, ll_b], [ll_ref, ll_ref], rtol=1e-12)
    np.testing.assert_allclose(ll_b_ref, ll_ref, rtol=1e-12)
    np.testing.assert_allclose(best, best_ref, rtol=1e-13)
    assert np.isfinite(ll) and finite.sum() > n_t  # a feasible problem, not a trivially −inf one
