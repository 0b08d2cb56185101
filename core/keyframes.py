"""Keyframe extraction with topological simplification (Sec 2.2.3, Eq 7, Proposition 1).

From the fused saliency Score(t) (Eq 6) we contract the dense set of local extrema into a sparse keyframe set K in
three steps, each callable on its own:

1. **Quantile candidates** (:func:`quantile_candidates`).  For each q in a grid Q (default
   ``linspace(0.60, 0.95, 8)``) take the samples with Score(t) > τ_q = quantile_q(Score) and snap each to the nearest
   local extremum within ``snap_radius`` samples (default 3), giving Ẽ_q.  q* minimises the sparsity–fidelity loss
   L(q) = |Ẽ_q|/T + λ·nMSE(P, P̂_{Ẽ_q}), where P̂ is a natural cubic spline through P at Ẽ_q ∪ {0, T−1} and
   nMSE = Σ_t‖P(t) − P̂(t)‖² / Σ_t‖P(t) − P̄‖² is the MSE divided by the signal's total variance.  The paper's MSE
   has units (m²) and would make λ unit-dependent; dividing by the variance makes L dimensionless, so q* — and with it
   K — is unchanged when the positions or the score are rescaled (Proposition 1.1).  P is the trajectory when given,
   else the score itself.
2. **Persistence** (:func:`extrema_persistence`, :func:`persistence_threshold`).  0-dimensional persistence of
   Score with the elder rule, by a union–find sweep over the samples sorted by value (O(T log T)): the superlevel
   filtration pairs each peak with the valley where its component merges into an older one, the sublevel filtration
   does the same for valleys; pers = |Score(p_max) − Score(p_min)| (Eq 7).  The global maximum and minimum never die
   and get the range max − min.  The curve g(α) = #{extrema with pers > α} is evaluated at α = 0 and at every
   distinct persistence value, and α* is its elbow by Kneedle (:func:`kneedle`).  E† = {e : pers(e) > α*}.
3. **Non-maximum suppression** (:func:`non_maximum_suppression`).  A peak survives if it is the largest peak of the
   set within ±w samples, a valley if it is the smallest valley within ±w.

Composition (the paper leaves it open; our decision): K = NMS_w({e ∈ Ẽ_{q*} : pers(e) > α*}).  Every step only
removes extrema (K ⊆ E† ⊆ Ẽ ⊆ extrema), which is the "bottom-up screening that contracts a dense set of local
extrema" of Sec 2.2.3 and the order K = NMS_w(E†) the paper writes.  Persistence and α* are computed on the *whole*
signal, not on the candidates, because persistence is a property of the signal's topology: a candidate's
persistence depends on extrema the quantile step has dropped, and a g-curve over the candidates alone would lose the
noise cliff that Kneedle needs.  NMS runs last, on the survivors, so that a discarded low-persistence ripple can
never suppress a structural extremum.  ``use_quantile=False`` makes Ẽ all extrema, ``use_persistence=False`` makes
E† = Ẽ, ``use_nms=False`` makes K = E† (the paper's ablations).

Further decisions, all documented on the functions:

- Ties in Score are broken by sample index (a later sample counts as larger), which makes the order total, so
  extrema, persistence pairs and NMS are well defined on plateaus.  An "extremum" whose persistence is 0 (a
  tie-breaking artefact on a plateau) is not an extremum for keyframe purposes.  The two end samples take part in
  the persistence computation but are never keyframes (a phase boundary is interior).
- A valley enters Ẽ_q only if it is itself above τ_q (a dip between two salient events); a super-threshold sample
  that snaps to a sub-threshold valley is dropped.  Sub-threshold valleys lie in quasi-stationary stretches, where
  the location of the minimum is set by noise (the "long constant-speed stretches; micro-jitter" failure of
  Table 8); without this rule tiny noise in a flat stretch moves or adds keyframes there.
- Kneedle: the knee of the convex decreasing curve g is the point farthest below its chord (the maximum of
  Kneedle's difference curve, Satopää et al. 2011), accepted only if that distance exceeds ``sensitivity`` times the
  mean normalised step (Kneedle's threshold).  When there is no knee — fewer than two distinct persistence values,
  or a curve that is not convex anywhere (no noise cliff: every extremum is about equally persistent) — α* = 0 and
  ``knee_found`` is False: the persistence step keeps every genuine extremum and leaves the pruning to NMS.
- The default NMS window is ``max(3, ceil(T/100))`` samples (1 % of the demonstration, at least 3), so that the
  same task recorded at 10 Hz and at 100 Hz gets the same window in time when the durations agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from core.errors import ConfigurationError

__all__ = [
    "DEFAULT_QUANTILES",
    "Extrema",
    "QuantileSelection",
    "PersistenceCurve",
    "Keyframes",
    "local_extrema",
    "persistence_pairs",
    "extrema_persistence",
    "spline_reconstruction",
    "quantile_candidates",
    "kneedle",
    "persistence_threshold",
    "non_maximum_suppression",
    "default_nms_window",
    "extract_keyframes",
]

DEFAULT_QUANTILES: tuple[float, ...] = tuple(float(q) for q in np.linspace(0.60, 0.95, 8))
_LOSS_RTOL = 1e-9  # relative tolerance of the argmin of L(q) and of the knee, so round-off cannot flip a tie


# ------------------------------------------------------------------------------------------------- kernels


@njit(cache=True)
def _elder_deaths(order: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Union–find sweep of a 1-D filtration.

    ``order`` lists the samples in the order they enter (decreasing value for the superlevel filtration, increasing
    for the sublevel one).  Returns, per sample, -2 if it gives birth to no component, -1 if its component never
    dies (the global extremum), else the sample at which its component merges into an older one (elder rule).
    """
    n = order.shape[0]
    parent = np.full(n, -1, np.int64)
    birth = np.full(n, -1, np.int64)
    step = np.empty(n, np.int64)
    death = np.full(n, -2, np.int64)
    for k in range(n):
        i = order[k]
        step[i] = k
        left = i > 0 and parent[i - 1] >= 0
        right = i < n - 1 and parent[i + 1] >= 0
        if left and right:
            rl = i - 1
            while parent[rl] != rl:  # find with path halving
                parent[rl] = parent[parent[rl]]
                rl = parent[rl]
            rr = i + 1
            while parent[rr] != rr:
                parent[rr] = parent[parent[rr]]
                rr = parent[rr]
            bl = birth[rl]
            br = birth[rr]
            if step[bl] < step[br]:  # the component born first (the elder) survives
                old, young, young_birth = rl, rr, br
            else:
                old, young, young_birth = rr, rl, bl
            death[young_birth] = i
            parent[young] = old
            parent[i] = old
        elif left:
            parent[i] = parent[i - 1]  # any member of the component will do; find() follows the chain
        elif right:
            parent[i] = parent[i + 1]
        else:
            parent[i] = i
            birth[i] = i
            death[i] = -1
    return death


