"""Phases that recur: the ergodic HSMM started from labels (``HSMM.fit(init_labels=)``), the run helpers, and
:func:`core.segmentation.recurrent.segment_recurrent` on data sampled from a known recurrent model."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import ConfigurationError
from core.hsmm import HSMM
from core.segmentation.recurrent import absorb_short_runs, initial_labels, segment_recurrent

SEED = 11


def _recurrent_truth(
    seed: int, n_demos: int = 3, length: int = 1500
) -> tuple[HSMM, list[np.ndarray], list[np.ndarray]]:
    """A 3-kind cycle 0 → 1 → 2 → 0 (with a 0 ↔ 1 shortcut), Gamma durations, sampled ``n_demos`` times."""
    rng = np.random.default_rng(seed)
    truth = HSMM(3, topology="ergodic", duration="gamma", max_duration=120, decimation=1, n_init=1, max_iter=0)
    labels = [np.tile(np.repeat(np.arange(3), 30), 10)]
    centres = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    truth.fit([centres[labels[0]] + rng.normal(size=(900, 2))], init_labels=labels)  # then the chain is set
    truth.transmat_ = np.array([[0.0, 0.8, 0.2], [0.3, 0.0, 0.7], [1.0, 0.0, 0.0]])
    truth.startprob_ = np.array([1.0, 0.0, 0.0])
    truth._refresh_caches()
    obs, paths = [], []
    for m in range(n_demos):
        X, z = truth.sample(length, random_state=seed + m)
        obs.append(X)
        paths.append(z)
    return truth, obs, paths


def test_labelled_start_em_never_decreases_and_recovers_the_transitions() -> None:
    truth, obs, paths = _recurrent_truth(SEED)
    rng = np.random.default_rng(SEED)
    noisy = []
    for z in paths:  # start from the true labels with 10 % of the run boundaries moved by up to 8 samples
        z = z.copy()
        edges = np.flatnonzero(np.diff(z)) + 1
        for e in edges[rng.random(edges.size) < 0.1]:
            z[e : e + int(rng.integers(1, 8))] = z[e - 1]
        noisy.append(z)
    model = HSMM(3, topology="ergodic", duration="gamma", max_duration=120, decimation=1, n_init=1, tol=0.0,
                 max_iter=10, random_state=SEED).fit(obs, init_labels=noisy)
    history = np.array(model.log_likelihood_history_)
    assert np.all(np.diff(history) >= -1e-7 * np.abs(history[1:]))
    counts = np.zeros((3, 3))  # the transitions the sampled paths actually made
    for z in paths:
        seg = z[np.r_[0, np.flatnonzero(np.diff(z)) + 1]]
        np.add.at(counts, (seg[:-1], seg[1:]), 1.0)
    np.testing.assert_allclose(model.transmat_, counts / counts.sum(axis=1, keepdims=True), atol=0.08)
    np.testing.assert_allclose(model.transmat_, truth.transmat_, atol=0.08)
    agree = np.mean(np.concatenate([model.decode(X).states == z for X, z in zip(obs, paths)]))
    assert agree > 0.97, agree


def test_labelled_start_estimates_start_and_transitions_from_run_counts() -> None:
    """Hand-worked: runs 0,1,0,2 and 1,2 → transition counts + ½ off the diagonal, start counts + ½."""
    X = [np.arange(40, dtype=float)[:, None], np.arange(20, dtype=float)[:, None]]
    z = [np.repeat([0, 1, 0, 2], 10), np.repeat([1, 2], 10)]
    model = HSMM(3, topology="ergodic", max_duration=30, decimation=1, n_init=1, max_iter=0).fit(X, init_labels=z)
    counts = np.array([[0.0, 1.5, 1.5], [1.5, 0.0, 1.5], [0.5, 0.5, 0.0]])
    np.testing.assert_allclose(model.transmat_, counts / counts.sum(axis=1, keepdims=True))
    np.testing.assert_allclose(model.startprob_, np.array([1.5, 1.5, 0.5]) / 3.5)
    # phase 1: samples 10..19 of the first and 0..9 of the second; phase 2: 30..39 and 10..19
    np.testing.assert_allclose(model.means_[:, 0], [np.mean(np.r_[0:10, 20:30]), 9.5, 24.5])


def test_sanitise_runs_drops_empty_runs_and_merges_equal_neighbours() -> None:
    model = HSMM(3, topology="ergodic")
    b, z = model._sanitise_runs(np.array([3.2, 3.4, 7.0]), np.array([0, 1, 0, 2]), 10)
    # the run of phase 1 became empty (3 → 3), so the two runs of phase 0 merge
    assert b.tolist() == [7] and z.tolist() == [0, 2]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(topology="left-to-right"), "needs topology='ergodic'"),
        (dict(labels=[np.zeros(5, dtype=int)]), "5 labels for 20 samples"),
        (dict(labels=[np.full(20, 3)]), "integers in 0..2"),
        (dict(labels=[np.zeros(20, dtype=int)]), "never use phase"),
        (dict(boundaries=True), "not both"),
    ],
)
def test_labelled_start_errors_name_the_problem(kwargs: dict, message: str) -> None:
    X = [np.random.default_rng(0).normal(size=(20, 2))]
    labels = kwargs.get("labels", [np.repeat([0, 1, 2, 0], 5)])
    model = HSMM(3, topology=kwargs.get("topology", "ergodic"), max_duration=10, decimation=1, n_init=1)
    with pytest.raises(ConfigurationError, match=message):
        model.fit(X, init_boundaries=[np.array([5, 10])] if kwargs.get("boundaries") else None, init_labels=labels)


def test_absorb_short_runs_hand_worked() -> None:
    z = np.array([0, 0, 0, 0, 1, 0, 0, 2, 2, 2, 2, 2, 1, 1])
    # runs 0×4, 1×1, 0×2, 2×5, 1×2: the single 1 joins its longer neighbour (the 0s, both sides 0 → merged),
    # then the 2-sample 1s at the end join the 2s
    assert absorb_short_runs(z, 2).tolist() == [0] * 7 + [2] * 5 + [1] * 2
    assert absorb_short_runs(z, 3).tolist() == [0] * 7 + [2] * 7
    assert absorb_short_runs(np.zeros(3, dtype=int), 10).tolist() == [0, 0, 0]


def test_initial_labels_use_every_kind_and_respect_the_shortest_run() -> None:
    _, obs, _ = _recurrent_truth(SEED + 1, n_demos=2, length=600)
    init = initial_labels(obs, 3, 6, random_state=0)
    assert set(np.concatenate(init).tolist()) == {0, 1, 2}
    for z in init:
        runs = np.diff(np.r_[0, np.flatnonzero(np.diff(z)) + 1, z.size])
        assert runs.min() >= 6


def test_segment_recurrent_recovers_a_wiping_like_task() -> None:
    """Three strokes back and forth per second-and-a-half, with a pause: the segments and their kinds."""
    from benchmarks.domains.recurrent import recurrent_suite
    from benchmarks.evaluation import pooled_f1
    from core.metrics import boundary_tolerance

    suite = recurrent_suite("back-forth", 1)
    seg = segment_recurrent(list(suite.demos), suite.n_kinds)
    assert pooled_f1(seg.boundaries, suite.boundaries, boundary_tolerance(suite.dt)) > 0.95
    for b, lab in zip(seg.boundaries, seg.segment_labels):
        assert lab.size == b.size + 1 and np.all(lab[1:] != lab[:-1])
    # one labelling for all demonstrations: each decoded kind maps onto one true kind, one-to-one
    decoded, true = np.concatenate(seg.labels), np.concatenate(suite.labels)
    assert decoded.size == true.size
    joint = np.zeros((suite.n_kinds, suite.n_kinds))
    np.add.at(joint, (decoded, true), 1.0)
    mapping = joint.argmax(axis=1)
    assert len(set(mapping.tolist())) == suite.n_kinds
    assert np.mean(mapping[decoded] == true) > 0.9


def test_segment_recurrent_rejects_bad_arguments() -> None:
    from benchmarks.domains.recurrent import recurrent_suite

    demos = list(recurrent_suite("back-forth", 1).demos)[:1]
    with pytest.raises(ConfigurationError, match="n_kinds"):
        segment_recurrent(demos, 1)
    with pytest.raises(ConfigurationError, match="ergodic"):
        segment_recurrent(demos, 2, topology="left-to-right")


def test_plot_recurrent_writes_a_figure(tmp_path) -> None:
    from core.plotting import plot_recurrent

    t = np.arange(200) * 0.01
    z = (np.arange(200) // 50) % 2
    out = plot_recurrent(tmp_path / "rec.png", [t, t], [np.abs(np.sin(t)), np.abs(np.cos(t))], [z, 1 - z],
                         reference=[np.array([50, 100]), np.array([150])])
    assert out.exists() and out.stat().st_size > 10_000
