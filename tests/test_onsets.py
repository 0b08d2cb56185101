"""core.onsets: the onset model's least squares against a slow reference, exact recovery, and what is left alone."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import ConfigurationError
from core.onsets import onset_residuals, refine_onsets

SEED = 7


def _minimum_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _dwell_move_dwell(onset: int = 60, length: int = 120, tail: int = 80) -> np.ndarray:
    """Rest at (0, 0), a minimum-jerk move to (1, 0.5) over samples onset .. onset + length, rest again."""
    T = onset + length + tail
    s = np.clip((np.arange(T) - onset) / length, 0.0, 1.0)
    return np.outer(_minimum_jerk(s), [1.0, 0.5])


def _slow_residuals(x: np.ndarray, moving_after: bool, degree: int) -> np.ndarray:
    W = x.shape[0]
    out = []
    for tau in range(1, W - 1):
        u = np.maximum(np.arange(W) - tau if moving_after else tau - np.arange(W), 0).astype(float)
        A = np.column_stack([np.ones(W)] + [u**p for p in range(2, degree + 1)])
        coef, *_ = np.linalg.lstsq(A, x, rcond=None)
        out.append(float(((x - A @ coef) ** 2).sum()))
    return np.array(out)


@pytest.mark.parametrize("degree", [3, 4])
@pytest.mark.parametrize("moving_after", [True, False])
def test_batched_residuals_equal_one_least_squares_fit_per_onset(moving_after, degree):
    x = np.random.default_rng(SEED).normal(size=(23, 2)).cumsum(axis=0)
    np.testing.assert_allclose(
        onset_residuals(x, moving_after=moving_after, degree=degree),
        _slow_residuals(x, moving_after, degree),
        rtol=1e-7,
        atol=1e-9,
    )


def test_data_from_the_model_has_zero_residual_at_its_onset():
    u = np.maximum(np.arange(30) - 11, 0).astype(float)
    x = np.column_stack([2.0 + 0.01 * u**2 + 0.003 * u**3 - 1e-5 * u**4, -1.0 + 0.002 * u**3])
    rss = onset_residuals(x, moving_after=True)
    assert int(np.argmin(rss)) + 1 == 11 and rss.min() < 1e-12 * float((x**2).sum())
    # time-reversed: a move that comes to rest at sample 18
    y = x[::-1]
    assert int(np.argmin(onset_residuals(y, moving_after=False))) + 1 == 29 - 11


def test_late_start_and_early_stop_move_to_the_minimum_jerk_onset_and_end():
    x = _dwell_move_dwell(onset=60, length=120)
    # what a Gaussian emission decodes: the dwell keeps the slow ends of the move
    refined = refine_onsets(x, [72, 168])
    assert abs(refined[0] - 60) <= 1 and abs(refined[1] - 180) <= 1
    # without the quartic term the fit leans into the move (the s⁴ term of minimum jerk is not negligible)
    cubic = refine_onsets(x, [72, 168], degree=3)
    assert cubic[0] - 60 > refined[0] - 60 and 180 - cubic[1] > 180 - refined[1]


def test_noisy_demonstration_lands_within_a_few_samples():
    rng = np.random.default_rng(SEED)
    x = _dwell_move_dwell(onset=60, length=120) + rng.normal(0.0, 0.002, size=(260, 2))
    speed = np.linalg.norm(np.gradient(_dwell_move_dwell(onset=60, length=120), axis=0), axis=1) + 1e-4
    refined = refine_onsets(x, [75, 165], speed=speed)
    assert abs(refined[0] - 60) <= 4 and abs(refined[1] - 180) <= 4


def test_a_boundary_between_two_moving_phases_is_left_alone():
    t = np.arange(200, dtype=float)
    x = np.where(t[:, None] < 100, np.column_stack([t, 0 * t]), np.column_stack([100 + 0 * t, t - 100])) * 0.01
    np.testing.assert_array_equal(refine_onsets(x, [103]), [103])


def test_bad_input_is_refused_with_the_reason():
    x = _dwell_move_dwell()
    with pytest.raises(ConfigurationError, match="increase strictly"):
        refine_onsets(x, [100, 90])
    with pytest.raises(ConfigurationError, match="fraction"):
        refine_onsets(x, [70], fraction=1.5)
    with pytest.raises(ConfigurationError, match="speed"):
        refine_onsets(x, [70], speed=np.ones(5))
    with pytest.raises(ConfigurationError, match="degree"):
        refine_onsets(x, [70], degree=5)
    with pytest.raises(ConfigurationError, match="window"):
        onset_residuals(np.zeros((2, 1)), moving_after=True)


def test_chunked_and_selected_onsets_equal_the_full_evaluation(monkeypatch):
    import core.onsets as onsets

    x = np.random.default_rng(SEED).normal(size=(40, 3)).cumsum(axis=0)
    full = onset_residuals(x, moving_after=True)
    monkeypatch.setattr(onsets, "_CHUNK_ELEMENTS", 3 * 40 * 4)  # three onsets per batched solve
    np.testing.assert_allclose(onset_residuals(x, moving_after=True), full, rtol=1e-10)
    picked = np.array([1, 7, 38])
    np.testing.assert_allclose(onset_residuals(x, moving_after=True, onsets=picked), full[picked - 1], rtol=1e-10)
    with pytest.raises(ConfigurationError, match="onsets"):
        onset_residuals(x, moving_after=True, onsets=np.array([0]))


def test_a_long_high_rate_move_is_searched_coarse_to_fine(monkeypatch):
    import core.onsets as onsets

    x = _dwell_move_dwell(onset=1500, length=3000, tail=1500)  # windows of ~1800 samples: coarse to fine
    refined = refine_onsets(x, [1700, 4300])
    assert abs(refined[0] - 1500) <= 45 and abs(refined[1] - 4500) <= 45  # within 1.5 % of the move
    monkeypatch.setattr(onsets, "_MAX_FULL_SEARCH", 10**9)  # every candidate: the same answer
    np.testing.assert_array_equal(refine_onsets(x, [1700, 4300]), refined)
