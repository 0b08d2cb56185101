"""Boundary instants after the joint alignment: a local change-point refinement and the covered-fraction rule.

Not in the paper; the HSMM's Viterbi boundaries (Sec 2.3.3) are where one phase's Gaussian stops explaining the
samples better than the next one's, which is neither a precise nor a documented instant.  Two steps make it one:

1. :func:`refine_change_points` — each boundary moves to the single change point of the observations that
   minimises the two-piece within-segment squared deviation (the L2 change-point cost of Truong et al. 2020) inside
   a window around it, bounded by the midpoints to its neighbours.  It assumes nothing about motion shapes; it
   places the boundary where the *distribution* of o_t changes most, at the resolution of the raw samples (the
   HSMM may have run decimated).
2. :func:`transport_instants` — the documented instant of a boundary between a stationary phase (still or
   working in place) and a transport.  Phase k is a *transport* when the median positions c_{k−1}, c_{k+1} of its
   neighbours are far apart compared with how much each neighbour moves about its own median (‖c_{k+1} − c_{k−1}‖
   > 4 max(r_{k−1}, r_{k+1}), r = median distance to the median) and phase k itself spreads more than twice as
   much as either neighbour.  Its covered fraction is λ(t) = (p(t) − c_{k−1})·(c_{k+1} − c_{k−1}) / ‖c_{k+1} −
   c_{k−1}‖², and

   - the **boundary** into the transport is the first sample at which λ ≥ ``settle`` (2 %) for good (the last
     crossing before the transport's half-way sample), the boundary out of it the first sample at which
     λ > 1 − ``settle``;
   - the **onset** (the other instant) is where λ leaves the stationary neighbour's own fluctuation
     (3 standard deviations of λ over the neighbour's quarter next to the boundary, at most ``settle``): the
     earliest sample at which the motion is visible above the noise.

   Every other boundary (between two stationary phases, a channel-only change, two transports) keeps its refined
   change point as both instants.

Why 2 % (``SETTLE``): a boundary must be a definite instant of the motion for every velocity profile.  The
mathematical onset (0 %) of a smooth move is invisible (a minimum-jerk move has covered 0.1 % of its way 5 % of
its duration after it started), the instant of peak speed depends on the profile; "has covered 2 % of its way"
is measurable from positions for any profile and sits 0–0.3 s after the onset.  ``benchmarks.domains.phased``
records both instants as ground truth, and every report scores both.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["SETTLE", "refine_change_points", "transport_instants"]

SETTLE = 0.02


def _cumulative(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c1 = np.concatenate([np.zeros((1, X.shape[1])), np.cumsum(X, axis=0)])
    c2 = np.concatenate([[0.0], np.cumsum(np.sum(X * X, axis=1))])
    return c1, c2


def _piece_cost(c1: np.ndarray, c2: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Σ ‖x_t − mean‖² over t ∈ [a, b) for arrays of piece ends (vectorised)."""
    s = c1[b] - c1[a]
    return (c2[b] - c2[a]) - np.sum(s * s, axis=-1) / np.maximum(b - a, 1)


