"""core.boundaries onsets: the two-regime fit (rest, then a power rise) and the periodic term, on hand-worked signals.

Every signal here has a known change point τ (the last sample at rest: the rise is 0 there and positive after),
so the answers are exact without noise and within a sample or two with seeded noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from core.boundaries import (
    EXPONENTS,
    ONSET_RISE,
    dominant_frequency,
    rest_departure,
    transport_instants,
)
from core.errors import ConfigurationError

SEED = 23


def _brute_force(y: np.ndarray, latest: int, omega: float | None, exponents: np.ndarray) -> int:
    """The same least squares by lstsq on the full design, τ by τ and p by p (slow, obviously right)."""
    T = y.size
    t = np.arange(T, dtype=float)
    best, arg = np.inf, latest
    for tau in range(2, latest + 1):
        rest = [np.ones(T)]
        if omega is not None:
            gate = (t < tau).astype(float)
            rest += [np.cos(omega * t) * gate, np.sin(omega * t) * gate]
        for p in exponents:
            x = np.maximum(0.0, (t - tau) / T) ** p
            D = np.column_stack([*rest, x])
            coef, *_ = np.linalg.lstsq(D, y, rcond=None)
            if coef[-1] <= 0:
                continue
            rss = float(((y - D @ coef) ** 2).sum())
            if rss < best:
                best, arg = rss, tau
    return arg


def test_a_constant_then_a_ramp_is_split_at_the_last_sample_at_rest() -> None:
    y = np.concatenate([np.full(50, 0.3), 0.3 + 0.01 * np.arange(1, 41)])  # y[49] = 0.3 (rest), y[50] = 0.31
    assert rest_departure(y) == 49
    rng = np.random.default_rng(SEED)
    for _ in range(5):
        noisy = y + rng.normal(scale=2e-3, size=y.size)
        assert abs(rest_departure(noisy) - 49) <= 2


@pytest.mark.parametrize("p", [1.0, 2.0, 3.0, 5.0])
def test_a_constant_then_a_power_rise_recovers_the_change_point_exactly(p: float) -> None:
    t = np.arange(150, dtype=float)
    tau = 61
    y = -0.2 + 0.4 * np.maximum(0.0, (t - tau) / 80.0) ** p
    assert rest_departure(y) == tau


def test_the_prefix_sum_solution_equals_the_brute_force_least_squares() -> None:
    rng = np.random.default_rng(SEED)
    t = np.arange(90, dtype=float)
    for omega in (None, 0.45):
        for _ in range(3):
            y = np.maximum(0.0, (t - 40) / 50) ** 2.5 + rng.normal(scale=0.01, size=t.size)
            if omega is not None:
                y += np.where(t < 40, 0.05 * np.sin(omega * t + 0.3), 0.0)
            ex = np.array([1.0, 2.0, 2.5, 3.5])
            assert rest_departure(y, 80, omega=omega, exponents=ex) == _brute_force(y, 80, omega, ex)


def test_a_sinusoid_then_a_ramp_needs_the_periodic_term() -> None:
    # work in place (amplitude 5 % of the way, 12 samples a period), then a quadratic rise from sample 70
    t = np.arange(130, dtype=float)
    omega = 2 * np.pi / 12
    tau = 70
    y = np.where(t < tau, 0.05 * np.sin(omega * t + 1.0), 0.0) + 0.3 * np.maximum(0.0, (t - tau) / 60) ** 2
    assert rest_departure(y, omega=omega) == tau
    rng = np.random.default_rng(SEED)
    errors = [abs(rest_departure(y + rng.normal(scale=2e-3, size=t.size), omega=omega) - tau) for _ in range(5)]
    assert max(errors) <= 2, errors
    # the frequency the fit uses comes from the stationary piece itself
    w = dominant_frequency(y[:tau, None] + rng.normal(scale=2e-3, size=(tau, 1)))
    assert w is not None and abs(w - omega) < 0.02 * omega
    assert abs(rest_departure(y, omega=w) - tau) <= 1


def test_latest_bounds_the_change_point_and_a_signal_without_a_rise_returns_it() -> None:
    t = np.arange(100, dtype=float)
    y = np.maximum(0.0, t - 60) * 0.01
    assert rest_departure(y, latest=40) <= 40
    assert rest_departure(-y, latest=80) == 80  # only a fall: no admissible rise (A ≥ 0)
    assert rest_departure(np.zeros(3)) == 2  # too short to fit: the last admissible sample


def test_rest_departure_rejects_bad_input() -> None:
    with pytest.raises(ConfigurationError, match="one-dimensional"):
        rest_departure(np.zeros((10, 2)))
    with pytest.raises(ConfigurationError, match="finite"):
        rest_departure(np.array([0.0, np.nan, 1.0, 2.0, 3.0, 4.0]))
    with pytest.raises(ConfigurationError, match="positive"):
        rest_departure(np.zeros(20), exponents=np.array([0.0, 1.0]))


def test_dominant_frequency_finds_a_three_dimensional_circle_and_nothing_in_noise() -> None:
    rng = np.random.default_rng(SEED)
    n = 90
    t = np.arange(n, dtype=float)
    omega = 2 * np.pi / 17.5
    circle = np.stack([0.03 * np.cos(omega * t), 0.018 * np.sin(omega * t), 0.004 * np.cos(omega * t)], axis=1)
    w = dominant_frequency(circle + rng.normal(scale=5e-4, size=(n, 3)) + np.array([0.2, -0.1, 0.4]))
    assert w is not None and abs(w - omega) < 0.02 * omega
    assert dominant_frequency(rng.normal(scale=1e-3, size=(n, 3))) is None
    assert dominant_frequency(np.ones((n, 3))) is None  # nothing varies
    assert dominant_frequency(np.linspace(0, 1, n)) is None  # a trend is not a period
    assert dominant_frequency(np.zeros((5, 3))) is None  # too short
    with pytest.raises(ConfigurationError, match="min_r2"):
        dominant_frequency(circle, min_r2=0.0)
    with pytest.raises(ConfigurationError, match="shape"):
        dominant_frequency(np.zeros((4, 4, 4)))


def _still_move_work(rng: np.random.Generator, noise: float) -> tuple[np.ndarray, int, int]:
    """Rest at A, a quadratic-then-decelerating move to B over 50 samples (from sample 100), then work in place at
    B (a 2.5 cm circle, 15 samples a period); returns positions, the true onset and arrival samples."""
    a, b = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.2, 0.0])
    n0, n_move, n1 = 100, 50, 120
    s = np.linspace(0.0, 1.0, n_move + 1)
    progress = np.where(s < 0.5, 2 * s**2, 1 - 2 * (1 - s) ** 2)  # constant acceleration, then deceleration
    lam = np.concatenate([np.zeros(n0), progress, np.ones(n1)])
    pos = a + lam[:, None] * (b - a)
    tt = np.arange(n1, dtype=float)
    omega = 2 * np.pi / 15
    circle = 0.025 * np.stack([np.sin(omega * tt), np.cos(omega * tt) - 1.0, 0.3 * np.sin(omega * tt)], axis=1)
    pos[n0 + n_move + 1 :] += circle
    return pos + rng.normal(scale=noise, size=pos.shape), n0, n0 + n_move


def test_transport_onset_and_arrival_next_to_work_in_place_are_within_two_samples() -> None:
    rng = np.random.default_rng(SEED)
    for noise in (0.0, 5e-4):
        pos, onset, arrival = _still_move_work(rng, noise)
        for viterbi in ([onset + 4, arrival - 3], [onset - 6, arrival + 5]):
            settled, ons = transport_instants(pos, np.array(viterbi))
            assert abs(ons[0] - onset) <= 2 and abs(ons[1] - arrival) <= 2, (noise, viterbi, ons)
            assert ons[0] <= settled[0] and ons[1] >= settled[1]


def test_onsets_are_invariant_to_where_the_task_happens_and_in_what_units() -> None:
    rng = np.random.default_rng(SEED)
    pos, _, _ = _still_move_work(rng, 5e-4)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    moved = 2.5 * pos @ q.T + np.array([1.0, -2.0, 0.5])  # rotated, scaled, translated: λ is the same
    viterbi = np.array([104, 147])
    for a, b in zip(transport_instants(pos, viterbi), transport_instants(moved, viterbi)):
        np.testing.assert_array_equal(a, b)


def test_the_onset_options_never_move_the_documented_boundary() -> None:
    rng = np.random.default_rng(SEED)
    pos, _, _ = _still_move_work(rng, 5e-4)
    viterbi = np.array([104, 147])
    settled, _ = transport_instants(pos, viterbi)
    for options in (dict(rise=0.1), dict(periodic_r2=1.0), dict(exponents=EXPONENTS[:4])):
        np.testing.assert_array_equal(transport_instants(pos, viterbi, **options)[0], settled)
    with pytest.raises(ConfigurationError, match="rise"):
        transport_instants(pos, viterbi, rise=0.5)
    assert 0 < ONSET_RISE < 0.5


def test_a_long_rest_is_read_through_a_bounded_window() -> None:
    from core.boundaries import MAX_WINDOW

    a, b = np.zeros(3), np.array([0.4, 0.0, 0.1])
    n_rest = 3 * MAX_WINDOW
    s = np.linspace(0.0, 1.0, 201)
    lam = np.concatenate([np.zeros(n_rest), s**2 * (3 - 2 * s), np.ones(400)])  # smoothstep: p = 2 at both ends
    pos = a + lam[:, None] * b + np.random.default_rng(SEED).normal(scale=2e-4, size=(lam.size, 3))
    _, ons = transport_instants(pos, np.array([n_rest + 10, n_rest + 190]))
    assert abs(ons[0] - n_rest) <= 2 and abs(ons[1] - (n_rest + 200)) <= 2, ons
