"""The tool's orientation in a plan: the skill's (goal-conditioned) orientation carried onto the plan's time base,
its angular-rate checks, and angle errors between rotations.

The planner optimises positions; the orientation is the skill's own (``Skill.generate(goal_orientation=…)``,
learned in the tangent space of each phase's mean rotation), resampled on the executable trajectory's samples:
the plan's time is mapped onto the reference's proportionally (a stretched plan stretches the orientation with
it, as :func:`planning.scoring.score` does for the positions) and the quaternions are interpolated by slerp.
The angular velocity is the world-frame rate ``ω_k = log(R_{k+1} R_kᵀ) / Δt`` averaged over the two sides of each
sample; ``PlanRequest.orientation_limits`` (a :class:`planning.limits.Limits` in rad/s, rad/s², rad/s³ per world
axis) is checked on it and on its finite differences.  The Panda then follows the pose with an orientation task
in its IK (:mod:`robots.kinematics`, :mod:`planning.arm`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from core.errors import ConfigurationError
from planning.limits import Limits

__all__ = [
    "orientation_on",
    "angular_velocity",
    "angle_between_deg",
    "orientation_limit_violations",
    "check_quaternion",
]


def check_quaternion(q, name: str = "goal_orientation") -> np.ndarray:
    """A unit quaternion ``[x, y, z, w]`` from 4 finite numbers of non-zero norm; a clear error otherwise."""
    try:
        arr = np.asarray(q, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name} must be 4 numbers [x, y, z, w], got {q!r}") from None
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        raise ConfigurationError(f"{name} must be 4 finite numbers [x, y, z, w], got {np.asarray(q).tolist()}")
    norm = float(np.linalg.norm(arr))
    if norm < 1e-9:
        raise ConfigurationError(f"{name} has norm {norm:.3g}, which is not a rotation")
    return arr / norm


def angular_velocity(t: np.ndarray, quaternions: np.ndarray) -> np.ndarray:
    """World-frame angular velocity (T, 3), rad/s: ``log(R_{k+1}R_kᵀ)/Δt`` averaged over both sides of a sample."""
    t = np.asarray(t, dtype=float)
    R = Rotation.from_quat(np.asarray(quaternions, dtype=float))
    if t.size < 2:
        return np.zeros((t.size, 3))
    step = (R[1:] * R[:-1].inv()).as_rotvec() / np.diff(t)[:, None]
    out = np.empty((t.size, 3))
    out[0], out[-1] = step[0], step[-1]
    out[1:-1] = 0.5 * (step[:-1] + step[1:])
    return out


def orientation_on(
    t_out: np.ndarray, t_ref: np.ndarray, quaternions: np.ndarray, ease: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """The reference's orientation on the plan's samples, at rest at both ends; and its angular velocity.

    The plan's time ``u = (t − t₀)/T ∈ [0, 1]`` maps onto the reference's by ``τ(u)`` whose rate is the trapezoid
    ``τ' = c·min(1, u/e, (1 − u)/e)``, ``c = 1/(1 − e)``, ``e = min(ease/T, 1/4)``: proportional in between
    (``c`` times, slightly faster), easing in and out over ``ease`` seconds so the orientation starts and ends
    at rest like the positions (the skill's own orientation need not: its ends are conditioned on positions'
    rest only) — a joint trajectory that must stop turning at its last knot would otherwise break the joints'
    acceleration limits there.  Then slerp.

    Parameters
    ----------
    t_out : ndarray, shape (T,)
        The plan's sample times.
    t_ref : ndarray, shape (T_ref,)
    quaternions : ndarray, shape (T_ref, 4)
        The reference's orientation, ``[x, y, z, w]``.

    Returns
    -------
    quaternions : ndarray, shape (T, 4)
        Sign-continuous.
    angular_velocity : ndarray, shape (T, 3)
    """
    t_out = np.asarray(t_out, dtype=float)
    t_ref = np.asarray(t_ref, dtype=float)
    nominal, total = float(t_ref[-1] - t_ref[0]), float(t_out[-1] - t_out[0])
    u = (t_out - t_out[0]) / total if total > 0 else np.zeros_like(t_out)
    e = min(float(ease) / total, 0.25) if total > 0 and ease > 0 else 0.0
    if e > 0:
        c = 1.0 / (1.0 - e)
        tau = np.where(u < e, c * u**2 / (2 * e), np.where(u > 1 - e, 1 - c * (1 - u) ** 2 / (2 * e), c * (u - e / 2)))
    else:
        tau = u
    tq = np.clip(t_ref[0] + tau * nominal, t_ref[0], t_ref[-1])
    q = Slerp(t_ref, Rotation.from_quat(np.asarray(quaternions, dtype=float)))(tq).as_quat()
    # sign continuity (q and −q are one rotation; neighbours on the same hemisphere)
    for k in range(1, q.shape[0]):
        if float(q[k] @ q[k - 1]) < 0.0:
            q[k] = -q[k]
    return q, angular_velocity(t_out, q)


def angle_between_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle (degrees) of ``R_a R_bᵀ`` per sample, for rotation matrices (T, 3, 3) or quaternions (T, 4)."""

    def rot(x):
        x = np.asarray(x, dtype=float)
        return Rotation.from_quat(x) if x.shape[-1] == 4 else Rotation.from_matrix(x)

    return np.degrees(np.linalg.norm((rot(R_a) * rot(R_b).inv()).as_rotvec(), axis=-1))


def orientation_limit_violations(t: np.ndarray, omega: np.ndarray, limits: Limits | None) -> list[str]:
    """Angular velocity/acceleration/jerk (finite differences) beyond ``limits`` (rad/s, rad/s², rad/s³), in words."""
    if limits is None or t.size < 2:
        return []
    wmax, amax, jmax = limits.arrays(3)
    alpha = np.gradient(omega, t, axis=0)
    jerk = np.gradient(alpha, t, axis=0)
    out = []
    for name, values, bound, unit in (
        ("angular velocity", omega, wmax, "rad/s"),
        ("angular acceleration", alpha, amax, "rad/s²"),
        ("angular jerk", jerk, jmax, "rad/s³"),
    ):
        peak = np.abs(values).max(axis=0)
        for axis in np.flatnonzero(peak > bound * (1 + 1e-3)):
            k = int(np.argmax(np.abs(values[:, axis])))
            out.append(
                f"the tool's {name} about axis {'xyz'[axis]} reaches {peak[axis]:.3g} {unit} at t = {t[k]:.2f} s "
                f"(limit {bound[axis]:.3g}); raise orientation_limits or increase duration_scale"
            )
    return out
