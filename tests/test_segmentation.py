"""Demonstrations → phases: inputs cached once, w-dependent alignment, keyframe initialisation, segment()."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from core.datasets import load_hammer
from core.demos import Demonstration
from core.errors import ConfigurationError
from core.hsmm.reference import sample_left_to_right
from core.metrics import boundary_scores, boundary_tolerance
from core.segmentation import (
    EQUAL_WEIGHTS,
    Segmentation,
    align,
    build_inputs,
    keyframe_boundaries,
    segment,
)

SEED = 5
DT = 0.01


def _known_hsmm_demos(n_demos: int = 6, seed: int = SEED):
    """Positions sampled from a known 4-phase left-to-right HSMM (Gamma dwell, Gaussian emissions)."""
    rng = np.random.default_rng(seed)
    means = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 1.0]])
    obs, bnd = sample_left_to_right(
        means, np.full((4, 3), 0.03), np.full(4, 20.0), np.array([3.0, 4.0, 2.5, 3.5]), n_demos, rng
    )
    return [Demonstration(X, dt=DT, name=f"hsmm[{i}]") for i, X in enumerate(obs)], bnd


def test_keyframe_boundaries_pick_the_keyframes_nearest_the_equal_split() -> None:
    # T = 100, N = 4: targets 25, 50, 75
    kf = np.array([5, 22, 30, 48, 70, 74, 95])
    np.testing.assert_array_equal(keyframe_boundaries(kf, 100, 4), [22, 48, 74])
    # the assignment is monotone: two targets never share a keyframe
    np.testing.assert_array_equal(keyframe_boundaries(np.array([49, 51]), 100, 3), [49, 51])
    # too few keyframes: the missing boundaries are the equal-split points farthest from every keyframe
    np.testing.assert_array_equal(keyframe_boundaries(np.array([52]), 100, 4), [25, 52, 75])
    np.testing.assert_array_equal(keyframe_boundaries(np.array([], dtype=int), 90, 3), [30, 60])
    assert keyframe_boundaries(kf, 100, 1).shape == (0,)
    # degenerate keyframes still give strictly increasing boundaries inside 1..T-1
    out = keyframe_boundaries(np.array([1, 2]), 6, 5)
    assert np.all(np.diff(out) > 0) and out[0] >= 1 and out[-1] <= 5


def test_build_inputs_standardises_pooled_columns_once() -> None:
    demos, _ = _known_hsmm_demos(3)
    assert build_inputs(demos).observation == ("motion", "velocity")  # the default; no channels in these demos
    inputs = build_inputs(demos, observation=("positions", "velocity", "saliency", "channels"))
    assert inputs.n_demos == 3 and inputs.dt == pytest.approx(DT)
    assert inputs.observation == ("positions", "velocity", "saliency")  # no channels in these demonstrations
    pooled = np.concatenate(inputs.base_observations)
    np.testing.assert_allclose(pooled.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(pooled.std(axis=0), 1.0, atol=1e-12)
    obs_a = inputs.observations(EQUAL_WEIGHTS)
    obs_b = inputs.observations([0.7, 0.1, 0.1, 0.1])
    assert obs_a[0].shape == (demos[0].n_samples, 7)
    np.testing.assert_array_equal(obs_a[0][:, :6], obs_b[0][:, :6])  # cached, w-independent columns
    assert not np.allclose(obs_a[0][:, 6], obs_b[0][:, 6])  # the saliency column depends on w
    obs_a[0][:] = 0.0  # callers get copies: the cache is unaffected
    assert np.any(inputs.observations(EQUAL_WEIGHTS)[0] != 0.0)
    with pytest.raises(ConfigurationError, match="observation"):
        build_inputs(demos, observation=("positions", "torque"))


def test_channels_and_features_are_optional_observation_parts() -> None:
    demos = load_hammer(orientation="channel")[:2]
    inputs = build_inputs(demos, observation=("positions", "features", "channels"))
    assert inputs.observation == ("positions", "features", "channels")
    assert inputs.observations()[0].shape[1] == 3 + 4 + 4  # xyz, four descriptors, quaternion


def test_a_channel_constant_in_some_demonstrations_only_is_warned_about(caplog: pytest.LogCaptureFixture) -> None:
    """A force sensor that recorded one value throughout one demonstration (the first ICSC wiping recording does
    this) makes the pooled channel tell the recordings apart: build_inputs says so, naming the channel and the
    demonstration; a channel that varies everywhere, or is constant everywhere, gives no warning."""
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 2.0, 101)
    pos = np.stack([np.sin(t), np.cos(t), t], axis=1)

    def demo(name: str, force: np.ndarray) -> Demonstration:
        return Demonstration(pos + rng.normal(scale=1e-3, size=pos.shape), dt=0.02, channels={"force": force},
                             name=name)

    varying = [demo(f"v{i}", rng.normal(size=(101, 3))) for i in range(2)]
    dead = demo("dead", np.full((101, 3), -12.4))
    with caplog.at_level("WARNING", logger="core.segmentation.inputs"):
        build_inputs([*varying, dead])
    assert len(caplog.records) == 1
    assert "'force'" in caplog.text and "1 of 3" in caplog.text and "dead" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="core.segmentation.inputs"):
        build_inputs(varying)
        build_inputs([demo(f"c{i}", np.zeros((101, 3))) for i in range(2)])
        build_inputs([*varying, dead], observation=("motion", "velocity"))  # the channel is not observed
    assert not caplog.records


def test_align_depends_on_the_weights() -> None:
    """With the saliency among the observations w shapes the alignment (the default observations leave w only
    the keyframe candidates of the initialisation)."""
    demos, _ = _known_hsmm_demos(3)
    inputs = build_inputs(demos, observation=("positions", "velocity", "saliency"))
    a = align(inputs, EQUAL_WEIGHTS, 4, n_init=1)
    b = align(inputs, [0.85, 0.05, 0.05, 0.05], 4, n_init=1)
    assert a.log_likelihood != b.log_likelihood
    assert len(a.keyframes) == 3 and a.n_phases == 4
    assert all(x.shape == (3,) for x in a.boundaries + a.init_boundaries)
    np.testing.assert_array_equal(a.weights, EQUAL_WEIGHTS)


def test_segment_recovers_the_phases_of_a_known_hsmm() -> None:
    """With the observation model that generated the data (positions; its samples jump between phase means, so
    their velocity is a train of spikes, not kinematics), the pipeline recovers N = 4 and the boundaries.

    These samples are independent given the phase, which the default effective-sample BIC does not assume (it
    counts one observation per second, right for smooth demonstrations); with a correlation time of 2 s it chose
    N* = 3 here, with 1 s it finds 4, as the paper's J(N) does."""
    demos, truth = _known_hsmm_demos()
    tol = boundary_tolerance(DT)
    options = dict(observation=("positions", "saliency"), selection_criterion="j")
    assert segment(demos, n_phases="auto", random_state=SEED, observation=options["observation"]).n_phases == 4
    for n_phases in (4, "auto"):
        seg = segment(demos, n_phases=n_phases, random_state=SEED, **options)  # type: ignore[arg-type]
        assert isinstance(seg, Segmentation)
        assert seg.n_phases == 4, f"seed {SEED}: J = {seg.selection.j if seg.selection else None}"
        f1 = [boundary_scores(b, r, tol).f1 for b, r in zip(seg.boundaries, truth)]
        assert min(f1) >= 0.95, f"seed {SEED}: F1 {f1}"
    assert seg.selection is not None and seg.selection.best == 4
    true_mean = np.mean([np.diff(np.r_[0, b, d.n_samples]) for b, d in zip(truth, demos)], axis=0)
    for k, dur in enumerate(seg.durations):
        assert dur.family == "gamma"
        assert dur.mean_s == pytest.approx(dur.mean_samples * DT)
        assert dur.mean_samples == pytest.approx(true_mean[k], rel=0.1)


