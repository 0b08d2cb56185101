"""Tests of core.features: Eqs 2–6 against hand-worked values, closed forms and a slow per-sample reference."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.datasets import load_hammer
from core.demos import Demonstration, preprocess
from core.errors import ConfigurationError, DemonstrationError
from core.features import (
    FEATURE_NAMES,
    V_MIN_FRACTION,
    _cross_sq,
    curvature,
    direction_change_rate,
    fuse,
    kinematic_features,
    normalise_minmax,
    saliency,
    validate_weights,
)

SEED = 20251213


def _orthonormal(d: int, k: int, rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(d, d)))
    return q[:, :k]


# --------------------------------------------------------------------------------------------- slow reference


def _reference_features(p: np.ndarray, dt: float, v_min: float) -> np.ndarray:
    """Per-sample loops over Eqs 2–5, written the obvious way (Menger curvature with the chord)."""
    n, d = p.shape
    vel = np.zeros((n, d))
    for t in range(n):
        if t == 0:
            vel[t] = (p[1] - p[0]) / dt
        elif t == n - 1:
            vel[t] = (p[-1] - p[-2]) / dt
        else:
            vel[t] = (p[t + 1] - p[t - 1]) / (2 * dt)
    acc = np.zeros((n, d))
    for t in range(n):
        if t == 0:
            acc[t] = (vel[1] - vel[0]) / dt
        elif t == n - 1:
            acc[t] = (vel[-1] - vel[-2]) / dt
        else:
            acc[t] = (vel[t + 1] - vel[t - 1]) / (2 * dt)
    speed = np.array([np.sqrt(np.sum(v * v)) for v in vel])
    kappa = np.zeros(n)
    for t in range(1, n - 1):
        a, b = p[t] - p[t - 1], p[t + 1] - p[t]
        la, lb, lc = np.linalg.norm(a), np.linalg.norm(b), np.linalg.norm(p[t + 1] - p[t - 1])
        if la > 0 and lb > 0 and lc > 0 and speed[t] >= v_min:
            ua, ub = a / la, b / lb
            angle = 2 * np.arctan2(np.linalg.norm(ua - ub), np.linalg.norm(ua + ub))  # Kahan's stable angle
            kappa[t] = 2 * la * lb * np.sin(angle) / (la * lb * lc)  # ‖a×b‖ = ‖a‖‖b‖ sin∠(a, b)
    kappa[0] = kappa[1] if speed[0] >= v_min else 0.0
    kappa[-1] = kappa[-2] if speed[-1] >= v_min else 0.0
    dcr = np.zeros(n)
    for t in range(1, n):
        if speed[t] >= v_min and speed[t - 1] >= v_min and speed[t] > 0 and speed[t - 1] > 0:
            dcr[t] = np.linalg.norm(vel[t] / speed[t] - vel[t - 1] / speed[t - 1])
    return np.column_stack([speed, [np.linalg.norm(x) for x in acc], kappa, dcr])


@pytest.mark.parametrize("d", [1, 2, 3, 5])
def test_features_match_slow_reference(d: int) -> None:
    rng = np.random.default_rng(SEED + d)
    t = np.linspace(0, 4, 120)[:, None]
    p = np.sin(t * rng.uniform(0.5, 2, d) + rng.uniform(0, 3, d)) + 0.01 * rng.normal(size=(120, d))
    streams = kinematic_features(p, 0.05)
    ref = _reference_features(p, 0.05, streams.v_min)
    assert streams.raw.shape == (120, 4)
    assert streams.names == FEATURE_NAMES
    np.testing.assert_allclose(streams.raw[:, :2], ref[:, :2], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(streams.raw[:, 2], ref[:, 2], rtol=1e-8, atol=1e-9 * ref[:, 2].max() + 1e-12)
    np.testing.assert_allclose(streams.raw[:, 3], ref[:, 3], rtol=1e-10, atol=1e-12)
    if d == 1:
        assert np.all(streams.raw[:, 2] == 0)


def test_velocity_and_acceleration_agree_with_preprocess() -> None:
    prepared = preprocess(load_hammer(orientation="channel")[0])
    streams = kinematic_features(prepared.positions, prepared.dt)
    np.testing.assert_allclose(streams.raw[:, 0], np.linalg.norm(prepared.velocity, axis=1), rtol=1e-12)
    np.testing.assert_allclose(streams.raw[:, 1], np.linalg.norm(prepared.acceleration, axis=1), rtol=1e-12)


# --------------------------------------------------------------------------------------------- curvature


@pytest.mark.parametrize("d", [2, 3, 6])
@pytest.mark.parametrize("n_points", [12, 100, 1000])
def test_curvature_of_a_circle_is_one_over_radius(d: int, n_points: int) -> None:
    rng = np.random.default_rng(SEED + 10 * d + n_points)
    r = 2.5
    theta = np.linspace(0, 2 * np.pi, n_points, endpoint=False)
    plane = _orthonormal(d, 2, rng)  # a circle in a random plane of R^d, off the origin
    p = (r * np.column_stack([np.cos(theta), np.sin(theta)])) @ plane.T + rng.normal(size=d)
    kappa = curvature(p)
    np.testing.assert_allclose(kappa, 1 / r, rtol=1e-6)


def test_curvature_hand_worked_right_triangle() -> None:
    # (0,0) → (1,0) → (1,1): ‖a×b‖ = 1, ‖a‖ = ‖b‖ = 1, chord √2 → κ = 2/√2 (circumradius √2/2).
    p = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(curvature(p), np.sqrt(2.0))


def test_curvature_straight_line_and_zero_steps_are_zero_and_finite() -> None:
    line = np.outer(np.arange(20.0), [1.0, 2.0, -1.0])
    assert np.allclose(curvature(line), 0.0, atol=1e-9)
    stops = np.array([[0, 0], [0, 0], [1, 0], [1, 0], [1, 0], [1, 1], [1, 1]], dtype=float)
    kappa = curvature(stops)
    assert np.all(np.isfinite(kappa))
    assert kappa[1] == 0 and kappa[3] == 0  # a zero-length step on either side
    streams = kinematic_features(stops, 0.1, v_min=0.0)
    assert np.all(np.isfinite(streams.raw)) and np.all(np.isfinite(streams.normalised))


def test_curvature_gate_uses_speed() -> None:
    theta = np.linspace(0, np.pi, 50)
    p = np.column_stack([np.cos(theta), np.sin(theta)])
    speed = np.full(50, 1.0)
    speed[10:20] = 0.01
    kappa = curvature(p, speed, v_min=0.1)
    assert np.all(kappa[10:20] == 0)
    np.testing.assert_allclose(kappa[25:40], 1.0, rtol=1e-6)


@settings(max_examples=20, derandomize=True, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.01, 100.0), st.integers(2, 5))
def test_curvature_is_rigid_motion_invariant_and_scales_inversely(seed: int, scale: float, d: int) -> None:
    rng = np.random.default_rng(seed)
    p = np.cumsum(rng.normal(size=(40, d)), axis=0)
    rotation = _orthonormal(d, d, rng)
    moved = scale * p @ rotation.T + rng.normal(size=d)
    np.testing.assert_allclose(curvature(moved), curvature(p) / scale, rtol=1e-7, atol=1e-12)
    # DCR and the normalised streams do not see rigid motions or scale either
    a = kinematic_features(p, 0.1)
    b = kinematic_features(moved, 0.1)
    np.testing.assert_allclose(b.raw[:, 3], a.raw[:, 3], atol=1e-9)
    np.testing.assert_allclose(b.normalised, a.normalised, atol=1e-7)


def test_cross_norm_is_lagranges_identity() -> None:
    rng = np.random.default_rng(SEED)
    for d in range(1, 7):
        a, b = rng.normal(size=(d, 200)), rng.normal(size=(d, 200))
        lagrange = np.sum(a * a, 0) * np.sum(b * b, 0) - np.sum(a * b, 0) ** 2
        np.testing.assert_allclose(_cross_sq(a, b), lagrange, rtol=1e-9, atol=1e-9)
        if d == 3:
            np.testing.assert_allclose(_cross_sq(a, b), np.sum(np.cross(a.T, b.T) ** 2, axis=1), rtol=1e-12)


# --------------------------------------------------------------------------------------------- DCR


def test_dcr_hand_worked_turn_and_reversal() -> None:
    vel = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 2.0], [0.0, 2.0], [0.0, -2.0]])
    np.testing.assert_allclose(direction_change_rate(vel, v_min=0.1), [0.0, 0.0, np.sqrt(2.0), 0.0, 2.0])


def test_dcr_gate_zeroes_slow_samples_and_their_successor() -> None:
    vel = np.array([[1.0, 0.0], [0.01, 0.01], [0.0, 1.0], [1.0, 0.0]])
    gated = direction_change_rate(vel, v_min=0.1)
    np.testing.assert_allclose(gated, [0.0, 0.0, 0.0, np.sqrt(2.0)])
    ungated = direction_change_rate(vel, v_min=0.0)
    assert ungated[1] > 0 and ungated[2] > 0
    still = direction_change_rate(np.zeros((5, 3)), v_min=0.0)  # zero speed with no gate: 0, not NaN
    assert np.all(still == 0)


def test_default_v_min_is_a_fraction_of_peak_speed_and_configurable() -> None:
    rng = np.random.default_rng(SEED)
    p = np.cumsum(rng.normal(size=(80, 3)), axis=0)
    streams = kinematic_features(p, 0.1)
    np.testing.assert_allclose(streams.v_min, V_MIN_FRACTION * streams.raw[:, 0].max())
    fast_only = kinematic_features(p, 0.1, v_min=np.median(streams.raw[:, 0]))
    slow = streams.raw[:, 0] < np.median(streams.raw[:, 0])
    assert np.all(fast_only.raw[slow, 3] == 0) and np.all(fast_only.raw[slow, 2] == 0)
    for bad in (-1.0, float("nan"), float("inf"), "fast"):
        with pytest.raises(ConfigurationError, match="v_min"):
            kinematic_features(p, 0.1, v_min=bad)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------- normalisation


def test_normalise_hand_worked_and_constant_columns() -> None:
    np.testing.assert_allclose(normalise_minmax([1.0, 2.0, 3.0]), [0.0, 0.5, 1.0])
    x = np.column_stack([np.arange(5.0), np.full(5, 7.0), np.full(5, 1 / 3) + np.array([0, 1, 0, 1, 0]) * 1e-17])
    out = normalise_minmax(x)
    np.testing.assert_allclose(out[:, 0], [0, 0.25, 0.5, 0.75, 1])
    assert np.all(out[:, 1] == 0) and np.all(out[:, 2] == 0)
    assert np.all(np.isfinite(out))
    with pytest.raises(ConfigurationError):
        normalise_minmax([1.0, np.nan])


@settings(max_examples=30, derandomize=True, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=3, max_size=40),
    st.floats(1e-3, 1e3),
    st.floats(-1e3, 1e3),
)
def test_normalise_is_affine_invariant(values: list[float], scale: float, shift: float) -> None:
    x = np.array(values)
    out = normalise_minmax(x)
    assert out.min() >= 0 and out.max() <= 1
    if np.ptp(x) > 1e-6 * max(1.0, np.abs(x).max()):
        np.testing.assert_allclose(normalise_minmax(scale * x + shift), out, atol=1e-6)


def test_kinematic_features_normalised_is_dt_free() -> None:
    rng = np.random.default_rng(SEED)
    p = np.cumsum(rng.normal(size=(60, 3)), axis=0)
    a, b = kinematic_features(p, 0.01), kinematic_features(p, 0.5)
    np.testing.assert_allclose(a.raw[:, 0], 50 * b.raw[:, 0])
    np.testing.assert_allclose(a.normalised, b.normalised, atol=1e-12)
    assert a.normalised.min() >= 0 and a.normalised.max() <= 1


# --------------------------------------------------------------------------------------------- weights + fusion


@pytest.mark.parametrize(
    "bad, match",
    [
        ([0.5, 0.5, 0.0], "4 entries"),
        ([0.25] * 5, "4 entries"),
        ([0.5, 0.6, -0.1, 0.0], "non-negative"),
        ([0.3, 0.3, 0.3, 0.3], "sum to 1"),
        ([np.nan, 0.5, 0.25, 0.25], "finite"),
        ("heavy", "4 numbers"),
    ],
)
def test_validate_weights_rejects(bad: object, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        validate_weights(bad)


def test_validate_weights_returns_a_fresh_simplex_vector() -> None:
    w = np.array([0.1, 0.2, 0.3, 0.4 + 1e-8])
    out = validate_weights(w)
    assert out is not w and out.sum() == pytest.approx(1.0, abs=1e-15)
    assert w[3] == 0.4 + 1e-8  # not modified


def test_fuse_hand_worked() -> None:
    x = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.5, 1.0], [0.2, 0.4, 0.6, 0.8]])
    w = [0.4, 0.3, 0.2, 0.1]
    np.testing.assert_allclose(fuse(x, w), [0.4, 0.3 + 0.1 + 0.1, 0.08 + 0.12 + 0.12 + 0.08])
    with pytest.raises(ConfigurationError):
        fuse(x[:, :3], w)


# --------------------------------------------------------------------------------------------- saliency


def test_saliency_accepts_demo_prepared_and_array_consistently() -> None:
    demo = load_hammer(orientation="channel")[1]
    prepared = preprocess(demo, window=9)
    s_demo = saliency(demo, window=9)
    s_prep = saliency(prepared)
    s_arr = saliency(prepared.positions, dt=prepared.dt)
    np.testing.assert_allclose(s_demo, s_prep)
    np.testing.assert_allclose(s_arr, s_prep)
    streams = kinematic_features(prepared.positions, prepared.dt)
    np.testing.assert_allclose(s_prep, streams.normalised.mean(axis=1))
    w = [0.7, 0.1, 0.1, 0.1]
    np.testing.assert_allclose(saliency(prepared, w), fuse(streams.normalised, w))
    assert s_prep.shape == (prepared.n_samples,) and s_prep.min() >= 0 and s_prep.max() <= 1


def test_saliency_option_errors() -> None:
    prepared = preprocess(load_hammer(orientation="channel")[0])
    with pytest.raises(ConfigurationError, match="dt"):
        saliency(prepared.positions)
    with pytest.raises(ConfigurationError, match="already pre-processed"):
        saliency(prepared, window=9)
    with pytest.raises(ConfigurationError, match="Demonstration"):
        saliency(prepared.positions, dt=0.1, window=9)
    with pytest.raises(ConfigurationError, match="dt"):
        saliency(prepared.positions, dt=-1.0)
    with pytest.raises(DemonstrationError, match="non-finite"):
        kinematic_features(np.array([[0.0], [np.nan], [1.0]]), 0.1)
    with pytest.raises(DemonstrationError, match="at least 3"):
        kinematic_features(np.zeros((2, 3)), 0.1)


def test_inputs_are_not_modified_and_outputs_are_read_only() -> None:
    rng = np.random.default_rng(SEED)
    p = np.cumsum(rng.normal(size=(50, 3)), axis=0)
    before = p.copy()
    streams = kinematic_features(p, 0.1)
    saliency(p, dt=0.1)
    np.testing.assert_array_equal(p, before)
    with pytest.raises(ValueError):
        streams.raw[0, 0] = 1.0
    with pytest.raises(ValueError):
        streams.normalised[0, 0] = 1.0


def test_static_demonstration_gives_zero_saliency() -> None:
    demo = Demonstration(np.ones((30, 3)), dt=0.1)
    s = saliency(demo)
    assert np.all(s == 0)
