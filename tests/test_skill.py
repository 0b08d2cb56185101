"""The Skill: generation with constraints, C¹ output, envelopes, re-alignment, exact JSON round trip, and the
leave-one-out calibration of the 2σ band on real (hammer, letters) and synthetic data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.datasets import load_hammer, load_letters
from core.demos import Demonstration
from core.errors import ConfigurationError, InfeasibleRequestError
from core.skill import FORMAT_VERSION, Skill, learn_skill, leave_one_out

SEED = 31337


def _min_jerk(n: int) -> np.ndarray:
    u = np.linspace(0, 1, n, endpoint=False)
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def synthetic_demos(m: int = 8, n_samples: int = 240, n_phases: int = 3, seed: int = SEED) -> list[Demonstration]:
    """Point-to-point moves through jittered waypoints with random phase durations (2-D, dt = 0.01 s)."""
    rng = np.random.default_rng(seed)
    way = rng.normal(size=(n_phases + 1, 2))
    out = []
    for i in range(m):
        lens = np.maximum((rng.dirichlet(np.full(n_phases, 30.0)) * n_samples).astype(int), 5)
        lens[-1] = n_samples - lens[:-1].sum()
        pts = way + rng.normal(0, 0.05, way.shape)
        y = np.concatenate([pts[k] + _min_jerk(lens[k])[:, None] * (pts[k + 1] - pts[k]) for k in range(n_phases)])
        out.append(Demonstration(y + rng.normal(0, 0.002, y.shape), dt=0.01, name=f"synthetic[{i}]"))
    return out


@pytest.fixture(scope="module")
def segmentation():  # type: ignore[no-untyped-def]
    from core.segmentation import segment

    # continuous moves through waypoints, no dwells: the phases differ by place, so positions + velocity (the
    # default observations read motion regimes and would split the moves at their speed ramps)
    return segment(synthetic_demos(), 3, random_state=SEED, n_init=1, observation=("positions", "velocity"))


@pytest.fixture(scope="module", params=["promp", "gmr", "dmp"])
def skill(request, segmentation):  # type: ignore[no-untyped-def]
    return learn_skill(synthetic_demos(), primitive=request.param, segmentation=segmentation, random_state=SEED)


def test_skill_attributes(skill: Skill, segmentation) -> None:  # type: ignore[no-untyped-def]
    assert skill.n_phases == 3 and skill.n_dims == 2 and skill.dt == pytest.approx(0.01)
    assert len(skill.durations) == 3 and all(d.mean_s > 0 for d in skill.durations)
    assert skill.phase_durations.shape == (3,)
    np.testing.assert_array_equal(skill.weights, segmentation.weights)
    assert [b.tolist() for b in skill.boundaries] == [np.asarray(b).tolist() for b in segmentation.boundaries]


def test_generate_is_c1_and_honours_start_goal_and_via_points(skill: Skill) -> None:
    plain = skill.generate()
    t = plain.t
    assert plain.mean.shape == (t.size, 2) and plain.covariance.shape == (t.size, 2, 2)
    assert plain.phase[0] == 0 and plain.phase[-1] == 2 and np.all(np.diff(plain.phase) >= 0)
    assert t[-1] == pytest.approx(skill.phase_durations.sum())
    np.testing.assert_allclose(plain.velocity[1:-1], np.gradient(plain.mean, t, axis=0)[1:-1], rtol=0.05, atol=0.1)
    start, goal = plain.mean[0] + [0.1, -0.05], plain.mean[-1] + [-0.1, 0.1]
    # Via-points placed on output samples, so the check is exact: one by time, one by (phase, s).
    i_via = int(np.flatnonzero(plain.phase == 2)[5])
    via_pos = plain.mean[i_via] + [0.05, 0.05]
    i_phase = int(np.flatnonzero(plain.phase == 1)[10])
    s_phase = float((t[i_phase] - skill.phase_durations[0]) / skill.phase_durations[1])
    phase_via = {"phase": 1, "s": s_phase, "position": (plain.mean[0] + plain.mean[-1]) / 2}
    out = skill.generate(start=start, goal=goal, via_points=[{"t": float(t[i_via]), "position": via_pos}, phase_via])
    np.testing.assert_allclose(out.mean[0], start, atol=1e-6)
    np.testing.assert_allclose(out.mean[-1], goal, atol=1e-6)
    np.testing.assert_allclose(out.mean[i_via], via_pos, atol=1e-5)
    np.testing.assert_allclose(out.mean[i_phase], phase_via["position"], atol=1e-5)
    # Still C¹: no jumps in position or velocity anywhere (steps of O(dt)).
    np.testing.assert_allclose(out.velocity[1:-1], np.gradient(out.mean, out.t, axis=0)[1:-1], rtol=0.05, atol=0.1)
    assert np.abs(np.diff(out.velocity, axis=0)).max() < 50 * skill.dt * np.abs(out.acceleration).max() + 1e-9


def test_duration_scale_and_dt(skill: Skill) -> None:
    base = skill.generate()
    slow = skill.generate(duration_scale=2.0, dt=0.005)
    assert slow.t[-1] == pytest.approx(2 * base.t[-1])
    n = min(slow.t[::4].size, base.t.size) - 1
    np.testing.assert_allclose(slow.t[::4][:n], 2 * base.t[:n])
    np.testing.assert_allclose(slow.mean[::4][:n], base.mean[:n], atol=1e-6 if skill.primitive != "dmp" else 1e-3)
    np.testing.assert_allclose(np.abs(slow.velocity).max(), 0.5 * np.abs(base.velocity).max(), rtol=0.02)
    with pytest.raises(ConfigurationError):
        skill.generate(duration_scale=0)
    with pytest.raises(InfeasibleRequestError):
        skill.generate(via_points=[{"t": 10 * base.t[-1], "position": [0, 0]}])
    with pytest.raises(ConfigurationError):
        skill.generate(via_points=[{"phase": 7, "s": 0.5, "position": [0, 0]}])
    with pytest.raises(ConfigurationError):
        skill.generate(start=[1.0, 2.0, 3.0])


def test_envelope(skill: Skill) -> None:
    env = skill.envelope(0.95)
    gen = skill.generate()
    np.testing.assert_array_equal(env.mean, gen.mean)
    np.testing.assert_allclose(env.upper - env.mean, 1.959963984540054 * env.std)
    np.testing.assert_allclose(env.mean - env.lower, 1.959963984540054 * env.std)
    assert np.all(env.std > 0) and env.phase.shape == env.t.shape
    with pytest.raises(ConfigurationError):
        skill.envelope(1.5)


def test_envelope_states_the_calibrated_joint_region(skill: Skill) -> None:
    from core.primitives import predictive_inflation
    from core.primitives.calibration import Q2, student_t_calibration

    cal = skill.region_calibration()
    # ProMP and GMR: cross-validated on the 8 training demonstrations; DMP: the Student-t predictive (κ = c(M))
    assert cal.method == ("student-t" if skill.primitive == "dmp" else "cross-validated")
    assert cal.n_demos == 8 and cal.n_dims == 2 and cal.confidence == pytest.approx(Q2)
    if skill.primitive == "dmp":
        assert cal == student_t_calibration(8, 2)
        assert cal.variance_factor == pytest.approx(predictive_inflation(8))
    assert cal.variance_factor > 0 and cal.joint_r2 > 0
    assert skill.joint_radius(Q2) == pytest.approx(np.sqrt(cal.joint_r2))
    env = skill.envelope(0.95)
    assert env.joint_radius == pytest.approx(skill.joint_radius(0.95)) and env.covariance is not None
    # the joint region: a point at 0.99 × r along a principal axis of Σ is inside, at 1.01 × r outside
    w, v = np.linalg.eigh(env.covariance[10])
    for f, inside in ((0.99, True), (1.01, False)):
        x = env.mean.copy()
        x[10] += f * env.joint_radius * np.sqrt(w[0]) * v[:, 0]
        assert env.contains(x, region="joint")[10] == inside
    assert env.contains(env.mean).all() and env.contains(env.mean, region="joint").all()
    with pytest.raises(ConfigurationError):
        env.contains(env.mean, region="bogus")
    # the calibration travels with the skill's JSON
    assert Skill.from_json(skill.to_json()).region_calibration() == cal


def test_json_round_trip_is_exact_and_versioned(skill: Skill) -> None:
    text = skill.to_json()
    data = json.loads(text)
    assert data["format_version"] == FORMAT_VERSION
    copy = Skill.from_json(text)
    for kwargs in ({}, {"goal": [0.3, 0.2], "via_points": [{"phase": 1, "s": 0.5, "position": [0.0, 0.1]}]}):
        a, b = skill.generate(**kwargs), copy.generate(**kwargs)
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.covariance, b.covariance)
    assert copy.to_json() == text
    demo = synthetic_demos(m=1, seed=SEED + 1)[0]
    np.testing.assert_array_equal(skill.align(demo), copy.align(demo))
    data["format_version"] = 99
    with pytest.raises(ConfigurationError, match="format_version"):
        Skill.from_json(json.dumps(data))
    with pytest.raises(ConfigurationError):
        Skill.from_json('{"primitive": "promp"}')
    with pytest.raises(ConfigurationError):
        Skill.from_json("not json")


def test_align_reproduces_training_boundaries(skill: Skill, segmentation) -> None:  # type: ignore[no-untyped-def]
    # The stored standardisation rebuilds exactly the training observations ...
    obs = segmentation.inputs.observations(segmentation.weights)
    for demo, o in zip(segmentation.inputs.demos, obs):
        np.testing.assert_allclose(skill.observation.observe(demo), o, atol=1e-10)
    # ... so decoding a training demonstration under the fixed HSMM gives its training boundaries.
    for demo, b in zip(segmentation.inputs.demos, segmentation.boundaries):
        np.testing.assert_array_equal(skill.align(demo), b)
    new = skill.align(synthetic_demos(m=1, seed=SEED + 2)[0])
    assert new.shape == (2,) and np.all(np.diff(new) > 0)


def test_learn_skill_with_weight_calibration() -> None:
    demos = synthetic_demos(m=4, n_samples=160, seed=SEED + 3)
    sk = learn_skill(demos, n_phases=3, primitive="promp", learn_weights=True, random_state=SEED)
    assert sk.calibration is not None and sk.calibration["n_calls"] >= 2
    np.testing.assert_allclose(sk.weights, sk.calibration["weights"])
    assert sk.calibration["sod"] <= sk.calibration["initial_sod"] + 1e-12
    assert len(sk.calibration["trace"]) >= 1
    json.loads(sk.to_json())  # strict JSON including the trace


def _check_calibration(report, name: str) -> None:  # type: ignore[no-untyped-def]
    for method in ("promp", "gmr"):
        cr = report.methods[method].coverage
        # The paper's target is 94–96 % at the nominal 2σ (95.45 %); see the report for the exact values.
        assert 0.92 <= cr <= 0.985, f"{name}/{method}: CR = {cr:.4f}"
    assert report.methods["promp"].gre < report.methods["linear"].gre


def test_leave_one_out_on_hammer() -> None:
    demos = load_hammer(orientation="channel")
    report = leave_one_out(demos, ("linear", "gmr", "promp"), n_phases=4, random_state=0, n_init=1)
    _check_calibration(report, "hammer")


def test_leave_one_out_on_letters() -> None:
    report = leave_one_out(load_letters("S")[:8], ("linear", "gmr", "promp"), n_phases=5, random_state=0, n_init=1)
    _check_calibration(report, "letters")


def test_leave_one_out_on_synthetic(segmentation) -> None:  # type: ignore[no-untyped-def]
    report = leave_one_out(synthetic_demos(), ("linear", "dmp", "gmr", "promp"), segmentation=segmentation,
                           primitive_options={"dmp": {"n_samples": 16}})
    _check_calibration(report, "synthetic")
    assert np.isnan(report.methods["linear"].coverage)
    assert report.methods["dmp"].jerk < report.methods["linear"].jerk
    assert set(report.to_dict()["methods"]) == {"linear", "dmp", "gmr", "promp"}
    assert "promp" in report.table()


def test_leave_one_out_refit_realigns_the_held_out_demo() -> None:
    demos = synthetic_demos(m=5, seed=SEED + 4)
    report = leave_one_out(demos, ("promp",), n_phases=3, mode="refit", random_state=SEED, n_init=1)
    assert report.mode == "refit" and len(report.boundaries) == 5
    assert all(b.shape == (2,) and np.all(np.diff(b) > 0) for b in report.boundaries)
    fold = report.methods["promp"].folds
    assert len(fold) == 5 and all(np.isfinite(f.gre) and 0.0 <= f.coverage <= 1.0 for f in fold)
    with pytest.raises(ConfigurationError):
        leave_one_out(demos, ("promp",), n_phases=3, mode="bogus")