def test_segment_on_the_hammer_demonstrations() -> None:
    demos = load_hammer(orientation="channel")
    seg = segment(demos, n_phases="auto", random_state=0, n_values=(2, 3, 4, 5, 6))
    # no labels exist for these recordings: reach, the strikes and the retreat make at least three phases
    assert seg.n_phases >= 3, f"J = {seg.selection.j}"
    assert seg.n_phases == seg.selection.best
    assert len(seg.boundaries) == len(demos)
    lengths = [d.n_samples for d in seg.inputs.demos]
    for b, T in zip(seg.boundaries, lengths):
        assert b.shape == (seg.n_phases - 1,)
        assert np.all(np.diff(np.r_[0, b, T]) >= 3)  # ordered phases of at least 3 samples
    # the phase durations add up to the demonstrations' length
    total = sum(d.mean_s for d in seg.durations)
    assert total == pytest.approx(np.mean(lengths) * seg.inputs.dt, rel=0.15)
    # the hammer motion starts, and the first phase ends, within the first 40 % of every demonstration
    assert all(b[0] < 0.4 * T for b, T in zip(seg.boundaries, lengths))


def test_learn_weights_selects_n_first_then_calibrates_then_realigns(monkeypatch: pytest.MonkeyPatch) -> None:
    demos, _ = _known_hsmm_demos(4)
    calls: list[dict] = []

    @dataclass
    class FakeCalibration:
        weights: np.ndarray

    def calibrate_weights(inputs, n_phases, *, random_state, executor, progress, keyframe_options,  # type: ignore[no-untyped-def]
                          hsmm_options):
        calls.append({"n_phases": n_phases, "random_state": random_state, "executor": executor,
                      "keyframe_options": keyframe_options, "hsmm_options": hsmm_options})
        return FakeCalibration(np.array([0.4, 0.3, 0.2, 0.1]))

    import core.segmentation.pipeline

    monkeypatch.setattr(core.segmentation.pipeline, "calibrate_weights", calibrate_weights)
    seg = segment(demos, n_phases="auto", learn_weights=True, random_state=3, n_values=(3, 4, 5))
    assert len(calls) == 1 and calls[0]["n_phases"] == seg.selection.best == seg.n_phases
    assert calls[0]["random_state"] == 3
    # the objective scores the pipeline w* is used in: one decimation for every candidate w and the final
    # alignment, the caller's keyframe options and initialisation rule
    options = calls[0]["hsmm_options"]
    assert options["decimation"] == seg.model.decimation_ and options["keyframe_init"] == "change-points"
    assert "n_init" not in options and options["min_duration"] == seg.model.min_duration
    assert calls[0]["keyframe_options"] == {}
    np.testing.assert_allclose(seg.weights, [0.4, 0.3, 0.2, 0.1])
    np.testing.assert_allclose(seg.alignment.weights, [0.4, 0.3, 0.2, 0.1])
    assert isinstance(seg.calibration, FakeCalibration)


