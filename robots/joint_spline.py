"""The continuous-time joint reference: a C² cubic spline through joint knots, and its exact limit extremes.

An executable joint trajectory is a list of knots ``(t_k, q_k)``; what the joint controller follows between them
is *this* spline (:class:`robots.panda.JointTrackingController`), so the planner checks its limits on the same
curve.  The spline is clamped: its velocity at the first and last knot is given (at rest by default), and it is
C² — positions, velocities and accelerations continuous, jerk piecewise constant.

On segment ``k`` (``τ = t − t_k ∈ [0, h_k]``) ``q(τ) = c₀τ³ + c₁τ² + c₂τ + c₃`` per joint, so

- the jerk ``6c₀`` is constant,
- the acceleration ``6c₀τ + 2c₁`` is linear: its extremes are at the knots,
- the velocity ``3c₀τ² + 2c₁τ + c₂`` is quadratic: its extremes are at the knots or at ``τ* = −c₁/(3c₀)``,
- the position's extremes are at the knots or at the roots of the velocity inside the segment.

:meth:`JointSpline.limit_excess` evaluates those exactly (no sampling).  Because the spline is linear in the knot
positions, :func:`spline_operators` gives the matrices mapping knots to velocities, accelerations and jerks — the
constraints of the planner's limit repair (:mod:`planning.joint_limits`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.interpolate import CubicSpline

from core.errors import ConfigurationError

__all__ = ["JointSpline", "LimitExcess", "spline_operators"]


def _check_knots(t: np.ndarray, q: np.ndarray) -> None:
    if t.ndim != 1 or t.size < 2:
        raise ConfigurationError(f"need at least two knot times in a 1-D array, got shape {t.shape}")
    if q.ndim != 2 or q.shape[0] != t.size:
        raise ConfigurationError(f"knots must have shape ({t.size}, nq), got {q.shape}")
    if np.any(np.diff(t) <= 0):
        raise ConfigurationError("knot times must be strictly increasing")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise ConfigurationError("knot times and positions must be finite")


@dataclass(frozen=True)
class LimitExcess:
    """Worst relative use of each limit by a spline: ``max |x| / x̄`` over joints and the whole duration.

    A value ≤ 1 means within the limit.  ``*_time`` and ``*_joint`` say where the worst one is; ``position`` is
    the largest excursion beyond the position range (rad, 0 when inside).
    """

    velocity: float
    acceleration: float
    jerk: float
    position: float
    velocity_time: float
    acceleration_time: float
    jerk_time: float
    velocity_joint: int
    acceleration_joint: int
    jerk_joint: int

    def within(self, scale: float = 1.0, tol: float = 1e-9, velocity_scale: float | None = None) -> bool:
        """Acceleration and jerk within ``scale`` of their limits, the velocity within ``velocity_scale``
        (default ``scale``), and the positions in range."""
        vs = scale if velocity_scale is None else velocity_scale
        return (self.velocity <= vs + tol and max(self.acceleration, self.jerk) <= scale + tol
                and self.position <= tol)  # fmt: skip

    def reasons(self, scale: float = 1.0, tol: float = 1e-9, velocity_scale: float | None = None) -> list[str]:
        """What :meth:`within` found broken, in words (joints numbered from 1)."""
        out = []
        vs = scale if velocity_scale is None else velocity_scale
        for name, value, when, joint, allowed in (
            ("velocity", self.velocity, self.velocity_time, self.velocity_joint, vs),
            ("acceleration", self.acceleration, self.acceleration_time, self.acceleration_joint, scale),
            ("jerk", self.jerk, self.jerk_time, self.jerk_joint, scale),
        ):
            if value > allowed + tol:
                out.append(
                    f"joint {joint + 1} reaches {value:.2f}x its {name} limit at t = {when:.2f} s on the "
                    f"interpolation the controller follows (allowed {allowed:.2f}x)"
                )
        if self.position > tol:
            out.append(f"the interpolated joints leave their position range by {self.position:.2e} rad")
        return out


class JointSpline:
    """C² cubic spline through joint knots, clamped to given end velocities.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Knot times (s), strictly increasing, T ≥ 2.
    q : ndarray, shape (T, nq)
        Joint positions at the knots (rad).
    start_velocity, end_velocity : ndarray, shape (nq,), optional
        Joint velocities at the first / last knot (default: zero, at rest).
    """

    def __init__(
        self,
        t: np.ndarray,
        q: np.ndarray,
        start_velocity: np.ndarray | None = None,
        end_velocity: np.ndarray | None = None,
    ) -> None:
        self.t = np.asarray(t, dtype=float).reshape(-1).copy()
        self.q = np.asarray(q, dtype=float).copy()
        _check_knots(self.t, self.q)
        nq = self.q.shape[1]
        v0 = np.zeros(nq) if start_velocity is None else np.asarray(start_velocity, dtype=float).reshape(nq)
        v1 = np.zeros(nq) if end_velocity is None else np.asarray(end_velocity, dtype=float).reshape(nq)
        self.start_velocity, self.end_velocity = v0.copy(), v1.copy()
        self._cs = CubicSpline(self.t, self.q, bc_type=((1, v0), (1, v1)))

    @property
    def nq(self) -> int:
        return int(self.q.shape[1])

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, q̇, q̈)`` at ``t`` (scalar → (nq,), array (n,) → (n, nq)); held at rest outside the knots' span."""
        ts = np.asarray(t, dtype=float)
        tc = np.clip(ts, self.t[0], self.t[-1])
        q, qd, qdd = self._cs(tc), self._cs(tc, 1), self._cs(tc, 2)
        outside = (ts < self.t[0]) | (ts > self.t[-1])
        if np.any(outside):
            qd, qdd = np.where(outside[..., None], 0.0, qd), np.where(outside[..., None], 0.0, qdd)
        return q, qd, qdd

    @property
    def coefficients(self) -> np.ndarray:
        """``(4, T−1, nq)``: ``c₀…c₃`` of ``q(τ) = c₀τ³ + c₁τ² + c₂τ + c₃`` on every segment."""
        return np.asarray(self._cs.c)

    def knot_velocities(self) -> np.ndarray:
        """``q̇`` at the knots, shape (T, nq)."""
        return np.asarray(self._cs(self.t, 1))

    def limit_excess(
        self,
        velocity_limit: np.ndarray,
        acceleration_limit: np.ndarray,
        jerk_limit: np.ndarray | None = None,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
    ) -> LimitExcess:
        """Exact worst relative velocity/acceleration/jerk and position-range excursion (see the module text).

        Parameters
        ----------
        velocity_limit, acceleration_limit : ndarray, shape (nq,)
        jerk_limit : ndarray, shape (nq,), optional
            Without: the jerk entry is 0.
        lower, upper : ndarray, shape (nq,), optional
            Position range; without: the position entry is 0.
        """
        c = self._cs.c  # (4, T-1, nq): c0 τ³ + c1 τ² + c2 τ + c3
        h = np.diff(self.t)[:, None]
        c0, c1, c2, c3 = c
        # velocity: knots and the vertex inside the segment
        v_start, v_end = c2, 3 * c0 * h**2 + 2 * c1 * h + c2
        with np.errstate(divide="ignore", invalid="ignore"):
            tau_v = np.where(np.abs(c0) > 1e-300, -c1 / (3 * c0), -1.0)
        inside = (tau_v > 0) & (tau_v < h)
        v_vertex = np.where(inside, 3 * c0 * tau_v**2 + 2 * c1 * tau_v + c2, 0.0)
        vel = np.stack([v_start, v_end, v_vertex])  # (3, T-1, nq)
        vel_tau = np.stack([np.zeros_like(h) + 0 * c0, h + 0 * c0, np.where(inside, tau_v, 0.0)])
        acc = np.stack([2 * c1, 6 * c0 * h + 2 * c1])
        acc_tau = np.stack([0 * c0, h + 0 * c0])
        jerk = 6 * c0
        t0 = self.t[:-1, None]

        def worst(values, taus, limit):
            r = np.abs(values) / np.asarray(limit, dtype=float)
            i = np.unravel_index(int(np.argmax(r)), r.shape)
            return float(r[i]), float(t0[i[-2], 0] + taus[i]), int(i[-1])

        v, vt, vj = worst(vel, vel_tau, velocity_limit)
        a, at, aj = worst(acc, acc_tau, acceleration_limit)
        if jerk_limit is not None:
            j, jt, jj = worst(jerk[None], (0 * c0)[None], jerk_limit)
        else:
            j, jt, jj = 0.0, float(self.t[0]), 0
        pos = 0.0
        if lower is not None or upper is not None:
            qs = [self.q[:-1], self.q[1:]]
            # roots of the velocity inside each segment: 3c0 τ² + 2c1 τ + c2 = 0
            A, B, C = 3 * c0, 2 * c1, c2
            disc = B**2 - 4 * A * C
            with np.errstate(divide="ignore", invalid="ignore"):
                sq = np.sqrt(np.clip(disc, 0.0, None))
                for sign in (1.0, -1.0):
                    r = np.where(np.abs(A) > 1e-300, (-B + sign * sq) / (2 * A), -C / np.where(B == 0, 1, B))
                    ok = (disc >= 0) & (r > 0) & (r < h)
                    rr = np.where(ok, r, 0.0)
                    qs.append(np.where(ok, c0 * rr**3 + c1 * rr**2 + c2 * rr + c3, c3))
            allq = np.stack(qs)
            if lower is not None:
                pos = max(pos, float((np.asarray(lower, dtype=float) - allq).max()))
            if upper is not None:
                pos = max(pos, float((allq - np.asarray(upper, dtype=float)).max()))
            pos = max(pos, 0.0)
        return LimitExcess(v, a, j, pos, vt, at, jt, vj, aj, jj)


