"""Metrics the pipeline itself uses (Sec 3.3): SOD (Eq 9), AE (Eq 19), boundary P/R/F1@δ, GRE, jerk, CR.

All functions are pure and take plain arrays.  Boundaries are sample indices: for a demonstration segmented into N
phases, ``boundaries`` has N − 1 entries, the first sample of phases 2..N.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from core.errors import ConfigurationError

__all__ = [
    "structural_dispersion",
    "alignment_error",
    "boundary_tolerance",
    "BoundaryScore",
    "boundary_scores",
    "reconstruction_error",
    "normalised_jerk",
    "coverage_rate",
]


def structural_dispersion(resampled: Sequence[np.ndarray]) -> float:
    """SOD, Eq (9): mean pairwise point-to-point distance of demonstrations on shared semantic nodes.

    Parameters
    ----------
    resampled : sequence of ndarray (T_m, d)
        Each demonstration resampled on the shared semantic time base; only the first T_min nodes are compared.
    """
    arrays = [np.asarray(a, dtype=float) for a in resampled]
    if len(arrays) < 2:
        raise ConfigurationError("SOD needs at least two demonstrations")
    arrays = [a[:, None] if a.ndim == 1 else a for a in arrays]
    t_min = min(a.shape[0] for a in arrays)
    stack = np.stack([a[:t_min] for a in arrays])  # (M, T_min, d)
    m = stack.shape[0]
    total = 0.0
    for i in range(m - 1):
        diff = stack[i + 1 :] - stack[i]  # (M-i-1, T_min, d)
        total += float(np.linalg.norm(diff, axis=2).mean(axis=1).sum())
    return 2.0 * total / (m * (m - 1))  # Eq (9)


def alignment_error(boundaries: Sequence[np.ndarray], dt: float = 1.0) -> float:
    """AE, Eq (19): Σ_m ‖τ^(m) − τ̄‖₂ over demonstrations, in seconds when ``dt`` is the sample period.

    Parameters
    ----------
    boundaries : sequence of ndarray (K,)
        Per demonstration, the same number K of boundary indices (τ_1..τ_K).
    """
    arr = [np.asarray(b, dtype=float).reshape(-1) for b in boundaries]
    if not arr:
        raise ConfigurationError("AE needs at least one demonstration")
    sizes = {a.size for a in arr}
    if len(sizes) != 1:
        raise ConfigurationError(f"AE needs the same number of boundaries per demonstration, got sizes {sorted(sizes)}")
    if arr[0].size == 0:
        return 0.0
    tau = np.stack(arr) * dt  # (M, K)
    return float(np.linalg.norm(tau - tau.mean(axis=0), axis=1).sum())  # Eq (19)


def boundary_tolerance(dt: float, frames: int = 5, seconds: float = 0.2) -> int:
    """δ = max(5 frames, 0.2 s) in samples (Sec 3.3)."""
    if dt <= 0:
        raise ConfigurationError(f"dt must be positive, got {dt}")
    return int(max(frames, math.ceil(seconds / dt - 1e-9)))


@dataclass(frozen=True)
class BoundaryScore:
    """Boundary precision, recall and F1 at tolerance δ after one-to-one Hungarian matching."""

    precision: float
    recall: float
    f1: float
    true_positives: int
    n_detected: int
    n_reference: int


def boundary_scores(detected: Sequence[float], reference: Sequence[float], tolerance: float) -> BoundaryScore:
    """P@δ, R@δ, F1@δ (Sec 3.3) with a one-to-one assignment by ``scipy.optimize.linear_sum_assignment``.

    An edge (b, d) exists when |b − d| ≤ δ; the assignment maximises the number of matched pairs (ties broken by
    the smaller total distance).  Empty sets: P = 1 when nothing is detected, R = 1 when nothing is to be found.
    """
    det = np.asarray(detected, dtype=float).reshape(-1)
    ref = np.asarray(reference, dtype=float).reshape(-1)
    tp = 0
    if det.size and ref.size:
        dist = np.abs(det[:, None] - ref[None, :])
        ok = dist <= tolerance
        # Cost: matched pairs are worth −1 each, minus a tiny distance term that only breaks ties.
        scale = 1.0 / (1.0 + float(dist[ok].max(initial=0.0)) * (det.size + ref.size))
        cost = np.where(ok, -1.0 + scale * dist, 0.0)
        rows, cols = linear_sum_assignment(cost)
        tp = int(ok[rows, cols].sum())
    precision = tp / det.size if det.size else 1.0
    recall = tp / ref.size if ref.size else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return BoundaryScore(precision, recall, f1, tp, int(det.size), int(ref.size))


def reconstruction_error(actual: np.ndarray, predicted: np.ndarray) -> float:
    """GRE: root-mean-square Euclidean error between two trajectories of equal shape (T, d)."""
    a = np.asarray(actual, dtype=float)
    p = np.asarray(predicted, dtype=float)
    if a.shape != p.shape:
        raise ConfigurationError(f"GRE needs equal shapes, got {a.shape} and {p.shape}")
    a2 = a.reshape(a.shape[0], -1)
    p2 = p.reshape(p.shape[0], -1)
    return float(np.sqrt(np.mean(np.sum((a2 - p2) ** 2, axis=1))))


def normalised_jerk(positions: np.ndarray, dt: float) -> float:
    """Jerk J = Σ_t ‖d³P/dt³‖² (Sec 3.3), normalised by duration⁵ / path-length² so it is scale-free."""
    p = np.asarray(positions, dtype=float)
    p = p[:, None] if p.ndim == 1 else p
    if p.shape[0] < 4:
        raise ConfigurationError("jerk needs at least 4 samples")
    jerk = np.diff(p, n=3, axis=0) / dt**3
    duration = (p.shape[0] - 1) * dt
    length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    if length <= 0:
        return 0.0
    return float(np.sum(jerk**2) * dt * duration**5 / length**2)


def coverage_rate(
    values: np.ndarray, mean: np.ndarray, std: np.ndarray, *, k: float = 2.0, segments: np.ndarray | None = None
) -> float:
    """CR (Sec 3.3): fraction of samples (per dimension) inside mean ± k·std.

    When ``segments`` (T,) gives the phase of each sample, coverage is averaged per segment and then weighted by
    segment length, as the paper prescribes; otherwise it is the plain per-dimension average.
    """
    y = np.asarray(values, dtype=float)
    mu = np.asarray(mean, dtype=float)
    sd = np.asarray(std, dtype=float)
    if y.shape != mu.shape or y.shape != sd.shape:
        raise ConfigurationError(f"CR needs equal shapes, got {y.shape}, {mu.shape}, {sd.shape}")
    inside = np.abs(y - mu) <= k * sd
    inside = inside.reshape(inside.shape[0], -1).mean(axis=1)  # per sample, fraction of dimensions inside
    if segments is None:
        return float(inside.mean())
    seg = np.asarray(segments).reshape(-1)
    total = 0.0
    for s in np.unique(seg):
        sel = seg == s
        total += float(inside[sel].mean()) * int(sel.sum())
    return total / inside.shape[0]
