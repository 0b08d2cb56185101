"""Semantic time: a hand-worked example, exactness on piecewise-linear paths, SOD invariants, warping."""

from __future__ import annotations

import numpy as np
import pytest

from core.alignment import (
    duration_statistics,
    phase_durations,
    phase_spans,
    resample_on_semantic_nodes,
    sample_phase,
    semantic_dispersion,
    semantic_time,
    semantic_to_time,
    time_grid,
    warp_to_durations,
)
from core.errors import ConfigurationError, DemonstrationError
from core.metrics import structural_dispersion

SEED = 20261213


def _warped_template(rng: np.random.Generator, knots: np.ndarray, lengths: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """A path that is linear inside each phase between ``knots`` (N+1, d), with phase k spanning lengths[k] steps."""
    pieces = []
    for k, n in enumerate(lengths):
        s = np.arange(n) / n
        pieces.append(knots[k] + s[:, None] * (knots[k + 1] - knots[k]))
    pieces.append(knots[-1:])
    return np.concatenate(pieces), np.cumsum(lengths)[:-1]


def test_semantic_time_hand_example() -> None:
    phase, s = semantic_time(10, [3, 7])
    assert phase.tolist() == [0, 0, 0, 1, 1, 1, 1, 2, 2, 2]
    np.testing.assert_allclose(s, [0, 1 / 3, 2 / 3, 0, 0.25, 0.5, 0.75, 0, 0.5, 1.0])
    starts, ends = phase_spans(10, [3, 7])
    assert starts.tolist() == [0, 3, 7] and ends.tolist() == [3, 7, 9]
    np.testing.assert_allclose(phase_durations(10, [3, 7], 0.5), [1.5, 2.0, 1.0])
    np.testing.assert_allclose(semantic_to_time(np.array([1.5, 2.0, 1.0]), phase, s), np.arange(10) * 0.5)


def test_single_phase_and_invalid_boundaries() -> None:
    phase, s = semantic_time(5, [])
    assert phase.tolist() == [0] * 5
    np.testing.assert_allclose(s, np.linspace(0, 1, 5))
    for bad in ([0, 3], [3, 3], [5, 2], [10], [2.5]):
        with pytest.raises(DemonstrationError):
            semantic_time(10, bad)


def test_resampling_is_exact_on_piecewise_linear_paths_and_sod_vanishes_under_time_warps() -> None:
    rng = np.random.default_rng(SEED)
    knots = rng.normal(size=(4, 3))
    demos = [_warped_template(rng, knots, list(rng.integers(5, 40, size=3))) for _ in range(5)]
    nodes = resample_on_semantic_nodes(*demos[0], nodes_per_phase=11)
    s = np.linspace(0, 1, 11)
    expected = np.concatenate([knots[k] + s[:, None] * (knots[k + 1] - knots[k]) for k in range(3)])
    np.testing.assert_allclose(nodes, expected, atol=1e-12)
    assert semantic_dispersion([p for p, _ in demos], [b for _, b in demos], 11) == pytest.approx(0.0, abs=1e-12)


def test_sod_matches_eq9_on_manual_resampling() -> None:
    rng = np.random.default_rng(SEED + 1)
    pos = [rng.normal(size=(n, 2)).cumsum(axis=0) for n in (30, 45, 38)]
    bnd = [np.array([10, 20]), np.array([12, 33]), np.array([5, 30])]
    manual = [resample_on_semantic_nodes(p, b, 7) for p, b in zip(pos, bnd)]
    assert semantic_dispersion(pos, bnd, 7) == pytest.approx(structural_dispersion(manual))
    # Eq (9) by hand: mean over pairs of the mean point-to-point distance.
    pairs = [(0, 1), (0, 2), (1, 2)]
    by_hand = np.mean([np.linalg.norm(manual[i] - manual[j], axis=1).mean() for i, j in pairs])
    assert semantic_dispersion(pos, bnd, 7) == pytest.approx(by_hand)
    with pytest.raises(ConfigurationError):
        semantic_dispersion(pos, [np.array([10, 20]), np.array([12]), np.array([5, 30])])


def test_a_single_sample_final_phase_is_allowed() -> None:
    phase, s = semantic_time(6, [2, 5])
    assert phase.tolist() == [0, 0, 1, 1, 1, 2] and s[-1] == 0.0
    np.testing.assert_allclose(phase_durations(6, [2, 5], 1.0), [2.0, 3.0, 0.0])
    nodes = resample_on_semantic_nodes(np.arange(6.0)[:, None], [2, 5], 3)
    np.testing.assert_allclose(nodes.ravel(), [0, 1, 2, 2, 3.5, 5, 5, 5, 5])


def test_sample_phase_reaches_into_neighbours_and_clips_at_the_ends() -> None:
    pos = np.arange(10.0)[:, None]
    np.testing.assert_allclose(sample_phase(pos, [3, 7], 1, np.array([-0.25, 0.0, 1.0, 1.5])).ravel(), [2, 3, 7, 9])
    np.testing.assert_allclose(sample_phase(pos, [3, 7], 0, np.array([-1.0])).ravel(), [0.0])


def test_inputs_are_not_mutated() -> None:
    pos = np.arange(20.0).reshape(10, 2)
    b = np.array([3, 7])
    pos0, b0 = pos.copy(), b.copy()
    resample_on_semantic_nodes(pos, b, 5)
    warp_to_durations(pos, b, np.array([1.0, 1.0, 1.0]), 0.1)
    np.testing.assert_array_equal(pos, pos0)
    np.testing.assert_array_equal(b, b0)


def test_duration_statistics() -> None:
    stats = duration_statistics([10, 13], [np.array([3, 7]), np.array([5, 9])], 0.1)
    np.testing.assert_allclose(stats.durations, [[0.3, 0.4, 0.2], [0.5, 0.4, 0.3]])
    np.testing.assert_allclose(stats.mean, [0.4, 0.4, 0.25])
    np.testing.assert_allclose(stats.std, np.std(stats.durations, axis=0, ddof=1))
    assert stats.n_phases == 3


def test_warp_onto_target_durations() -> None:
    rng = np.random.default_rng(SEED + 2)
    knots = rng.normal(size=(4, 2))
    pos, b = _warped_template(rng, knots, [10, 25, 15])
    # Onto its own durations: the identity.
    own = phase_durations(pos.shape[0], b, 0.01)
    same = warp_to_durations(pos, b, own, 0.01)
    np.testing.assert_allclose(same.positions, pos, atol=1e-12)
    # Onto other durations: the phase boundaries land where the target says and the path is unchanged.
    target = np.array([0.2, 0.1, 0.3])
    warped = warp_to_durations(pos, b, target, 0.01)
    assert warped.t[-1] == pytest.approx(target.sum())
    first = [int(np.argmax(warped.phase == k)) for k in (1, 2)]
    np.testing.assert_allclose(warped.t[first], np.cumsum(target)[:-1], atol=1e-9)
    np.testing.assert_allclose(warped.positions[first], knots[1:3], atol=1e-9)
    np.testing.assert_allclose(warped.positions[-1], knots[-1], atol=1e-12)


def test_time_grid_ends_exactly_on_the_total() -> None:
    t, phase, s = time_grid(np.array([0.105, 0.2]), 0.01)
    assert t[-1] == pytest.approx(0.305) and s[-1] == 1.0 and phase[-1] == 1
    assert np.all(np.diff(t) > 0)
    with pytest.raises(ConfigurationError):
        time_grid(np.array([0.1, 0.0]), 0.01)
