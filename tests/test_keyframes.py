"""Tests of core.keyframes: persistence against slow references, hand-worked NMS/Kneedle, Proposition 1 properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from core.datasets import load_hammer
from core.demos import prepare
from core.errors import ConfigurationError
from core.features import saliency
from core.keyframes import (
    DEFAULT_QUANTILES,
    _quantiles_sorted,
    default_nms_window,
    extract_keyframes,
    extrema_persistence,
    kneedle,
    local_extrema,
    non_maximum_suppression,
    persistence_pairs,
    persistence_threshold,
    quantile_candidates,
    spline_reconstruction,
)

SEED = 20251213
FAST = settings(max_examples=25, derandomize=True, deadline=None)


# --------------------------------------------------------------------------------------------- slow references


def _ranks(s: np.ndarray) -> np.ndarray:
    """Position of each sample in the total order (value, index)."""
    order = sorted(range(len(s)), key=lambda i: (s[i], i))
    r = np.empty(len(s), int)
    r[order] = np.arange(len(s))
    return r


def _reference_by_cancellation(s: np.ndarray) -> dict[int, tuple[int, float]]:
    """Iterative removal of the smallest adjacent peak–valley pair, once per filtration.

    For the peaks the signal is padded with −∞ at both ends (so an end sample is a peak only if it is above its
    neighbour, and the padding valleys never die); the adjacent (peak, valley) pair with the smallest rank difference
    is removed and the peak is recorded as dying at that valley.  Valleys: the same on the reversed order.  Working on
    ranks makes ties harmless; the persistence is then read from the values.
    """
    out: dict[int, tuple[int, float]] = {}
    ranks = _ranks(s)
    gmax, gmin = int(np.argmax(ranks)), int(np.argmin(ranks))
    for sign in (1, -1):
        r = sign * ranks
        padded = [(-math.inf, -1)] + [(float(r[i]), i) for i in range(len(s))] + [(-math.inf, -2)]
        seq = [padded[0]]
        for k in range(1, len(padded) - 1):
            left, mid, right = padded[k - 1][0], padded[k][0], padded[k + 1][0]
            if (mid > left and mid > right) or (mid < left and mid < right):
                seq.append(padded[k])
        seq.append(padded[-1])
        # seq alternates valley, peak, valley, ..., valley (in the sign-adjusted order)
        while len(seq) > 3:
            best, best_k = math.inf, -1
            for k in range(1, len(seq) - 1, 2):  # peaks
                for v in (k - 1, k + 1):
                    if seq[v][1] >= 0 and seq[k][0] - seq[v][0] < best:
                        best, best_k = seq[k][0] - seq[v][0], (k, v)
            k, v = best_k
            peak, valley = seq[k][1], seq[v][1]
            out[peak] = (valley, abs(s[peak] - s[valley]))
            del seq[max(k, v)]
            del seq[min(k, v)]
        last = seq[1][1]
        out[last] = (gmin if sign == 1 else gmax, float(np.ptp(s)))
    return out


def _reference_by_definition(s: np.ndarray) -> dict[int, float]:
    """Elder rule from its definition: a peak dies at the highest level that connects it to a higher sample."""
    n = len(s)
    key = [(s[i], i) for i in range(n)]
    out: dict[int, float] = {}
    for sign in (1, -1):
        for i in range(n):
            nbrs = [j for j in (i - 1, i + 1) if 0 <= j < n]
            if not all((key[i] > key[j]) if sign == 1 else (key[i] < key[j]) for j in nbrs):
                continue
            levels = []
            for step in (-1, 1):
                j, extreme = i + step, None
                while 0 <= j < n and ((key[j] < key[i]) if sign == 1 else (key[j] > key[i])):
                    extreme = s[j] if extreme is None else (min(extreme, s[j]) if sign == 1 else max(extreme, s[j]))
                    j += step
                if 0 <= j < n:
                    levels.append(extreme)
            if not levels:
                out[i] = float(np.ptp(s))
            else:
                merge = max(levels) if sign == 1 else min(levels)
                out[i] = abs(s[i] - merge)
    return out


def _reference_nms(s: np.ndarray, idx: np.ndarray, pol: np.ndarray, w: int) -> list[int]:
    key = {int(i): (s[i], int(i)) for i in idx}
    kept = []
    for i, p in zip(idx.tolist(), pol.tolist()):
        rivals = [j for j, q in zip(idx.tolist(), pol.tolist()) if q == p and j != i and abs(j - i) <= w]
        if all((key[i] > key[j]) if p > 0 else (key[i] < key[j]) for j in rivals):
            kept.append(i)
    return sorted(kept)


def _signals(rng: np.random.Generator) -> list[np.ndarray]:
    return [
        rng.normal(size=rng.integers(3, 60)),
        rng.integers(0, 4, size=rng.integers(3, 60)).astype(float),  # many ties
        np.cumsum(rng.normal(size=200)),
    ]


# --------------------------------------------------------------------------------------------- persistence


def test_persistence_hand_worked() -> None:
    s = np.array([0.0, 5.0, 2.0, 3.0, 1.0, 4.0, 0.5])
    ext = extrema_persistence(s)
    np.testing.assert_array_equal(ext.indices, np.arange(7))
    np.testing.assert_array_equal(ext.polarity, [-1, 1, -1, 1, -1, 1, -1])
    # peak 3 dies at valley 2 (3 − 2), peak 5 at valley 4 (4 − 1); valley 2 dies at peak 3, valley 4 at peak 5,
    # the end valley 6 (0.5) at the global max 1; the global max and min span the range 5.
    np.testing.assert_allclose(ext.persistence, [5.0, 5.0, 1.0, 1.0, 3.0, 3.0, 4.5])
    np.testing.assert_array_equal(ext.partner, [1, 0, 3, 2, 5, 4, 1])
    births, deaths, pers = persistence_pairs(s, 1)
    np.testing.assert_array_equal(births, [1, 3, 5])
    np.testing.assert_array_equal(deaths, [0, 2, 4])
    np.testing.assert_allclose(pers, [5.0, 1.0, 3.0])


def test_persistence_matches_both_slow_references_on_random_signals() -> None:
    rng = np.random.default_rng(SEED)
    for _ in range(40):
        for s in _signals(rng):
            ext = extrema_persistence(s)
            by_cancel = _reference_by_cancellation(s)
            by_def = _reference_by_definition(s)
            assert sorted(by_cancel) == ext.indices.tolist() == sorted(by_def)
            for i, pers, partner in zip(ext.indices, ext.persistence, ext.partner):
                assert by_cancel[int(i)] == (int(partner), pytest.approx(pers, abs=1e-12))
                assert by_def[int(i)] == pytest.approx(pers, abs=1e-12)


@FAST
@given(st.lists(st.integers(-3, 3), min_size=3, max_size=40))
def test_persistence_matches_reference_with_ties(values: list[int]) -> None:
    s = np.array(values, dtype=float)
    ext = extrema_persistence(s)
    ref = _reference_by_definition(s)
    assert ext.indices.tolist() == sorted(ref)
    np.testing.assert_allclose(ext.persistence, [ref[int(i)] for i in ext.indices])
    idx, pol = local_extrema(s)
    np.testing.assert_array_equal(idx, ext.indices)
    np.testing.assert_array_equal(pol, ext.polarity)


def test_plateau_tie_break_is_by_index() -> None:
    s = np.array([0.0, 1.0, 1.0, 1.0, 0.0])
    idx, pol = local_extrema(s)
    np.testing.assert_array_equal(idx, [0, 3, 4])  # the plateau's last sample is the peak
    np.testing.assert_array_equal(pol, [-1, 1, -1])
    with pytest.raises(ConfigurationError):
        persistence_pairs(s, 0)


# --------------------------------------------------------------------------------------------- Kneedle / g(α)


def test_kneedle_hand_worked() -> None:
    # x̂ = [0, .25, .5, .75, 1], ŷ = [1, .3, .1, .05, 0]: D = [0, .45, .4, .2, 0] → knee at index 1 (> 1/4).
    assert kneedle([0, 1, 2, 3, 4], [10, 3, 1, 0.5, 0]) == 1
    assert kneedle([0, 1, 2, 3, 4], [4, 3, 2, 1, 0]) is None  # a straight line has no knee
    assert kneedle([0, 1, 2, 3, 4], [4, 3.9, 3.5, 2, 0]) is None  # concave: plateau then cliff
    assert kneedle([0, 1], [1, 0]) is None
    assert kneedle([0, 1, 2], [1, 1, 1]) is None


def test_kneedle_agrees_with_kneed_on_convex_decreasing_curves() -> None:
    kneed = pytest.importorskip("kneed")
    for rate in (0.2, 0.5, 1.0, 2.0):
        x = np.linspace(0, 10, 60)
        y = np.exp(-rate * x)
        ours = kneedle(x, y)
        theirs = kneed.KneeLocator(x, y, curve="convex", direction="decreasing").knee
        assert ours is not None and theirs is not None
        assert x[ours] == pytest.approx(theirs)


def test_persistence_threshold_cuts_at_the_noise_cliff() -> None:
    rng = np.random.default_rng(SEED)
    noise = rng.uniform(0.001, 0.02, 200)
    structural = np.array([0.4, 0.55, 0.7, 0.8, 0.9, 1.0])
    curve = persistence_threshold(np.concatenate([noise, structural]))
    assert curve.knee_found
    assert curve.alpha == pytest.approx(noise.max())
    np.testing.assert_array_equal(curve.counts[0], 206)
    assert curve.alphas[0] == 0 and np.all(np.diff(curve.alphas) > 0) and np.all(np.diff(curve.counts) <= 0)
    tied = np.array([0.1, 0.1, 0.3, 0.0, 0.3, 0.3, 0.7])
    g = persistence_threshold(tied)
    np.testing.assert_array_equal(g.alphas, [0.0, 0.1, 0.3, 0.7])
    np.testing.assert_array_equal(g.counts, [np.sum(tied > a) for a in g.alphas])
    flat = persistence_threshold(structural)  # no cliff: keep everything
    assert not flat.knee_found and flat.alpha == 0.0


# --------------------------------------------------------------------------------------------- NMS


def test_nms_hand_worked() -> None:
    s = np.zeros(50)
    s[[10, 14, 20, 40]] = [0.9, 1.0, 0.8, 0.7]
    s[[12, 17, 30]] = [-0.5, -0.2, -0.6]
    idx = np.array([10, 12, 14, 17, 20, 30, 40])
    pol = np.array([1, -1, 1, -1, 1, -1, 1])
    # w = 5: peak 10 loses to 14 (distance 4); 20 is 6 from 14 and stays; valley 17 loses to 12 (distance 5).
    np.testing.assert_array_equal(non_maximum_suppression(s, idx, pol, 5), [12, 14, 20, 30, 40])
    np.testing.assert_array_equal(non_maximum_suppression(s, idx, pol, 0), idx)
    # Not greedy: a rising chain loses every member but the top.
    chain = np.zeros(30)
    chain[[5, 10, 15]] = [0.5, 0.6, 0.7]
    np.testing.assert_array_equal(non_maximum_suppression(chain, [5, 10, 15], [1, 1, 1], 5), [15])
    # Ties: the later sample counts as larger.
    tie = np.zeros(20)
    tie[[5, 8]] = 1.0
    np.testing.assert_array_equal(non_maximum_suppression(tie, [5, 8], [1, 1], 5), [8])
    with pytest.raises(ConfigurationError):
        non_maximum_suppression(s, idx, pol, -1)
    with pytest.raises(ConfigurationError):
        non_maximum_suppression(s, idx, np.ones(7) * 2, 3)


def test_nms_matches_slow_reference() -> None:
    rng = np.random.default_rng(SEED)
    for _ in range(30):
        s = np.round(rng.normal(size=120), 1)  # rounding creates ties
        idx = np.sort(rng.choice(120, size=rng.integers(1, 40), replace=False))
        pol = rng.choice([-1, 1], size=idx.size)
        w = int(rng.integers(0, 12))
        assert non_maximum_suppression(s, idx, pol, w).tolist() == _reference_nms(s, idx, pol, w)


# --------------------------------------------------------------------------------------------- quantile step


def test_spline_reconstruction_matches_scipy_natural_spline() -> None:
    rng = np.random.default_rng(SEED)
    y = rng.normal(size=(80, 3))
    for knots in ([0, 79], [0, 40, 79], [0, 3, 4, 20, 51, 79], np.unique(np.r_[0, rng.choice(80, 25), 79])):
        k = np.asarray(knots)
        ours = spline_reconstruction(k, y)
        if k.size == 2:
            ref = np.column_stack([np.interp(np.arange(80), k, y[k, j]) for j in range(3)])
        else:
            ref = CubicSpline(k, y[k], bc_type="natural", axis=0)(np.arange(80))
        np.testing.assert_allclose(ours, ref, atol=1e-10)
    with pytest.raises(ConfigurationError):
        spline_reconstruction([0, 0, 5], y)


def test_quantile_candidates_follow_their_definition() -> None:
    rng = np.random.default_rng(SEED)
    t = np.arange(300)
    s = np.sin(t / 9.0) ** 2 + 0.3 * np.sin(t / 2.3) + 0.02 * rng.normal(size=300)
    pos = np.column_stack([np.cos(t / 40), np.sin(t / 30), t / 300])
    sel = quantile_candidates(s, pos, fidelity_weight=3.0)
    np.testing.assert_allclose(sel.thresholds, np.quantile(s, DEFAULT_QUANTILES))
    np.testing.assert_allclose(_quantiles_sorted(np.sort(s), np.array([0.1, 0.5, 0.99])),
                               np.quantile(s, [0.1, 0.5, 0.99]))
    ext = extrema_persistence(s)
    interior = (ext.indices > 0) & (ext.indices < 299) & (ext.persistence > 0)
    e_idx, e_pol = ext.indices[interior], ext.polarity[interior]
    for q_i, tau in enumerate(sel.thresholds):
        # slow definition: snap every super-threshold sample to its nearest extremum within radius 3
        expected = set()
        for i in np.flatnonzero(s > tau):
            d = np.abs(e_idx - i)
            near = np.flatnonzero(d == d.min())
            if d.min() > 3:
                continue
            j = near[np.argmax(s[e_idx[near]])] if near.size > 1 else near[0]
            if s[e_idx[near]].max() == s[e_idx[near]].min() and near.size > 1:
                j = near[-1]
            if e_pol[j] > 0 or s[e_idx[j]] > tau:
                expected.add(int(e_idx[j]))
        assert sel.sizes[q_i] == len(expected)
        knots = np.array(sorted(expected | {0, 299}))
        recon = CubicSpline(knots, pos[knots], bc_type="natural", axis=0)(t)
        nmse = np.sum((pos - recon) ** 2) / np.sum((pos - pos.mean(0)) ** 2)
        assert sel.errors[q_i] == pytest.approx(nmse, rel=1e-9)
        if q_i == int(np.argmin(sel.losses)):
            assert sel.candidates.tolist() == sorted(expected)
    np.testing.assert_allclose(sel.losses, sel.sizes / 300 + 3.0 * sel.errors)
    assert np.all(np.diff(sel.sizes) <= 0)  # nested in q
    assert sel.q_star == pytest.approx(sel.quantiles[int(np.argmin(sel.losses))])


# --------------------------------------------------------------------------------------------- pipeline


def _bumps(t: np.ndarray, centres: np.ndarray, heights: np.ndarray, half_width: float) -> np.ndarray:
    out = np.zeros_like(t, dtype=float)
    for c, h in zip(centres, heights):
        u = (t - c) / half_width
        out += np.where(np.abs(u) < 1, h * 0.5 * (1 + np.cos(np.pi * u)), 0.0)
    return out


def test_pipeline_ablation_switches_and_nesting() -> None:
    rng = np.random.default_rng(SEED)
    t = np.arange(600.0)
    s = _bumps(t, np.array([80, 200, 330, 470]), np.array([1, 0.8, 0.9, 0.7]), 30) + 0.01 * rng.normal(size=600)
    full = extract_keyframes(s)
    assert set(full.indices) <= set(full.after_persistence) <= set(full.candidates) <= set(full.extrema)
    np.testing.assert_array_equal(full.indices, full.after_nms)
    assert full.nms_window == default_nms_window(600) == 6
    assert np.all(np.diff(full.indices) > 0) and full.indices.min() > 0 and full.indices.max() < 599
    assert np.all(full.persistence > full.alpha)
    for c in (80, 200, 330, 470):  # each bump gives one keyframe near its top
        assert np.sum(np.abs(full.indices - c) <= 10) == 1
    no_q = extract_keyframes(s, use_quantile=False)
    assert no_q.q_star is None and no_q.losses.size == 0
    np.testing.assert_array_equal(no_q.candidates, full.extrema)
    no_p = extract_keyframes(s, use_persistence=False)
    np.testing.assert_array_equal(no_p.after_persistence, no_p.candidates)
    assert no_p.alpha == full.alpha
    no_n = extract_keyframes(s, use_nms=False)
    np.testing.assert_array_equal(no_n.indices, no_n.after_persistence)
    nothing = extract_keyframes(s, use_quantile=False, use_persistence=False, use_nms=False)
    np.testing.assert_array_equal(nothing.indices, full.extrema)
    assert len(no_p) >= len(full) and len(no_n) >= len(full)


@pytest.mark.parametrize(
    "options",
    [
        {"quantiles": [0.5, 1.2]},
        {"quantiles": []},
        {"snap_radius": -1},
        {"snap_radius": 1.5},
        {"fidelity_weight": 0.0},
        {"fidelity_weight": float("nan")},
        {"nms_window": -2},
        {"knee_sensitivity": -1.0},
        {"use_nms": "yes"},
        {"nms_widow": 3},
    ],
)
def test_invalid_options_raise_configuration_error(options: dict) -> None:
    s = np.sin(np.arange(100) / 5.0)
    with pytest.raises(ConfigurationError):
        extract_keyframes(s, **options)


def test_invalid_inputs_raise_configuration_error() -> None:
    s = np.sin(np.arange(100) / 5.0)
    bad = s.copy()
    bad[10] = np.nan
    with pytest.raises(ConfigurationError, match="non-finite"):
        extract_keyframes(bad)
    with pytest.raises(ConfigurationError, match="non-finite"):
        extract_keyframes(np.where(np.arange(100) == 3, np.inf, s))
    with pytest.raises(ConfigurationError, match="shape"):
        extract_keyframes(s, np.zeros((99, 3)))
    with pytest.raises(ConfigurationError):
        extract_keyframes(s[:2])


def test_inputs_not_modified_and_outputs_read_only() -> None:
    rng = np.random.default_rng(SEED)
    s = rng.normal(size=200)
    pos = rng.normal(size=(200, 2))
    s0, p0 = s.copy(), pos.copy()
    kf = extract_keyframes(s, pos)
    np.testing.assert_array_equal(s, s0)
    np.testing.assert_array_equal(pos, p0)
    with pytest.raises(ValueError):
        kf.indices[0] = 1


# --------------------------------------------------------------------------------------------- Proposition 1


@FAST
@given(
    st.integers(0, 2**31 - 1),
    st.floats(1e-3, 1e3),
    st.sampled_from(["smooth", "rough"]),
    st.booleans(),
)
def test_scale_invariance(seed: int, lam: float, kind: str, with_positions: bool) -> None:
    """Proposition 1.1: K(λ·Score) = K(Score) for λ > 0 (also with trajectory reconstruction)."""
    rng = np.random.default_rng(seed)
    n = 400
    if kind == "smooth":
        t = np.arange(n)
        s = _bumps(t, np.sort(rng.uniform(20, n - 20, 5)), rng.uniform(0.3, 1, 5), 25)
        s = s + 0.02 * rng.normal(size=n)
    else:
        s = np.abs(np.cumsum(rng.normal(size=n)))
    pos = np.cumsum(rng.normal(size=(n, 3)), axis=0) if with_positions else None
    a = extract_keyframes(s, pos)
    b = extract_keyframes(lam * s, pos)
    np.testing.assert_array_equal(a.indices, b.indices)
    assert a.q_star == b.q_star
    assert b.alpha == pytest.approx(lam * a.alpha, rel=1e-9)
    if pos is not None:  # the normalised reconstruction error does not see the units of the trajectory either
        c = extract_keyframes(s, pos * 1e3 + 5.0)
        np.testing.assert_array_equal(a.indices, c.indices)


def _warp(n: int, slopes: list[float]) -> tuple[np.ndarray, int]:
    """A monotone piecewise-linear warp φ on [0, n-1] with the given local stretches; returns φ on 0..n-1, n'."""
    knots = np.linspace(0, n - 1, len(slopes) + 1)
    phi_knots = np.concatenate([[0.0], np.cumsum(np.diff(knots) * np.array(slopes))])
    phi = np.interp(np.arange(n), knots, phi_knots)
    return phi, int(np.floor(phi_knots[-1])) + 1