def test_auto_gives_the_n_above_the_choice_a_second_start_and_reuses_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """The second start above the choice (core.selection, ``restart``) is the full alignment at N* + 1 with the
    options of the final alignment, so when N* moves there the final alignment is that one, not a second run."""
    import core.segmentation.pipeline

    demos, _ = _known_hsmm_demos(3)
    asked: list[tuple[int, dict]] = []
    real = core.segmentation.pipeline.align

    def spy(inputs, weights, n_phases, **kw):  # type: ignore[no-untyped-def]
        asked.append((n_phases, kw))
        return real(inputs, weights, n_phases, **kw)

    monkeypatch.setattr(core.segmentation.pipeline, "align", spy)
    seg = segment(demos, n_phases="auto", random_state=SEED, n_values=(2, 3, 4, 5))
    n_star, sel = seg.n_phases, seg.selection
    assert sel is not None and n_star == sel.best
    starts = [n for n, _ in asked]
    assert starts[0] >= 3 and all(n in sel.n_values.tolist() for n in starts)  # only candidates are asked about
    assert max(starts) in (n_star, n_star + 1)  # the search went up until the N above the choice did not move it
    assert starts.count(n_star) == 1  # N* is aligned once: reused from its second start, or aligned at the end
    assert all(kw == asked[0][1] for _, kw in asked)  # every alignment with one set of options
    final = real(seg.inputs, seg.weights, n_star, **asked[0][1])
    for a, b in zip(final.boundaries, seg.alignment.boundaries):
        np.testing.assert_array_equal(a, b)


