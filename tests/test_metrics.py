"""Pipeline metrics against hand-worked values and slow references."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from core.errors import ConfigurationError
from core.metrics import (
    alignment_error,
    boundary_scores,
    boundary_tolerance,
    coverage_rate,
    normalised_jerk,
    reconstruction_error,
    structural_dispersion,
)


def test_sod_hand_worked() -> None:
    a = np.zeros((4, 2))
    b = np.ones((4, 2))  # distance √2 everywhere
    c = np.zeros((6, 2))  # longer: only first T_min = 4 nodes compared
    # pairs: (a,b)=√2, (a,c)=0, (b,c)=√2 → mean = 2√2/3
    assert structural_dispersion([a, b, c]) == pytest.approx(2 * np.sqrt(2) / 3)


def test_sod_matches_double_loop() -> None:
    rng = np.random.default_rng(3)
    arrays = [rng.normal(size=(int(rng.integers(10, 15)), 3)) for _ in range(5)]
    t_min = min(len(a) for a in arrays)
    ref = np.mean(
        [np.mean(np.linalg.norm(x[:t_min] - y[:t_min], axis=1)) for x, y in itertools.combinations(arrays, 2)]
    )
    assert structural_dispersion(arrays) == pytest.approx(ref)


def test_ae_hand_worked() -> None:
    # mean boundaries (2, 4); deviations: (−1, 0) and (1, 0) → Σ‖·‖ = 2; in seconds with dt = 0.5 → 1.
    assert alignment_error([np.array([1, 4]), np.array([3, 4])]) == pytest.approx(2.0)
    assert alignment_error([np.array([1, 4]), np.array([3, 4])], dt=0.5) == pytest.approx(1.0)
    with pytest.raises(ConfigurationError):
        alignment_error([np.array([1]), np.array([1, 2])])


def test_tolerance() -> None:
    assert boundary_tolerance(0.01) == 20  # 0.2 s at 100 Hz
    assert boundary_tolerance(0.1) == 5  # 5 frames dominate at 10 Hz (0.2 s = 2 frames)


def test_boundary_scores_one_to_one() -> None:
    # Two detections near one reference: only one may match.
    score = boundary_scores([10, 12], [11], tolerance=3)
    assert (score.true_positives, score.precision, score.recall) == (1, 0.5, 1.0)
    # Greedy nearest matching would pair 10→9 and leave 14 unmatched; the assignment matches both.
    score = boundary_scores([10, 14], [9, 11], tolerance=3)
    assert score.true_positives == 2 and score.f1 == 1.0
    assert boundary_scores([], [], 3).f1 == 1.0
    assert boundary_scores([1], [], 3).precision == 0.0


def test_boundary_scores_match_brute_force() -> None:
    rng = np.random.default_rng(5)
    for _ in range(30):
        det = rng.integers(0, 40, size=int(rng.integers(0, 6)))
        ref = rng.integers(0, 40, size=int(rng.integers(0, 6)))
        best = 0
        for k in range(min(len(det), len(ref)) + 1):
            for ds in itertools.permutations(range(len(det)), k):
                for rs in itertools.combinations(range(len(ref)), k):
                    if all(abs(det[i] - ref[j]) <= 4 for i, j in zip(ds, rs)):
                        best = max(best, k)
        assert boundary_scores(det, ref, 4).true_positives == best


def test_gre_and_jerk() -> None:
    a = np.zeros((5, 2))
    b = np.full((5, 2), 3.0)
    assert reconstruction_error(a, b) == pytest.approx(np.sqrt(18))
    t = np.linspace(0, 1, 101)
    line = np.column_stack([t, t])
    assert normalised_jerk(line, 0.01) == pytest.approx(0.0, abs=1e-9)
    # Scale-free: scaling space leaves it unchanged.
    curve = np.column_stack([np.sin(3 * t), t**3])
    assert normalised_jerk(5 * curve, 0.01) == pytest.approx(normalised_jerk(curve, 0.01))


def test_coverage_segment_weighting() -> None:
    y = np.array([[0.0], [0.0], [5.0], [0.0]])
    mu = np.zeros((4, 1))
    sd = np.ones((4, 1))
    assert coverage_rate(y, mu, sd) == pytest.approx(0.75)
    # Segment 0 (1 sample) fully inside, segment 1 (3 samples) 2/3 inside → (1·1 + 3·2/3)/4 = 0.75.
    assert coverage_rate(y, mu, sd, segments=np.array([0, 1, 1, 1])) == pytest.approx(0.75)
