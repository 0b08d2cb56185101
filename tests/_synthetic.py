"""Synthetic demonstrations shared by the primitive tests (not a test module)."""

from __future__ import annotations

import numpy as np

from core.alignment import semantic_time
from core.hsmm.reference import sample_left_to_right


def phased_demos(rng: np.random.Generator, m: int, dt: float = 0.01) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """m 2-D demos on 3 phases with random durations, amplitude and offset; returns positions and boundaries."""
    pos, bnd = [], []
    for _ in range(m):
        durs = np.array([0.6, 0.9, 0.5]) * rng.uniform(0.8, 1.2, 3)
        t = np.arange(0, durs.sum(), dt)
        b = np.searchsorted(t, np.cumsum(durs)[:-1])
        ph, s = semantic_time(t.size, b)
        u = ph + s
        y = np.stack([np.sin(1.3 * u) * rng.normal(1, 0.1), 0.5 * np.cos(u)], 1) + rng.normal(0, 0.05, 2)
        pos.append(y + rng.normal(0, 0.002, y.shape))
        bnd.append(b)
    return pos, bnd


def four_state_observations(seed: int, n_demos: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """n_demos 2-D observation sequences of a 4-state left-to-right HSMM (the corners of a 3 × 3 square, std 0.7,
    Gamma durations of mean 40, 25, 45, 30 samples) and their true boundaries: the alignment restarts' test data."""
    rng = np.random.default_rng(seed)
    means = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])
    stds = np.full((4, 2), 0.7)
    shape = np.full(4, 20.0)
    scale = np.array([40.0, 25.0, 45.0, 30.0]) / shape
    return sample_left_to_right(means, stds, shape, scale, n_demos, rng)
