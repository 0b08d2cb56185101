"""The detour stage's windows: runs of colliding samples, padded and widened until both ends are configurations
the joint-space planner may start and end at, and the words that say where a window collides."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning.arm.collision import ArmCollisionChecker, CollisionReport, bounding_spread

__all__ = ["WindowEnds", "collision_at", "colliding_windows"]


@dataclass(frozen=True)
class WindowEnds:
    """Whether sample ``k`` of ``joints`` may end a window: clear by the window's margin plus the planner's buffer
    (its own validity test), with the chance margin of the colliding samples the window replaces."""

    checker: ArmCollisionChecker
    joints: np.ndarray
    spread: np.ndarray
    bad: np.ndarray
    margin: float

    def spread_of(self, w) -> np.ndarray:
        """``S̄`` of window ``w = [a, b]``: the margin belongs to the colliding samples the window replaces, not
        to the whole window (a wide envelope elsewhere would inflate the obstacle until no end is ever clear); the
        final dense check uses every sample's own margin."""
        return bounding_spread(self.spread[w[0] : w[1] + 1][self.bad[w[0] : w[1] + 1]])

    def ok(self, k: int, w) -> bool:
        return self.checker.clearance_one(self.joints[k], self.margin, self.spread_of(w)) > 0.0


def collision_at(t: np.ndarray, report: CollisionReport, names, a: int, b: int) -> str:
    """Where window ``[a, b]`` first collides: obstacle, arm shape, time, distance and how short of the margin."""
    bad = report.clearance < 0.0
    first_bad = a + int(np.argmax(bad[a : b + 1]))
    where = (
        f"obstacle {int(report.obstacle[first_bad])} collides with the arm ({names[int(report.shape[first_bad])]}) "
        f"at t = {t[first_bad]:.2f} s (distance {report.distance[first_bad]:.3f} m, short of its tightened margin "
        f"by {-report.clearance[first_bad]:.3f} m)"
    )
    touching = np.flatnonzero(report.distance[a : b + 1] < 0.0)
    if touching.size:
        k = a + int(touching[0])
        where += f", in contact from t = {t[k]:.2f} s (penetration {-report.distance[a : b + 1].min():.3f} m)"
    return where


def colliding_windows(bad: np.ndarray, ok_end, pad: int) -> list[list[int]]:
    """Runs of ``bad`` samples, padded and widened until ``ok_end(k, window)`` holds at both ends."""
    T = bad.size
    idx = np.flatnonzero(bad)
    runs: list[list[int]] = []
    for i in idx:
        if runs and i <= runs[-1][1] + 2 * pad + 1:
            runs[-1][1] = int(i)
        else:
            runs.append([int(i), int(i)])
    wins = [[max(0, a - pad), min(T - 1, b + pad)] for a, b in runs]
    while True:
        for w in wins:
            while w[0] > 0 and not ok_end(w[0], w):
                w[0] -= 1
            while w[1] < T - 1 and not ok_end(w[1], w):
                w[1] += 1
        merged: list[list[int]] = []
        for w in wins:
            if merged and w[0] <= merged[-1][1] + 1:
                merged[-1][1] = max(merged[-1][1], w[1])
            else:
                merged.append(w)
        if len(merged) == len(wins):
            return merged
        wins = merged