@njit(cache=True)
def _second_derivatives(knots: np.ndarray, values: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Second derivatives (d, K) of the natural cubic spline through ``values`` (d, K) at integer ``knots`` (K,).

    Solves h_{i-1} m_{i-1} + 2(h_{i-1} + h_i) m_i + h_i m_{i+1} = 6(Δy_i/h_i − Δy_{i-1}/h_{i-1}), m_0 = m_{K-1} = 0,
    by the Thomas algorithm; the elimination factors depend on the knots only and are shared by the d columns.
    """
    d, k = values.shape
    m = np.zeros((d, k))  # natural ends: m[:, 0] = m[:, k-1] = 0
    if k < 3:
        return m
    h = (knots[1:] - knots[:-1]).astype(np.float64)
    inv_h = 1.0 / h
    diag = np.empty(k - 2)
    factor = np.zeros(k - 2)  # elimination multipliers h_i / diag_{i-1}
    diag[0] = 2.0 * (h[0] + h[1])
    for i in range(1, k - 2):
        factor[i] = h[i] / diag[i - 1]
        diag[i] = 2.0 * (h[i] + h[i + 1]) - factor[i] * h[i]
    inv_diag = 1.0 / diag
    rhs = np.empty(k - 2)
    for j in range(d):
        for i in range(1, k - 1):
            rhs[i - 1] = 6.0 * ((values[j, i + 1] - values[j, i]) * inv_h[i]
                                - (values[j, i] - values[j, i - 1]) * inv_h[i - 1])
        for i in range(1, k - 2):
            rhs[i] -= factor[i] * rhs[i - 1]
        m[j, k - 2] = rhs[k - 3] * inv_diag[k - 3]
        for i in range(k - 4, -1, -1):
            m[j, i + 1] = (rhs[i] - h[i + 1] * m[j, i + 2]) * inv_diag[i]
    return m


@njit(cache=True, fastmath=True)
def _spline_sse(knots: np.ndarray, rows: np.ndarray) -> float:  # pragma: no cover - compiled
    """Σ_t ‖P(t) − P̂(t)‖² of the natural cubic spline through ``rows`` (d, T) at ``knots`` (residual 0 at knots)."""
    d = rows.shape[0]
    k = knots.shape[0]
    values = np.empty((d, k))
    for i in range(k):
        values[:, i] = rows[:, knots[i]]
    m = _second_derivatives(knots, values)
    total = 0.0
    for j in range(d):
        for seg in range(k - 1):
            x0 = knots[seg]
            x1 = knots[seg + 1]
            h = float(x1 - x0)
            inv_h = 1.0 / h
            ya, yb = values[j, seg], values[j, seg + 1]
            ma, mb = m[j, seg] * h * h / 6.0, m[j, seg + 1] * h * h / 6.0
            for t in range(x0 + 1, x1):
                b = (t - x0) * inv_h
                a = 1.0 - b
                r = rows[j, t] - (a * ya + b * yb + (a * a * a - a) * ma + (b * b * b - b) * mb)
                total += r * r
    return total


@njit(cache=True)
def _nms_kernel(where: np.ndarray, key: np.ndarray, window: int) -> np.ndarray:  # pragma: no cover - compiled
    """Keep-mask: element i survives if no element within ±window samples has a larger key; ``where`` increasing."""
    n = where.shape[0]
    keep = np.ones(n, np.bool_)
    for i in range(n):
        j = i - 1
        while j >= 0 and where[i] - where[j] <= window:
            if key[j] > key[i]:
                keep[i] = False
                break
            j -= 1
        if keep[i]:
            j = i + 1
            while j < n and where[j] - where[i] <= window:
                if key[j] > key[i]:
                    keep[i] = False
                    break
                j += 1
    return keep


@njit(cache=True)
def _snap_kernel(s: np.ndarray, ext_idx: np.ndarray, radius: int) -> np.ndarray:  # pragma: no cover - compiled
    """keys[e] = max score over the samples whose nearest extremum (within ``radius``) is ext_idx[e]."""
    n = s.shape[0]
    m = ext_idx.shape[0]
    keys = np.full(m, -np.inf)
    r = 0  # first extremum at or after t
    for t in range(n):
        while r < m and ext_idx[r] < t:
            r += 1
        best = -1
        dist = radius + 1
        if r < m:
            best = r
            dist = ext_idx[r] - t
        if r > 0:
            dl = t - ext_idx[r - 1]
            if best < 0 or dl < dist or (dl == dist and s[ext_idx[r - 1]] > s[ext_idx[r]]):
                best = r - 1
                dist = dl
        if best >= 0 and dist <= radius and s[t] > keys[best]:
            keys[best] = s[t]
    return keys


# ------------------------------------------------------------------------------------------------- results


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Extrema:
    """Local extrema of a signal with their 0-dimensional persistence (Eq 7).

    Attributes
    ----------
    indices : ndarray (E,) int      Sample indices, increasing (end samples included).
    polarity : ndarray (E,) int     +1 for a peak (birth in the superlevel filtration), -1 for a valley.
    persistence : ndarray (E,)      |Score(birth) − Score(death)|; the global max and min get max − min.
    partner : ndarray (E,) int      The sample where the extremum's component dies (for the global max its partner
                                    is the global min and vice versa).
    """

    indices: np.ndarray
    polarity: np.ndarray
    persistence: np.ndarray
    partner: np.ndarray


@dataclass(frozen=True, eq=False)
class QuantileSelection:
    """Outcome of the quantile step (Sec 2.2.3, item 1).

    Attributes
    ----------
    candidates : ndarray (C,) int   Ẽ_{q*}, increasing.
    q_star : float                  The selected quantile.
    quantiles, thresholds : ndarray (L,)   The grid Q and τ_q.
    sizes : ndarray (L,) int        |Ẽ_q|.
    errors : ndarray (L,)           nMSE(P, P̂_{Ẽ_q}).
    losses : ndarray (L,)           L(q) = |Ẽ_q|/T + λ·nMSE.
    """

    candidates: np.ndarray
    q_star: float
    quantiles: np.ndarray
    thresholds: np.ndarray
    sizes: np.ndarray
    errors: np.ndarray
    losses: np.ndarray


@dataclass(frozen=True, eq=False)
class PersistenceCurve:
    """g(α) = #{extrema with pers > α} and its Kneedle elbow α* (Sec 2.2.3, item 2).

    Attributes
    ----------
    alpha : float                   α* (0 when no knee was found).
    alphas : ndarray (G,)           α grid: 0 and every distinct positive persistence value, increasing.
    counts : ndarray (G,) int       g(α) on the grid.
    knee_found : bool
    """

    alpha: float
    alphas: np.ndarray
    counts: np.ndarray
    knee_found: bool


@dataclass(frozen=True, eq=False)
class Keyframes:
    """Keyframes of one saliency signal and every intermediate set (enough to draw the paper's Fig. 2).

    Attributes
    ----------
    indices : ndarray (K,) int          The keyframes K, increasing (= ``after_nms``).
    polarity : ndarray (K,) int         +1 peak, -1 valley.
    persistence : ndarray (K,)          Persistence of each keyframe.
    alpha : float                       α*, the Kneedle elbow of g (computed even when ``use_persistence=False``).
    knee_found : bool                   False when g had no knee and α* fell back to 0.
    candidates : ndarray (C,) int       Ẽ_{q*} (all interior extrema when ``use_quantile=False``).
    q_star : float or None              None when the quantile step is off.
    quantiles, losses : ndarray (L,)    The L(q) curve (empty when the quantile step is off).
    after_persistence : ndarray int     E† (= candidates when the persistence step is off).
    after_nms : ndarray int             NMS_w(E†) (= E† when NMS is off).
    alphas, counts : ndarray (G,)       The g(α) curve.
    extrema, extrema_polarity, extrema_persistence : ndarray (E,)
                                        All interior extrema with positive persistence and their persistence.
    nms_window : int                    The window w used (samples).
    """

    indices: np.ndarray
    polarity: np.ndarray
    persistence: np.ndarray
    alpha: float
    knee_found: bool
    candidates: np.ndarray
    q_star: float | None
    quantiles: np.ndarray
    losses: np.ndarray
    after_persistence: np.ndarray
    after_nms: np.ndarray
    alphas: np.ndarray
    counts: np.ndarray
    extrema: np.ndarray
    extrema_polarity: np.ndarray
    extrema_persistence: np.ndarray
    nms_window: int

    def __len__(self) -> int:
        return int(self.indices.shape[0])


# ------------------------------------------------------------------------------------------------- helpers


def _as_score(score: object) -> np.ndarray:
    try:
        s = np.array(score, dtype=float)  # copy: never alias the caller's array
    except (TypeError, ValueError):
        raise ConfigurationError("score must be a numeric array of shape (T,)") from None
    if s.ndim == 2 and s.shape[1] == 1:
        s = s[:, 0]
    if s.ndim != 1:
        raise ConfigurationError(f"score must have shape (T,), got {s.shape}")
    if s.shape[0] < 3:
        raise ConfigurationError(f"score needs at least 3 samples, got {s.shape[0]}")
    if not np.all(np.isfinite(s)):
        t = int(np.flatnonzero(~np.isfinite(s))[0])
        raise ConfigurationError(f"score has a non-finite value at sample {t}; compute it from finite positions")
    return s


def _ascending_order(s: np.ndarray) -> np.ndarray:
    """Samples sorted by (value, index): the total order used throughout (ties broken by index)."""
    order = np.argsort(s)
    sv = s[order]
    if np.any(sv[1:] == sv[:-1]):
        order = np.lexsort((np.arange(s.shape[0]), s))
    return order


def _extrema_from_order(s: np.ndarray, order: np.ndarray) -> Extrema:
    peak_death = _elder_deaths(order[::-1].copy())  # superlevel filtration: decreasing (value, index)
    valley_death = _elder_deaths(order)  # sublevel filtration: increasing (value, index)
    is_peak = peak_death != -2
    idx = np.flatnonzero(is_peak | (valley_death != -2))  # peaks and valleys are disjoint
    peak = is_peak[idx]
    pol = np.where(peak, 1, -1).astype(np.int64)
    partner = np.where(peak, peak_death[idx], valley_death[idx])
    partner[partner == -1] = np.where(peak[partner == -1], order[0], order[-1])  # global max ↔ global min
    pers = np.abs(s[idx] - s[partner])  # Eq (7); the global max/min pair spans the range
    return Extrema(indices=_frozen(idx), polarity=_frozen(pol), persistence=_frozen(pers), partner=_frozen(partner))


def _check_int(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < minimum:
        raise ConfigurationError(f"{name} must be an integer ≥ {minimum}, got {value!r}")
    return int(value)


def _check_positions(positions: object, n: int) -> np.ndarray:
    try:
        p = np.array(positions, dtype=float)
    except (TypeError, ValueError):
        raise ConfigurationError("positions must be a numeric array of shape (T, d)") from None
    if p.ndim == 1:
        p = p[:, None]
    if p.ndim != 2 or p.shape[0] != n:
        raise ConfigurationError(f"positions must have shape (T, d) with T = {n} (the score's length), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ConfigurationError("positions contain non-finite values; fill gaps first (core.demos.preprocess)")
    return p


def _check_quantiles(quantiles: object) -> np.ndarray:
    try:
        q = np.array(quantiles, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigurationError(f"quantiles must be numbers in (0, 1), got {quantiles!r}") from None
    if q.size == 0 or not np.all(np.isfinite(q)) or np.any(q <= 0) or np.any(q >= 1):
        raise ConfigurationError(f"quantiles must be a non-empty list of numbers in (0, 1), got {q.tolist()}")
    return np.sort(q)


def _check_positive(name: str, value: object) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name} must be a positive number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ConfigurationError(f"{name} must be a positive, finite number, got {value!r}")
    return v


def _quantiles_sorted(sorted_values: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``numpy.quantile(..., method="linear")`` from already sorted values."""
    h = (sorted_values.shape[0] - 1) * q
    lo = np.floor(h).astype(np.int64)
    hi = np.minimum(lo + 1, sorted_values.shape[0] - 1)
    return sorted_values[lo] + (h - lo) * (sorted_values[hi] - sorted_values[lo])


def _interior(ext: Extrema, n: int) -> np.ndarray:
    """Mask of the extrema that can be keyframes: not an end sample, positive persistence."""
    return (ext.indices > 0) & (ext.indices < n - 1) & (ext.persistence > 0)


def _rank(order: np.ndarray) -> np.ndarray:
    rank = np.empty(order.shape[0], np.int64)
    rank[order] = np.arange(order.shape[0])
    return rank


# ------------------------------------------------------------------------------------------------- steps


def local_extrema(score: object) -> tuple[np.ndarray, np.ndarray]:
    """Local extrema under the total order (value, index).

    Parameters
    ----------
    score : array_like, shape (T,)

    Returns
    -------
    indices : ndarray (E,) int
        Samples larger (peak) or smaller (valley) than each neighbour, end samples included.
    polarity : ndarray (E,) int
        +1 peak, -1 valley.
    """
    s = _as_score(score)
    up = s[1:] >= s[:-1]  # up[t]: sample t+1 is above sample t in the total order
    peak = np.empty(s.shape[0], bool)
    valley = np.empty(s.shape[0], bool)
    peak[1:-1] = up[:-1] & ~up[1:]
    valley[1:-1] = ~up[:-1] & up[1:]
    peak[0], valley[0] = not up[0], bool(up[0])
    peak[-1], valley[-1] = bool(up[-1]), not up[-1]
    idx = np.flatnonzero(peak | valley)
    return idx, np.where(peak[idx], 1, -1).astype(np.int64)


def persistence_pairs(score: object, polarity: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """0-dimensional persistence pairs of one filtration (elder rule, union–find, O(T log T)).

    Parameters
    ----------
    score : array_like, shape (T,)
    polarity : {1, -1}
        1: superlevel filtration, births are peaks and deaths valleys; -1: sublevel filtration, births are valleys.

    Returns
    -------
    births : ndarray (P,) int
        The extrema of that polarity, increasing.
    deaths : ndarray (P,) int
        Where each dies; the global extremum is paired with the opposite global extremum.
    persistence : ndarray (P,)
        |Score(birth) − Score(death)| (Eq 7).
    """
    if polarity not in (1, -1):
        raise ConfigurationError(f"polarity must be 1 (peaks) or -1 (valleys), got {polarity!r}")
    ext = extrema_persistence(score)
    keep = ext.polarity == polarity
    return ext.indices[keep].copy(), ext.partner[keep].copy(), ext.persistence[keep].copy()


def extrema_persistence(score: object) -> Extrema:
    """Every local extremum of ``score`` with its persistence (both filtrations, Eq 7).

    Peaks carry the persistence of the superlevel filtration, valleys that of the sublevel filtration; ties in value
    are broken by index.  The global max and min get the range.

    Parameters
    ----------
    score : array_like, shape (T,)

    Returns
    -------
    Extrema
    """
    s = _as_score(score)
    return _extrema_from_order(s, _ascending_order(s))


def spline_reconstruction(knots: object, target: object) -> np.ndarray:
    """Natural cubic spline through ``target`` at ``knots`` evaluated at every sample (the P̂ of L(q)).

    Parameters
    ----------
    knots : array_like (K,) int
        Strictly increasing sample indices, K ≥ 2 (two knots give the straight line).
    target : array_like, shape (T,) or (T, d)

    Returns
    -------
    ndarray, shape (T, d)
    """
    y = np.array(target, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    k = np.array(knots, dtype=np.int64).reshape(-1)
    if k.size < 2 or np.any(np.diff(k) <= 0) or k[0] < 0 or k[-1] >= y.shape[0]:
        raise ConfigurationError("knots must be at least 2 strictly increasing sample indices inside the signal")
    values = np.ascontiguousarray(y[k].T)  # (d, K)
    m = _second_derivatives(k, values)
    t = np.arange(y.shape[0], dtype=float)
    seg = np.clip(np.searchsorted(k, t, side="right") - 1, 0, k.size - 2)
    h = (k[seg + 1] - k[seg]).astype(float)
    b = (t - k[seg]) / h
    a = 1.0 - b
    recon = (a * values[:, seg] + b * values[:, seg + 1]
             + ((a**3 - a) * m[:, seg] + (b**3 - b) * m[:, seg + 1]) * h**2 / 6.0)
    return np.ascontiguousarray(recon.T)


def _snap_keys(s: np.ndarray, ext_idx: np.ndarray, ext_pol: np.ndarray, radius: int) -> np.ndarray:
    """Per extremum, the largest score among the samples that snap to it (valleys: their own score).

    Every sample snaps to the nearest extremum of ``ext_idx`` (at equal distance to the one with the larger score)
    if that is at most ``radius`` samples away; Ẽ_q is then {e : key(e) > τ_q}.
    """
    keys: np.ndarray = _snap_kernel(s, ext_idx, radius)
    valley = ext_pol < 0
    keys[valley] = s[ext_idx[valley]]  # a valley is a candidate only when it is itself above τ_q
    return keys


def quantile_candidates(
    score: object,
    positions: object | None = None,
    *,
    quantiles: object = DEFAULT_QUANTILES,
    snap_radius: int = 3,
    fidelity_weight: float = 1.0,
) -> QuantileSelection:
    """Candidate extrema from a quantile grid and the sparsity–fidelity choice of q* (Sec 2.2.3, item 1).

    Parameters
    ----------
    score : array_like, shape (T,)
    positions : array_like, shape (T, d), optional
        Trajectory reconstructed by the spline; the score itself when omitted.
    quantiles : array_like (L,)
        Grid Q ⊂ (0, 1).
    snap_radius : int
        A super-threshold sample farther than this from every extremum is dropped.
    fidelity_weight : float
        λ > 0 in L(q) = |Ẽ_q|/T + λ·nMSE.

    Returns
    -------
    QuantileSelection
    """
    s = _as_score(score)
    order = _ascending_order(s)
    return _quantile_step(
        s, order, extrema_persistence(s), positions, _check_quantiles(quantiles),
        _check_int("snap_radius", snap_radius, 0), _check_positive("fidelity_weight", fidelity_weight),
    )


def _quantile_step(
    s: np.ndarray,
    order: np.ndarray,
    ext: Extrema,
    positions: object | None,
    q: np.ndarray,
    radius: int,
    lam: float,
) -> QuantileSelection:
    n = s.shape[0]
    target = s[None, :] if positions is None else np.ascontiguousarray(_check_positions(positions, n).T)  # (d, T)
    mask = _interior(ext, n)
    ext_idx, ext_pol = ext.indices[mask], ext.polarity[mask]
    tau = _quantiles_sorted(s[order], q)  # τ_q
    keys = _snap_keys(s, ext_idx, ext_pol, radius) if ext_idx.size else np.empty(0)
    total = float(np.sum((target - target.mean(axis=1)[:, None]) ** 2))
    sizes = np.empty(q.size, np.int64)
    errors = np.empty(q.size)
    cache: dict[int, float] = {}
    for i, thr in enumerate(tau):
        chosen = ext_idx[keys > thr]  # Ẽ_q; nested in q, so its size identifies it
        sizes[i] = chosen.size
        if chosen.size not in cache:
            knots = np.concatenate([[0], chosen, [n - 1]]).astype(np.int64)
            sse = float(_spline_sse(knots, target))
            cache[chosen.size] = sse / total if total > 0 else 0.0
        errors[i] = cache[chosen.size]
    losses = sizes / n + lam * errors  # L(q): sparsity + λ · normalised reconstruction error
    best = int(np.flatnonzero(losses <= losses.min() + _LOSS_RTOL * max(1.0, abs(float(losses.min()))))[0])
    chosen = ext_idx[keys > tau[best]] if ext_idx.size else np.empty(0, np.int64)
    return QuantileSelection(
        candidates=_frozen(chosen.astype(np.int64)),
        q_star=float(q[best]),
        quantiles=_frozen(q.copy()),
        thresholds=_frozen(tau),
        sizes=_frozen(sizes),
        errors=_frozen(errors),
        losses=_frozen(losses),
    )


def kneedle(x: object, y: object, *, sensitivity: float = 1.0) -> int | None:
    """Knee of a convex, decreasing curve by Kneedle (Satopää et al. 2011).

    Both axes are normalised to [0, 1]; the difference curve D = (1 − x̂) − ŷ is the height of the chord above the
    curve, and the knee is its maximum (the first one within round-off).  It is accepted only if D exceeds
    ``sensitivity`` × mean(Δx̂), Kneedle's threshold.

    Parameters
    ----------
    x : array_like (G,)
        Strictly increasing.
    y : array_like (G,)
        Non-increasing values.
    sensitivity : float
        Kneedle's S ≥ 0.

    Returns
    -------
    int or None
        Index of the knee, or None when the curve has fewer than 3 points, is flat, or has no convex bend.
    """
    xs = np.asarray(x, dtype=float).reshape(-1)
    ys = np.asarray(y, dtype=float).reshape(-1)
    if xs.shape != ys.shape:
        raise ConfigurationError(f"x and y must have the same length, got {xs.size} and {ys.size}")
    if not math.isfinite(sensitivity) or sensitivity < 0:
        raise ConfigurationError(f"sensitivity must be a non-negative number, got {sensitivity}")
    if xs.size >= 2 and np.any(np.diff(xs) <= 0):
        raise ConfigurationError("kneedle needs strictly increasing x")
    return _knee(xs, ys, float(sensitivity))


def _knee(xs: np.ndarray, ys: np.ndarray, sensitivity: float) -> int | None:
    g = xs.size
    if g < 3:
        return None
    y_lo, y_hi = ys.min(), ys.max()
    if y_hi <= y_lo:
        return None
    diff = (1.0 - (xs - xs[0]) / (xs[-1] - xs[0])) - (ys - y_lo) / (y_hi - y_lo)  # Kneedle's difference curve
    top = float(diff.max())
    if top <= sensitivity / (g - 1):  # Kneedle threshold S · mean(Δx̂)
        return None
    return int(np.argmax(diff >= top - _LOSS_RTOL * top))  # the first maximum within round-off


def persistence_threshold(persistence: object, *, sensitivity: float = 1.0) -> PersistenceCurve:
    """g(α) = #{pers > α} and its elbow α* (Sec 2.2.3, item 2).

    Parameters
    ----------
    persistence : array_like (E,)
        Persistence of the extrema (non-negative; zeros are ignored).
    sensitivity : float
        Kneedle's S.

    Returns
    -------
    PersistenceCurve
        α* = the α of the knee, or 0 with ``knee_found=False`` (see the module notes).
    """
    p = np.asarray(persistence, dtype=float).reshape(-1)
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ConfigurationError("persistence values must be finite and non-negative")
    if not math.isfinite(sensitivity) or sensitivity < 0:
        raise ConfigurationError(f"sensitivity must be a non-negative number, got {sensitivity}")
    return _persistence_curve(p, float(sensitivity))


def _persistence_curve(p: np.ndarray, sensitivity: float) -> PersistenceCurve:
    p = np.sort(p[p > 0])
    if p.size:
        last = np.empty(p.size, bool)  # last occurrence of each distinct value
        last[-1] = True
        np.not_equal(p[1:], p[:-1], out=last[:-1])
        alphas = np.concatenate([[0.0], p[last]])
        counts = np.concatenate([[p.size], p.size - 1 - np.flatnonzero(last)])  # g(α) = #{pers > α}
    else:
        alphas, counts = np.zeros(1), np.zeros(1, np.int64)
    knee = _knee(alphas, counts, sensitivity)
    alpha = float(alphas[knee]) if knee is not None else 0.0
    return PersistenceCurve(alpha=alpha, alphas=_frozen(alphas), counts=_frozen(counts.astype(np.int64)),
                            knee_found=knee is not None)


def _nms_mask(rank: np.ndarray, indices: np.ndarray, polarity: np.ndarray, window: int) -> np.ndarray:
    """Keep-mask of NMS over ``indices`` (any order); ``rank`` is the total-order rank of every sample."""
    keep = np.ones(indices.shape[0], bool)
    if window == 0 or indices.size == 0:
        return keep
    for sign in (1, -1):
        members = np.flatnonzero(polarity == sign)
        if members.size < 2:
            continue
        srt = members[np.argsort(indices[members])]
        keep[srt] = _nms_kernel(indices[srt], sign * rank[indices[srt]], window)
    return keep


def non_maximum_suppression(score: object, indices: object, polarity: object, window: int) -> np.ndarray:
    """Same-polarity non-maximum suppression (Sec 2.2.3, item 3).

    A peak is kept if no other peak of ``indices`` within ±``window`` samples is larger, a valley if no other valley
    within ±``window`` is smaller (ties broken by index, a later sample counting as larger).

    Parameters
    ----------
    score : array_like, shape (T,)
    indices : array_like (n,) int
        Extrema to filter (distinct samples).
    polarity : array_like (n,) int
        +1 peak, -1 valley, one per index.
    window : int
        Half-width w ≥ 0 in samples (0 keeps everything).

    Returns
    -------
    ndarray int
        The kept indices, increasing.
    """
    s = _as_score(score)
    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    pol = np.asarray(polarity, dtype=np.int64).reshape(-1)
    if idx.shape != pol.shape:
        raise ConfigurationError("indices and polarity must have the same length")
    if idx.size and (idx.min() < 0 or idx.max() >= s.shape[0] or np.unique(idx).size != idx.size):
        raise ConfigurationError("indices must be distinct samples of the score")
    if not np.all(np.isin(pol, (-1, 1))):
        raise ConfigurationError("polarity entries must be +1 (peak) or -1 (valley)")
    w = _check_int("window", window, 0)
    keep = _nms_mask(_rank(_ascending_order(s)), idx, pol, w)
    return np.sort(idx[keep])


def default_nms_window(n_samples: int) -> int:
    """The default NMS half-width: ``max(3, ceil(T / 100))`` samples."""
    return max(3, math.ceil(n_samples / 100))


# ------------------------------------------------------------------------------------------------- pipeline


def extract_keyframes(
    score: object,
    positions: object | None = None,
    *,
    quantiles: object = DEFAULT_QUANTILES,
    snap_radius: int = 3,
    fidelity_weight: float = 1.0,
    nms_window: int | None = None,
    knee_sensitivity: float = 1.0,
    use_quantile: bool = True,
    use_persistence: bool = True,
    use_nms: bool = True,
    **unknown: Any,
) -> Keyframes:
    """Keyframes K = NMS_w({e ∈ Ẽ_{q*} : pers(e) > α*}) of a saliency signal (Sec 2.2.3).

    Parameters
    ----------
    score : array_like, shape (T,)
        Saliency Score(t) (Eq 6), finite, T ≥ 3.  Not modified.
    positions : array_like, shape (T, d), optional
        The trajectory the quantile step reconstructs; the score itself when omitted.
    quantiles : array_like (L,)
        Quantile grid Q ⊂ (0, 1), default ``linspace(0.60, 0.95, 8)``.
    snap_radius : int
        Snapping radius of the quantile step (samples), default 3.
    fidelity_weight : float
        λ > 0 of the sparsity–fidelity loss, default 1.
    nms_window : int, optional
        NMS half-width w in samples, default :func:`default_nms_window` (``max(3, ceil(T/100))``).
    knee_sensitivity : float
        Kneedle's S, default 1.
    use_quantile, use_persistence, use_nms : bool
        Switch each step off for ablations.

    Returns
    -------
    Keyframes

    Raises
    ------
    ConfigurationError
        A non-finite or too short score, mismatched positions, an option outside its domain or an unknown option.
    """
    if unknown:
        raise ConfigurationError(
            f"unknown keyframe option(s) {sorted(unknown)}; valid options are quantiles, snap_radius, fidelity_weight, "
            "nms_window, knee_sensitivity, use_quantile, use_persistence, use_nms"
        )
    for name, flag in (("use_quantile", use_quantile), ("use_persistence", use_persistence), ("use_nms", use_nms)):
        if not isinstance(flag, (bool, np.bool_)):
            raise ConfigurationError(f"{name} must be True or False, got {flag!r}")
    s = _as_score(score)
    n = s.shape[0]
    q = _check_quantiles(quantiles)
    radius = _check_int("snap_radius", snap_radius, 0)
    lam = _check_positive("fidelity_weight", fidelity_weight)
    w = default_nms_window(n) if nms_window is None else _check_int("nms_window", nms_window, 0)
    try:
        sens = float(knee_sensitivity)
    except (TypeError, ValueError):
        raise ConfigurationError(f"knee_sensitivity must be a non-negative number, got {knee_sensitivity!r}") from None
    if not math.isfinite(sens) or sens < 0:
        raise ConfigurationError(f"knee_sensitivity must be a non-negative number, got {knee_sensitivity!r}")

    order = _ascending_order(s)
    ext = _extrema_from_order(s, order)
    interior = _interior(ext, n)
    ext_idx, ext_pol, ext_pers = ext.indices[interior], ext.polarity[interior], ext.persistence[interior]

    if use_quantile:
        sel = _quantile_step(s, order, ext, positions, q, radius, lam)
        candidates, q_star = sel.candidates, sel.q_star
        q_grid, losses = sel.quantiles, sel.losses
    else:
        if positions is not None:
            _check_positions(positions, n)
        candidates, q_star = ext_idx, None
        q_grid, losses = np.empty(0), np.empty(0)
    cand_pos = np.searchsorted(ext_idx, candidates)
    cand_pol = ext_pol[cand_pos]
    cand_pers = ext_pers[cand_pos]

    curve = _persistence_curve(ext_pers, sens)
    if use_persistence:
        keep = cand_pers > curve.alpha  # E† = {e : pers(e) > α*}
        after_pers, pers_pol = candidates[keep], cand_pol[keep]
    else:
        after_pers, pers_pol = candidates, cand_pol

    if use_nms:
        mask = _nms_mask(_rank(order), after_pers, pers_pol, w)  # K = NMS_w(E†)
        final, final_pol = after_pers[mask], pers_pol[mask]
    else:
        final, final_pol = after_pers, pers_pol

    final = np.asarray(final, np.int64)
    return Keyframes(
        indices=_frozen(final.copy()),
        polarity=_frozen(np.asarray(final_pol, np.int64).copy()),
        persistence=_frozen(ext_pers[np.searchsorted(ext_idx, final)].copy()),
        alpha=curve.alpha,
        knee_found=curve.knee_found,
        candidates=_frozen(np.asarray(candidates, np.int64).copy()),
        q_star=q_star,
        quantiles=_frozen(np.asarray(q_grid, float).copy()),
        losses=_frozen(np.asarray(losses, float).copy()),
        after_persistence=_frozen(np.asarray(after_pers, np.int64).copy()),
        after_nms=_frozen(final.copy()),
        alphas=curve.alphas,
        counts=curve.counts,
        extrema=_frozen(ext_idx.copy()),
        extrema_polarity=_frozen(ext_pol.copy()),
        extrema_persistence=_frozen(ext_pers.copy()),
        nms_window=w,
    )
