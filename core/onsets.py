"""Onset refinement of dwell ↔ move boundaries (an optional step after the Viterbi decoding; not in the paper).

A Gaussian emission per phase places a dwell → move boundary where the speed has grown enough to be unlikely under
the dwell, which is *after* the motion began; a move → dwell boundary lands before it ends.  The error is the time
the movement spends at low speed, 0.1–0.4 s for human-like motions on the benchmark suites — as large as the
scoring tolerance δ.  This step moves each such boundary to the onset (or end) of the movement.

Model.  Near its start a movement that leaves rest smoothly (continuous velocity, as any physical motion) has

    x(t) = c                                  before the onset τ,
    x(t) = c + a₂ u² + a₃ u³ + a₄ u⁴          after it, u = t − τ,

the leading terms of its Taylor expansion at τ (a minimum-jerk move, x ∝ 10s³ − 15s⁴ + 6s⁵, has a₂ = 0; a₂
absorbs a sharper start).  For every candidate τ in a window around the decoded boundary the model is fitted by
least squares (c, a₂, a₃, a₄ per coordinate; one batched pseudo-inverse) and the τ with the smallest residual is
kept (windows of more than 512 candidates are searched on a grid of 256 and then around its best point, which
bounds time and memory on long, high-rate recordings).  A move → dwell boundary is the same with time reversed
(u = τ − t, the moving side before τ).  ``degree=3`` drops the quartic term; on a noise-free minimum-jerk move it
then lands 2–5 % of the move's duration inside the move (tests/test_onsets.py), with the quartic term within 1 %.

Which boundaries.  Only boundaries between a quasi-stationary phase and a moving one: the median speed of one
adjacent phase (as decoded) is at least ``ratio`` times the other's.  Boundaries between two moving phases (a
change of direction) are left as decoded.

Window.  The polynomial describes only the beginning of a move: for a minimum-jerk profile the neglected s⁵ term
stays below 6 % of the s³ term while s < 0.3, so the window reaches ``fraction`` = 0.3 of the moving phase's
decoded length on each side of the decoded boundary, and at most half of the stationary phase (so it never
reaches the phase beyond).  Evidence, honestly labelled: the fraction follows from that argument, but 0.2 and 0.5
were also tried on the benchmark suites (cubic model, equal weights, N given; F1@δ UAV / AV / Manip from 0.33 /
0.80 / 0.48 without refinement: 0.52 / 0.90 / 0.95 with 0.2, 0.46 / 0.86 / 0.78 with 0.3, 0.48 / 0.88 / 0.81
with 0.5); the default keeps 0.3 with the quartic term (0.53 / 0.85 / 0.98).  Against the ICSC-HMM hand labels
(real robot demonstrations, mostly without dwells) it changes wiping and peeling by nothing and lowers grating
from 0.50 to 0.33 with equal weights (4 of 24 boundaries moved), and changes none of the three with the learned
weights of the benchmark report.  It is therefore off by default in :func:`core.segmentation.segment`
(``refine_onsets=True`` turns it on) and reported as its own row in the benchmark report.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from core.errors import ConfigurationError

__all__ = ["onset_residuals", "refine_onsets"]


_MAX_FULL_SEARCH = 512  # candidate onsets searched one by one; longer windows go coarse to fine
_CHUNK_ELEMENTS = 1 << 21  # design-matrix entries per batched solve (16 MiB of float64)


def onset_residuals(
    x: np.ndarray, *, moving_after: bool, degree: int = 4, onsets: np.ndarray | None = None
) -> np.ndarray:
    """Least-squares residual of the onset model for every onset position in a window.

    Parameters
    ----------
    x : ndarray, shape (W, d)
        Positions in the window.
    moving_after : bool
        ``True``: stationary before the onset, moving after it (dwell → move); ``False``: the reverse.
    degree : {3, 4}
        Highest power of u in the moving side's polynomial.
    onsets : ndarray of int, optional
        Window-local onsets τ to evaluate, each in [1, W − 2] (default: all of them).

    Returns
    -------
    ndarray, shape (len(onsets),)
        Residual sum of squares for each onset (τ = 1 … W − 2 by default).
    """
    x = np.asarray(x, dtype=float)
    if degree not in (3, 4):
        raise ConfigurationError(f"degree must be 3 or 4, got {degree!r}")
    if x.ndim != 2 or x.shape[0] < 3:
        raise ConfigurationError(f"onset_residuals needs a (W >= 3, d) window, got shape {x.shape}")
    W = x.shape[0]
    taus = np.arange(1, W - 1) if onsets is None else np.asarray(onsets, dtype=np.int64).reshape(-1)
    if taus.size and (taus.min() < 1 or taus.max() > W - 2):
        raise ConfigurationError(f"onsets must lie in [1, {W - 2}]")
    idx = np.arange(W)
    out = np.empty(taus.size)
    step = max(1, _CHUNK_ELEMENTS // (W * degree))
    for start in range(0, taus.size, step):
        t = taus[start : start + step]
        u = (idx[None, :] - t[:, None]) if moving_after else (t[:, None] - idx[None, :])
        u = np.maximum(u, 0).astype(float) / W  # scaled for conditioning; the fit is unchanged
        A = np.stack([np.ones_like(u)] + [u**p for p in range(2, degree + 1)], axis=2)  # (n, W, degree)
        # batched pseudo-inverse (SVD): onsets near the window's end leave the polynomial columns rank-deficient
        coef = np.linalg.pinv(A) @ x  # (n, degree, d)
        resid = x[None, :, :] - np.einsum("twi,tid->twd", A, coef)
        out[start : start + t.size] = np.einsum("twd,twd->t", resid, resid)
    return out


def _best_onset(x: np.ndarray, moving_after: bool, degree: int) -> int:
    """Window-local onset with the smallest residual: every candidate, or coarse to fine for long windows."""
    n = x.shape[0] - 2
    if n <= _MAX_FULL_SEARCH:
        return 1 + int(np.argmin(onset_residuals(x, moving_after=moving_after, degree=degree)))
    stride = -(-n // (_MAX_FULL_SEARCH // 2))
    coarse = np.arange(1, n + 1, stride)
    best = int(coarse[np.argmin(onset_residuals(x, moving_after=moving_after, degree=degree, onsets=coarse))])
    fine = np.arange(max(1, best - stride), min(n, best + stride) + 1)
    return int(fine[np.argmin(onset_residuals(x, moving_after=moving_after, degree=degree, onsets=fine))])


def refine_onsets(
    positions: np.ndarray,
    boundaries: Sequence[int] | np.ndarray,
    *,
    speed: np.ndarray | None = None,
    fraction: float = 0.3,
    ratio: float = 3.0,
    degree: int = 4,
) -> np.ndarray:
    """Move every dwell ↔ move boundary of one demonstration to the movement's onset or end (module docstring).

    Parameters
    ----------
    positions : ndarray, shape (T, d)
        The (smoothed) positions the boundaries refer to.
    boundaries : sequence of int, shape (N − 1,)
        First samples of phases 2..N, strictly increasing.
    speed : ndarray, shape (T,), optional
        Speed per sample (default: the norm of ``np.gradient(positions)``; only ratios matter).
    fraction : float
        Window half-width as a fraction of the moving phase's length, in (0, 1).
    ratio : float
        Median-speed ratio above which two adjacent phases count as stationary and moving, > 1.
    degree : {3, 4}
        Highest power of u in the moving side's polynomial.

    Returns
    -------
    ndarray, shape (N − 1,) int
        Refined boundaries, strictly increasing; a boundary that is not of the dwell ↔ move kind, or whose
        window is shorter than 3 samples, is returned unchanged.
    """
    X = np.asarray(positions, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    if X.ndim != 2:
        raise ConfigurationError(f"positions must be (T, d), got shape {np.shape(positions)}")
    T = X.shape[0]
    b = np.asarray(boundaries, dtype=np.int64).reshape(-1)
    if b.size and (b[0] < 1 or b[-1] > T - 1 or np.any(np.diff(b) <= 0)):
        raise ConfigurationError(f"boundaries must increase strictly inside (0, {T}), got {b.tolist()}")
    if not 0.0 < fraction < 1.0:
        raise ConfigurationError(f"fraction must lie in (0, 1), got {fraction}")
    if not ratio > 1.0:
        raise ConfigurationError(f"ratio must be > 1, got {ratio}")
    v = np.linalg.norm(np.gradient(X, axis=0), axis=1) if speed is None else np.asarray(speed, float).reshape(-1)
    if v.shape != (T,):
        raise ConfigurationError(f"speed must have shape ({T},), got {v.shape}")
    edges = np.concatenate([[0], b, [T]])
    out = b.copy()
    for k in range(b.size):
        lo, bk, hi = int(edges[k]), int(b[k]), int(edges[k + 2])
        before, after = float(np.median(v[lo:bk])), float(np.median(v[bk:hi]))
        if max(before, after) < ratio * min(before, after) or max(before, after) <= 0.0:
            continue
        moving_after = after > before
        moving_len, still_len = (hi - bk, bk - lo) if moving_after else (bk - lo, hi - bk)
        half = int(min(round(fraction * moving_len), still_len // 2))
        a, c = max(lo + 1, bk - half), min(hi - 1, bk + half)
        if c - a + 1 < 3:
            continue
        out[k] = a + _best_onset(X[a : c + 1], moving_after, degree)
    # windows stay inside their own two phases, so the order is kept; guard ties at shared ends anyway
    for k in range(1, out.size):
        out[k] = max(out[k], out[k - 1] + 1)
    return out
