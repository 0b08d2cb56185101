"""Which stretches of a reference must be re-planned around obstacles (planning.ompl_planner.blocked_windows)."""

from __future__ import annotations

import numpy as np

from planning.ompl_planner import blocked_windows
from planning.reference import Sphere


def _line(n: int = 101) -> np.ndarray:
    x = np.linspace(-1.0, 1.0, n)
    return np.column_stack([x, np.zeros(n)])


def test_ends_clear_by_the_blocked_margin_even_when_the_envelope_is_wide_elsewhere() -> None:
    mean = _line()
    ob = Sphere(center=(0.0, 0.0), radius=0.1)
    # A tight envelope near the obstacle and a wide one at the start (wide, but the start is still clear of it):
    # the window closes near the obstacle instead of running to the start.
    margins = np.where(mean[:, 0] < -0.8, 0.6, 0.05)[None, :]
    windows = blocked_windows(mean, [ob], margins, pad=1)
    assert len(windows) == 1
    a, b = windows[0]
    assert 0 < a < b < len(mean) - 1
    dist = ob.signed_distance(mean)
    blocked = dist <= margins[0]
    m = margins[0][blocked].max()
    assert dist[a] > m and dist[b] > m
    # every blocked sample is inside the window
    assert np.all((np.nonzero(blocked)[0] >= a) & (np.nonzero(blocked)[0] <= b))


def test_merged_windows_clear_the_larger_margin() -> None:
    mean = _line(201)
    obstacles = [Sphere(center=(-0.2, 0.0), radius=0.05), Sphere(center=(0.2, 0.0), radius=0.05)]
    # The right obstacle needs a big clearance, the left one a small one.  The right window widens past the left
    # one, the two merge, and the merged window's ends must then clear the big margin for both obstacles (before
    # the fix the merged window kept the left window's start, clear by the small margin only).
    x = mean[:, 0]
    margins = np.vstack([np.full(x.size, 0.1), np.full(x.size, 0.1)])
    margins[:, (x > 0.1) & (x < 0.3)] = 0.3
    windows = blocked_windows(mean, obstacles, margins, pad=1)
    assert len(windows) == 1
    a, b = windows[0]
    dist = np.array([o.signed_distance(mean) for o in obstacles])
    m = np.where(dist <= margins, margins, -np.inf).max(axis=1)
    assert np.all(dist[:, a] > m.max()) and np.all(dist[:, b] > m.max())


def test_nothing_blocked() -> None:
    mean = _line()
    assert blocked_windows(mean, [Sphere(center=(0.0, 5.0), radius=0.1)], np.full((1, len(mean)), 0.1)) == []
