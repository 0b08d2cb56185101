"""Bayesian online change-point detection (Adams & MacKay 2007), the boundary-level baseline of Sec 3.4 (ii).

Model.  Observations x_t ∈ R^d arrive one at a time; the data since the last change point are i.i.d. with each
coordinate Gaussian of unknown mean and variance under a normal–inverse-gamma prior NIG(μ₀, κ₀, α₀, β₀)
(coordinates independent given the run).  The hazard is constant, H = 1/λ.  With r_t the run length (samples since
the last change point) before x_t, the recursion over the joint P(r_t, x_{0:t−1}) is

    growth   P(r_{t+1} = r + 1, x_{0:t}) = P(r_t = r, x_{0:t−1}) · π_t(r) · (1 − H)
    change   P(r_{t+1} = 0,     x_{0:t}) = Σ_r P(r_t = r, x_{0:t−1}) · π_t(r) · H

where π_t(r) = p(x_t | the last r samples) is the NIG posterior predictive, a product over coordinates of Student-t
densities with 2α_r degrees of freedom, location μ_r and squared scale β_r (κ_r + 1) / (α_r κ_r), and

    κ_r = κ₀ + r,  μ_r = (κ₀ μ₀ + S₁) / κ_r,  α_r = α₀ + r / 2,
    β_r = β₀ + ½ (S₂ − S₁² / r) + κ₀ r (S₁ / r − μ₀)² / (2 κ_r)

with S₁, S₂ the sum and sum of squares of those r samples.

Implementation.  Run lengths are truncated at R: a run longer than R − 1 is represented by its last R − 1 samples
(the mass that would grow to R is merged into R − 1), so the stored run-length posterior is (T + 1) × R — memory
O(T·R) — and each step is one vectorised update over R run lengths in the log domain; S₁, S₂ for every run length
come from cumulative sums of x and x².  With R > T it is the exact algorithm.  :func:`bocpd_reference` is a slow,
loop-by-loop transcription of the same rule for the tests.

Change points.  The MAP run length r*_t gives the MAP start t − r*_t of the current run; every such start c > 0 is
a candidate, its strength the number of steps for which it remained the MAP start (how long the run it opened
survived).  :func:`bocpd_detector` applies this to each demonstration's velocity (standardised per coordinate) and
reduces the candidates to N − 1 with :func:`benchmarks.baselines.base.reduce_to`; the expected run length λ is
T/N (the mean phase length implied by N, which every method is given).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import gammaln

from benchmarks.baselines.base import Detection, check_inputs, reduce_to
from core.demos import PreparedDemonstration
from core.errors import ConfigurationError

__all__ = ["BOCPDResult", "bocpd", "bocpd_reference", "map_change_points", "bocpd_detector"]


@dataclass(frozen=True, eq=False)
class BOCPDResult:
    """Output of :func:`bocpd`.

    Attributes
    ----------
    log_run_length : ndarray (T + 1, R)
        log P(r_t = r | x_{0:t−1}) for t = 0..T (row t is before seeing x_t; row T after the last sample);
        −inf where impossible.
    map_run_length : ndarray (T + 1,) int
    log_evidence : float
        log p(x_{0:T−1}).
    """

    log_run_length: np.ndarray
    map_run_length: np.ndarray
    log_evidence: float


def _check(x: np.ndarray, hazard: float, max_run: int) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    arr = arr[:, None] if arr.ndim == 1 else arr
    if arr.ndim != 2 or arr.shape[0] < 1:
        raise ConfigurationError(f"BOCPD needs observations of shape (T, d), got {np.shape(x)}")
    if not np.all(np.isfinite(arr)):
        raise ConfigurationError("BOCPD observations must be finite")
    if not 0 < hazard < 1:
        raise ConfigurationError(f"hazard must be in (0, 1), got {hazard}")
    if int(max_run) != max_run or max_run < 2:
        raise ConfigurationError(f"max_run must be an integer ≥ 2, got {max_run}")
    return arr


def _lse(a: np.ndarray) -> float:
    """log Σ exp(a) (a 1-D array with at least one finite entry)."""
    m = float(a.max())
    return m + math.log(float(np.exp(a - m).sum()))


def _run_constants(R: int, prior: tuple[float, ...]) -> tuple[np.ndarray, ...]:
    """κ_r, α_r and log Γ((ν+1)/2) − log Γ(ν/2) for r = 0..R−1 (they depend on r only)."""
    _, kappa0, alpha0, _ = prior
    r = np.arange(R, dtype=float)
    kappa = kappa0 + r
    alpha = alpha0 + r / 2.0
    lg = gammaln(alpha + 0.5) - gammaln(alpha)
    return r[:, None], kappa[:, None], alpha[:, None], lg[:, None]


def _log_student(
    x: np.ndarray,
    k: int,
    s1: np.ndarray,
    s2: np.ndarray,
    prior: tuple[float, ...],
    consts: tuple[np.ndarray, ...],
) -> np.ndarray:
    """Σ_coordinates log Student-t predictive of x (d,) for run lengths 0..k−1 with window sums s1, s2 (k, d)."""
    mu0, kappa0, _, beta0 = prior
    rr, kappa, alpha, lg = (c[:k] for c in consts)
    mu = (kappa0 * mu0 + s1) / kappa
    mean = s1 / np.maximum(rr, 1.0)  # 0 for r = 0 (s1 = 0)
    scatter = np.maximum(s2 - s1 * mean, 0.0)
    beta = beta0 + 0.5 * scatter + kappa0 * rr * (mean - mu0) ** 2 / (2.0 * kappa)
    nu = 2.0 * alpha
    scale2 = beta * (kappa + 1.0) / (alpha * kappa)
    z = (x[None, :] - mu) ** 2 / (nu * scale2)
    logp = lg - 0.5 * np.log(nu * math.pi * scale2) - (nu + 1) / 2 * np.log1p(z)
    return logp.sum(axis=1)


def bocpd(
    x: np.ndarray,
    *,
    hazard: float = 0.01,
    max_run: int = 500,
    mu0: float = 0.0,
    kappa0: float = 1.0,
    alpha0: float = 1.0,
    beta0: float = 1.0,
) -> BOCPDResult:
    """Run-length posterior of BOCPD with NIG-Gaussian observations and constant hazard, truncated at ``max_run``.

    Parameters
    ----------
    x : ndarray (T, d) or (T,)
    hazard : float
        H = 1/λ.
    max_run : int
        R: number of run lengths kept (0..R−1).
    mu0, kappa0, alpha0, beta0 : float
        NIG prior (per coordinate).

    Returns
    -------
    BOCPDResult
    """
    arr = _check(x, hazard, max_run)
    n, d = arr.shape
    R = int(max_run)
    prior = (float(mu0), float(kappa0), float(alpha0), float(beta0))
    c1 = np.vstack([np.zeros(d), np.cumsum(arr, axis=0)])  # c1[t] = Σ_{s<t} x_s
    c2 = np.vstack([np.zeros(d), np.cumsum(arr**2, axis=0)])
    log_h, log_1h = math.log(hazard), math.log1p(-hazard)
    out = np.full((n + 1, R), -np.inf)
    out[0, 0] = 0.0
    evidence = 0.0
    r_all = np.arange(R)
    consts = _run_constants(R, prior)
    for t in range(n):
        k = min(t, R - 1) + 1  # run lengths 0..k-1 are possible
        r = r_all[:k]
        s1 = c1[t] - c1[t - r]  # Σ of the last r samples, for every r at once
        s2 = c2[t] - c2[t - r]
        joint = out[t, :k] + _log_student(arr[t], k, s1, s2, prior, consts)
        new = np.full(R, -np.inf)
        new[0] = _lse(joint) + log_h
        if k < R:
            new[1 : k + 1] = joint + log_1h
        else:  # truncation: mass growing to R is merged into R − 1
            new[1:R] = joint[: R - 1] + log_1h
            new[R - 1] = np.logaddexp(new[R - 1], joint[R - 1] + log_1h)
        z = _lse(new)
        evidence += z
        out[t + 1] = new - z
    return BOCPDResult(out, np.argmax(out, axis=1), float(evidence))


def bocpd_reference(
    x: np.ndarray,
    *,
    hazard: float = 0.01,
    max_run: int = 500,
    mu0: float = 0.0,
    kappa0: float = 1.0,
    alpha0: float = 1.0,
    beta0: float = 1.0,
) -> BOCPDResult:
    """Slow reference: probabilities (not logs), explicit loops, the window of each run length sliced out and its
    NIG posterior computed from the sample mean and scatter.  Same truncation rule as :func:`bocpd`."""
    arr = _check(x, hazard, max_run)
    n, d = arr.shape
    R = int(max_run)
    probs = np.zeros((n + 1, R))
    probs[0, 0] = 1.0
    evidence = 0.0
    for t in range(n):
        new = np.zeros(R)
        for r in range(min(t, R - 1) + 1):
            if probs[t, r] == 0.0:
                continue
            window = arr[t - r : t]
            pred = 1.0
            for j in range(d):
                kappa = kappa0 + r
                alpha = alpha0 + r / 2
                if r > 0:
                    m = window[:, j].mean()
                    scatter = float(((window[:, j] - m) ** 2).sum())
                    mu = (kappa0 * mu0 + r * m) / kappa
                    beta = beta0 + 0.5 * scatter + kappa0 * r * (m - mu0) ** 2 / (2 * kappa)
                else:
                    mu, beta = mu0, beta0
                nu = 2 * alpha
                scale2 = beta * (kappa + 1) / (alpha * kappa)
                dens = math.exp(math.lgamma((nu + 1) / 2) - math.lgamma(nu / 2)) / math.sqrt(
                    nu * math.pi * scale2
                )
                pred *= dens * (1 + (arr[t, j] - mu) ** 2 / (nu * scale2)) ** (-(nu + 1) / 2)
            mass = probs[t, r] * pred
            new[0] += mass * hazard
            new[min(r + 1, R - 1)] += mass * (1 - hazard)
        z = new.sum()
        evidence += math.log(z)
        probs[t + 1] = new / z
    with np.errstate(divide="ignore"):
        logs = np.log(probs)
    return BOCPDResult(logs, np.argmax(probs, axis=1), evidence)


def map_change_points(map_run_length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Candidate change points from the MAP run lengths and their support.

    Row t of the run-length posterior is P(r_t | x_{0:t−1}), so the MAP run in force before x_t started at sample
    c = t − r*_t.  Each start c > 0 is a candidate; its strength is the number of rows for which it was the MAP
    start.

    Returns
    -------
    starts : ndarray (K,) int (sorted)
    support : ndarray (K,) int
    """
    r = np.asarray(map_run_length, dtype=np.int64)
    t = np.arange(r.size)
    starts = t - r
    valid = (r > 0) & (starts > 0)  # r = 0 means "a run starts at t", not yet supported by any sample
    c, counts = np.unique(starts[valid], return_counts=True)
    return c.astype(np.int64), counts.astype(np.int64)


