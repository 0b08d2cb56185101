"""Joint rates of a sampled joint trajectory by finite differences (the convention of
:meth:`robots.kinematics.ArmKinematics.cartesian_to_joint`): backward-difference velocities, their differences as
accelerations, the worst relative excess of the joint limits, and the knot velocities the arm planner reports."""

from __future__ import annotations

import numpy as np

__all__ = ["backward_rates", "joint_limit_violations", "joint_velocities"]


def backward_rates(t: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Backward-difference velocities (T−1, nq) and their differences, the accelerations (T−2, nq)."""
    dt = np.diff(t)[:, None]
    v = np.diff(Q, axis=0) / dt
    acc = np.diff(v, axis=0) / (0.5 * (dt[1:] + dt[:-1])) if len(Q) > 2 else np.zeros((0, Q.shape[1]))
    return v, acc


def joint_limit_violations(
    t: np.ndarray, Q: np.ndarray, velocity_limit: np.ndarray, acceleration_limit: np.ndarray, tol: float = 1e-6
) -> tuple[float, float]:
    """Worst relative excess of the joint velocity and acceleration limits, by finite differences.

    Parameters
    ----------
    t : ndarray, shape (T,)
    Q : ndarray, shape (T, nq)
    velocity_limit, acceleration_limit : ndarray, shape (nq,)
    tol : float
        Relative tolerance.

    Returns
    -------
    velocity_excess, acceleration_excess : float
        ``max |v|/v̄ − 1`` and ``max |a|/ā − 1`` (≤ ``tol`` means within the limits).
    """
    v, acc = backward_rates(np.asarray(t, float), np.asarray(Q, float))
    ve = float((np.abs(v) / velocity_limit).max() - 1.0) if v.size else -1.0
    ae = float((np.abs(acc) / acceleration_limit).max() - 1.0) if acc.size else -1.0
    return ve, ae


def joint_velocities(t: np.ndarray, Q: np.ndarray, initial_velocity: np.ndarray) -> np.ndarray:
    """Central velocities as the mean of adjacent backward differences (``cartesian_to_joint``'s rule)."""
    vel = np.zeros_like(Q)
    if len(Q) < 2:
        return vel
    back = np.diff(Q, axis=0) / np.diff(t)[:, None]
    vel[0] = 0.5 * (initial_velocity + back[0])
    vel[1:-1] = 0.5 * (back[:-1] + back[1:])
    vel[-1] = 0.5 * back[-1]
    return vel
