"""Fixtures shared by the arm tests (test_arm_planning, test_arm_posture, test_arm_stages): the Panda kinematics and
the joint-1 sweep of :mod:`_arm`, each built once per module that asks for it."""

from __future__ import annotations

import pytest
from _arm import joint_one_sweep

from robots.kinematics import ArmKinematics


@pytest.fixture(scope="module")
def arm() -> ArmKinematics:
    return ArmKinematics.panda()


@pytest.fixture(scope="module")
def sweep(arm: ArmKinematics):  # type: ignore[no-untyped-def]
    return joint_one_sweep(arm)
