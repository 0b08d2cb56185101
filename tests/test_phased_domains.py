"""benchmarks.domains.phased: the widened task families are seeded, consistent and follow the boundary definition."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.domains.phased import DEV_SEEDS, FAMILIES, draw_test_seeds, move_progress, phased_suite
from core.demos import prepare


@pytest.mark.parametrize("profile,shape", [("minjerk", 0.0), ("trapezoid", 0.2), ("asymmetric", 0.5),
                                           ("asymmetric", 2.0), ("abrupt", 0.02)])
def test_move_progress_is_a_monotone_map_of_the_unit_interval(profile: str, shape: float) -> None:
    s = np.linspace(0.0, 1.0, 501)
    p = move_progress(s, profile, shape)
    assert p[0] == pytest.approx(0.0, abs=1e-12) and p[-1] == pytest.approx(1.0)
    assert np.all(np.diff(p) >= -1e-12)


def test_every_family_is_seeded_and_its_truth_is_consistent() -> None:
    for family in FAMILIES:
        a, b = phased_suite(family, DEV_SEEDS[0]), phased_suite(family, DEV_SEEDS[0])
        assert a.n_phases == b.n_phases and len(a.demos) == len(b.demos)
        np.testing.assert_array_equal(np.concatenate(a.boundaries), np.concatenate(b.boundaries))
        assert 8 <= len(a.demos) <= 16 and 3 <= a.n_phases <= 8
        prepared = prepare(list(a.demos))
        for demo, bnd, ons in zip(prepared, a.boundaries, a.onsets):
            assert bnd.shape == (a.n_phases - 1,) and ons.shape == bnd.shape
            assert np.all(np.diff(bnd) > 0) and 0 < bnd[0] and bnd[-1] < demo.n_samples
            if a.info["split_at"] < 0:  # stationary, move, stationary, ...: even boundaries enter a move
                # the onset of a move comes before its 2 % instant, the arrival after its 98 % instant
                assert np.all(ons[0::2] <= bnd[0::2]) and np.all(ons[1::2] >= bnd[1::2])
        assert (phased_suite(family, DEV_SEEDS[1]).info["seed"]) == DEV_SEEDS[1]


def test_transport_boundaries_sit_where_two_percent_of_the_way_is_covered() -> None:
    suite = phased_suite("minjerk-still", 0)
    demo = prepare(list(suite.demos))[0]
    pos, b = demo.positions, suite.boundaries[0]
    a_site, b_site = np.median(pos[: b[0] - 5], axis=0), np.median(pos[b[1] + 5 : b[2]], axis=0)
    lam = (pos - a_site) @ (b_site - a_site) / np.sum((b_site - a_site) ** 2)
    # noise and the smoothing blur the crossing by a few samples only
    assert np.all(lam[b[0] - 10 : b[0] - 3] < 0.04) and lam[b[0] + 3] > 0.02


def test_test_seeds_are_fresh_and_reproducible() -> None:
    seeds, entropy = draw_test_seeds(3)
    again, _ = draw_test_seeds(3, entropy=entropy)
    assert seeds == again and all(s >= 10_000 for s in seeds) and not set(seeds) & set(DEV_SEEDS)


def test_channel_only_boundaries_of_the_gripper_and_orientation_families() -> None:
    from scipy.spatial.transform import Rotation

    suite = phased_suite("orientation-twist", 2)  # still, move, still with a turn in place in the last one
    assert suite.info["split_at"] == 2
    demo = prepare(list(suite.demos))[0]
    b = suite.boundaries[0][-1]
    rot = Rotation.from_quat(demo.orientations)
    before = rot[b - 8]
    turned = (rot * before.inv()).magnitude()
    total = turned[-1]
    assert np.radians(20) < total < np.radians(95)
    assert np.all(turned[b - 8 : b - 2] < 0.05 * total + np.radians(2))  # sensor noise ~0.5° per axis
    assert turned[b + 10] > 0.05 * total
    assert np.ptp(demo.positions[b - 8 : b + 10], axis=0).max() < 0.02  # the tool turns in place
    grip = phased_suite("gripper-toggle", 0)
    demo = prepare(list(grip.demos))[0]
    g = demo.channels["gripper"][:, 0]
    k = grip.info["split_at"]
    b = grip.boundaries[0][k]  # the phase split by the gripper is the k-th stationary one
    start, end = np.median(g[: max(b - 3, 1)]), np.median(g[-10:])
    assert abs(end - start) > 0.9
    assert abs(g[b - 3] - start) < 0.1 and abs(g[b + 8] - start) > 0.1
