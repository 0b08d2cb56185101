"""benchmarks.profile_import (issue 14's import-speed must-show: a 10-minute 100 Hz ROS 2 MCAP bag with pose and
wrench loads in ≤ 2 s): the bag it writes, at a few seconds' length, reads back as exactly what was written — the
figure it prints is for loading the real thing, not an empty or partial read.  No timing is asserted here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks.profile_import import SEED, main, write_bag
from core.demos import load_demonstrations


def test_the_benchmark_bag_reads_back_exactly(tmp_path: Path) -> None:
    minutes, rate = 0.05, 100.0  # 3 s: 300 poses and 300 wrenches
    n_msgs = write_bag(tmp_path / "bag", minutes, rate)
    assert n_msgs == 600
    (demo,) = load_demonstrations(tmp_path / "bag", channels={"wrench": "/wrench"})
    # the same draws write_bag made (its seeded generator, in its order)
    rng = np.random.default_rng(SEED)
    pos = np.cumsum(rng.normal(scale=1e-3, size=(300, 3)), axis=0)
    ang = np.cumsum(rng.normal(scale=1e-3, size=300))
    force = rng.normal(size=(300, 6))
    np.testing.assert_array_equal(demo.positions, pos)
    np.testing.assert_array_equal(demo.channels["wrench"], force)  # same stamps: no interpolation error
    assert demo.orientations is not None
    expected = np.stack([np.zeros(300), np.zeros(300), np.sin(ang / 2), np.cos(ang / 2)], axis=1)
    np.testing.assert_allclose(demo.orientations, expected, rtol=0, atol=1e-15)
    assert demo.timestamps is not None
    np.testing.assert_allclose(demo.timestamps, np.arange(300) * 0.01, rtol=0, atol=1e-12)


def test_the_benchmark_prints_its_figure_and_the_goal(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--minutes", "0.02", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "loaded: 120 samples, positions (120, 3), orientations (120, 4), wrench (120, 6)" in out
    assert "load_demonstrations: median" in out and "goal ≤ 2 s:" in out
