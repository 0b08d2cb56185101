"""Issue 14's sign-invariance must-show in the demo's own configuration (``n_phases="auto"``, CMA-ES weights,
ProMP, the hammer data with the tool's orientation): the copy with every quaternion negated, and one with a random
sign per sample, give the same N*, the same boundaries and the same skill — every field of the skill file except
the calibration's two wall-clock readings (``tests/test_skill_orientation.py`` checks the same at N = 4 with fixed
weights)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.datasets import load_hammer
from core.demos import Demonstration
from core.skill import learn_skill

SEED = 1414
#: what a skill file records of the wall clock (the calibration's timing), the one thing two fits may not share
TIMING = ("wall_time", "time_per_call")


def _fit(demos):  # type: ignore[no-untyped-def]
    return learn_skill(demos, n_phases="auto", primitive="promp", learn_weights=True, random_state=0)


def _without_timing(skill) -> dict:  # type: ignore[no-untyped-def]
    data = json.loads(skill.to_json())
    for key in TIMING:
        data["calibration"].pop(key)
    return data


@pytest.fixture(scope="module")
def original():  # type: ignore[no-untyped-def]
    demos = load_hammer(orientation="pose")
    return demos, _fit(demos)


@pytest.mark.parametrize("pattern", ["all", "random"])
def test_sign_flipped_hammer_gives_the_same_segmentation_and_skill(original, pattern: str) -> None:  # type: ignore[no-untyped-def]
    demos, skill = original
    rng = np.random.default_rng(SEED)
    flipped = []
    for d in demos:
        assert d.orientations is not None and d.timestamps is not None
        signs = -np.ones(d.n_samples) if pattern == "all" else rng.choice([-1.0, 1.0], size=d.n_samples)
        flipped.append(Demonstration(d.positions, timestamps=d.timestamps, orientations=d.orientations * signs[:, None],
                                     name=d.name))  # fmt: skip
    assert any(not np.array_equal(f.orientations, d.orientations) for f, d in zip(flipped, demos))
    other = _fit(flipped)
    assert other.n_phases == skill.n_phases
    assert all(np.array_equal(a, b) for a, b in zip(skill.boundaries, other.boundaries))
    assert _without_timing(other) == _without_timing(skill)  # every array bit-identical
    a, b = skill.generate(), other.generate()
    assert a.orientations is not None and b.orientations is not None
    np.testing.assert_array_equal(a.orientations, b.orientations)
