"""The consensus restart of :func:`core.segmentation.align` (:func:`core.segmentation.alignment.consensus_fit`)."""

from __future__ import annotations

import numpy as np
from _synthetic import four_state_observations

from core.segmentation.alignment import consensus_fit

SEED = 5


def _demos(n_demos: int = 8) -> tuple[list[np.ndarray], list[np.ndarray]]:
    return four_state_observations(SEED, n_demos)


def test_needs_three_demonstrations() -> None:
    obs, truth = _demos(2)
    assert consensus_fit(obs, truth, 4, dict(n_init=1, decimation=1)) is None


def test_align_keeps_the_likelier_fit_and_it_realigns_a_dev_suite() -> None:
    """Dev suite gripper-toggle #1: from the change-point starts EM ends with the first move merged into the rest
    before it in several demonstrations; the consensus restart is likelier and finds the phases."""
    from benchmarks.domains.phased import phased_suite
    from benchmarks.evaluation import pooled_f1
    from core.boundaries import boundary_instants
    from core.metrics import boundary_tolerance
    from core.segmentation import align, build_inputs

    suite = phased_suite("gripper-toggle", 1)
    inputs = build_inputs(list(suite.demos))
    on = align(inputs, None, suite.n_phases)
    off = align(inputs, None, suite.n_phases, consensus_restart=False)
    assert on.log_likelihood > off.log_likelihood
    tol = boundary_tolerance(suite.dt)

    def f1(alignment) -> float:  # at the documented instants, as segment() returns them
        return pooled_f1([boundary_instants(d.positions, b)[0] for d, b in zip(inputs.demos, alignment.boundaries)],
                         suite.boundaries, tol)

    assert f1(off) < 0.7
    assert f1(on) > 0.95


def test_no_restart_without_em() -> None:
    """``max_iter=0`` (the weight calibration's objective) only initialises: the restart is skipped."""
    from benchmarks.domains.phased import phased_suite
    from core.segmentation import align, build_inputs

    suite = phased_suite("gripper-toggle", 1)
    inputs = build_inputs(list(suite.demos))
    a = align(inputs, None, suite.n_phases, max_iter=0, n_init=1)
    b = align(inputs, None, suite.n_phases, max_iter=0, n_init=1, consensus_restart=False)
    assert all(np.array_equal(x, y) for x, y in zip(a.boundaries, b.boundaries))


def test_no_consensus_when_the_half_cannot_explain_a_demonstration() -> None:
    """One demonstration 20 times longer than the others: the half's model (short phases) cannot decode it, so
    there is no restart (None), and nothing raises."""
    rng = np.random.default_rng(SEED)
    means = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])

    def demo(length: int) -> np.ndarray:
        return np.repeat(means, length, axis=0) + rng.normal(0.0, 0.3, size=(4 * length, 2))

    obs = [demo(25), demo(26), demo(24), demo(500)]
    init = [np.array([1, 2, 3]) * X.shape[0] // 4 for X in obs]
    assert consensus_fit(obs, init, 4, dict(n_init=1, decimation=1, min_duration=5)) is None