def bocpd_detector(
    prepared: Sequence[PreparedDemonstration],
    n_phases: int,
    *,
    max_run: int | None = None,
    signal: str = "velocity",
) -> Detection:
    """Baseline 3: BOCPD on each demonstration's standardised velocity (or ``signal="position"``).

    Parameters
    ----------
    prepared : sequence of PreparedDemonstration
    n_phases : int
    max_run : int, optional
        R; default min(T + 1, max(2 T / N, 200)) — twice the mean phase length.
    signal : {"velocity", "position"}
    """
    demos = check_inputs(prepared, n_phases)
    if signal not in ("velocity", "position"):
        raise ConfigurationError(f"signal must be 'velocity' or 'position', got {signal!r}")
    bounds, cands = [], []
    for d in demos:
        x = d.velocity if signal == "velocity" else d.positions
        sd = x.std(axis=0)
        x = (x - x.mean(axis=0)) / np.where(sd > 0, sd, 1.0)
        T = d.n_samples
        lam = max(T / n_phases, 2.0)
        R = int(max_run) if max_run is not None else int(min(T + 1, max(2 * T / n_phases, 200)))
        res = bocpd(x, hazard=1.0 / lam, max_run=R)
        c, s = map_change_points(res.map_run_length)
        c = c[c < T]
        s = s[: c.size]
        cands.append(c)
        bounds.append(reduce_to(c, s, n_phases - 1, T))
    return Detection("BOCPD", bounds, cands, [c.copy() for c in cands], {"signal": signal})
