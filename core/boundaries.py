"""Boundary instants after the joint alignment: the covered-fraction rule (the documented instant) and onsets.

Not in the paper.  The HSMM's Viterbi boundaries (Sec 2.3.3) are where one phase's Gaussian stops explaining the
samples better than the next one's — not a documented instant of the motion.  :func:`transport_instants` makes the
boundary between a stationary phase (still or working in place) and a transport one:

- phase k is a *transport* when the median positions c_{k−1}, c_{k+1} of its neighbours are far apart compared
  with how much each neighbour moves about its own median (‖c_{k+1} − c_{k−1}‖ > 4 max(r_{k−1}, r_{k+1}),
  r = median distance to the median) and phase k itself spreads more than twice as much as either neighbour;
- its covered fraction is λ(t) = (p(t) − c_{k−1})·(c_{k+1} − c_{k−1}) / ‖c_{k+1} − c_{k−1}‖²;
- the **boundary** into the transport is the first sample at which λ ≥ ``settle`` (2 %) for good (after the
  last crossing before the transport's half-way sample), the boundary out of it the first sample at which
  λ > 1 − ``settle``;
- the **onset** (the other instant) is where λ leaves the stationary neighbour's own fluctuation (3 standard
  deviations of λ over the middle half of the neighbour, between 0.1 % and ``settle``): the earliest sample at
  which the motion shows above the noise; symmetrically the arrival.

Every other boundary (between two stationary phases, a channel-only change, two transports) keeps its Viterbi
instant for both.  The rule reads positions only, so it holds for any velocity profile.

Why 2 % (``SETTLE``): a boundary must be a definite instant of the motion whatever the velocity profile.  The
mathematical onset (0 %) of a smooth move is invisible (a minimum-jerk move has covered 0.1 % of its way 5 % of
its duration after it started) and the instant of peak speed depends on the profile; "has covered 2 % of its way"
is measurable from positions for every profile and sits 0–0.3 s after the onset.  ``benchmarks.domains.phased``
records both instants as ground truth, and the reports score both.  A local L2 change-point search around each
Viterbi boundary (±0.6 s) was tried before this rule and dropped: on the dev seeds it moved boundaries away from
both instants (mean F1@2 % 0.997 with it, 0.999 without).
"""

from __future__ import annotations

import numpy as np

__all__ = ["SETTLE", "transport_instants", "boundary_instants"]

SETTLE = 0.02


def _fluctuation(
    P: np.ndarray, begin: int, end: int, origin: np.ndarray, chord: np.ndarray, dist: float, settle: float
) -> float:
    """3 standard deviations of λ over the middle half of a stationary phase [begin, end), in [1e-3, settle]."""
    q = (end - begin) // 4
    lam = (P[begin + q : end - q] - origin) @ chord / dist**2
    if lam.size < 3:
        return settle
    return min(settle, max(3.0 * float(np.std(lam)), 1e-3))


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
    boundaries, onsets : ndarray (N − 1,) int each, strictly increasing in 1..T − 1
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
        # onsets: where λ leaves the neighbour's own fluctuation (its middle half), at most settle
        level_in = _fluctuation(P, edges[k - 1], edges[k], a, chord, dist, settle)
        quiet = np.flatnonzero(lam[:t50] <= level_in)
        onset = int(quiet[-1]) + 1 if quiet.size else start
        level_out = _fluctuation(P, edges[k + 1], edges[k + 2], a, chord, dist, settle)
        arrived = np.flatnonzero(lam[t50:] >= 1.0 - level_out)
        arrival = t50 + int(arrived[0]) if arrived.size else end
        out[k - 1], out[k] = lo + start, lo + end
        ons[k - 1], ons[k] = lo + min(onset, start), lo + max(arrival, end)
    return _strictly_increasing(out, P.shape[0]), _strictly_increasing(ons, P.shape[0])


def _strictly_increasing(b: np.ndarray, n_samples: int) -> np.ndarray:
    """Boundaries kept in 1..T − 1 and strictly increasing (no empty phase), moving as little as possible."""
    out = np.asarray(b, dtype=np.int64).copy()
    for k in range(out.size):
        out[k] = max(out[k], out[k - 1] + 1 if k else 1)
    for k in range(out.size - 1, -1, -1):
        out[k] = min(out[k], out[k + 1] - 1 if k < out.size - 1 else n_samples - 1)
    return out


def boundary_instants(
    positions: np.ndarray, boundaries: np.ndarray, *, settle: float = SETTLE
) -> tuple[np.ndarray, np.ndarray]:
    """Viterbi boundaries → (boundaries, onsets) of one demonstration (alias of :func:`transport_instants`, the
    one entry point :mod:`core.segmentation` and :meth:`core.skill.Skill.align` call)."""
    return transport_instants(positions, boundaries, settle=settle)
