"""Demonstrations: validation errors, loaders, resampling, gap filling, smoothing, differentiation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.datasets import load_hammer, load_letters
from core.demos import (
    Demonstration,
    demonstrations_from_dict,
    load_demonstrations,
    prepare,
    preprocess,
)
from core.errors import CadenceError, ConfigurationError, DemonstrationError


def _line(n: int = 50, d: int = 3) -> np.ndarray:
    t = np.arange(n)[:, None] * 0.1
    return np.hstack([t * (k + 1) for k in range(d)])


# ------------------------------------------------------------------------------------------- validation


def test_errors_are_value_errors() -> None:
    assert issubclass(DemonstrationError, CadenceError)
    assert issubclass(CadenceError, ValueError)


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan"), float("inf")])
def test_non_positive_dt_rejected(dt: float) -> None:
    with pytest.raises(DemonstrationError, match="dt must be a positive"):
        Demonstration(_line(), dt=dt)


def test_needs_dt_or_timestamps_not_both() -> None:
    with pytest.raises(DemonstrationError, match="either a fixed sample period"):
        Demonstration(_line())
    with pytest.raises(DemonstrationError, match="not both"):
        Demonstration(_line(5), dt=0.1, timestamps=np.arange(5.0))


def test_timestamps_strictly_increasing() -> None:
    ts = np.arange(10) * 0.1
    ts[5] = ts[4]
    with pytest.raises(DemonstrationError, match=r"strictly increasing; t\[5\]"):
        Demonstration(_line(10), timestamps=ts)
    with pytest.raises(DemonstrationError, match="one timestamp per sample"):
        Demonstration(_line(10), timestamps=np.arange(9.0))


def test_infinite_values_rejected_with_hint() -> None:
    pos = _line(20)
    pos[7, 1] = np.inf
    with pytest.raises(DemonstrationError, match="infinite value at sample 7"):
        Demonstration(pos, dt=0.1)


def test_long_gap_rejected_short_gap_filled_and_reported() -> None:
    pos = _line(60)
    short = pos.copy()
    short[10:13] = np.nan
    prepared = preprocess(Demonstration(short, dt=0.1), max_gap=5)
    assert prepared.n_filled == 3
    # Linear interpolation of a linear signal is exact (before smoothing).
    np.testing.assert_allclose(prepared.raw, pos, atol=1e-12)
    long = pos.copy()
    long[10:20] = np.nan
    with pytest.raises(DemonstrationError, match="gap of 10 samples starting at sample 10"):
        preprocess(Demonstration(long, dt=0.1), max_gap=5)


def test_missing_timestamps_are_a_gap() -> None:
    t = np.arange(40) * 0.1
    keep = np.ones(40, bool)
    keep[20:23] = False  # three samples dropped from the recording
    pos = np.column_stack([np.sin(t), np.cos(t)])
    prepared = preprocess(Demonstration(pos[keep], timestamps=t[keep]), max_gap=5)
    assert prepared.n_samples == 40
    assert prepared.n_filled == 3
    with pytest.raises(DemonstrationError, match="gap of 3 samples"):
        preprocess(Demonstration(pos[keep], timestamps=t[keep]), max_gap=2)


def test_shorter_than_window() -> None:
    with pytest.raises(DemonstrationError, match="shorter than the smoothing window W=7"):
        preprocess(Demonstration(_line(5), dt=0.1), window=7)


@pytest.mark.parametrize("window", [4, 1, 8])
def test_bad_window(window: int) -> None:
    with pytest.raises(ConfigurationError, match="window"):
        preprocess(Demonstration(_line(), dt=0.1), window=window)


def test_mismatched_dimensions_and_too_few_demos() -> None:
    a = Demonstration(_line(30, 3), dt=0.1)
    b = Demonstration(_line(30, 2), dt=0.1)
    with pytest.raises(DemonstrationError, match="same position dimension"):
        prepare([a, b])
    with pytest.raises(DemonstrationError, match="at least 2 are needed"):
        prepare([a], min_demos=2)


def test_channel_length_mismatch() -> None:
    with pytest.raises(DemonstrationError, match="channel 'force' has 9 samples"):
        Demonstration(_line(10), dt=0.1, channels={"force": np.zeros((9, 3))})


def test_inputs_not_mutated() -> None:
    pos = _line(30)
    pos[4] = np.nan
    before = pos.copy()
    demo = Demonstration(pos, dt=0.1)
    preprocess(demo)
    np.testing.assert_array_equal(pos, before)
    np.testing.assert_array_equal(demo.positions, before)


# ------------------------------------------------------------------------------------------- numerics


def test_resampling_to_uniform_grid_is_exact_for_linear_motion() -> None:
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.08, 0.12, 60))
    t -= t[0]
    pos = np.column_stack([2.0 * t + 1.0, -t])
    prepared = preprocess(Demonstration(pos, timestamps=t), dt=0.1)
    np.testing.assert_allclose(np.diff(prepared.t), 0.1, atol=1e-12)
    np.testing.assert_allclose(prepared.raw[:, 0], 2.0 * prepared.t + 1.0, atol=1e-9)
    # Savitzky–Golay with polyorder ≥ 1 reproduces a line; central differences give the slope exactly.
    np.testing.assert_allclose(prepared.positions, prepared.raw, atol=1e-9)
    np.testing.assert_allclose(prepared.velocity, np.tile([2.0, -1.0], (prepared.n_samples, 1)), atol=1e-7)
    np.testing.assert_allclose(prepared.acceleration, 0.0, atol=1e-5)


def test_smoothing_reduces_noise_and_derivatives_match_closed_form() -> None:
    rng = np.random.default_rng(1)
    dt = 0.01
    t = np.arange(400) * dt
    clean = np.column_stack([np.sin(2 * t), np.cos(3 * t)])
    noisy = clean + rng.normal(0, 0.0005, clean.shape)
    prepared = preprocess(Demonstration(noisy, dt=dt), window=9, polyorder=3)
    err_raw = np.sqrt(np.mean((noisy - clean) ** 2))
    err_smooth = np.sqrt(np.mean((prepared.positions - clean) ** 2))
    assert err_smooth < 0.6 * err_raw
    inner = slice(10, -10)
    true_vel = np.column_stack([2 * np.cos(2 * t), -3 * np.sin(3 * t)])
    np.testing.assert_allclose(prepared.velocity[inner], true_vel[inner], atol=0.08)


def test_prepare_uses_common_period() -> None:
    a = Demonstration(_line(40), dt=0.1)
    b = Demonstration(_line(80), dt=0.05)
    prepared = prepare([a, b], dt=0.1)
    assert all(p.dt == 0.1 for p in prepared)
    assert prepared[1].n_samples == 40


# ------------------------------------------------------------------------------------------- loading


def test_json_round_trip_with_gap(tmp_path) -> None:
    pos = _line(20, 2)
    pos[3] = np.nan
    demo = Demonstration(pos, dt=0.05, channels={"force": np.ones((20, 1))})
    payload = {"dt": 0.05, "demonstrations": [demo.to_dict(), Demonstration(_line(25, 2), dt=0.05).to_dict()]}
    path = tmp_path / "demos.json"
    path.write_text(json.dumps(payload))
    loaded = load_demonstrations(path)
    assert len(loaded) == 2
    np.testing.assert_array_equal(np.isnan(loaded[0].positions), np.isnan(pos))
    assert loaded[0].channels["force"].shape == (20, 1)


def test_json_rejects_bare_nan(tmp_path) -> None:
    path = tmp_path / "bad.json"
    path.write_text('{"dt": 0.1, "demonstrations": [{"positions": [[0, NaN], [1, 2]]}]}')
    with pytest.raises(DemonstrationError, match="not valid JSON"):
        load_demonstrations(path)


def test_dict_payload_errors() -> None:
    with pytest.raises(DemonstrationError, match='"demonstrations"'):
        demonstrations_from_dict({"dt": 0.1})
    with pytest.raises(DemonstrationError, match=r"demonstrations\[0\] must be an object"):
        demonstrations_from_dict({"dt": 0.1, "demonstrations": [[1, 2]]})


def test_npz_with_dt_and_with_timestamps(tmp_path) -> None:
    p1 = tmp_path / "a.npz"
    np.savez(p1, demo0=_line(30), demo1=_line(35), dt=np.array(0.02))
    assert [d.n_samples for d in load_demonstrations(p1)] == [30, 35]
    p2 = tmp_path / "b.npz"
    np.savez(p2, demo0=_line(30), t0=np.arange(30) * 0.1)
    assert load_demonstrations(p2)[0].timestamps is not None
    p3 = tmp_path / "c.npz"
    np.savez(p3, demo0=_line(30))
    with pytest.raises(DemonstrationError, match="needs a 'dt'"):
        load_demonstrations(p3)


def test_csv_folder(tmp_path) -> None:
    for i in range(2):
        lines = ["t,x,y,force.x,force.y"] + [f"{k * 0.1},{k},{2 * k},{0.5},{-0.5}" for k in range(20 + i)]
        (tmp_path / f"demo{i}.csv").write_text("\n".join(lines))
    demos = load_demonstrations(tmp_path)
    assert [d.n_samples for d in demos] == [20, 21]
    assert demos[0].n_dims == 2
    assert demos[0].channels["force"].shape == (20, 2)


def test_unknown_format(tmp_path) -> None:
    path = tmp_path / "x.txt"
    path.write_text("hello")
    with pytest.raises(DemonstrationError, match="unknown format"):
        load_demonstrations(path)


def test_bundled_datasets_load_and_prepare() -> None:
    hammer = prepare(load_hammer(orientation="channel"), min_demos=2)
    assert len(hammer) == 6
    assert all(p.n_dims == 3 and p.channels["orientation"].shape[1] == 4 for p in hammer)
    assert all(abs(p.dt - 0.1) < 1e-3 for p in hammer)
    letters = prepare(load_letters("S"), min_demos=2)
    assert len(letters) >= 10 and letters[0].positions.shape == (200, 2)