@FAST
@given(
    st.lists(st.floats(0.7, 1.4), min_size=2, max_size=5),
    st.integers(0, 2**31 - 1),
    st.booleans(),
)
def test_time_warp_stability(slopes: list[float], seed: int, use_quantile: bool) -> None:
    """Proposition 1.2: under a monotone warp with bounded stretch, order is kept and shifts are O(w_nms).

    Without the quantile step the valleys of the rippled flat stretches between the bumps are candidates too, and
    which of several equally deep ripple minima carries the large persistence is decided by round-off, so it can
    jump anywhere in the stretch; the proposition then holds for the peaks only (see the module notes of
    core.keyframes on sub-threshold valleys).
    """
    rng = np.random.default_rng(seed)
    n, w = 700, 6
    centres = np.array([80.0, 230.0, 380.0, 530.0]) + rng.uniform(-15, 15, 4)
    heights = rng.uniform(0.95, 1.0, 4)
    ripple_phase = rng.uniform(0, 2 * np.pi)

    def signal(u: np.ndarray) -> np.ndarray:  # defined in original time u
        return _bumps(u, centres, heights, 35) + 0.01 * np.sin(2 * np.pi * u / 9 + ripple_phase)

    phi, n_warped = _warp(n, slopes)
    s = signal(np.arange(n, dtype=float))
    inverse = np.interp(np.arange(n_warped, dtype=float), phi, np.arange(n, dtype=float))
    s_warped = signal(inverse)  # the same motion replayed on a warped clock
    a = extract_keyframes(s, nms_window=w, use_quantile=use_quantile)
    b = extract_keyframes(s_warped, nms_window=w, use_quantile=use_quantile)
    ka, kb = a.indices, b.indices
    if not use_quantile:
        ka, kb = ka[a.polarity > 0], kb[b.polarity > 0]
    assert len(ka) == len(kb) >= 4
    mapped = np.interp(ka, np.arange(n), phi)
    assert np.all(np.diff(kb) > 0)
    assert np.max(np.abs(mapped - kb)) <= w
    for c in centres:  # and the keyframes are the bump tops
        assert np.sum(np.abs(ka - c) <= w) == 1


