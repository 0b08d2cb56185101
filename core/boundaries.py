"""Boundary instants after the joint alignment: the covered-fraction rule (the documented instant) and onsets.

Not in the paper.  The HSMM's Viterbi boundaries (Sec 2.3.3) are where one phase's Gaussian stops explaining the
samples better than the next one's — not a documented instant of the motion.  :func:`transport_instants` makes the
boundary between a stationary phase (still or working in place) and a transport one:

- phase k is a *transport* when the median positions c_{k−1}, c_{k+1} of its neighbours are far apart compared
  with how much each neighbour moves about its own median (‖c_{k+1} − c_{k−1}‖ > 4 max(r_{k−1}, r_{k+1}),
  r = median distance to the median) and phase k itself either spreads more than twice as much as either
  neighbour, or makes at least half of the way from c_{k−1} to c_{k+1} (from its first to its last sample, along
  c_{k+1} − c_{k−1}) while neither neighbour gets further than a quarter of that distance from where it started
  (a transport whose Viterbi phase also holds a long slow start, next to a neighbour that works in place,
  spreads little about its median but still makes the way; a stroke between two strokes does not qualify);
- its covered fraction is λ(t) = (p(t) − c_{k−1})·(c_{k+1} − c_{k−1}) / ‖c_{k+1} − c_{k−1}‖²;
- the **boundary** into the transport is the first sample at which λ ≥ ``settle`` (2 %) for good (after the
  last crossing before the transport's half-way sample), the boundary out of it the first sample at which
  λ > 1 − ``settle``;
- the **onset** (the other instant, where the motion leaves rest) is the change point τ of a two-regime
  least-squares fit of λ from the middle of the stationary neighbour up to the first sample past ``ONSET_RISE``
  (25 %) of the way (:func:`rest_departure`): rest is a constant level plus, when the neighbour works in place,
  its dominant periodic component (:func:`dominant_frequency` of the neighbour's positions without its first and
  last eighths, kept only where a sinusoid explains ≥ ``PERIODIC_R2`` of their variance) that stops at τ; the
  motion is A (t − τ)₊^p, A ≥ 0, with the exponent p free in ``EXPONENTS`` (1…8) — the leading-order growth of
  any motion that leaves rest, whatever its velocity profile (p = 1 for a step in speed, 2 for a step in
  acceleration, 3 for a step in jerk, higher for slower starts; one fixed exponent does much worse on the dev
  suites, see the study below).  The arrival is the same fit on 1 − λ run backwards from the middle of the next
  neighbour.  The onset is never later than the boundary, the arrival never earlier; one fit reads at most
  ``MAX_WINDOW`` samples of rest.

Every other boundary (between two stationary phases, a channel-only change, two transports) keeps its Viterbi
instant for both.  The rule reads positions only.

Why 2 % (``SETTLE``): a boundary must be a definite instant of the motion whatever the velocity profile.  The
mathematical onset (0 %) of a smooth move is invisible (a minimum-jerk move has covered 0.1 % of its way 5 % of
its duration after it started) and the instant of peak speed depends on the profile; "has covered 2 % of its way"
is measurable from positions for every profile and sits 0–0.3 s after the onset.  The onset is an estimate by
extrapolation, not a measurement; ``benchmarks.domains.phased`` records both instants as ground truth, the reports
score both, and :mod:`benchmarks.onset_study` compares onset rules on the dev seeds (docs/onset_study.json; the
constants above were chosen there, on dev seeds only).  A threshold rule (λ leaves 3 σ of the neighbour's own λ,
at most 2 %) came before the fit and is kept in the study as ``threshold``.  A local L2 change-point search around
each Viterbi boundary (±0.6 s) was tried before the covered-fraction rule and dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from core.errors import ConfigurationError

__all__ = [
    "SETTLE",
    "ONSET_RISE",
    "EXPONENTS",
    "PERIODIC_R2",
    "MAX_WINDOW",
    "dominant_frequency",
    "rest_departure",
    "Transport",
    "transports",
    "transport_instants",
    "boundary_instants",
]

SETTLE = 0.02
ONSET_RISE = 0.25
EXPONENTS = np.arange(1.0, 8.0 + 1e-9, 0.25)
PERIODIC_R2 = 0.6
MAX_WINDOW = 1024  # samples one onset fit reads at most (the cost grows with its square)


def dominant_frequency(X: np.ndarray, *, min_r2: float = PERIODIC_R2, min_cycles: float = 1.0) -> float | None:
    """The angular frequency (rad per sample) of the sinusoid that best explains a stationary piece, or None.

    Parameters
    ----------
    X : ndarray (n,) or (n, d)
        Samples of one stationary phase (positions, or one coordinate).
    min_r2 : float
        Fraction of the variance about a linear trend that one sinusoid (its amplitude and phase free per column,
        one frequency shared) must explain; below it the piece is not periodic and None is returned.
    min_cycles : float
        The lowest frequency considered, in cycles over the piece.

    Returns
    -------
    float or None
        ω in (0, π) rad per sample from a zero-padded periodogram, refined on a fine grid around its peak.
    """
    A = np.asarray(X, dtype=float)
    if A.ndim == 1:
        A = A[:, None]
    if A.ndim != 2:
        raise ConfigurationError(f"X must be (n,) or (n, d), got shape {A.shape}")
    if not 0.0 < min_r2 <= 1.0:
        raise ConfigurationError(f"min_r2 must be in (0, 1], got {min_r2}")
    n = A.shape[0]
    if n < 8 or not np.all(np.isfinite(A)):
        return None
    t = np.arange(n, dtype=float)
    trend = np.stack([np.ones(n), t - t.mean()], axis=1)
    coef, *_ = np.linalg.lstsq(trend, A, rcond=None)
    R = A - trend @ coef
    base = float((R**2).sum())
    if base <= 0.0:
        return None
    n_fft = 8 * int(2 ** np.ceil(np.log2(n)))
    power = (np.abs(np.fft.rfft(R, n=n_fft, axis=0)) ** 2).sum(axis=1)
    omega = 2.0 * np.pi * np.arange(power.size) / n_fft
    allowed = (omega >= 2.0 * np.pi * min_cycles / n) & (omega < np.pi * 0.95)
    if not allowed.any():
        return None
    w0 = float(omega[np.flatnonzero(allowed)[np.argmax(power[allowed])]])
    # refine on a grid of one periodogram bin either side: the sinusoid's gain over the trend for each ω at once
    step = 2.0 * np.pi / n_fft
    w = np.linspace(max(w0 - step, 1e-6), w0 + step, 9)
    q, _ = np.linalg.qr(trend)
    C, S = np.cos(np.outer(t, w)), np.sin(np.outer(t, w))
    C, S = C - q @ (q.T @ C), S - q @ (q.T @ S)  # (n, 9): the sinusoids without their trend
    G = np.stack([np.stack([(C * C).sum(0), (C * S).sum(0)], -1), np.stack([(C * S).sum(0), (S * S).sum(0)], -1)], -2)
    rhs = np.stack([C.T @ R, S.T @ R], axis=1)  # (9, 2, d)
    G = G + 1e-12 * np.maximum(np.einsum("wii->w", G), 1e-300)[:, None, None] * np.eye(2)
    gain = np.einsum("wid,wid->w", rhs, np.linalg.solve(G, rhs))
    best = int(np.argmax(gain))
    return float(w[best]) if gain[best] >= min_r2 * base else None


def rest_departure(
    y: np.ndarray,
    latest: int | None = None,
    *,
    omega: float | None = None,
    exponents: np.ndarray = EXPONENTS,
    earliest: int = 2,
) -> int:
    """Where a signal leaves rest: the change point of a two-regime least-squares fit.

    The model is y(t) = c + [a cos ωt + b sin ωt]·1(t < τ) + A (t − τ)₊^p with A ≥ 0: a constant level (plus a
    periodic fluctuation at ω when given, which stops at τ) and then a rise that grows like a power of the time
    since τ, p ∈ ``exponents``.  τ runs over the samples ``earliest``..``latest``; c, a, b, A are linear and solved
    exactly for every (τ, p) (prefix sums and one product, no loop over τ).

    Parameters
    ----------
    y : ndarray (T,)
        The signal, at rest first and rising at the end (e.g. a transport's covered fraction λ up to 25 %).
    latest : int, optional
        The latest admissible τ (default T − 3).
    omega : float, optional
        Angular frequency (rad per sample) of the rest regime's periodic fluctuation (:func:`dominant_frequency`).
    exponents : ndarray
        Candidate growth exponents p > 0.
    earliest : int
        The earliest admissible τ (at least 2: the rest regime has two samples).

    Returns
    -------
    int
        τ̂, the sample at which the rise starts (the rise is 0 there: the last sample at rest, the first at or
        after the onset); ``latest`` when no admissible rise (A > 0) is found.
    """
    y = np.asarray(y, dtype=float)
    p = np.asarray(exponents, dtype=float).ravel()
    if y.ndim != 1:
        raise ConfigurationError(f"y must be one-dimensional, got shape {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ConfigurationError("y must be finite (fill gaps before calling rest_departure)")
    if p.size == 0 or np.any(p <= 0):
        raise ConfigurationError("exponents must be positive")
    T = y.size
    hi = T - 3 if latest is None else min(int(latest), T - 3)
    if hi < 2:
        return max(0, min(T - 1, hi if latest is not None else T - 1))
    if max(2, int(earliest)) > hi:
        return int(hi)
    taus = np.arange(max(2, int(earliest)), hi + 1)
    t = np.arange(T, dtype=float)
    span = T - int(taus[0])  # the longest rising regime
    u = (np.arange(span) / T)[:, None] ** p[None, :]  # (span, P): the rise's shape u = t − τ samples in, ≤ 1
    m = T - taus  # samples in the rising regime
    sx = np.concatenate([np.zeros((1, p.size)), np.cumsum(u, axis=0)])[m]  # Σ x, (nτ, P)
    sxx = np.concatenate([np.zeros((1, p.size)), np.cumsum(u * u, axis=0)])[m]  # Σ x²
    hankel = np.lib.stride_tricks.sliding_window_view(np.concatenate([y, np.zeros(span)]), span)[taus]  # y[τ + u]
    sxy = hankel @ u  # Σ x y
    # rest regime: columns 1 and, when periodic, cos ωt, sin ωt on t < τ (disjoint from the rise's support, so
    # only the constant couples to x): its normal matrix M(τ) and right-hand side r(τ), then the Schur complement
    cols = [np.ones(T)] if omega is None else [np.ones(T), np.cos(omega * t), np.sin(omega * t)]
    k = len(cols)
    M = np.empty((taus.size, k, k))
    r = np.empty((taus.size, k))
    for i in range(k):
        r[:, i] = y.sum() if i == 0 else np.concatenate([[0.0], np.cumsum(cols[i] * y)])[taus]
        for j in range(i, k):
            v = float(T) if i == j == 0 else np.concatenate([[0.0], np.cumsum(cols[i] * cols[j])])[taus]
            M[:, i, j] = M[:, j, i] = v
    M += 1e-9 * np.maximum(np.einsum("nii->ni", M), 1e-12)[:, :, None] * np.eye(k)
    Minv = np.linalg.inv(M)
    h = np.einsum("nij,nj->ni", Minv, r)  # the rest regime's coefficients without the rise
    rest = float(y @ y) - np.einsum("ni,ni->n", h, r)  # rss of rest alone, (nτ,)
    num = sxy - sx * h[:, :1]  # x's correlation with the residual of rest
    den = sxx - sx * sx * Minv[:, :1, 0]
    gain = np.where((num > 0) & (den > 0), num * num / np.where(den > 0, den, 1.0), -np.inf)
    rss = rest[:, None] - gain
    if not np.isfinite(rss).any():
        return int(hi)
    return int(taus[int(np.argmin(rss)) // rss.shape[1]])


def _middle(P: np.ndarray, begin: int, end: int) -> np.ndarray:
    """The piece [begin, end) without its first and last eighths (where a phase meets its neighbours)."""
    q = (end - begin) // 8
    return P[begin + q : end - q]


@threadpool_limits.wrap(limits=1, user_api="blas")  # small products: one BLAS thread is faster on a busy machine
def transport_instants(
    positions: np.ndarray,
    boundaries: np.ndarray,
    *,
    settle: float = SETTLE,
    rise: float = ONSET_RISE,
    periodic_r2: float = PERIODIC_R2,
    exponents: np.ndarray = EXPONENTS,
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
    rise, periodic_r2, exponents
        The onset fit's options (``ONSET_RISE``, ``PERIODIC_R2``, ``EXPONENTS``; :mod:`benchmarks.onset_study`
        varies them); they never move the boundaries.

    Returns
    -------
    boundaries, onsets : ndarray (N − 1,) int each, strictly increasing in 1..T − 1
    """
    P = np.asarray(positions, dtype=float)
    b = np.asarray(boundaries, dtype=np.int64)
    n_phases = b.size + 1
    out, ons = b.copy(), b.copy()
    if not 0.0 < rise < 0.5:
        raise ConfigurationError(
            f"rise must be in (0, 0.5) (the fit stops before the transport's half-way), got {rise}"
        )
    if n_phases < 3:
        return out, ons
    edges = np.concatenate([[0], b, [P.shape[0]]]).astype(np.int64)
    periodic: dict[int, float | None] = {}  # the stationary phases' dominant frequencies, each computed once
    for tr in transports(P, b, settle=settle):
        k, lo, lam, t50, start, end = tr.phase, tr.offset, tr.covered, tr.half_way, tr.start, tr.end
        out[k - 1], out[k] = lo + start, lo + end
        # onsets: the two-regime fit on λ (departure) and on 1 − λ backwards (arrival)
        for j in (k - 1, k + 1):
            if j not in periodic:
                periodic[j] = dominant_frequency(_middle(P, edges[j], edges[j + 1]), min_r2=periodic_r2)
        onset = _departure(lam[:t50], start, periodic[k - 1], rise, exponents, settle)
        back = (1.0 - lam[t50:])[::-1]
        arrival = lam.size - 1 - _departure(back, lam.size - 1 - end, periodic[k + 1], rise, exponents, settle)
        ons[k - 1], ons[k] = lo + min(onset, start), lo + max(arrival, end)
    return _strictly_increasing(out, P.shape[0]), _strictly_increasing(ons, P.shape[0])


@dataclass(frozen=True, eq=False)
class Transport:
    """One transport phase found by :func:`transports`: its covered fraction λ over [offset, offset + len(λ)) —
    from the middle of the phase before to the middle of the phase after — and, window-local, the first sample
    past half-way and the boundary instants into and out of it (module docstring)."""

    phase: int
    offset: int
    covered: np.ndarray
    half_way: int
    start: int
    end: int
    origin: np.ndarray
    chord: np.ndarray


def transports(positions: np.ndarray, boundaries: np.ndarray, *, settle: float = SETTLE) -> list[Transport]:
    """The transports between two stationary neighbours of one demonstration (module docstring), with their covered
    fraction and their ``settle`` boundary instants; the one test of :func:`transport_instants` (and of the onset
    rules that :mod:`benchmarks.onset_study` compares with it)."""
    P = np.asarray(positions, dtype=float)
    b = np.asarray(boundaries, dtype=np.int64)
    n_phases = b.size + 1
    if n_phases < 3:
        return []
    edges = np.concatenate([[0], b, [P.shape[0]]]).astype(np.int64)
    pieces = [P[edges[k] : max(edges[k + 1], edges[k] + 1)] for k in range(n_phases)]
    centres = [np.median(p, axis=0) for p in pieces]
    spread = [float(np.median(np.linalg.norm(p - c, axis=1))) for p, c in zip(pieces, centres)]
    found = []
    for k in range(1, n_phases - 1):
        a, c = centres[k - 1], centres[k + 1]
        chord = c - a
        dist = float(np.linalg.norm(chord))
        if dist <= 0:
            continue
        neighbours = max(spread[k - 1], spread[k + 1])
        made = float((pieces[k][-1] - pieces[k][0]) @ chord) / dist  # the way phase k makes along the chord
        moved = max(float(np.linalg.norm(pieces[j][-1] - pieces[j][0])) for j in (k - 1, k + 1))
        makes_the_way = made >= 0.5 * dist and moved <= 0.25 * dist
        if not (dist > 4.0 * neighbours and (spread[k] > 2.0 * neighbours or makes_the_way)):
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
        found.append(Transport(k, lo, lam, t50, start, end, a, chord))
    return found


def _departure(
    lam: np.ndarray, start: int, omega: float | None, rise: float, exponents: np.ndarray, settle: float
) -> int:
    """:func:`rest_departure` of λ (at rest first) fitted up to the first sample past ``rise`` for good, τ ≤ start;
    at most the last ``MAX_WINDOW`` samples of rest before the 2 % instant (long recordings stay cheap), and the
    documented instant itself where there is too little to fit or λ is not finite.

    τ is searched no earlier than twice the lead a power rise can have: u^p with p ≤ max(exponents) that covers
    ``settle`` at u_s and ``rise`` at u_r has u_s / u_r = (settle / rise)^(1/p) ≤ r, so
    τ ≥ t_s − r / (1 − r)·(t_r − t_s).
    """
    low = np.flatnonzero(lam < rise)
    n = min(int(low[-1]) + 2, lam.size) if low.size else lam.size
    first = max(0, min(n - MAX_WINDOW, start - 16))
    y = lam[first:n]
    if y.size < 6 or start - first < 2 or not np.all(np.isfinite(y)):
        return start
    r = (settle / rise) ** (1.0 / float(np.max(exponents)))
    lead = int(np.ceil(2.0 * r / (1.0 - r) * max(n - start, 1))) + 2
    return first + rest_departure(
        y, min(start - first, y.size - 3), omega=omega, exponents=exponents, earliest=start - first - lead
    )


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
