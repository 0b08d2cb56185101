"""Baselines: the reduction rule, BOCPD against a slow reference, DTW, PELT, thresholds, benchmark metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.baselines.base import peaks_above, reduce_to
from benchmarks.baselines.bocpd import bocpd, bocpd_detector, bocpd_reference, map_change_points
from benchmarks.baselines.dtw import dtw, dtw_reference, dtw_sod, warp_onto
from benchmarks.baselines.pelt import pelt_detector
from benchmarks.baselines.threshold import curvature_quantile, equal_weights
from benchmarks.evaluation import (
    aar,
    common_boundaries,
    per_demo_ae,
    per_demo_sod,
    sanitise,
    tcr,
    template_reconstructions,
)
from core.alignment import semantic_dispersion
from core.demos import Demonstration, prepare
from core.metrics import alignment_error


def test_reduce_to_keeps_the_strongest_and_pads_by_splitting() -> None:
    c = np.array([10, 40, 41, 70, 90])
    s = np.array([0.5, 3.0, 1.0, 2.0, 0.1])
    np.testing.assert_array_equal(reduce_to(c, s, 2, 100), [40, 70])
    # fewer than needed: [50] then split the longest segment [50, 100) at 75, then [0, 50) at 25
    np.testing.assert_array_equal(reduce_to(np.array([50]), np.array([1.0]), 3, 100), [25, 50, 75])
    np.testing.assert_array_equal(reduce_to(np.zeros(0, int), np.zeros(0), 1, 10), [5])
    # duplicates count once; out-of-range candidates are ignored
    np.testing.assert_array_equal(
        reduce_to(np.array([0, 5, 5, 7]), np.array([9.0, 2.0, 3.0, 1.0]), 2, 10), [5, 7]
    )


def test_peaks_above_one_per_excursion() -> None:
    x = np.array([0, 2, 3, 2, 0, 0, 5, 0, 1, 4, 4, 0], dtype=float)
    idx, h = peaks_above(x, 1.5)
    np.testing.assert_array_equal(idx, [2, 6, 9])
    np.testing.assert_array_equal(h, [3, 5, 4])
    assert peaks_above(x, 10)[0].size == 0


@pytest.mark.parametrize("max_run", [100, 7])
def test_bocpd_matches_the_slow_reference(max_run: int) -> None:
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 1, (25, 2)), rng.normal(3, 0.5, (15, 2)), rng.normal(-1, 2, (10, 2))])
    fast = bocpd(x, hazard=0.05, max_run=max_run, mu0=0.1, kappa0=0.5, alpha0=2.0, beta0=1.5)
    slow = bocpd_reference(x, hazard=0.05, max_run=max_run, mu0=0.1, kappa0=0.5, alpha0=2.0, beta0=1.5)
    np.testing.assert_allclose(np.exp(fast.log_run_length), np.exp(slow.log_run_length), atol=1e-12)
    assert fast.log_evidence == pytest.approx(slow.log_evidence, rel=1e-12)
    np.testing.assert_allclose(np.exp(fast.log_run_length).sum(axis=1), 1.0)
    assert fast.log_run_length.shape == (x.shape[0] + 1, max_run)  # memory O(T·R)


def test_bocpd_evidence_of_one_sample_is_the_student_t() -> None:
    # One observation: p(x) = Student-t(2α₀, μ₀, β₀(κ₀+1)/(α₀κ₀)).
    from scipy import stats

    res = bocpd(np.array([0.7]), hazard=0.1, max_run=5, mu0=0.2, kappa0=2.0, alpha0=3.0, beta0=1.0)
    scale = math.sqrt(1.0 * 3.0 / (3.0 * 2.0))
    assert res.log_evidence == pytest.approx(stats.t(df=6.0, loc=0.2, scale=scale).logpdf(0.7))


def test_bocpd_finds_a_clear_step() -> None:
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(0, 0.3, 80), rng.normal(2.0, 0.3, 80)])
    res = bocpd(x, hazard=1 / 80, max_run=200)
    starts, support = map_change_points(res.map_run_length)
    best = starts[np.argmax(support)]
    assert abs(int(best) - 80) <= 2


def test_map_change_points_hand_worked() -> None:
    r = np.array([0, 1, 2, 3, 1, 2, 3, 4])  # MAP start: t − r = 0,0,0,0,3,3,3,3
    starts, support = map_change_points(r)
    np.testing.assert_array_equal(starts, [3])
    np.testing.assert_array_equal(support, [4])


def test_dtw_matches_reference_and_warps_a_stretched_copy_back() -> None:
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(9, 2)), rng.normal(size=(12, 2))
    cost, path = dtw(a, b)
    assert cost == pytest.approx(dtw_reference(a, b))
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (8, 11)
    assert np.all(np.diff(path, axis=0) >= 0)
    t = np.linspace(0, 1, 60)
    ref = np.stack([np.sin(2 * np.pi * t), t], axis=1)
    slow = np.stack([np.sin(2 * np.pi * t**1.5), t**1.5], axis=1)  # same path, warped time
    back = warp_onto(slow, ref)
    assert np.abs(back - ref).max() < 0.15
    assert dtw_sod([ref, slow]) < 0.1 * np.linalg.norm(ref - slow, axis=1).mean() + 0.02


def _step_demos(n: int = 3, seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    demos = []
    for m in range(n):
        t1, t2 = 100 + 10 * m, 220 + 5 * m
        v = np.zeros((320, 2))
        v[t1:t2, 0] = 1.0
        v[t2:, 1] = 1.0
        pos = np.cumsum(v, axis=0) * 0.01 + rng.normal(0, 1e-4, (320, 2))
        demos.append(Demonstration(pos, dt=0.01, name=f"step{m}"))
    return demos


def test_signal_detectors_find_sharp_motion_changes() -> None:
    demos = _step_demos()
    prepared = prepare(demos)
    truth = [np.array([100 + 10 * m, 220 + 5 * m]) for m in range(3)]
    for det in (pelt_detector(prepared, 3), bocpd_detector(prepared, 3), equal_weights(prepared, 3)):
        for b, g in zip(det.boundaries, truth):
            assert b.shape == (2,)
            assert np.abs(b - g).max() <= 12, (det.name, b, g)
    det = curvature_quantile(prepared, 3)
    for b, g in zip(det.boundaries, truth):
        assert np.abs(b[1] - g[1]) <= 12  # the 90° corner; the start from rest has no curvature


def test_aar_tcr_and_common_boundaries() -> None:
    assert aar([10, 50], [12, 30, 49], 3) == pytest.approx(2 / 3)
    assert tcr(5, 100) == pytest.approx(0.95)
    # three demos, candidates near 10 and 50; a spurious 80 only in one demo
    cands = [[9, 50, 80], [11, 52], [10, 49]]
    np.testing.assert_allclose(common_boundaries(cands, 3), [10.0, 50.0])
    # support counts demonstrations, not candidates: two detectors on demo 0 alone do not make a cluster
    np.testing.assert_allclose(common_boundaries([[30], [30], [70]], 2, demo_ids=[0, 0, 1], n_demos=3), [])


def test_per_demo_ae_and_sod_add_up_to_the_core_metrics() -> None:
    rng = np.random.default_rng(3)
    b = [np.sort(rng.choice(np.arange(5, 95), 3, replace=False)) for _ in range(5)]
    ae = per_demo_ae(b, 0.01)
    assert ae.sum() == pytest.approx(alignment_error(b, 0.01))
    pos = [np.cumsum(rng.normal(size=(100, 2)), axis=0) for _ in range(5)]
    assert per_demo_sod(pos, b).mean() == pytest.approx(semantic_dispersion(pos, b))


def test_template_reconstruction_is_exact_for_identical_demos() -> None:
    t = np.linspace(0, 1, 120)
    p = np.stack([np.sin(3 * t), t**2], axis=1)
    gre, jerk, recs = template_reconstructions([p, p, p], [np.array([40, 80])] * 3, 0.01)
    assert np.all(gre < 1e-3)
    assert np.all(np.isfinite(jerk))


def test_sanitise() -> None:
    np.testing.assert_array_equal(sanitise(np.array([1, 61, 68, 100]), 101), [1, 61, 68, 99])
    np.testing.assert_array_equal(sanitise(np.array([0, 0, 99, 100]), 101), [1, 2, 98, 99])
    np.testing.assert_array_equal(sanitise(np.array([10, 20]), 50), [10, 20])


def test_dynp_peer_is_the_exact_l2_partition_of_ruptures_dynp() -> None:
    import ruptures as rpt

    from benchmarks.baselines.changepoint import optimal_partition

    rng = np.random.default_rng(11)
    for trial in range(3):
        X = np.concatenate([rng.normal(mu, 1.0, (n, 2)) for mu, n in ((0, 30), (1.2, 25), (-0.8, 35), (0.5, 20))])
        k = 3 + trial % 2
        slow = rpt.Dynp(model="l2", min_size=2, jump=1).fit(X).predict(n_bkps=k)[:-1]
        fast = optimal_partition(X, k, kernel="linear")
        np.testing.assert_array_equal(fast, slow)


def _steps(seed: int, T: int = 240) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    truth = np.array([70, 150, 190])
    level = np.zeros(T)
    for j, b in enumerate(truth):
        level[b:] = 2.0 * (j + 1) * (-1) ** j
    return level[:, None] + rng.normal(0, 0.2, (T, 1)), truth


def test_change_point_peers_find_clear_steps_and_the_rbf_block_means_map_back(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from benchmarks.baselines import changepoint
    from benchmarks.baselines.changepoint import optimal_partition

    X, truth = _steps(5)
    for kernel in ("rbf", "linear"):
        np.testing.assert_array_equal(optimal_partition(X, 3, kernel=kernel), truth)
    monkeypatch.setattr(changepoint, "MAX_RBF_SAMPLES", 60)  # 240 samples → block means of 4
    b = optimal_partition(X, 3, kernel="rbf")
    assert np.all(b % 4 == 0) and np.abs(b - truth).max() <= 4
    assert optimal_partition(X, 0, kernel="rbf").size == 0


def test_peer_signal_and_detectors_on_prepared_demonstrations() -> None:
    from benchmarks.baselines.changepoint import dynp_detector, kernelcpd_detector, peer_signal

    demos = _step_demos()
    prepared = prepare(demos)
    X = peer_signal(prepared[0])
    assert X.shape == (prepared[0].n_samples, 3)  # speed + 2 velocity columns
    np.testing.assert_allclose(X.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(X.std(axis=0), 1.0)
    truth = [np.array([100 + 10 * m, 220 + 5 * m]) for m in range(3)]
    for det in (kernelcpd_detector(prepared, 3), dynp_detector(prepared, 3)):
        for b, c, g in zip(det.boundaries, det.candidates, truth):
            np.testing.assert_array_equal(b, c)  # n_bkps = N − 1: raw detections are the boundaries
            assert np.abs(b - g).max() <= 3, (det.name, b, g)


def test_left_to_right_hmm_recovers_a_known_segmentation_and_keeps_its_topology() -> None:
    from benchmarks.baselines.gaussian_hmm import gaussian_hmm_detector, left_to_right_hmm
    from core.segmentation import build_inputs

    rng = np.random.default_rng(12)
    means = np.array([[0.0, 0.0], [3.0, -1.0], [-2.0, 2.0]])
    seqs, truth = [], []
    for m in range(4):
        d = [40 + 5 * m, 60 - 4 * m, 50 + 3 * m]
        seqs.append(np.concatenate([rng.normal(means[k], 0.5, (d[k], 2)) for k in range(3)]))
        truth.append(np.cumsum(d)[:-1])
    model = left_to_right_hmm(seqs, 3, random_state=0)
    A = model.transmat_
    assert np.all(A[np.tril_indices(3, -1)] == 0) and A[0, 2] == 0  # no backward moves, no skips
    np.testing.assert_allclose(A.sum(axis=1), 1.0)
    for x, g in zip(seqs, truth):
        states = model.predict(x)
        assert np.all(np.diff(states) >= 0)
        np.testing.assert_array_equal(np.flatnonzero(np.diff(states)) + 1, g)
    # the detector on prepared demonstrations: raw changes are at most N − 1, boundaries exactly N − 1
    prepared = prepare(_step_demos())
    det = gaussian_hmm_detector(build_inputs(prepared), 3, random_state=0)
    for b, c in zip(det.boundaries, det.candidates):
        assert b.shape == (2,) and c.size <= 2 and set(c.tolist()) <= set(b.tolist())
