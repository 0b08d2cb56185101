"""Slow, obvious HSMM references used to test the kernels (never used by the estimator).

- :func:`enumerate_segmentations` lists every segmentation of T samples into (state, duration) segments that
  the parameters allow, and :func:`brute_force` scores each one with the joint density of Eq (11), giving the
  exact likelihood (Eq 12 for one sequence), the MAP path, the state posteriors γ (Eq 15) and the expected
  duration counts (Eq 16 summed over t) by explicit summation.  Exponential in T: use T ≤ 12 and N ≤ 3.
- :func:`forward_reference` is Eq (13) written literally, with products of emission probabilities recomputed
  for every (t, i, d, j) — O(N²·T·D_max²) but with no cumulative-sum or pruning tricks.
- :func:`sample_left_to_right` draws demonstrations from a known left-to-right HSMM (Gamma dwell, Gaussian
  emissions) for parameter-recovery tests.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

__all__ = [
    "enumerate_segmentations",
    "brute_force",
    "BruteForceResult",
    "forward_reference",
    "sample_left_to_right",
]


def enumerate_segmentations(
    n_samples: int, log_start: np.ndarray, log_trans: np.ndarray, max_duration: int
) -> Iterator[list[tuple[int, int]]]:
    """Yield every list of (state, duration) segments covering ``n_samples`` that the topology allows."""
    n = log_start.shape[0]

    def rec(remaining: int, prev: int) -> Iterator[list[tuple[int, int]]]:
        for state in range(n):
            allowed = log_start[state] if prev < 0 else log_trans[prev, state]
            if allowed == -np.inf:
                continue
            for d in range(1, min(max_duration, remaining) + 1):
                if d == remaining:
                    yield [(state, d)]
                else:
                    for tail in rec(remaining - d, state):
                        yield [(state, d), *tail]

    yield from rec(n_samples, -1)


@dataclass(frozen=True)
class BruteForceResult:
    """Exact quantities by enumeration: log-likelihood, MAP path and its score, γ (T, N), η (N, D)."""

    log_likelihood: float
    best_log_prob: float
    best_path: list[tuple[int, int]]
    gamma: np.ndarray
    eta: np.ndarray
    n_paths: int


def brute_force(
    log_start: np.ndarray,
    log_trans: np.ndarray,
    log_dur: np.ndarray,
    log_end: np.ndarray,
    log_emission: np.ndarray,
    log_dur_last: np.ndarray | None = None,
) -> BruteForceResult:
    """Score every segmentation with Eq (11) and sum/maximise explicitly.

    ``log_dur_last`` (N, D), if given, scores the duration of the last segment instead of ``log_dur`` (a log
    survival function for a right-censored, partial sequence).

    Parameters
    ----------
    log_start : (N,)
    log_trans : (N, N)
    log_dur : (N, D)
    log_end : (N,)
    log_emission : (T, N)
        log b_i(o_t).
    """
    n_t, n = log_emission.shape
    d_max = log_dur.shape[1]
    scores = []
    paths = []
    for path in enumerate_segmentations(n_t, log_start, log_trans, d_max):
        score = 0.0
        t = 0
        prev = -1
        for r, (state, d) in enumerate(path):
            last = log_dur_last is not None and r == len(path) - 1
            score += log_start[state] if prev < 0 else log_trans[prev, state]  # Eq (11)
            score += (log_dur_last if last else log_dur)[state, d - 1]  # type: ignore[index]
            score += float(np.sum(log_emission[t : t + d, state]))
            t += d
            prev = state
        score += log_end[prev]
        scores.append(score)
        paths.append(path)
    arr = np.array(scores)
    log_lik = float(logsumexp(arr)) if arr.size else -np.inf
    gamma = np.zeros((n_t, n))
    eta = np.zeros((n, d_max))
    if np.isfinite(log_lik):
        weights = np.exp(arr - log_lik)
        for wgt, path in zip(weights, paths):
            t = 0
            for state, d in path:
                gamma[t : t + d, state] += wgt
                eta[state, d - 1] += wgt
                t += d
    best = int(np.argmax(arr)) if arr.size else -1
    return BruteForceResult(
        log_likelihood=log_lik,
        best_log_prob=float(arr[best]) if best >= 0 else -np.inf,
        best_path=paths[best] if best >= 0 else [],
        gamma=gamma,
        eta=eta,
        n_paths=len(paths),
    )


def forward_reference(
    log_start: np.ndarray,
    log_trans: np.ndarray,
    log_dur: np.ndarray,
    log_end: np.ndarray,
    log_emission: np.ndarray,
) -> tuple[np.ndarray, float]:
    """Eq (13) literally: alpha (T + 1, N) with alpha_0 = π, and the log-likelihood."""
    n_t, n = log_emission.shape
    d_max = log_dur.shape[1]
    alpha = np.full((n_t + 1, n), -np.inf)
    for t in range(1, n_t + 1):
        for i in range(n):
            terms = []
            for d in range(1, min(d_max, t) + 1):
                seg = float(np.sum(log_emission[t - d : t, i]))  # Π_r b_i(o_{t-r})
                if t - d == 0:
                    terms.append(log_start[i] + log_dur[i, d - 1] + seg)
                else:
                    for j in range(n):
                        terms.append(alpha[t - d, j] + log_trans[j, i] + log_dur[i, d - 1] + seg)  # Eq (13)
            alpha[t, i] = logsumexp(terms) if terms else -np.inf
    return alpha, float(logsumexp(alpha[n_t] + log_end))


def sample_left_to_right(
    means: np.ndarray,
    stds: np.ndarray,
    duration_shape: np.ndarray,
    duration_scale: np.ndarray,
    n_demos: int,
    rng: np.random.Generator,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Synthetic demonstrations from a known left-to-right HSMM with continuous Gamma durations (rounded, ≥
    1).

    Parameters
    ----------
    means : (N, k) phase means; stds : (N, k) per-feature noise;
    duration_shape, duration_scale : (N,) Gamma parameters of the dwell in samples.

    Returns
    -------
    observations : list of (T_m, k) arrays; boundaries : list of (N − 1,) int arrays (first sample of phases
    2..N)
    """
    n, k = means.shape
    observations, boundaries = [], []
    for _ in range(n_demos):
        durations = np.maximum(1, np.round(rng.gamma(duration_shape, duration_scale))).astype(int)
        parts = [means[i] + stds[i] * rng.standard_normal((durations[i], k)) for i in range(n)]
        observations.append(np.concatenate(parts, axis=0))
        boundaries.append(np.cumsum(durations)[:-1])
    return observations, boundaries
