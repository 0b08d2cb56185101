"""Splicing a joint-space detour into the trajectory: re-timing, pulling back, smoothing, checking.

The OMPL path is placed on the window's timing (arc-length fractions of the original joint motion, blended with
uniform ones: :func:`retime`), pulled back towards the original IK joints wherever that stays valid
(:func:`pull_to_original`, so the tool returns to the planned path where no obstacle is in the way), then smoothed
by a banded least-squares filter (third differences, position and velocity continuity at both ends) with
decreasing smoothing until the spliced trajectory passes the dense whole-arm check with every sample's own
directional margin **and** the joint velocity and acceleration limits (backward and second finite differences, the
convention of :meth:`robots.kinematics.ArmKinematics.cartesian_to_joint`) and the tool's Cartesian limits
(:func:`fit_window`).
"""

from __future__ import annotations

import numpy as np

from planning.arm.collision import ArmCollisionChecker
from planning.arm.rates import joint_limit_violations
from planning.limits import limit_violations

__all__ = ["fit_window", "pull_to_original", "retime", "smooth_window"]


def retime(path: np.ndarray, original: np.ndarray) -> np.ndarray:
    """Place a joint path on a window's samples by arc-length fractions of the original joint motion.

    Parameters
    ----------
    path : ndarray, shape (n, nq)
    original : ndarray, shape (K, nq)
        The window's original joints (ends equal the path's).

    Returns
    -------
    ndarray, shape (K, nq)
    """
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    oseg = np.linalg.norm(np.diff(original, axis=0), axis=1)
    ocum = np.concatenate([[0.0], np.cumsum(oseg)])
    K = original.shape[0]
    # blend with uniform fractions so a pause of the original does not freeze the (longer) detour
    frac = 0.5 * (ocum / ocum[-1] if ocum[-1] > 1e-9 else np.linspace(0.0, 1.0, K)) + 0.5 * np.linspace(0, 1, K)
    s = frac * cum[-1]
    return np.column_stack([np.interp(s, cum, path[:, i]) for i in range(path.shape[1])])


def pull_to_original(
    target: np.ndarray,
    original: np.ndarray,
    checker: ArmCollisionChecker,
    margin: float,
    spread: np.ndarray,
    levels: int = 20,
    width: int = 5,
) -> np.ndarray:
    """Pull the re-timed detour back towards the original (IK) joints wherever that stays valid.

    Sample ``k`` becomes ``target_k + β_k (original_k − target_k)`` with ``β_k`` the largest of ``levels``
    values in [0, 1] for which the configuration keeps the planner's clearance and its own sample's chance
    margin, eroded and averaged over
    ``width`` samples so that neighbours move together (continuity).  Every configuration is re-checked by
    the caller's dense check; this only brings the tool back towards the demonstrated behaviour where the
    planner's path wandered off with no obstacle to avoid.

    Parameters
    ----------
    target, original : ndarray, shape (K, nq)
    checker : ArmCollisionChecker
    margin : float
        Deterministic clearance (m), the planner's (clearance + buffer).
    spread : ndarray, shape (K, 3, 3)
        ``z_k²Σ_k`` of each sample (each re-timed configuration knows its time, unlike a planner state).
    levels, width : int
        Number of ``β`` values tried; half-width (samples) of the erosion and averaging.

    Returns
    -------
    ndarray, shape (K, nq)
    """
    from scipy.ndimage import minimum_filter1d, uniform_filter1d

    K = target.shape[0]
    beta = np.zeros(K)
    done = np.zeros(K, dtype=bool)
    for level in np.linspace(1.0, 0.0, levels + 1)[:-1]:
        cand = target + level * (original - target)
        ok = (checker.clearance(cand, margin, spread) > 0.0) & ~done
        beta[ok] = level
        done |= ok
    beta = minimum_filter1d(beta, size=2 * width + 1, mode="nearest")
    beta = np.minimum(beta, uniform_filter1d(beta, size=2 * width + 1, mode="nearest"))
    beta[0] = beta[-1] = 0.0
    return target + beta[:, None] * (original - target)


def _tool_limit_excess(t, Qc, a, b, tool, arm) -> list[str]:
    """Cartesian limits the tool would break with ``fk(Qc)`` in the window (the way the result is scored)."""
    P, V, A, limits = tool
    T = P.shape[0]
    lo, hi = max(0, a - 6), min(T, b + 7)
    Pn = P[lo:hi].copy()
    Pn[a - lo : b + 1 - lo] = arm.tool_positions(Qc[a : b + 1])
    tl = t[lo:hi]
    Vf = np.gradient(Pn, tl, axis=0)
    Af = np.gradient(Vf, tl, axis=0)
    Vn, An = V[lo:hi].copy(), A[lo:hi].copy()
    grown = slice(max(a - 2 - lo, 0), min(b + 3 - lo, hi - lo))
    Vn[grown], An[grown] = Vf[grown], Af[grown]
    jerk = np.diff(An, axis=0) / np.diff(tl)[:, None]
    return limit_violations(Vn, An, limits, jerk=jerk, tol=1e-3)