def test_auto_reuses_the_second_start_when_the_choice_moves_there(monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    import core.segmentation.pipeline

    demos, _ = _known_hsmm_demos(3)
    asked: list[int] = []
    real_align, real_select = core.segmentation.pipeline.align, core.segmentation.pipeline.select_n_phases

    def spy(inputs, weights, n_phases, **kw):  # type: ignore[no-untyped-def]
        asked.append(n_phases)
        return real_align(inputs, weights, n_phases, **kw)

    def select_moving_to_three(observations, n_values, *, restart, **kw):  # type: ignore[no-untyped-def]
        restart(3)  # as select_n_phases does when the sweep chose 2 and the second start at 3 moved it up
        return dataclasses.replace(real_select(observations, n_values, **kw), best=3)

    monkeypatch.setattr(core.segmentation.pipeline, "align", spy)
    monkeypatch.setattr(core.segmentation.pipeline, "select_n_phases", select_moving_to_three)
    seg = segment(demos, n_phases="auto", random_state=SEED, n_values=(2, 3, 4))
    assert seg.n_phases == 3 and asked == [3]  # no second alignment at N* = 3
    again = segment(demos, n_phases=3, random_state=SEED, decimation=seg.model.decimation_, n_init=1)
    for a, b in zip(again.alignment.boundaries, seg.alignment.boundaries):
        np.testing.assert_array_equal(a, b)


def test_segment_passes_progress_and_rejects_bad_n() -> None:
    demos, _ = _known_hsmm_demos(2)
    stages: set[str] = set()
    segment(demos, n_phases=3, progress=lambda stage, **kw: stages.add(stage), n_init=1)
    assert {"init", "em"} <= stages
    with pytest.raises(ConfigurationError, match="n_phases"):
        segment(demos, n_phases="many")


def test_least_squares_keyframe_init_picks_the_change_points() -> None:
    x = np.concatenate([np.zeros(20), np.ones(60), np.full(20, -1.0)])[:, None]  # phases of unequal length
    kf = np.array([10, 20, 35, 65, 80, 90])  # the change points 20 and 80 among distractors
    np.testing.assert_array_equal(keyframe_boundaries(kf, 100, 3, x, min_length=5), [20, 80])
    np.testing.assert_array_equal(keyframe_boundaries(kf, 100, 3), [35, 65])  # nearest the equal split 33, 67
    assert keyframe_boundaries(np.array([40]), 100, 3, x).tolist() == [40, 67]  # too few keyframes: fill-in


def test_default_pipeline_finds_the_documented_instants_on_phased_dev_suites() -> None:
    """Regression on dev seeds of benchmarks.domains.phased (still and in-place work phases, curved transports):
    with N given the default pipeline puts every boundary within δ of the 2 %-covered instant, and the Viterbi
    boundaries alone (``refine_boundaries=False``) do clearly worse on work phases.  ~3 s."""
    from benchmarks.domains.phased import phased_suite

    for family, seed in (("work-minjerk", 0), ("asymmetric-still", 1)):
        data = phased_suite(family, seed)
        tol = boundary_tolerance(data.dt)
        scores = {}
        for label, refine in (("default", True), ("viterbi", False)):
            seg = segment(list(data.demos), n_phases=data.n_phases, refine_boundaries=refine)
            scores[label] = float(
                np.mean([boundary_scores(b, g, tol).f1 for b, g in zip(seg.boundaries, data.boundaries)])
            )
            if refine:
                for o, b in zip(seg.onsets, seg.boundaries):
                    assert o.shape == b.shape and np.all(np.diff(o) >= 0)
        assert scores["default"] >= 0.95, (data.name, scores)
        if family == "work-minjerk":
            assert scores["default"] > scores["viterbi"] + 0.3, (data.name, scores)


def test_onset_refinement_moves_dwell_boundaries_onto_the_movement() -> None:
    """segment(refine_onsets=True): the Viterbi boundaries stay in ``alignment``; the refined ones are
    core.onsets.refine_onsets of them, and on these dwell-and-move demonstrations (truth = the operator's switch,
    before the motion) they are no farther from the truth than the Viterbi ones.  ~5 s."""
    from benchmarks.domains import manip
    from core.onsets import refine_onsets

    data = manip(n_subjects=2, demos_per_subject=3, rate=50, seed=2)
    plain = segment(list(data.demos), n_phases=data.n_phases, refine_boundaries=False)
    refined = segment(list(data.demos), n_phases=data.n_phases, refine_onsets=True)
    for a, b in zip(plain.boundaries, refined.alignment.boundaries):
        np.testing.assert_array_equal(a, b)
    for d, viterbi, b in zip(refined.inputs.demos, refined.alignment.boundaries, refined.boundaries):
        speed = np.linalg.norm(d.velocity, axis=1)
        np.testing.assert_array_equal(b, refine_onsets(d.positions, viterbi, speed=speed))
    err = {
        label: float(np.mean([np.mean(np.abs(b - g)) for b, g in zip(seg.boundaries, data.boundaries)]))
        for label, seg in (("plain", plain), ("refined", refined))
    }
    assert err["refined"] <= err["plain"], err


def test_segment_cost_matches_a_slow_reference_and_the_sweep_table_matches_single_n() -> None:
    from core.segmentation.initialisation import PieceTable, _segment_cost

    rng = np.random.default_rng(SEED)
    X = rng.normal(size=(60, 3)) + np.repeat(rng.normal(scale=3, size=(4, 3)), 15, axis=0)
    points = np.array([0, 5, 14, 15, 29, 30, 44, 51, 60])
    fast = _segment_cost(X, points, min_length=2)
    for i, a in enumerate(points):
        for j, b in enumerate(points):
            if b - a >= 2:
                piece = X[a:b]
                assert fast[i, j] == pytest.approx(np.sum((piece - piece.mean(axis=0)) ** 2), rel=1e-9, abs=1e-9)
            else:
                assert fast[i, j] == np.inf
    table = PieceTable.build(points[1:-1], X, 6, 2)
    for n in range(2, 7):
        np.testing.assert_array_equal(table.boundaries(n), PieceTable.build(points[1:-1], X, n, 2).boundaries(n))
    np.testing.assert_array_equal(table.boundaries(4), [15, 30, 44])  # the true change points are among them


def test_orientations_enter_as_angular_velocity_and_quaternion_signs_do_not_matter() -> None:
    from core.demos import Demonstration

    demos = load_hammer(orientation="pose")[:3]
    inputs = build_inputs(demos)
    assert inputs.observation == ("motion", "velocity", "angular", "orientation")
    flipped = [
        Demonstration(d.positions, timestamps=d.timestamps, dt=None if d.timestamps is not None else d.dt,
                      orientations=-np.asarray(d.orientations), name=d.name)
        for d in demos
    ]
    for a, b in zip(inputs.observations(), build_inputs(flipped).observations()):
        np.testing.assert_allclose(a, b, atol=1e-9)
    assert build_inputs(load_hammer(orientation="none")[:3]).observation == ("motion", "velocity")


def test_the_orientation_part_is_the_rotation_about_the_mean_orientation() -> None:
    from core.demos import Demonstration, prepare
    from core.features import kinematic_features
    from core.rotations import rotation_exp
    from core.segmentation.inputs import observation_columns

    angle = np.linspace(-0.6, 0.6, 61)  # a turn about z, symmetric about 0: the mean orientation is the identity
    q = rotation_exp(np.column_stack([np.zeros(61), np.zeros(61), angle]))
    tilt = rotation_exp(np.array([0.3, 0.0, 0.0]))  # any base: the columns are relative to the mean
    demo = prepare([Demonstration(np.zeros((61, 3)), dt=0.05, orientations=q)])[0]
    cols = observation_columns("orientation", demo, kinematic_features(demo.positions, demo.dt))
    np.testing.assert_allclose(cols, np.column_stack([np.zeros(61), np.zeros(61), angle]), atol=1e-9)
    from scipy.spatial.transform import Rotation

    turned = (Rotation.from_quat(tilt) * Rotation.from_quat(q)).as_quat()
    demo2 = prepare([Demonstration(np.zeros((61, 3)), dt=0.05, orientations=-turned)])[0]
    cols2 = observation_columns("orientation", demo2, kinematic_features(demo2.positions, demo2.dt))
    np.testing.assert_allclose(np.linalg.norm(cols2, axis=1), np.abs(angle), atol=1e-6)


def test_a_phase_only_the_orientation_shows_is_found() -> None:
    from benchmarks.domains.phased import phased_suite
    from benchmarks.evaluation import pooled_f1
    from core.metrics import boundary_tolerance

    suite = phased_suite("orientation-twist", 2)  # a dev seed: still, turn in place, move, still
    seg = segment(list(suite.demos), n_phases=suite.n_phases)
    assert pooled_f1(seg.boundaries, suite.boundaries, boundary_tolerance(suite.dt)) >= 0.95
    without = segment(list(suite.demos), n_phases=suite.n_phases, observation=("motion", "velocity", "angular"))
    assert pooled_f1(without.boundaries, suite.boundaries, boundary_tolerance(suite.dt)) < 0.9
