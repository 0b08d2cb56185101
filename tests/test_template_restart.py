"""The template restarts of :func:`core.segmentation.align` (:func:`core.segmentation.alignment.template_fit`)."""

from __future__ import annotations

import numpy as np
from _synthetic import four_state_observations

from core.hsmm import HSMM
from core.segmentation.alignment import MAX_TEMPLATES, template_fit

SEED = 7


def _demos(n_demos: int = 6) -> tuple[list[np.ndarray], list[np.ndarray]]:
    return four_state_observations(SEED, n_demos)


def test_needs_three_demonstrations() -> None:
    obs, truth = _demos(2)
    assert template_fit(obs, truth, 4, dict(n_init=1, decimation=1)) is None


def test_one_demonstration_that_starts_right_is_enough() -> None:
    """Every demonstration but the third starts with its phases in the wrong places (the second boundary in the
    middle of the last phase); the third starts at its true boundaries, the farthest from the median fractions, so
    it is one of the templates.  The fit aligns every demonstration to within a few samples of its truth."""
    obs, truth = _demos(6)
    assert len(obs) > MAX_TEMPLATES  # not every demonstration is a template; the farthest from the median is
    init = []
    for m, (X, b) in enumerate(zip(obs, truth)):
        if m == 2:
            init.append(np.asarray(b, dtype=np.int64))
        else:
            T = X.shape[0]
            init.append(np.array([b[0], (b[2] + T) // 2 - 5, (b[2] + T) // 2 + 5], dtype=np.int64))
    options = dict(n_init=1, decimation=1, min_duration=5)
    fit = template_fit(obs, init, 4, options)
    assert fit is not None
    for X, b in zip(obs, truth):
        assert np.max(np.abs(fit.decode(X).boundaries - np.asarray(b))) <= 4
    from_truth = HSMM(4, **options).fit(obs, init_boundaries=[np.asarray(b, dtype=np.int64) for b in truth])
    assert fit.log_likelihood_ >= from_truth.log_likelihood_ - 1e-3 * abs(from_truth.log_likelihood_)


def test_deterministic() -> None:
    obs, truth = _demos(5)
    init = [np.asarray(b, dtype=np.int64) + 3 for b in truth]
    options = dict(n_init=1, decimation=1, min_duration=5)
    a, b = template_fit(obs, init, 4, options), template_fit(obs, init, 4, options)
    assert a is not None and b is not None
    assert a.log_likelihood_ == b.log_likelihood_
    assert all(np.array_equal(a.decode(X).boundaries, b.decode(X).boundaries) for X in obs)


def test_align_realigns_a_dev_suite_the_change_points_and_their_consensus_get_wrong() -> None:
    """Dev suite channel-press #12: from the change points, and from their consensus, EM spends a state on
    splitting a move's arrival and leaves a long phase whole in every demonstration (F1 0.79); one
    demonstration's template leads to a likelier fit that finds the phases."""
    from benchmarks.domains.phased import phased_suite
    from benchmarks.evaluation import pooled_f1
    from core.boundaries import boundary_instants
    from core.metrics import boundary_tolerance
    from core.segmentation import align, build_inputs

    suite = phased_suite("channel-press", 12)
    inputs = build_inputs(list(suite.demos))
    on = align(inputs, None, suite.n_phases)
    off = align(inputs, None, suite.n_phases, consensus_restart=False)
    assert on.log_likelihood > off.log_likelihood
    tol = boundary_tolerance(suite.dt)

    def f1(alignment) -> float:  # at the documented instants, as segment() returns them
        return pooled_f1([boundary_instants(d.positions, b)[0] for d, b in zip(inputs.demos, alignment.boundaries)],
                         suite.boundaries, tol)

    assert f1(off) < 0.8
    assert f1(on) > 0.95