def refine_change_points(observations: np.ndarray, boundaries: np.ndarray, window: int) -> np.ndarray:
    """Move every boundary to the best single L2 change point within ±``window`` samples (module docstring).

    Parameters
    ----------
    observations : ndarray (T, k)
        The demonstration's observations o_t (standardised).
    boundaries : ndarray (K,) int
        Increasing boundaries (first samples of phases 2..K+1).
    window : int
        Half-width of the search window in samples; each boundary also stays between the midpoints to its
        neighbours (so the order is kept).

    Returns
    -------
    ndarray (K,) int, non-decreasing.
    """
    X = np.asarray(observations, dtype=float)
    b = np.asarray(boundaries, dtype=np.int64)
    n = X.shape[0]
    if b.size == 0 or X.shape[1] == 0:
        return b.copy()
    c1, c2 = _cumulative(X)
    edges = np.concatenate([[0], b, [n]])
    out = b.copy()
    for k in range(b.size):
        lo = max((edges[k] + edges[k + 1]) // 2, int(b[k]) - window)
        hi = min((edges[k + 1] + edges[k + 2]) // 2, int(b[k]) + window)
        cand = np.arange(lo + 1, hi)
        if cand.size == 0:
            continue
        cost = _piece_cost(c1, c2, np.full(cand.size, lo), cand) + _piece_cost(c1, c2, cand, np.full(cand.size, hi))
        out[k] = cand[int(np.argmin(cost))]
    return np.maximum.accumulate(out)


def transport_instants(
    positions: np.ndarray, boundaries: np.ndarray, *, settle: float = SETTLE
) -> tuple[np.ndarray, np.ndarray]:
    """The boundary and onset instants of one demonstration (module docstring).

    Parameters
    ----------
    positions : ndarray (T, d)
        Smoothed positions.
    boundaries : ndarray (N − 1,) int
        The (refined) boundaries.
    settle : float
        Covered fraction that defines a boundary into / out of a transport (``SETTLE`` = 0.02).

    Returns
    -------
    boundaries, onsets : ndarray (N − 1,) int each, non-decreasing
    """
    P = np.asarray(positions, dtype=float)
    b = np.asarray(boundaries, dtype=np.int64)
    n_phases = b.size + 1
    out, ons = b.copy(), b.copy()
    if n_phases < 3:
        return out, ons
    edges = np.concatenate([[0], b, [P.shape[0]]]).astype(np.int64)
    pieces = [P[edges[k] : max(edges[k + 1], edges[k] + 1)] for k in range(n_phases)]
    centres = [np.median(p, axis=0) for p in pieces]
    spread = [float(np.median(np.linalg.norm(p - c, axis=1))) for p, c in zip(pieces, centres)]
    for k in range(1, n_phases - 1):
        a, c = centres[k - 1], centres[k + 1]
        chord = c - a
        dist = float(np.linalg.norm(chord))
        neighbours = max(spread[k - 1], spread[k + 1])
        if not (dist > 4.0 * neighbours and spread[k] > 2.0 * neighbours and dist > 0):
            continue
        lo = int(edges[k - 1] + (edges[k] - edges[k - 1]) // 2)
        hi = int(edges[k + 1] + (edges[k + 2] - edges[k + 1]) // 2)
        lam = (P[lo:hi] - a) @ chord / dist**2
        half = np.flatnonzero(lam >= 0.5)
        if half.size == 0:
            continue
        t50 = int(half[0])
        below = np.flatnonzero(lam[:t50] < settle)
        start = int(below[-1]) + 1 if below.size else 0
        above = np.flatnonzero(lam[t50:] > 1.0 - settle)
        end = t50 + int(above[0]) if above.size else hi - lo - 1
        # onsets: where λ leaves the neighbour's own fluctuation (at most settle)
        q_in = max(1, int(edges[k] - edges[k - 1]) // 4)
        before = lam[max(0, start - q_in) : start]
        level_in = min(settle, max(3.0 * float(np.std(before)) if before.size > 2 else settle, 1e-3))
        quiet = np.flatnonzero(lam[:t50] <= level_in)
        onset = int(quiet[-1]) + 1 if quiet.size else start
        q_out = max(1, int(edges[k + 2] - edges[k + 1]) // 4)
        after = lam[end : end + q_out]
        level_out = min(settle, max(3.0 * float(np.std(after)) if after.size > 2 else settle, 1e-3))
        arrived = np.flatnonzero(lam[t50:] >= 1.0 - level_out)
        arrival = t50 + int(arrived[0]) if arrived.size else end
        out[k - 1], out[k] = lo + start, lo + end
        ons[k - 1], ons[k] = lo + min(onset, start), lo + max(arrival, end)
    return np.maximum.accumulate(out), np.maximum.accumulate(ons)


def refine_all(
    observations: Sequence[np.ndarray],
    positions: Sequence[np.ndarray],
    boundaries: Sequence[np.ndarray],
    window: int,
    *,
    settle: float = SETTLE,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """:func:`refine_change_points` then :func:`transport_instants` for every demonstration."""
    settled, onsets = [], []
    for X, P, b in zip(observations, positions, boundaries):
        s, o = transport_instants(P, refine_change_points(X, b, window), settle=settle)
        settled.append(s)
        onsets.append(o)
    return settled, onsets
