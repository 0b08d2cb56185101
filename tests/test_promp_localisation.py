"""Covariance localisation of the stitched ProMP: few demonstrations, no spurious long-range coupling."""

from __future__ import annotations

import numpy as np

from core.primitives.stitching import StitchedProMP

SEED = 11


def _demos(m: int, seed: int = SEED) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """m 1-D two-phase demos whose start and goal offsets are independent draws (any sample correlation is noise)."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, 200)
    demos, bounds = [], []
    for _ in range(m):
        a, b = rng.normal(0.0, 0.3), rng.normal(0.0, 0.02)
        shape = np.sin(np.pi * s) * 0.5
        y = (1 - s) * a + s * (1.0 + b) + shape
        demos.append(y[:, None])
        bounds.append(np.array([100]))
    return demos, bounds


def _fit(localisation: float | None) -> StitchedProMP:
    demos, bounds = _demos(6)
    return StitchedProMP(n_basis=8, localisation=localisation).fit(demos, bounds, np.array([1.0, 1.0]))


def test_goal_conditioning_leaves_the_start_alone() -> None:
    from core.primitives.stitching import Constraint

    phase = np.array([0, 1])
    s = np.array([0.0, 1.0])
    shifts = {}
    for loc in (None, 0.25):
        model = _fit(loc)
        base = model.generate(phase, s)
        goal = base.mean[1] + 0.1  # a goal 5σ away from the demonstrated goals
        cond = model.generate(phase, s, constraints=[Constraint(1, 1.0, goal, 0, 0.0)])
        np.testing.assert_allclose(cond.mean[1], goal, atol=1e-6)
        shifts[loc] = abs(float(cond.mean[0, 0] - base.mean[0, 0]))
    # Without localisation the 6-sample correlation between start and goal drags the start along; with it the
    # start moves by far less than the goal shift.
    assert shifts[0.25] < 0.02
    assert shifts[None] > 2 * shifts[0.25]


def test_start_and_goal_conditioning_keeps_a_band_in_between() -> None:
    from core.primitives.stitching import Constraint

    phase = np.array([0, 0, 1])
    s = np.array([0.0, 1.0, 1.0])
    model = _fit(0.25)
    base = model.generate(phase, s)
    cons = [Constraint(0, 0.0, base.mean[0], 0, 0.0), Constraint(1, 1.0, base.mean[2], 0, 0.0)]
    cond = model.generate(phase, s, constraints=cons)
    mid_before = float(np.sqrt(base.covariance[1, 0, 0]))
    mid_after = float(np.sqrt(cond.covariance[1, 0, 0]))
    assert mid_after > 0.3 * mid_before


def test_localised_covariance_is_psd_and_keeps_c1() -> None:
    model = _fit(0.25)
    eig = np.linalg.eigvalsh(model.cov_)
    assert eig.min() > -1e-10 * eig.max()
    rows = model._continuity_rows()
    assert rows is not None
    # Every direction of the covariance satisfies the boundary constraints: A Σ = 0, A μ = 0.
    np.testing.assert_allclose(rows @ model.cov_, 0.0, atol=1e-9 * float(np.abs(model.cov_).max()))
    np.testing.assert_allclose(rows @ model.mean_, 0.0, atol=1e-9)
