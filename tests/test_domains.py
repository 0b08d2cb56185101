"""Domain simulators: shapes, determinism, ground truth that matches the simulated dynamics, perturbations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.domains import (
    add_noise,
    av,
    demo_grid,
    drop_samples,
    manip,
    split_indices,
    stress,
    time_warp,
    uav,
)
from benchmarks.domains.common import Dwell, DwellLaw, Move, SubjectStyle, render_schedule, track
from core.demos import prepare

SMALL = {
    "uav": lambda seed=0: uav(n_subjects=2, demos_per_subject=2, rate=50.0, seed=seed),
    "av": lambda seed=0: av(n_subjects=2, demos_per_subject=2, seed=seed),
    "manip": lambda seed=0: manip(n_subjects=2, demos_per_subject=2, rate=50.0, seed=seed),
    "stress3": lambda seed=0: stress("3seg", n_sequences=6, seed=seed),
}


@pytest.mark.parametrize("suite", sorted(SMALL))
def test_suite_shapes_and_prepare(suite: str) -> None:
    data = SMALL[suite]()
    assert len(data) == len(data.boundaries) == len(data.subjects) == len(data.clean)
    prepared = prepare(data.demos, dt=data.dt)
    for p, b, clean, n in zip(prepared, data.boundaries, data.clean, data.lengths):
        assert p.n_samples == n == clean.shape[0]  # boundaries index the prepared grid
        assert b.shape == (data.n_phases - 1,)
        assert np.all(np.diff(b) > 0) and 0 < b[0] and b[-1] < n
        assert np.all(np.isfinite(p.positions))
    assert sum(p.n_filled for p in prepared) > 0  # samples were dropped and filled
    assert any(d.timestamps is not None for d in data.demos) or suite == "stress3"


@pytest.mark.parametrize("suite", sorted(SMALL))
def test_deterministic_per_seed(suite: str) -> None:
    a, b, c = SMALL[suite](0), SMALL[suite](0), SMALL[suite](5)
    np.testing.assert_array_equal(a.clean[0], b.clean[0])
    np.testing.assert_array_equal(a.demos[1].positions, b.demos[1].positions)
    assert not np.array_equal(
        a.clean[0][: min(len(a.clean[0]), len(c.clean[0]))],
        c.clean[0][: min(len(a.clean[0]), len(c.clean[0]))],
    )


def _phase_speed(data, demo: int) -> np.ndarray:
    clean = data.clean[demo]
    speed = np.linalg.norm(
        np.gradient(clean[:, :3] if clean.shape[1] >= 3 else clean, data.dt, axis=0), axis=1
    )
    edges = np.concatenate([[0], data.boundaries[demo], [clean.shape[0]]])
    return np.array([speed[a:b].mean() for a, b in zip(edges[:-1], edges[1:])])


@pytest.mark.parametrize("suite", ["uav", "manip"])
def test_dwell_phases_are_slow_and_moves_fast(suite: str) -> None:
    data = SMALL[suite]()
    for m in range(len(data)):
        v = _phase_speed(data, m)
        moves, dwells = v[0::2], v[1::2]  # both tasks alternate move, dwell
        assert dwells.max() < 0.5 * moves.min(), (suite, m, v)


def test_av_wait_is_stopped_and_turn_ends_heading_north() -> None:
    data = SMALL["av"]()
    for m in range(len(data)):
        speed = data.info[m]["speed"]
        b = data.boundaries[m]
        assert speed[b[1] : b[2]].max() < 0.1  # waiting at the stop line
        assert speed[: b[0]].mean() > 6.0  # cruising on approach
        heading = demo_grid(data.demos[m], data.dt)[1]["heading"][:, 0]
        assert np.nanmean(heading[b[4] + 5 :]) == pytest.approx(math.pi / 2, abs=0.1)
        assert np.nanmean(heading[: b[0]]) == pytest.approx(0.0, abs=0.1)


def test_render_schedule_boundaries_follow_the_warp() -> None:
    sched = [Move(np.array([1.0]), 1.0), Dwell(2.0), Move(np.array([0.0]), 1.0)]
    dt = 0.01
    _, t, b = render_schedule(np.zeros(1), sched, dt, warp_exponent=1.0)
    np.testing.assert_array_equal(b, [100, 300])
    for gamma in (0.8, 1.25):
        _, t, b = render_schedule(np.zeros(1), sched, dt, warp_exponent=gamma)
        total = 4.0
        expected = np.ceil(total * (np.array([1.0, 3.0]) / total) ** (1 / gamma) / dt - 1e-9)
        np.testing.assert_array_equal(b, expected)


def test_track_with_full_feedforward_follows_the_reference() -> None:
    dt = 0.01
    ref, _, _ = render_schedule(np.zeros(2), [Move(np.array([1.0, -2.0]), 2.0), Dwell(1.0)], dt)
    out = track(ref, dt, SubjectStyle(feedforward=1.0, tremor=0.0), np.random.default_rng(0))
    assert (
        np.abs(out - ref).max() < 0.01
    )  # exact ZOH of an exactly fed-forward loop: only discretisation error
    lag = track(ref, dt, SubjectStyle(feedforward=0.3, damping=0.4, tremor=0.0), np.random.default_rng(0))
    assert np.abs(lag - ref).max() > 5 * np.abs(out - ref).max()  # weak anticipation lags and overshoots
    assert lag[:, 0].max() > 1.0  # overshoot past the target


def test_dwell_laws_are_not_geometric() -> None:
    rng = np.random.default_rng(0)
    g = np.array([DwellLaw("gamma", mean=3.0, shape=6.0).sample(rng) for _ in range(4000)])
    assert g.mean() == pytest.approx(3.0, rel=0.05)
    assert g.std() / g.mean() == pytest.approx(1 / math.sqrt(6), rel=0.1)  # a geometric law has CV ≈ 1
    bi = np.array(
        [DwellLaw("bimodal", mean=2.0, long_mean=8.0, p_long=0.5, shape=9.0).sample(rng) for _ in range(4000)]
    )
    hist, _ = np.histogram(bi, bins=np.arange(0.0, 14.0, 1.0))
    assert hist[4] < 0.7 * hist[6:10].max() and hist[4] < 0.3 * hist[1]  # a trough between the two modes


def test_time_warp_identity_and_boundary_motion() -> None:
    data = SMALL["av"]()
    same = time_warp(data, 1.0)
    for a, b in zip(data.boundaries, same.boundaries):
        np.testing.assert_array_equal(a, b)
    fast = time_warp(data, 0.8)
    for m, (a, b) in enumerate(zip(data.boundaries, fast.boundaries)):
        n = data.lengths[m]
        total = (n - 1) * data.dt
        expected = np.ceil(total * (a * data.dt / total) ** (1 / 0.8) / data.dt - 1e-9)
        np.testing.assert_array_equal(b, np.maximum(expected, 1))
        assert np.all(b <= a)  # t^0.8 is a speed-up: every event happens earlier, T (τ/T)^{1/0.8} ≤ τ
    prepare(fast.demos, dt=fast.dt)


def test_noise_and_drops() -> None:
    data = SMALL["manip"]()
    noisy = add_noise(data, 0.05, seed=1)
    g0 = demo_grid(data.demos[0], data.dt)[0]
    g1 = demo_grid(noisy.demos[0], data.dt)[0]
    ok = np.isfinite(g0).all(axis=1)
    assert np.std(g1[ok] - g0[ok]) == pytest.approx(0.05, rel=0.1)
    dropped = drop_samples(data, 0.2, seed=2)
    lost = np.mean(np.isnan(demo_grid(dropped.demos[0], data.dt)[0]).any(axis=1))
    assert 0.17 < lost < 0.27
    assert all(np.array_equal(a, b) for a, b in zip(data.boundaries, dropped.boundaries))
    prepare(dropped.demos, dt=data.dt)


def test_stress_split_and_families() -> None:
    two = stress("2seg", n_sequences=10, seed=0)
    assert two.n_phases == 2 and all(b.size == 1 for b in two.boundaries)
    train, test = split_indices(two)
    assert train.size == 8 and test.size == 2 and set(train).isdisjoint(test)
    three = SMALL["stress3"]()
    assert three.n_phases == 3
    lost = np.mean([np.isnan(d.positions).any(axis=1).mean() for d in three.demos])
    assert 0.07 < lost < 0.12


def test_full_size_uav_matches_the_paper_scale() -> None:
    data = uav(n_subjects=1, demos_per_subject=2, seed=0)
    assert data.dt == 0.01
    assert 2000 < np.median(data.lengths) < 4000  # T ≈ 2900 at 100 Hz (Table 2)


def test_manip_workspace_is_reachable_by_the_panda() -> None:
    pytest.importorskip("pinocchio")
    data = manip(n_subjects=1, demos_per_subject=1, rate=25.0, seed=0, check_reachability=True)
    assert len(data) == 1


def test_uav_dwell_corrections_are_slow() -> None:
    data = uav(n_subjects=6, demos_per_subject=2, rate=50.0, seed=3)
    for m in range(len(data)):
        v = np.linalg.norm(np.gradient(data.clean[m], data.dt, axis=0), axis=1)
        b = np.concatenate([[0], data.boundaries[m], [data.clean[m].shape[0]]])
        margin = int(0.5 / data.dt)  # skip the arrival transient
        for k in (1, 3):  # hover and loiter
            inner = v[b[k] + margin : b[k + 1] - margin]
            if inner.size:
                assert inner.max() < 1.5, (m, k)  # corrections ≤ 0.8 m/s plus tremor and wind
