"""Explicit-duration HSMM recursions as numba kernels over plain arrays (Eq 13–18 of the paper).

Every kernel works in the log domain (Eq 18) on the same five inputs, all for one sequence:

============  ==============  ================================================================================
name          shape           meaning
============  ==============  ================================================================================
log_start     (N,)            log π_i, the first segment's state
log_trans     (N, N)          log a_ij between *segments* (−inf where the topology forbids it, incl. i = j)
log_dur       (N, D)          log p_i(d) for d = 1..D (column d − 1); D = D_max
log_end       (N,)            0 where a state may close the sequence, −inf otherwise (left-to-right:
                              only the last)
log_cum       (N, T + 1)      C_i[t] = Σ_{r<t} log b_i(o_r), so a segment (s, s + d] of state i costs
                              C_i[s + d] − C_i[s] in O(1)
============  ==============  ================================================================================

Times are *cut points* t = 0..T: a segment "(s, e]" covers observations s..e−1 (0-based) and has duration e −
s.

- ``alpha[i, t]`` = log P(o_<t, a segment of i ends at t)                               — Eq (13)
- ``log_u[i, s]`` = log P(o_<s, a segment of i starts at s) = LSE_j alpha[j, s] + log a_ji (log π_i at s = 0)
- ``beta[i, t]``  = log P(o_≥t | a segment of i ended at t), beta[i, T] = log_end[i]      — Eq (14)
- ``log_bstar[i, s]`` = log P(o_≥s | a segment of i starts at s)

so that log P(O) = LSE_i alpha[i, T] + log_end[i] = LSE_i log π_i + log_bstar[i, 0].  The forward pass stores
``v = log_u − C`` and the backward pass ``g = C + beta`` so that the inner loop over d is one addition of two
contiguous arrays plus a log-sum-exp; the state-segment posterior of (s, s + d] for state i is exp(v[i, s] +
log_dur[i, d − 1] + g[i, s + d] − log P(O)), from which the duration posterior (Eq 16 summed over t), the
state posterior γ (Eq 15, via cumulative sums of segment starts and ends) and the transition posterior follow.

Log-sum-exp over the D_max durations (Eq 18), chosen by measurement.  The window maximum is taken in blocks of
16 terms with four independent accumulators (a single max chain is latency-bound and LLVM does not vectorise
float max reductions), keeping each block's maximum; then Σ exp(x − max) is computed only over blocks whose
maximum is within ``PRUNE`` of the window's, branch-free inside a block with a polynomial exponential that
LLVM vectorises: exp(y) = (p(y / 64))⁶⁴ with p the degree-16 Taylor polynomial, for y = x − max clamped at
−``PRUNE`` = −50.  A clamped term contributes at most e^-50 ≈ 2e-22 of the result and there are at most D_max
of them, so the sum is unchanged at double precision; the relative error of the exponential is below 3e-14
(tested against the brute-force enumeration to 1e-10 absolute).  libm's scalar ``exp`` was 5–9 ns per term on
the benchmark machine, the polynomial about 1 ns.  Once t ≥ D_max, blocks are not even visited when they
cannot matter: a sliding maximum of 16 samples of v (forward, Viterbi) or g (backward) and the block maxima of
the duration rows bound every term of a block; the block with the largest bound is evaluated first and any
block whose bound lies below the running maximum − PRUNE (Viterbi: below the running maximum) is skipped — it
would contribute nothing, so the result is the same.  The N × N transition step shares one maximum over the
predecessors, so it needs N exponentials per time step instead of N² (rows that could underflow are done
exactly).

Complexity: forward, backward and the duration posterior are O(N·T·D_max + N²·T) each; Viterbi the same with
max.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["PRUNE", "forward", "backward", "posteriors", "viterbi", "cumulative_log_emissions"]

PRUNE = 50.0
_NEG_INF = -np.inf
# reassociation (vectorised sums), no NaNs anywhere; infinities are allowed (−inf marks impossible paths)
_FM = {"nnan", "nsz", "reassoc", "contract", "arcp"}


def cumulative_log_emissions(log_emission: np.ndarray) -> np.ndarray:
    """C_i[t] = Σ_{r<t} log b_i(o_r) as an (N, T + 1) C-contiguous array from log_emission (T, N)."""
    log_emission = np.asarray(log_emission, dtype=np.float64)
    out = np.zeros((log_emission.shape[1], log_emission.shape[0] + 1))
    np.cumsum(log_emission.T, axis=1, out=out[:, 1:])
    return out


@njit(fastmath=_FM, inline="always", cache=True)
def _exp_clamped(y):  # pragma: no cover - compiled
    """exp(max(y, −PRUNE)) for y ≤ 0 as (p(y/64))^64, p the degree-16 Taylor polynomial (error < 3e-14)."""
    z = (y if y > -PRUNE else -PRUNE) * 0.015625
    # Horner scheme of Σ_{j ≤ 16} z^j / j!
    p = 4.7794773323873853e-14
    p = 7.6471637318198164e-13 + z * p
    p = 1.1470745597729725e-11 + z * p
    p = 1.6059043836821613e-10 + z * p
    p = 2.0876756987868100e-09 + z * p
    p = 2.5052108385441720e-08 + z * p
    p = 2.7557319223985888e-07 + z * p
    p = 2.7557319223985893e-06 + z * p
    p = 2.4801587301587302e-05 + z * p
    p = 1.9841269841269841e-04 + z * p
    p = 1.3888888888888889e-03 + z * p
    p = 8.3333333333333332e-03 + z * p
    p = 4.1666666666666664e-02 + z * p
    p = 1.6666666666666666e-01 + z * p
    p = 0.5 + z * p
    p = 1.0 + z * p
    p = 1.0 + z * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    return p * p


_BLOCK = 16


@njit(fastmath=_FM, inline="always", cache=True)
def _window_max(a, ao, b, bo, n, bmax):  # pragma: no cover - compiled
    """max_k (a[ao + k] + b[bo + k]), k < n; also the maximum of every block of 16 terms in ``bmax``.

    Four independent accumulators per block (a single max chain is latency-bound).
    """
    m = _NEG_INF
    nb = (n + _BLOCK - 1) // _BLOCK
    for blk in range(nb):
        lo = blk * _BLOCK
        hi = min(lo + _BLOCK, n)
        m0 = _NEG_INF
        m1 = _NEG_INF
        m2 = _NEG_INF
        m3 = _NEG_INF
        k = lo
        while k + 4 <= hi:
            x0 = a[ao + k] + b[bo + k]
            x1 = a[ao + k + 1] + b[bo + k + 1]
            x2 = a[ao + k + 2] + b[bo + k + 2]
            x3 = a[ao + k + 3] + b[bo + k + 3]
            m0 = x0 if x0 > m0 else m0
            m1 = x1 if x1 > m1 else m1
            m2 = x2 if x2 > m2 else m2
            m3 = x3 if x3 > m3 else m3
            k += 4
        while k < hi:
            x0 = a[ao + k] + b[bo + k]
            m0 = x0 if x0 > m0 else m0
            k += 1
        m0 = m0 if m0 > m1 else m1
        m2 = m2 if m2 > m3 else m3
        m0 = m0 if m0 > m2 else m2
        bmax[blk] = m0
        m = m0 if m0 > m else m
    return m


@njit(fastmath=_FM, inline="always", cache=True)
def _block_max(a, ao, b, bo, lo, hi):  # pragma: no cover - compiled
    """max_k (a[ao + k] + b[bo + k]) for lo ≤ k < hi with four independent accumulators."""
    m0 = _NEG_INF
    m1 = _NEG_INF
    m2 = _NEG_INF
    m3 = _NEG_INF
    k = lo
    while k + 4 <= hi:
        x0 = a[ao + k] + b[bo + k]
        x1 = a[ao + k + 1] + b[bo + k + 1]
        x2 = a[ao + k + 2] + b[bo + k + 2]
        x3 = a[ao + k + 3] + b[bo + k + 3]
        m0 = x0 if x0 > m0 else m0
        m1 = x1 if x1 > m1 else m1
        m2 = x2 if x2 > m2 else m2
        m3 = x3 if x3 > m3 else m3
        k += 4
    while k < hi:
        x0 = a[ao + k] + b[bo + k]
        m0 = x0 if x0 > m0 else m0
        k += 1
    m0 = m0 if m0 > m1 else m1
    m2 = m2 if m2 > m3 else m3
    return m0 if m0 > m2 else m2


@njit(fastmath=_FM, inline="always", cache=True)
def _window_max_bounded(a, ao, b, n, bmax, a16, b16, margin, partial_bounded):  # pragma: no cover
    """Like :func:`_window_max` (with b offset 0), but skips blocks that cannot matter.

    ``a16[ao + 16·blk]`` bounds a over block blk (a sliding maximum of 16 samples, or of a superset) and
    ``b16[blk]`` bounds b, so U = a16 + b16 bounds every term of the block.  The block with the largest U is
    evaluated first; any other block with U < m − ``margin`` (m the running maximum) is skipped and gets
    bmax = −inf.  With margin = PRUNE a skipped block lies entirely below m − PRUNE, which
    :func:`_window_sumexp` would skip anyway, so the result is unchanged; with margin = 0 (Viterbi) a skipped
    block cannot hold the maximum.  A last partial block is evaluated exactly unless ``partial_bounded``.
    """
    nb = (n + _BLOCK - 1) // _BLOCK
    n_full = n // _BLOCK
    best = 0
    best_u = _NEG_INF
    for blk in range(nb):
        if blk < n_full or partial_bounded:
            ub = a16[ao + blk * _BLOCK] + b16[blk]
        else:
            ub = np.inf
        bmax[blk] = ub  # the bound, for now
        if ub > best_u:
            best_u = ub
            best = blk
    if best_u == _NEG_INF:
        for blk in range(nb):
            bmax[blk] = _NEG_INF
        return _NEG_INF
    lo = best * _BLOCK
    m = _block_max(a, ao, b, 0, lo, min(lo + _BLOCK, n))
    bmax[best] = m
    for blk in range(nb):
        if blk == best:
            continue
        if bmax[blk] >= m - margin:
            lo = blk * _BLOCK
            x = _block_max(a, ao, b, 0, lo, min(lo + _BLOCK, n))
            bmax[blk] = x
            m = x if x > m else m
        else:
            bmax[blk] = _NEG_INF
    return m


@njit(fastmath=_FM, inline="always", cache=True)
def _window_sumexp(a, ao, b, bo, n, m, bmax):  # pragma: no cover - compiled
    """Σ_k exp(a[ao + k] + b[bo + k] − m) (Eq 18 without the log), skipping blocks below m − PRUNE."""
    s = 0.0
    lo_val = m - PRUNE
    nb = (n + _BLOCK - 1) // _BLOCK
    for blk in range(nb):
        if bmax[blk] > lo_val:
            lo = blk * _BLOCK
            hi = min(lo + _BLOCK, n)
            for k in range(lo, hi):
                s += _exp_clamped(a[ao + k] + b[bo + k] - m)
    return s


@njit(fastmath=_FM, inline="always", cache=True)
def _mix(x, trans, log_trans, incoming, e, out):  # pragma: no cover - compiled
    """out[i] = LSE_j (x[j] + log a_ji) if ``incoming`` else LSE_j (log a_ij + x[j]), for all i.

    One shared maximum m = max_j x[j] and N exponentials e_j = exp(x[j] − m) instead of N² (then out[i] = m +
    log Σ_j e_j a_ji); a row whose best term lies more than 600 nats below m, where the shared scaling could
    underflow, is computed exactly term by term instead.
    """
    n = x.shape[0]
    m = _NEG_INF
    for j in range(n):
        m = x[j] if x[j] > m else m
    if m == _NEG_INF:
        for i in range(n):
            out[i] = _NEG_INF
        return
    for j in range(n):
        e[j] = np.exp(x[j] - m)
    for i in range(n):
        mi = _NEG_INF
        s = 0.0
        for j in range(n):
            lp = log_trans[j, i] if incoming else log_trans[i, j]
            y = x[j] + lp
            mi = y if y > mi else mi
            s += e[j] * (trans[j, i] if incoming else trans[i, j])
        if mi == _NEG_INF:
            out[i] = _NEG_INF
        elif mi > m - 600.0:
            out[i] = m + np.log(s)
        else:
            s = 0.0
            for j in range(n):
                lp = log_trans[j, i] if incoming else log_trans[i, j]
                s += np.exp(x[j] + lp - mi)
            out[i] = mi + np.log(s)


@njit(fastmath=_FM, cache=True, nogil=True)
def _block_bounds(rows, nb):  # pragma: no cover - compiled
    """out[i, blk] = max rows[i, 16·blk : 16·blk + 16] (the last block may be partial)."""
    n, width = rows.shape
    out = np.full((n, nb), _NEG_INF)
    for i in range(n):
        for blk in range(nb):
            m = _NEG_INF
            for k in range(blk * _BLOCK, min(blk * _BLOCK + _BLOCK, width)):
                m = rows[i, k] if rows[i, k] > m else m
            out[i, blk] = m
    return out


@njit(fastmath=_FM, inline="always", cache=True)
def _slide16_forward(a, a16, t):  # pragma: no cover - compiled
    """After a[t] is known: a16[t − 15] = max a[t − 15 .. t]."""
    s0 = t - _BLOCK + 1
    if s0 >= 0:
        m = _NEG_INF
        for k in range(s0, t + 1):
            m = a[k] if a[k] > m else m
        a16[s0] = m


@njit(fastmath=_FM, inline="always", cache=True)
def _slide16_backward(a, a16, t, n_t):  # pragma: no cover - compiled
    """After a[t] is known (and all later entries): a16[t] = max a[t .. min(t + 15, n_t)]."""
    m = _NEG_INF
    for k in range(t, min(t + _BLOCK, n_t + 1)):
        m = a[k] if a[k] > m else m
    a16[t] = m


@njit(fastmath=_FM, cache=True, nogil=True)
def _lse_vec(x: np.ndarray) -> float:  # pragma: no cover - compiled
    m = _NEG_INF
    for k in range(x.shape[0]):
        if x[k] > m:
            m = x[k]
    if m == _NEG_INF:
        return _NEG_INF
    s = 0.0
    for k in range(x.shape[0]):
        if x[k] > m - PRUNE:
            s += np.exp(x[k] - m)
    return m + np.log(s)


@njit(fastmath=_FM, cache=True, nogil=True)
def forward(log_start, log_trans, log_dur, log_dur_last, log_end, log_cum):  # pragma: no cover - compiled
    """Forward pass, Eq (13).  Returns (alpha (N, T+1), v = log_u − C (N, T+1), log_likelihood).

    ``log_dur_last`` (N, D) replaces ``log_dur`` for a segment that ends at T: pass ``log_dur`` itself for a
    complete sequence, the log survival function log P(d' ≥ d) for a partial one (a right-censored last
    segment).
    """
    n, t1 = log_cum.shape
    n_t = t1 - 1
    d_max = log_dur.shape[1]
    # reversed duration rows, so that the window over s = t − d is contiguous in both operands
    rev = np.ascontiguousarray(log_dur[:, ::-1])
    rev_last = np.ascontiguousarray(log_dur_last[:, ::-1])
    alpha = np.full((n, t1), _NEG_INF)
    v = np.full((n, t1), _NEG_INF)
    for i in range(n):
        v[i, 0] = log_start[i] - log_cum[i, 0]
    tmp = np.empty(n)
    trans = np.exp(log_trans)
    col = np.empty(n)
    e = np.empty(n)
    u = np.empty(n)
    nb = (d_max + _BLOCK - 1) // _BLOCK
    bmax = np.empty(nb)
    rev16 = _block_bounds(rev, nb)
    v16 = np.full((n, t1), _NEG_INF)  # v16[i, s] = max v[i, s .. s + 15]
    for i in range(n):
        _slide16_forward(v[i], v16[i], 0)
    for t in range(1, t1):
        dm = min(d_max, t)
        bounded = t >= d_max and t < n_t
        for i in range(n):
            r = rev_last[i] if t == n_t else rev[i]
            # Eq (13): alpha_t(i) = C_i[t] + LSE_{d ≤ dm} [v(i, t − d) + log p_i(d)]
            if bounded:
                m = _window_max_bounded(v[i], t - dm, r, dm, bmax, v16[i], rev16[i], PRUNE, False)
            else:
                m = _window_max(v[i], t - dm, r, d_max - dm, dm, bmax)
            if m > _NEG_INF:
                sm = _window_sumexp(v[i], t - dm, r, d_max - dm, dm, m, bmax)
                alpha[i, t] = log_cum[i, t] + m + np.log(sm)
        if t < n_t:
            for j in range(n):
                col[j] = alpha[j, t]
            _mix(col, trans, log_trans, True, e, u)  # log_u(i, t) = LSE_j alpha_t(j) + log a_ji
            for i in range(n):
                v[i, t] = u[i] - log_cum[i, t]
                _slide16_forward(v[i], v16[i], t)
    for i in range(n):
        tmp[i] = alpha[i, n_t] + log_end[i]
    return alpha, v, _lse_vec(tmp)


@njit(fastmath=_FM, cache=True, nogil=True)
def backward(log_start, log_trans, log_dur, log_dur_last, log_end, log_cum):  # pragma: no cover - compiled
    """Backward pass, Eq (14).  Returns (beta (N, T+1), log_bstar (N, T+1), log_likelihood)."""
    n, t1 = log_cum.shape
    n_t = t1 - 1
    d_max = log_dur.shape[1]
    beta = np.full((n, t1), _NEG_INF)
    g = np.full((n, t1), _NEG_INF)  # g = C + beta
    bstar = np.full((n, t1), _NEG_INF)
    for i in range(n):
        beta[i, n_t] = log_end[i]
        g[i, n_t] = log_cum[i, n_t] + log_end[i]
    tmp = np.empty(n)
    trans = np.exp(log_trans)
    col = np.empty(n)
    e = np.empty(n)
    u = np.empty(n)
    nb = (d_max + _BLOCK - 1) // _BLOCK
    bmax = np.empty(nb)
    ld16 = _block_bounds(np.ascontiguousarray(log_dur), nb)
    g16 = np.full((n, t1), _NEG_INF)  # g16[j, s] = max g[j, s .. min(s + 15, T)]
    for j in range(n):
        _slide16_backward(g[j], g16[j], n_t, n_t)
    for t in range(n_t - 1, -1, -1):
        dm = min(d_max, n_t - t)
        last = t + dm == n_t  # the longest duration reaches the end: it uses log_dur_last
        n_main = dm - 1 if last else dm
        for j in range(n):
            if not last:
                m = _window_max_bounded(g[j], t + 1, log_dur[j], n_main, bmax, g16[j], ld16[j], PRUNE, True)
            else:
                m = _window_max(g[j], t + 1, log_dur[j], 0, n_main, bmax)
            x_end = g[j, n_t] + log_dur_last[j, dm - 1] if last else _NEG_INF
            if x_end > m:
                m = x_end
            if m > _NEG_INF:
                s = _window_sumexp(g[j], t + 1, log_dur[j], 0, n_main, m, bmax)
                if last:
                    s += _exp_clamped(x_end - m)
                bstar[j, t] = m + np.log(s) - log_cum[j, t]
        if t > 0:
            for j in range(n):
                col[j] = bstar[j, t]
            _mix(col, trans, log_trans, False, e, u)  # Eq (14): beta_t(i) = LSE_j log a_ij + log_bstar(j, t)
            for i in range(n):
                beta[i, t] = u[i]
                g[i, t] = log_cum[i, t] + beta[i, t]
                _slide16_backward(g[i], g16[i], t, n_t)
    for i in range(n):
        tmp[i] = log_start[i] + bstar[i, 0]
    return beta, bstar, _lse_vec(tmp)


@njit(fastmath=_FM, cache=True, nogil=True)
def posteriors(
    log_trans, log_dur, log_dur_last, log_cum, alpha, v, beta, bstar, log_likelihood
):  # pragma: no cover
    """E-step statistics from a forward and a backward pass (Eq 15–16).

    Returns
    -------
    gamma : (T, N)      state posteriors γ_t(i), Eq (15)
    eta : (N, D)        expected number of segments of state i with duration d, Σ_t ξ_{t,d}(·, i), Eq (16)
    xi : (N, N)         expected number of i → j segment transitions
    start : (N,)        posterior of the first segment's state
    """
    n, t1 = log_cum.shape
    n_t = t1 - 1
    d_max = log_dur.shape[1]
    gamma = np.zeros((n_t, n))
    eta = np.zeros((n, d_max))
    xi = np.zeros((n, n))
    start = np.zeros(n)
    for i in range(n):
        start[i] = np.exp(v[i, 0] + log_cum[i, 0] + bstar[i, 0] - log_likelihood)
        g = log_cum[i] + beta[i]
        ld = log_dur[i]
        eta_i = eta[i]
        running = 0.0
        for s in range(n_t):
            log_ps = v[i, s] + log_cum[i, s] + bstar[i, s] - log_likelihood  # segment of i starts at s
            if s > 0:
                running -= np.exp(alpha[i, s] + beta[i, s] - log_likelihood)  # a segment of i ended at s
            if log_ps > -PRUNE:
                running += np.exp(log_ps)
                base = v[i, s] - log_likelihood
                dm = min(d_max, n_t - s)
                last = s + dm == n_t
                n_main = dm - 1 if last else dm
                for d in range(n_main):
                    x = base + ld[d] + g[s + 1 + d]  # Eq (16), summed over t: duration posterior
                    eta_i[d] += _exp_clamped(x) if x > -PRUNE else 0.0
                if last:
                    x = base + log_dur_last[i, dm - 1] + g[n_t]
                    if x > -PRUNE:
                        eta_i[dm - 1] += np.exp(x)
            gamma[s, i] = min(max(running, 0.0), 1.0)  # Eq (15) as starts minus ends up to s
    for t in range(1, n_t):
        for i in range(n):
            a = alpha[i, t] - log_likelihood
            if a > -PRUNE - 10.0:
                for j in range(n):
                    x = a + log_trans[i, j] + bstar[j, t]
                    if x > -PRUNE - 10.0:
                        xi[i, j] += np.exp(x)
    return gamma, eta, xi, start


@njit(fastmath=_FM, cache=True, nogil=True)
def viterbi(log_start, log_trans, log_dur, log_dur_last, log_end, log_cum):  # pragma: no cover - compiled
    """Semi-Markov Viterbi: the MAP segmentation (max-product version of Eq 13).

    Returns
    -------
    log_prob : float        log P(O, Q*, D*) of the best path (−inf if no path is feasible)
    seg_states : (K,) int   state of each segment, in order
    seg_ends : (K,) int     cut point where each segment ends (last = T)
    """
    n, t1 = log_cum.shape
    n_t = t1 - 1
    d_max = log_dur.shape[1]
    rev = np.ascontiguousarray(log_dur[:, ::-1])
    rev_last = np.ascontiguousarray(log_dur_last[:, ::-1])
    delta = np.full((n, t1), _NEG_INF)
    w = np.full((n, t1), _NEG_INF)  # best log_u − C
    nb = (d_max + _BLOCK - 1) // _BLOCK
    bmax = np.empty(nb)
    rev16 = _block_bounds(rev, nb)
    w16 = np.full((n, t1), _NEG_INF)  # w16[i, s] = max w[i, s .. s + 15]
    best_d = np.zeros((n, t1), dtype=np.int32)
    best_prev = np.full((n, t1), -1, dtype=np.int32)
    for i in range(n):
        w[i, 0] = log_start[i] - log_cum[i, 0]
        _slide16_forward(w[i], w16[i], 0)
    for t in range(1, t1):
        dm = min(d_max, t)
        bounded = t >= d_max and t < n_t
        for i in range(n):
            r = rev_last[i] if t == n_t else rev[i]
            wi = w[i]
            if bounded:
                m = _window_max_bounded(wi, t - dm, r, dm, bmax, w16[i], rev16[i], 0.0, False)
            else:
                m = _window_max(wi, t - dm, r, d_max - dm, dm, bmax)
            if m > _NEG_INF:
                # the shortest duration attaining the maximum: the last block (window index k = dm − d) whose
                # maximum is m, scanned from its end
                arg = 1
                blk = (dm + _BLOCK - 1) // _BLOCK - 1
                while blk > 0 and bmax[blk] != m:
                    blk -= 1
                for k in range(min(blk * _BLOCK + _BLOCK, dm) - 1, blk * _BLOCK - 1, -1):
                    if wi[t - dm + k] + r[d_max - dm + k] == m:
                        arg = dm - k
                        break
                delta[i, t] = m + log_cum[i, t]
                best_d[i, t] = arg
        if t < n_t:
            for i in range(n):
                m = _NEG_INF
                arg = -1
                for j in range(n):
                    x = delta[j, t] + log_trans[j, i]
                    if x > m:
                        m = x
                        arg = j
                w[i, t] = m - log_cum[i, t]
                best_prev[i, t] = arg
                _slide16_forward(w[i], w16[i], t)
    m = _NEG_INF
    state = -1
    for i in range(n):
        x = delta[i, n_t] + log_end[i]
        if x > m:
            m = x
            state = i
    if state < 0:
        return m, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    states_rev = []
    ends_rev = []
    t = n_t
    while t > 0:
        states_rev.append(state)
        ends_rev.append(t)
        d = best_d[state, t]
        s = t - d
        if s > 0:
            state = best_prev[state, s]
        t = s
    k = len(states_rev)
    seg_states = np.empty(k, dtype=np.int64)
    seg_ends = np.empty(k, dtype=np.int64)
    for r in range(k):
        seg_states[r] = states_rev[k - 1 - r]
        seg_ends[r] = ends_rev[k - 1 - r]
    return m, seg_states, seg_ends
