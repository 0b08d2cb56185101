"""The diagonal restart of the full-covariance alignment (core.segmentation.alignment): never less likely than the
plain fit, the likelier of two fits reproduced by hand, and the dev case it was built for."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from benchmarks.domains.phased import phased_suite
from benchmarks.segmentation_report import pooled_f1
from core.demos import prepare
from core.hsmm import HSMM
from core.metrics import boundary_tolerance
from core.segmentation import build_inputs, segment
from core.segmentation.alignment import hsmm_defaults


@pytest.fixture(scope="module")
def gripper_suite():  # type: ignore[no-untyped-def]
    # dev seed 1 of the gripper family: the gripper closes during the first pause (a channel-only boundary)
    suite = phased_suite("gripper-toggle", 1)
    return suite, build_inputs(prepare(list(suite.demos)))


def test_the_restart_keeps_the_likelier_fit_and_finds_the_gripper_boundary(gripper_suite) -> None:  # type: ignore[no-untyped-def]
    suite, inputs = gripper_suite
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        plain = segment(inputs, n_phases=suite.n_phases, diagonal_restart=False)
        both = segment(inputs, n_phases=suite.n_phases)
    assert both.alignment.log_likelihood >= plain.alignment.log_likelihood
    # by hand: a diagonal fit from the same start, its Viterbi boundaries, a full fit from them
    observations = inputs.observations(plain.weights)
    model = plain.model
    options = dict(hsmm_defaults(inputs, suite.n_phases, {"random_state": 0}), n_init=1,
                   decimation=model.decimation_, max_duration=model.max_duration_ * model.decimation_)
    diagonal = HSMM(suite.n_phases, **dict(options, covariance="diag")).fit(
        observations, init_boundaries=plain.alignment.init_boundaries)
    alternative = HSMM(suite.n_phases, **options).fit(
        observations, init_boundaries=[diagonal.decode(X).boundaries for X in observations])
    expected = max(alternative.log_likelihood_, plain.alignment.log_likelihood)
    assert both.alignment.log_likelihood == pytest.approx(expected, rel=1e-12)
    # the case it was built for: the plain fit misses the gripper boundary, the restart finds it
    tol = boundary_tolerance(suite.dt)
    assert pooled_f1(plain.boundaries, suite.boundaries, tol) < 0.7
    assert pooled_f1(both.boundaries, suite.boundaries, tol) > 0.95
    np.testing.assert_array_equal(both.alignment.init_boundaries[0], plain.alignment.init_boundaries[0])