def fit_window(t, Q, a, b, target, checker, m, S, arm, tool=None, held=None) -> tuple[np.ndarray | None, str]:
    """Smooth the re-timed detour into ``Q[a:b+1]``; the smoothest version passing collision and limits.

    With ``tool = (P, V, A, limits)`` the tool's Cartesian limits (of ``fk(joints)``, as it is scored) must
    hold too; with ``held = (rotations (b−a+1, 3, 3), angle)`` (the full pose) the tool must stay within
    ``angle`` (rad) of the orientation planned for each sample (smoothing in joint space turns it)."""
    T = Q.shape[0]
    lo, hi = max(0, a - 2), min(T - 1, b + 2)
    fixed = np.array([Q[max(a - 1, 0)], Q[a], Q[b], Q[min(b + 1, T - 1)]])
    last = "could not be smoothed"
    for lam in (1e-3, 1e-2, 1e-1, 1.0, 10.0, np.inf):
        Qc = Q.copy()
        Qc[a + 1 : b] = smooth_window(fixed, target[1:-1], lam)
        Qc[a + 1 : b] = np.clip(Qc[a + 1 : b], arm.lower, arm.upper)
        rep = checker.check_trajectory(Qc[lo : hi + 1], m[lo : hi + 1], S[lo : hi + 1])
        if not rep.collision_free:
            last = f"clips the arm's margin after re-timing (clearance {rep.min_clearance:.3f} m)"
            continue
        ve, ae = joint_limit_violations(t[lo : hi + 1], Qc[lo : hi + 1], arm.velocity_limit, arm.acceleration_limit)
        if ve > 1e-6 or ae > 1e-6:
            last = (
                f"exceeds the joint limits on the window's timing (velocity {100 * max(ve, 0):.0f} %, "
                f"acceleration {100 * max(ae, 0):.0f} % over); increase duration_scale"
            )
            continue
        if tool is not None and tool[3] is not None:
            excess = _tool_limit_excess(t, Qc, a, b, tool, arm)
            if excess:
                last = f"moves the tool beyond its limits ({excess[0]})"
                continue
        if held is not None:
            worst = _turned(arm, Qc[a : b + 1], held[0])
            if worst > held[1]:
                last = f"turns the tool {np.degrees(worst):.1f}° from its planned orientation"
                continue
        return Qc, ""
    return None, last


def _turned(arm, Q: np.ndarray, rotations: np.ndarray) -> float:
    """Largest angle (rad) between the tool's orientation at ``Q`` and the planned ``rotations``, sample by
    sample (``arccos((tr(R*ᵀR) − 1)/2)``)."""
    cos = [(float(np.trace(Rk.T @ arm.fk(q).rotation)) - 1.0) / 2.0 for q, Rk in zip(Q, rotations)]
    return float(np.arccos(np.clip(min(cos), -1.0, 1.0)))


def _third_differences(n_free: int) -> np.ndarray:
    """Third-difference operator on ``n_free`` free samples with two fixed samples at each end, (n+1, n+4)."""
    n_ext = n_free + 4
    D = np.zeros((n_ext - 3, n_ext))
    for i in range(n_ext - 3):
        D[i, i : i + 4] = (-1.0, 3.0, -3.0, 1.0)
    return D


def smooth_window(Q_ext_fixed: np.ndarray, target: np.ndarray, lam: float) -> np.ndarray:
    """Smooth the free samples of a window.

    Parameters
    ----------
    Q_ext_fixed : ndarray, shape (4, nq)
        ``q_{a−1}, q_a, q_b, q_{b+1}`` (kept: position and velocity continuity at both ends).
    target : ndarray, shape (n, nq)
        The re-timed detour at the free samples ``a+1 … b−1``.
    lam : float
        Weight of the tracking term (``inf``: no smoothing).

    Returns
    -------
    ndarray, shape (n, nq)
    """
    n = target.shape[0]
    if not np.isfinite(lam) or n == 0:
        return target.copy()
    D = _third_differences(n)
    free = np.arange(2, n + 2)
    fixed = np.array([0, 1, n + 2, n + 3])
    Df, Dx = D[:, free], D[:, fixed]
    A = Df.T @ Df + lam * np.eye(n)
    rhs = lam * target - Df.T @ (Dx @ Q_ext_fixed)
    return np.linalg.solve(A, rhs)
