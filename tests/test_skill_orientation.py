"""Orientation in a skill: tangent-space phase models, C¹ stitching on SO(3), goal orientation, angular envelope,
sign invariance, exact JSON round trip, reading version-1 skill files, leave-one-out angular coverage (hammer)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from core.alignment import duration_statistics, time_grid
from core.datasets import load_hammer
from core.demos import Demonstration
from core.errors import ConfigurationError
from core.primitives.orientation import PhaseOrientationModel, _p0, _p1, angular_envelope
from core.skill import FORMAT_VERSION, Skill, learn_skill, orientation_leave_one_out

SEED = 1414
DATA = Path(__file__).parent / "data"


def _angle_deg(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    return np.degrees((Rotation.from_quat(q1).inv() * Rotation.from_quat(q2)).magnitude())


@pytest.fixture(scope="module")
def hammer_segmentation():  # type: ignore[no-untyped-def]
    from core.segmentation import segment

    return segment(load_hammer(orientation="pose"), 4, learn_weights=False, random_state=0)


@pytest.fixture(scope="module")
def hammer_model(hammer_segmentation):  # type: ignore[no-untyped-def]
    prep = hammer_segmentation.inputs.demos
    bnd = [np.asarray(b) for b in hammer_segmentation.boundaries]
    dur = duration_statistics([d.n_samples for d in prep], bnd, prep[0].dt).mean
    return {kind: PhaseOrientationModel(kind).fit([d.orientations for d in prep], bnd, dur) for kind in
            ("promp", "gmr")}, dur


def test_window_polynomials_boundary_conditions() -> None:
    u = np.array([0.0, 1.0])
    for p, value_at_1, slope_at_1 in ((_p0, 1.0, 0.0), (_p1, 0.0, 1.0)):
        v, dv = p(u)
        assert v[0] == 0 and dv[0] == 0 and v[1] == pytest.approx(value_at_1) and dv[1] == pytest.approx(slope_at_1)
        h = 1e-5  # second derivative by central differences: 0 at both ends
        for x in (h, 1 - h):
            second = (p(np.array([x + h]))[0] - 2 * p(np.array([x]))[0] + p(np.array([x - h]))[0]) / h**2
            assert abs(second[0]) < 1e-3


@pytest.mark.parametrize("kind", ["promp", "gmr"])
def test_stitching_is_c1_and_leaves_phases_alone_outside_the_windows(hammer_model, kind: str) -> None:  # type: ignore[no-untyped-def]
    models, dur = hammer_model
    model = models[kind]
    eps = 1e-7
    for k in range(model.n_phases_ - 1):
        out = model.generate(np.array([k, k + 1]), np.array([1.0 - eps, eps]), dur)
        assert _angle_deg(out.quaternions[0], out.quaternions[1]) < 1e-4
        np.testing.assert_allclose(out.angular_velocity[0], out.angular_velocity[1], atol=1e-4)
        # without stitching the phase models disagree at the boundary (what the correction removes)
        ra, _, _ = model._phase(k, np.array([1.0]), float(dur[k]), None)
        rb, _, _ = model._phase(k + 1, np.array([0.0]), float(dur[k + 1]), None)
        raw_a = (Rotation.from_quat(model.means_[k]) * Rotation.from_rotvec(ra[0])).as_quat()
        raw_b = (Rotation.from_quat(model.means_[k + 1]) * Rotation.from_rotvec(rb[0])).as_quat()
        assert _angle_deg(raw_a, raw_b) > 1e-3
    # mid-phase, outside every window: exactly R̄_k exp(r_k(s))
    out = model.generate(np.array([1]), np.array([0.5]), dur)
    r, _, _ = model._phase(1, np.array([0.5]), float(dur[1]), None)
    plain = (Rotation.from_quat(model.means_[1]) * Rotation.from_rotvec(r[0])).as_quat()
    assert _angle_deg(out.quaternions[0], plain) < 1e-9


@pytest.mark.parametrize("kind", ["promp", "gmr"])
def test_angular_velocity_is_the_derivative_of_the_orientation(hammer_model, kind: str) -> None:  # type: ignore[no-untyped-def]
    models, dur = hammer_model
    dt = 0.005
    t, phase, s = time_grid(dur, dt)
    out = models[kind].generate(phase, s, dur)
    rot = Rotation.from_quat(out.quaternions)
    inner = slice(1, t.size - 2)  # the grid's last step is shorter
    numeric = (rot[2:-1] * rot[:-3].inv()).as_rotvec() / (2 * dt)
    scale = np.abs(out.angular_velocity).max()
    assert np.abs(numeric - out.angular_velocity[inner]).max() < 0.01 * scale
    np.testing.assert_allclose(np.linalg.norm(out.quaternions, axis=1), 1.0, atol=1e-12)


def test_angular_envelope_closed_form() -> None:
    sig = np.radians([1.0, 2.0, 3.0])
    half, radius = angular_envelope(np.diag(sig**2)[None], 0.95)
    np.testing.assert_allclose(half[0], 1.959963984540054 * np.array([1.0, 2.0, 3.0]), rtol=1e-12)
    assert radius[0] == pytest.approx(np.sqrt(stats.chi2.ppf(0.95, 3)) * 3.0, rel=1e-12)
    with pytest.raises(ConfigurationError):
        angular_envelope(np.diag(sig**2)[None], 1.0)
    # with a calibrated joint radius² r²: the ball around δᵀ Σ⁻¹ δ ≤ r²
    _, radius = angular_envelope(np.diag(sig**2)[None], 0.95, joint_r2=20.0)
    assert radius[0] == pytest.approx(np.sqrt(20.0) * 3.0, rel=1e-12)


def test_orientation_covariance_stays_positive_semi_definite_across_boundaries(hammer_model) -> None:  # type: ignore[no-untyped-def]
    models, dur = hammer_model
    t, phase, s = time_grid(dur, 0.01)
    for model in models.values():
        cov = model.generate(phase, s, dur).covariance
        assert np.linalg.eigvalsh(cov).min() >= -1e-12 * np.abs(cov).max()


@pytest.fixture(scope="module", params=["promp", "gmr", "dmp"])
def hammer_skill(request, hammer_segmentation) -> Skill:  # type: ignore[no-untyped-def]
    return learn_skill(load_hammer(orientation="pose"), primitive=request.param, segmentation=hammer_segmentation,
                       random_state=SEED)


def test_goal_orientation_reached_and_json_round_trip_exact(hammer_skill: Skill) -> None:
    plain = hammer_skill.generate()
    assert plain.orientations is not None and plain.angular_velocity is not None
    assert plain.orientations.shape == (plain.t.size, 4) and plain.orientation_covariance is not None
    goal = (Rotation.from_quat(plain.orientations[-1]) * Rotation.from_rotvec(np.radians([10.0, -15.0, 20.0])))
    out = hammer_skill.generate(goal=plain.mean[-1] + [0.02, 0.0, -0.01], goal_orientation=-goal.as_quat())
    assert out.orientations is not None
    assert _angle_deg(out.orientations[-1], goal.as_quat()) < 0.5
    assert _angle_deg(out.orientations[-1], goal.as_quat()) < 1e-6  # exact up to round-off, in fact
    # no jumps anywhere: every step is what the angular velocity accounts for
    steps = np.radians(_angle_deg(out.orientations[:-1], out.orientations[1:]))
    assert out.angular_velocity is not None
    speed = np.linalg.norm(out.angular_velocity, axis=1)
    assert np.all(steps <= 1.2 * np.maximum(speed[:-1], speed[1:]) * np.diff(out.t) + 1e-4)
    data = json.loads(hammer_skill.to_json())
    assert data["format_version"] == FORMAT_VERSION == 2 and data["orientation"]["kind"] in ("promp", "gmr")
    back = Skill.from_json(hammer_skill.to_json())
    again = back.generate(goal=plain.mean[-1] + [0.02, 0.0, -0.01], goal_orientation=-goal.as_quat())
    for name in ("mean", "covariance", "orientations", "angular_velocity", "orientation_covariance"):
        np.testing.assert_array_equal(getattr(again, name), getattr(out, name))
    env = hammer_skill.envelope(0.95)
    assert env.angular_halfwidth_deg is not None and env.angular_radius_deg is not None
    assert np.all(env.angular_radius_deg >= env.angular_halfwidth_deg.max(axis=1) * 0.999)
    with pytest.raises(ConfigurationError, match="goal_orientation must be a quaternion"):
        hammer_skill.generate(goal_orientation=[0.0, 0.0, 0.0, 0.0])


def test_sign_flipped_quaternions_give_the_same_segmentation_and_skill() -> None:
    from core.segmentation import segment

    rng = np.random.default_rng(SEED)
    demos = load_hammer(orientation="pose")
    flipped = []
    for d in demos:
        assert d.orientations is not None and d.timestamps is not None
        signs = rng.choice([-1.0, 1.0], size=d.n_samples)[:, None]
        flipped.append(Demonstration(d.positions, timestamps=d.timestamps, orientations=d.orientations * signs,
                                     name=d.name))
    seg_a = segment(demos, 4, learn_weights=False, random_state=0)
    seg_b = segment(flipped, 4, learn_weights=False, random_state=0)
    assert all(np.array_equal(a, b) for a, b in zip(seg_a.boundaries, seg_b.boundaries))
    a = learn_skill(demos, segmentation=seg_a, random_state=SEED).to_json()
    b = learn_skill(flipped, segmentation=seg_b, random_state=SEED).to_json()
    assert a == b


def test_version_1_skill_files_still_read_and_generate_the_same() -> None:
    skill = Skill.from_json((DATA / "skill_v1.json").read_text())
    expected = json.loads((DATA / "skill_v1_generate.json").read_text())
    assert json.loads((DATA / "skill_v1.json").read_text())["format_version"] == 1
    assert not skill.has_orientation
    out = skill.generate(goal=expected["goal"])
    np.testing.assert_array_equal(out.t, expected["t"])
    # to rounding: the stored arrays were written on one CPU, and another CPU's BLAS kernels (AVX2 against
    # AVX-512) round the same products differently in the last bits (5.7e-15 between an AMD EPYC and an Intel Xeon)
    np.testing.assert_allclose(out.mean, expected["mean"], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(out.std, expected["std"], rtol=1e-12, atol=1e-14)
    assert out.orientations is None
    assert json.loads(skill.to_json())["format_version"] == FORMAT_VERSION
    with pytest.raises(ConfigurationError, match="learned from demonstrations with orientations"):
        skill.generate(goal_orientation=[0, 0, 0, 1])
    # stored before calibrations: the Student-t inflation c(M) it was generated with, and its joint radius
    from core.primitives import predictive_inflation

    cal = skill.region_calibration()
    assert cal.method == "student-t" and cal.variance_factor == pytest.approx(predictive_inflation(skill.n_demos))
    with pytest.raises(ConfigurationError):
        skill.region_calibration("orientation")


def test_leave_one_out_angular_coverage_on_hammer(hammer_segmentation) -> None:  # type: ignore[no-untyped-def]
    demos = load_hammer(orientation="pose")
    for kind in ("promp", "gmr"):
        report = orientation_leave_one_out(demos, kind=kind, segmentation=hammer_segmentation)
        print(f"hammer orientation LOO ({kind}, N={report.n_phases}): 2σ CR {100 * report.coverage:.2f} %, "
              f"joint {100 * report.joint:.2f} %, angular RMSE {report.rmse_deg:.2f}°")
        assert len(report.folds) == 6
        # each fold's model calibrated by cross-validation on its five training demonstrations: within a few points
        # of the nominal 95.45 % (the figures: python -m benchmarks.coverage_report, docs/coverage.json)
        assert 0.90 <= report.coverage <= 0.99
        assert 0.85 <= report.joint <= 0.995
        assert all(f["variance_factor"] > 0 and f["joint_r2"] > 0 for f in report.folds)
