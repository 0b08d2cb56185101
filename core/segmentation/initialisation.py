"""Initial boundaries for the HSMM: the optimal N-piece least-squares segmentation over keyframe and grid
candidates (one dynamic programme per demonstration, solved once for a whole N sweep), or the keyframes nearest
the equal split.  The rules are described in :mod:`core.segmentation`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from core.errors import ConfigurationError
from core.keyframes import Keyframes, extract_keyframes
from core.segmentation.inputs import SegmentationInputs

__all__ = ["KEYFRAME_INITS", "keyframe_boundaries", "initial_boundaries", "PieceTable"]

KEYFRAME_INITS = ("equal-split", "least-squares", "change-points")
_GRID_POINTS = 100


def _segment_cost(X: np.ndarray, points: np.ndarray, min_length: int) -> np.ndarray:
    """Within-segment sum of squared deviations of X over [points_a, points_b) for all pairs a < b, (P, P).

    Σ_t ‖x_t‖² − ‖Σ_t x_t‖² / L from prefix sums; the cross term ‖S_b − S_a‖² = ‖S_b‖² + ‖S_a‖² − 2 S_a·S_b
    comes from one Gram matrix (a BLAS product) instead of a (P, P, k) difference array.
    """
    c1 = np.concatenate([np.zeros((1, X.shape[1])), np.cumsum(X, axis=0)])[points]
    c2 = np.concatenate([[0.0], np.cumsum(np.sum(X * X, axis=1))])[points]
    sq = np.sum(c1 * c1, axis=1)
    cross = sq[:, None] + sq[None, :] - 2.0 * (c1 @ c1.T)
    length = points[None, :] - points[:, None]
    cost = (c2[None, :] - c2[:, None]) - cross / np.maximum(length, 1)
    return np.where(length >= max(1, min_length), np.maximum(cost, 0.0), np.inf)


@dataclass(frozen=True, eq=False)
class PieceTable:
    """The dynamic programme of the least-squares initialisation for every N ≤ ``n_max`` at once."""

    points: np.ndarray
    acc: np.ndarray  # (n_max + 1, P) best cost of k pieces ending at points[j]
    arg: np.ndarray  # (n_max + 1, P) the previous boundary's index

    @classmethod
    def build(cls, candidates: np.ndarray, observations: np.ndarray, n_max: int, min_length: int) -> PieceTable:
        n_samples = observations.shape[0]
        points = np.concatenate([[0], candidates, [n_samples]]).astype(int)
        cost = _segment_cost(np.asarray(observations, dtype=float), points, min_length)
        n_p = points.size
        acc = np.full((n_max + 1, n_p), np.inf)
        arg = np.zeros((n_max + 1, n_p), dtype=int)
        acc[0, 0] = 0.0
        cols = np.arange(n_p)
        for k in range(1, n_max + 1):
            total = acc[k - 1][:, None] + cost  # previous boundary a, this one b
            arg[k] = np.argmin(total, axis=0)
            acc[k] = total[arg[k], cols]
        return cls(points, acc, arg)

    def boundaries(self, n_phases: int) -> np.ndarray | None:
        if n_phases >= self.acc.shape[0] or not np.isfinite(self.acc[n_phases, -1]):
            return None
        j, out = self.points.size - 1, []
        for k in range(n_phases, 1, -1):
            j = int(self.arg[k, j])
            out.append(int(self.points[j]))
        return np.array(out[::-1], dtype=int)


def _least_squares_keyframes(
    kf: np.ndarray, observations: np.ndarray, n_phases: int, min_length: int, table: PieceTable | None = None
) -> np.ndarray | None:
    """N − 1 of the keyframes that minimise the total within-phase squared deviation of the observations
    (from ``table`` when it was built for these candidates with ``n_max`` ≥ N)."""
    if table is None or table.acc.shape[0] <= n_phases:
        table = PieceTable.build(kf, observations, n_phases, min_length)
    return table.boundaries(n_phases)


def keyframe_boundaries(
    keyframes: np.ndarray,
    n_samples: int,
    n_phases: int,
    observations: np.ndarray | None = None,
    min_length: int = 1,
    table: PieceTable | None = None,
) -> np.ndarray:
    """N − 1 initial boundaries from one demonstration's keyframes (module docstring).

    Parameters
    ----------
    keyframes : ndarray (K,) int
        Keyframe sample indices.
    n_samples : int
        T of the demonstration.
    n_phases : int
        N.
    observations : ndarray (T, k), optional
        The demonstration's observations o_t; when given (and there are enough keyframes), the N − 1 keyframes
        are those whose segmentation has the least within-phase squared deviation of o_t, otherwise those
        nearest the equal split.
    min_length : int
        Shortest piece the least-squares choice may make (samples).
    table : optional
        The least-squares programme already solved for these keyframes and observations up to some N_max ≥ N
        (reused across the N sweep).

    Returns
    -------
    ndarray (N − 1,) int
        Strictly increasing, in 1..T − 1.
    """
    n_b = n_phases - 1
    if n_b <= 0:
        return np.zeros(0, dtype=int)
    targets = np.arange(1, n_phases) * n_samples / n_phases
    kf = np.unique(np.asarray(keyframes, dtype=int))
    kf = kf[(kf > 0) & (kf < n_samples)]
    chosen_ls = None
    if observations is not None and kf.size >= n_b:
        chosen_ls = _least_squares_keyframes(kf, observations, n_phases, min_length, table)
    if chosen_ls is not None:
        out = chosen_ls
    elif kf.size >= n_b:
        # DP: choose an increasing subsequence of n_b keyframes minimising Σ_k |kf_{j_k} − target_k|
        cost = np.abs(kf[None, :] - targets[:, None])  # (n_b, K)
        acc = np.full((n_b, kf.size), np.inf)
        arg = np.full((n_b, kf.size), -1, dtype=int)
        acc[0] = cost[0]
        for k in range(1, n_b):
            run_min, run_arg = np.inf, -1
            for j in range(1, kf.size):
                if acc[k - 1, j - 1] < run_min:
                    run_min, run_arg = acc[k - 1, j - 1], j - 1
                acc[k, j] = cost[k, j] + run_min
                arg[k, j] = run_arg
        j = int(np.argmin(acc[-1]))
        chosen = [j]
        for k in range(n_b - 1, 0, -1):
            j = int(arg[k, j])
            chosen.append(j)
        out = kf[np.array(chosen[::-1])]
    else:
        out = kf.astype(float)
        remaining = list(targets)
        while out.size < n_b:
            dist = [np.min(np.abs(out - t)) if out.size else np.inf for t in remaining]
            out = np.sort(np.append(out, remaining.pop(int(np.argmax(dist)))))
        out = np.round(out).astype(int)
    # strictly increasing inside 1..T-1
    out = np.sort(out)
    for k in range(n_b):
        out[k] = max(out[k], (out[k - 1] + 1) if k else 1)
    for k in range(n_b - 1, -1, -1):
        out[k] = min(out[k], (out[k + 1] - 1) if k < n_b - 1 else n_samples - 1)
    return out.astype(int)


def initial_boundaries(
    inputs: SegmentationInputs,
    keyframes: list[Keyframes],
    n_phases: int,
    min_length: int,
    rule: str,
    tables: dict[int, PieceTable] | None = None,
    n_max: int | None = None,
) -> list[np.ndarray]:
    """Initial boundaries of every demonstration (module docstring): ``rule="change-points"`` is the optimal
    N-piece least-squares segmentation of the w-independent observation columns over the keyframes and a uniform
    grid of at most 100 candidates; ``"least-squares"`` the same over the keyframes alone (both fall back to the
    equal-split rule when there are no w-independent columns); ``"equal-split"`` the keyframes closest to the
    equal split.  ``tables`` (filled here, keyed by demonstration) keeps each demonstration's programme, solved
    up to ``n_max``, for the other N of a sweep."""
    if rule not in KEYFRAME_INITS:
        raise ConfigurationError(f"keyframe_init must be one of {KEYFRAME_INITS}, got {rule!r}")
    out = []
    for m, (k, X) in enumerate(zip(keyframes, inputs.base_observations)):
        candidates = np.unique(np.asarray(k.indices, dtype=int))
        if rule == "change-points":
            step = max(1, X.shape[0] // _GRID_POINTS)
            candidates = np.union1d(candidates, np.arange(step, X.shape[0], step))
        candidates = candidates[(candidates > 0) & (candidates < X.shape[0])]
        obs = X if (X.shape[1] and rule != "equal-split") else None
        table = None
        if obs is not None and tables is not None:
            if m not in tables:
                tables[m] = PieceTable.build(candidates, obs, max(n_phases, n_max or n_phases), min_length)
            table = tables[m]
        out.append(keyframe_boundaries(candidates, X.shape[0], n_phases, obs, min_length, table))
    return out


def keyframes_for(
    inputs: SegmentationInputs, scores: list[np.ndarray], options: dict[str, Any]
) -> list[Keyframes]:
    return [extract_keyframes(s, d.positions, **options) for s, d in zip(scores, inputs.demos)]
