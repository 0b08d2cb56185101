"""The tool's orientation held by a joint-space detour (the full pose, issue 14).

A joint-space search does not know the time of a state, so it cannot hold the orientation planned for that time;
:func:`near_orientations` is what it can test — the tool within ``tolerance`` of *some* planned orientation of
the window.  Once the path is placed on the window's samples, :func:`hold_orientation` turns each sample's tool
to the orientation planned for its time, keeping the tool where the detour put it: per sample, Gauss–Newton steps
of least joint motion ``δ = J⁺ [p − p(q); −log₃(R(q)R*ᵀ)]`` (the 6×7 world-aligned tool Jacobian; the one free
direction of the 7-joint arm is left where the detour chose it).  The caller checks the result densely again.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

__all__ = ["hold_orientation", "near_orientations"]


def near_orientations(rotation: np.ndarray, planned: np.ndarray, tolerance: float) -> bool:
    """Whether ``rotation`` (3, 3) lies within ``tolerance`` (rad) of one of ``planned`` (K, 3, 3).

    The angle between two rotations is ``arccos((tr(AᵀB) − 1) / 2)``; the closest of the window's is taken.
    """
    cos = (np.einsum("kij,ij->k", planned, rotation) - 1.0) / 2.0
    return bool(float(cos.max()) >= np.cos(tolerance))


def hold_orientation(
    arm, Q: np.ndarray, rotations: np.ndarray, *, iterations: int = 6, tol: float = 1e-9
) -> np.ndarray:
    """Each sample's tool turned to its planned orientation, its position kept (least joint motion).

    Parameters
    ----------
    arm : robots.kinematics.ArmKinematics
    Q : ndarray, shape (K, nq)
        Joint samples (a detour placed on the window's times).
    rotations : ndarray, shape (K, 3, 3)
        The orientation planned for each sample.
    iterations : int
        Gauss–Newton steps per sample at most (stops earlier below ``tol`` in the 6-D error).

    Returns
    -------
    ndarray, shape (K, nq)
        Within the joint position limits (clipped); the first and last samples unchanged (the window's ends).
    """
    Q = np.asarray(Q, dtype=float)
    out = Q.copy()
    for k in range(1, Q.shape[0] - 1):
        q = Q[k].copy()
        p_goal = arm.fk(q).translation.copy()
        for _ in range(int(iterations)):
            pose = arm.fk(q)
            err = np.concatenate([p_goal - pose.translation, -pin.log3(pose.rotation @ rotations[k].T)])
            if float(np.abs(err).max()) < tol:
                break
            q = np.clip(q + np.linalg.pinv(arm.jacobian(q)) @ err, arm.lower, arm.upper)
        out[k] = q
    return out
