"""Dynamic time warping (Sakoe & Chiba 1978) as the alignment baseline for SOD.

DTW aligns sequences without a generative dwell model (the paper's Sec 4 positioning).  For the SOD column we warp
every demonstration onto one reference — the medoid, the demonstration with the smallest total DTW cost to the
others — and average, for each reference sample, the samples matched to it; SOD (Eq 9) of the warped set is then
the DTW analogue of the semantic-time SOD of the segmenting methods.  DTW yields no boundaries of its own, so the
AE/F1 columns are empty for it.

The recursion D[i, j] = c(i, j) + min(D[i−1, j−1], D[i−1, j], D[i, j−1]) with c the Euclidean distance runs as a
numba kernel, optionally inside a Sakoe–Chiba band; :func:`dtw_reference` is the plain-Python double loop used by
the tests.  Long sequences are decimated by ``stride`` first (cost O(T²/stride²)).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

from core.errors import ConfigurationError
from core.metrics import structural_dispersion

__all__ = ["dtw", "dtw_reference", "warp_onto", "dtw_sod"]


@numba.njit(cache=True)
def _dtw_kernel(a: np.ndarray, b: np.ndarray, band: int) -> np.ndarray:  # pragma: no cover - compiled
    n, m = a.shape[0], b.shape[0]
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0.0
    for i in range(1, n + 1):
        centre = (i * m) // n
        lo = max(1, centre - band) if band > 0 else 1
        hi = min(m, centre + band) if band > 0 else m
        for j in range(lo, hi + 1):
            c = 0.0
            for k in range(a.shape[1]):
                diff = a[i - 1, k] - b[j - 1, k]
                c += diff * diff
            c = math.sqrt(c)
            best = D[i - 1, j - 1]
            if D[i - 1, j] < best:
                best = D[i - 1, j]
            if D[i, j - 1] < best:
                best = D[i, j - 1]
            D[i, j] = c + best
    return D


def _backtrack(D: np.ndarray) -> np.ndarray:
    i, j = D.shape[0] - 1, D.shape[1] - 1
    path = [(i - 1, j - 1)]
    while i > 1 or j > 1:
        options = ((D[i - 1, j - 1], i - 1, j - 1), (D[i - 1, j], i - 1, j), (D[i, j - 1], i, j - 1))
        _, i, j = min(options, key=lambda o: o[0])
        path.append((i - 1, j - 1))
    return np.array(path[::-1], dtype=np.int64)


def _as2d(x: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(np.asarray(x, dtype=float))
    a = a[:, None] if a.ndim == 1 else a
    if a.ndim != 2 or a.shape[0] < 1 or not np.all(np.isfinite(a)):
        raise ConfigurationError("DTW needs finite sequences of shape (T, d)")
    return a


def dtw(a: np.ndarray, b: np.ndarray, *, band: int | None = None) -> tuple[float, np.ndarray]:
    """DTW cost and optimal path between ``a`` (n, d) and ``b`` (m, d).

    Parameters
    ----------
    a, b : ndarray
    band : int, optional
        Sakoe–Chiba half-width in samples of ``b`` around the diagonal (None = unconstrained).  Must be at least
        |n − m|·m/n-compatible for a path to exist; an infeasible band raises.

    Returns
    -------
    cost : float
    path : ndarray (L, 2) int
        Matched index pairs (i, j), monotone, from (0, 0) to (n − 1, m − 1).
    """
    x, y = _as2d(a), _as2d(b)
    if x.shape[1] != y.shape[1]:
        raise ConfigurationError("DTW sequences must have the same dimension")
    D = _dtw_kernel(x, y, int(band) if band else 0)
    if not math.isfinite(D[-1, -1]):
        raise ConfigurationError(f"no warping path inside a band of {band} samples; widen it")
    return float(D[-1, -1]), _backtrack(D)


def dtw_reference(a: np.ndarray, b: np.ndarray) -> float:
    """Slow reference: the textbook double loop, no band."""
    x, y = _as2d(a), _as2d(b)
    n, m = x.shape[0], y.shape[0]
    D = [[math.inf] * (m + 1) for _ in range(n + 1)]
    D[0][0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            c = math.dist(x[i - 1], y[j - 1])
            D[i][j] = c + min(D[i - 1][j - 1], D[i - 1][j], D[i][j - 1])
    return D[n][m]


def warp_onto(sequence: np.ndarray, reference: np.ndarray, *, band: int | None = None) -> np.ndarray:
    """``sequence`` on the time axis of ``reference``: each reference sample gets the mean of its matches."""
    x, r = _as2d(sequence), _as2d(reference)
    _, path = dtw(x, r, band=band)
    out = np.zeros_like(r)
    counts = np.zeros(r.shape[0])
    np.add.at(out, path[:, 1], x[path[:, 0]])
    np.add.at(counts, path[:, 1], 1.0)
    return out / counts[:, None]


def dtw_sod(positions: Sequence[np.ndarray], *, stride: int = 1, band_fraction: float | None = None) -> float:
    """SOD (Eq 9) after DTW-warping every demonstration onto the medoid.

    Parameters
    ----------
    positions : sequence of ndarray (T_m, d)
    stride : int
        Keep every ``stride``-th sample first (speed).
    band_fraction : float, optional
        Sakoe–Chiba band as a fraction of the reference length (None = unconstrained).
    """
    seqs = [_as2d(p)[:: int(stride)] for p in positions]
    if len(seqs) < 2:
        raise ConfigurationError("DTW-SOD needs at least two demonstrations")
    m = len(seqs)
    cost = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1, m):
            band = (
                None
                if band_fraction is None
                else max(int(band_fraction * seqs[j].shape[0]), abs(seqs[i].shape[0] - seqs[j].shape[0]) + 1)
            )
            cost[i, j] = cost[j, i] = dtw(seqs[i], seqs[j], band=band)[0]
    medoid = int(np.argmin(cost.sum(axis=1)))
    ref = seqs[medoid]
    warped = [ref if k == medoid else warp_onto(s, ref) for k, s in enumerate(seqs)]
    return structural_dispersion(warped)