@FAST
@given(st.integers(0, 2**31 - 1), st.floats(1e-5, 1e-3))
def test_tiny_noise_adds_no_keyframes_in_flat_regions(seed: int, sigma: float) -> None:
    rng = np.random.default_rng(seed)
    n = 800
    t = np.arange(n, dtype=float)
    centres = np.array([120.0, 330.0, 520.0, 690.0]) + rng.uniform(-10, 10, 4)
    clean = _bumps(t, centres, rng.uniform(0.5, 1.0, 4), 30)
    noisy = clean + sigma * rng.normal(size=n)
    flat = np.min(np.abs(t[:, None] - centres[None, :]), axis=1) > 30 + 5  # away from every bump
    k_clean = extract_keyframes(clean)
    k_noisy = extract_keyframes(noisy)
    assert np.sum(flat[k_noisy.indices]) <= np.sum(flat[k_clean.indices])
    assert np.sum(flat[k_noisy.indices]) == 0
    for c in centres:  # the structural peaks survive the noise
        assert np.any(np.abs(k_noisy.indices - c) <= 3)


# --------------------------------------------------------------------------------------------- real data


def test_hammer_demonstrations_give_sensible_keyframes() -> None:
    prepared = prepare(load_hammer(orientation="channel"))
    for demo in prepared:
        score = saliency(demo)
        kf = extract_keyframes(score, demo.positions)
        assert 3 <= len(kf) <= 40, (demo.name, len(kf))
        assert kf.indices.dtype.kind == "i"
        assert np.all(np.diff(kf.indices) > 0)
        assert kf.indices.min() > 0 and kf.indices.max() < demo.n_samples - 1
        assert set(np.unique(kf.polarity)) <= {-1, 1}
        assert kf.q_star in set(kf.quantiles.tolist())
