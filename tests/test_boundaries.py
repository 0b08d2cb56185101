"""core.boundaries: the covered-fraction instants on hand-built trajectories whose answers are known exactly."""

from __future__ import annotations

import numpy as np
import pytest

from core.boundaries import SETTLE, boundary_instants, transport_instants

SEED = 11


def _still_move_still(progress: np.ndarray, n_still: int = 80, noise: float = 0.0) -> tuple[np.ndarray, int, int]:
    """Hold at A, move to B along ``progress`` (0 → 1), hold at B; returns positions and the true move span."""
    rng = np.random.default_rng(SEED)
    a, b = np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.1, 0.2])
    lam = np.concatenate([np.zeros(n_still), progress, np.ones(n_still)])
    pos = a + lam[:, None] * (b - a) + rng.normal(scale=noise, size=(lam.size, 3))
    return pos, n_still, n_still + progress.size


@pytest.mark.parametrize("profile", ["linear", "minjerk", "abrupt"])
def test_boundaries_are_the_first_samples_past_two_and_ninety_eight_percent(profile: str) -> None:
    s = np.linspace(0.0, 1.0, 60)
    progress = {"linear": s, "minjerk": s**3 * (10 - 15 * s + 6 * s**2), "abrupt": np.minimum(1.0, 3 * s)}[profile]
    pos, start, end = _still_move_still(progress)
    lam = np.concatenate([np.zeros(start), progress, np.ones(pos.shape[0] - end)])
    expected_in = int(np.flatnonzero(lam >= SETTLE)[0])
    expected_out = int(np.flatnonzero(lam > 1 - SETTLE)[0])
    moving = np.flatnonzero((lam > 0) & (lam < 1))
    first, last = int(moving[0]), int(moving[-1]) + 1
    for viterbi in ([first + 3, last - 4], [first - 5, last + 4]):  # wherever the HSMM put them nearby
        settled, onsets = transport_instants(pos, np.array(viterbi))
        assert settled.tolist() == [expected_in, expected_out]
        # noise-free: the onset is the last sample at rest (λ = 0, the move starts there), the arrival the first
        # sample at λ = 1; exact where the move starts or ends with a step in speed (p = 1 is a candidate), within
        # 5 % of the move for minimum jerk (its quintic is fitted by one power up to 25 % of the way)
        slack = 3 if profile == "minjerk" else 0
        assert abs(onsets[0] - (first - 1)) <= slack, (onsets, first - 1)
        assert abs(onsets[1] - int(np.flatnonzero(lam >= 1.0)[0])) <= slack, (onsets, last)
        assert onsets[0] <= settled[0] and onsets[1] >= settled[1]


def test_noise_moves_the_onset_but_not_the_settled_instant_by_more_than_a_sample_or_two() -> None:
    s = np.linspace(0.0, 1.0, 100)
    progress = s**3 * (10 - 15 * s + 6 * s**2)
    clean, start, end = _still_move_still(progress)
    noisy, _, _ = _still_move_still(progress, noise=5e-4)
    b_clean, _ = transport_instants(clean, np.array([start, end]))
    b_noisy, o_noisy = transport_instants(noisy, np.array([start, end]))
    assert np.all(np.abs(b_noisy - b_clean) <= 2)
    assert o_noisy[0] <= b_noisy[0] and o_noisy[1] >= b_noisy[1]


def test_boundaries_that_are_not_at_a_transport_are_kept() -> None:
    # two still phases at one place (say a press only a force shows) then a move: the first boundary has no
    # transport next to it on both sides... phase 1 is still, so boundary 0 (still → still) stays where it was
    s = np.linspace(0.0, 1.0, 50)
    pos, start, end = _still_move_still(s, n_still=120)
    viterbi = np.array([60, start + 3, end - 2])
    settled, onsets = transport_instants(pos, viterbi)
    assert settled[0] == 60 and onsets[0] == 60
    lam = np.concatenate([np.zeros(start), s, np.ones(pos.shape[0] - end)])
    assert settled[1] == int(np.flatnonzero(lam >= SETTLE)[0])
    # continuous motion with no stationary neighbour: nothing to refine
    line = np.linspace(0.0, 1.0, 300)[:, None] * np.array([[1.0, 0.0, 0.0]])
    out, ons = transport_instants(line, np.array([100, 200]))
    assert out.tolist() == [100, 200] and ons.tolist() == [100, 200]


def test_a_transport_whose_phase_holds_a_long_slow_start_next_to_work_in_place_is_still_a_transport() -> None:
    # work in place (a 1.5 cm circle) at A, then a move to B 8 cm away whose first 100 samples creep (λ ≤ 1 %) and
    # whose last 40 go the rest of the way, then a hold at B.  The HSMM put the boundary where the work stopped,
    # so the move's phase is mostly the creep: it spreads less about its median than the working neighbour does,
    # but it makes the whole way from A to B, which is what makes it a transport.
    a, b = np.zeros(3), np.array([0.08, 0.0, 0.0])
    t = np.arange(150)
    work = a + 0.015 * np.stack([np.zeros(t.size), np.cos(2 * np.pi * t / 25), np.sin(2 * np.pi * t / 25)], axis=1)
    creep = np.linspace(0.0, 0.01, 100)
    s = np.linspace(0.0, 1.0, 41)[1:]
    lam = np.concatenate([creep, 0.01 + 0.99 * s * s * (3 - 2 * s), np.ones(120)])
    pos = np.concatenate([work, a + lam[:, None] * (b - a)])
    viterbi = np.array([150, 150 + 140])  # where the work stops, where the move arrives
    pieces = [pos[:150], pos[150:290], pos[290:]]
    spread = [float(np.median(np.linalg.norm(p - np.median(p, axis=0), axis=1))) for p in pieces]
    assert spread[1] < 2.0 * spread[0]  # the old spread test alone would not call it a transport
    settled, _ = transport_instants(pos, viterbi)
    full = np.concatenate([np.zeros(150), lam])
    assert settled[0] == int(np.flatnonzero(full >= SETTLE)[0])  # 2 % of the way: in the fast part, not at 150
    assert settled[0] > 250
    assert settled[1] == int(np.flatnonzero(full > 1 - SETTLE)[0])


def test_boundary_instants_is_the_one_entry_point_and_keeps_order() -> None:
    s = np.linspace(0.0, 1.0, 40)
    pos, start, end = _still_move_still(s)
    a = boundary_instants(pos, np.array([start, end]))
    b = transport_instants(pos, np.array([start, end]))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert transport_instants(pos, np.array([start]))[0].tolist() == [start]  # N = 2: no interior phase


def test_outputs_never_make_an_empty_phase() -> None:
    from core.boundaries import _strictly_increasing

    assert _strictly_increasing(np.array([3, 3, 3]), 10).tolist() == [3, 4, 5]
    assert _strictly_increasing(np.array([0, 9, 9]), 10).tolist() == [1, 8, 9]
    s = np.linspace(0.0, 1.0, 40)
    pos, start, end = _still_move_still(s, n_still=3)  # stationary neighbours of 3 samples only
    for viterbi in ([1, 2], [start, end], [2, pos.shape[0] - 1]):
        for out in transport_instants(pos, np.array(viterbi)):
            assert np.all(np.diff(out) > 0) and out[0] >= 1 and out[-1] <= pos.shape[0] - 1