def spline_operators(t: np.ndarray) -> dict[str, sp.csr_matrix]:
    """Linear maps from the knot positions of one joint (T,) to its clamped-at-rest spline's quantities.

    For a spline with zero end velocities, ``op[name] @ q`` gives: ``"velocity"`` at the knots (T,),
    ``"inner_velocity"`` and ``"inner_position"`` at a quarter, half and three quarters of every segment
    (3(T−1),, segment-major), ``"acceleration"`` at the knots (T,) — its extremes, since it is linear in
    between — and ``"jerk"`` per segment (T−1,).  Entries below 1e-12 (the spline's influence decays
    geometrically away from a knot) are dropped: the maps are sparse (CSR).

    Parameters
    ----------
    t : ndarray, shape (T,)

    Returns
    -------
    dict of str to ndarray
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    T = t.size
    if T < 2 or np.any(np.diff(t) <= 0):
        raise ConfigurationError("spline_operators needs T ≥ 2 strictly increasing knot times")
    cs = CubicSpline(t, np.eye(T), bc_type="clamped")  # column j: the spline of the j-th unit vector
    inner = (t[:-1, None] + np.array([0.25, 0.5, 0.75]) * np.diff(t)[:, None]).reshape(-1)

    def sparse(M: np.ndarray) -> sp.csr_matrix:
        return sp.csr_matrix(np.where(np.abs(M) > 1e-12, M, 0.0))

    return {
        "velocity": sparse(cs(t, 1)),
        "inner_velocity": sparse(cs(inner, 1)),
        "inner_position": sparse(cs(inner)),
        "acceleration": sparse(cs(t, 2)),
        "jerk": sparse(6.0 * cs.c[0]),
    }
