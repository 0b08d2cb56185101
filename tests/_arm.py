"""The Panda test scene shared by the arm-planning and posture tests: a joint-1 sweep and an obstacle on its wrist."""

from __future__ import annotations

import numpy as np

from planning.reference import Sphere
from robots.kinematics import ArmKinematics

# an obstacle on top of link 7 half way through the sweep: it touches the arm, never the tool path
WRIST_OBSTACLE = Sphere(center=(0.297, 0.022, 0.776), radius=0.03)


def joint_one_sweep(arm: ArmKinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint 1 swings the home configuration through 2.4 rad in 6 s: times, the tool path and its IK joints."""
    t = np.arange(0.0, 6.0 + 1e-9, 0.05)
    s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])
    qa, qb = arm.home.copy(), arm.home.copy()
    qa[0] -= 1.2
    qb[0] += 1.2
    tool = arm.tool_positions(qa + s[:, None] * (qb - qa))
    return t, tool, arm.cartesian_to_joint(t, tool).q
