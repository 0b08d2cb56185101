"""Kinematic limits and their enforcement with the Community edition of Ruckig.

Ruckig's Community edition computes time-optimal (or duration-synchronised) jerk-limited trajectories between
two full kinematic states; intermediate waypoints are a Pro feature, and constructing ``Ruckig`` with a
waypoint capacity makes it call a third-party cloud service.  This module never does that.  Instead a dense
trajectory (the optimiser's output) is enforced by **chaining state-to-state segments**:

1. Pick waypoints every ``stride`` samples (plus the last sample).
2. Each waypoint's target state ``(p, v, a)`` is the optimiser's own state there, projected into the limits
   (``|v| ≤ v_max``, ``|a| ≤ a_max`` and ``|v| + a²/(2j) ≤ v_max``: braking the acceleration to zero, forwards
   or backwards in time, must not cross the velocity limit, or Ruckig rejects the target).  The last waypoint
   is the goal at rest.
3. Each segment starts exactly at the previous segment's target state (C² continuity) and is computed with
   ``minimum_duration`` set to the optimiser's time between the waypoints, so the timing of the learned phases
   is kept whenever the limits allow; when they do not, Ruckig returns a longer segment and the trajectory is
   reported as *stretched*.

Every segment satisfies the velocity, acceleration and jerk limits exactly (Ruckig's guarantee), so the
sampled trajectory does too — finite differences of a function are weighted averages of its derivatives.
Ruckig does **not** enforce position limits: :func:`position_limit_violations` checks them.

Chaining with ``minimum_duration`` makes Ruckig's duration-synchronised profiles run the jerk at ±j_max
inside each segment (bang-bang jerk, stepped velocities).  :func:`certify_piecewise_cubic` — what
:func:`planning.plan` uses by default — keeps a jerk-limited optimiser solution instead wherever Ruckig
certifies it (the piece is within the limits and Ruckig's time-optimal duration between its end states fits in
the segment's time) and uses Ruckig's profiles only for the segments that are not certified.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import ruckig

from core.errors import ConfigurationError

__all__ = [
    "Limits",
    "LimitedTrajectory",
    "CertifiedTrajectory",
    "enforce_limits",
    "certify_piecewise_cubic",
    "position_limit_violations",
    "limit_violations",
]


def _per_axis(value: float | Sequence[float] | np.ndarray | None, n_dims: int, name: str) -> np.ndarray:
    if value is None:
        return np.full(n_dims, np.inf)
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n_dims, float(arr))
    if arr.shape != (n_dims,):
        raise ConfigurationError(
            f"{name} limit must be a scalar or have {n_dims} entries, got shape {arr.shape}"
        )
    if np.any(np.isnan(arr)) or np.any(arr <= 0):
        raise ConfigurationError(
            f"{name} limits must be positive (use None for no limit), got {arr.tolist()}"
        )
    return arr


@dataclass(frozen=True)
class Limits:
    """Symmetric per-axis (or per-joint) kinematic limits; ``None`` means unlimited.

    Parameters
    ----------
    velocity, acceleration, jerk : float or sequence of float or None
        Scalar (all axes) or one value per axis.
    position_lower, position_upper : sequence of float or None
        Optional workspace / joint-range bounds (checked, not enforced by Ruckig).
    """

    velocity: float | Sequence[float] | None = None
    acceleration: float | Sequence[float] | None = None
    jerk: float | Sequence[float] | None = None
    position_lower: Sequence[float] | None = None
    position_upper: Sequence[float] | None = None

    def arrays(self, n_dims: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(v_max, a_max, j_max)``, each (n_dims,), ``inf`` where unlimited; validates the values."""
        return (
            _per_axis(self.velocity, n_dims, "velocity"),
            _per_axis(self.acceleration, n_dims, "acceleration"),
            _per_axis(self.jerk, n_dims, "jerk"),
        )

    def position_bounds(self, n_dims: int) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)``, each (n_dims,), ``∓inf`` where not given."""
        lo = (
            np.full(n_dims, -np.inf)
            if self.position_lower is None
            else np.asarray(self.position_lower, float)
        )
        hi = (
            np.full(n_dims, np.inf) if self.position_upper is None else np.asarray(self.position_upper, float)
        )
        if lo.shape != (n_dims,) or hi.shape != (n_dims,):
            raise ConfigurationError(f"position bounds must have {n_dims} entries each")
        if np.any(lo >= hi):
            raise ConfigurationError("position_lower must be below position_upper on every axis")
        return lo, hi

    def to_dict(self) -> dict:
        """JSON-ready dict (``None`` for unlimited)."""

        def conv(v):
            if v is None:
                return None
            arr = np.asarray(v, dtype=float)
            return float(arr) if arr.ndim == 0 else arr.tolist()

        return {
            "velocity": conv(self.velocity),
            "acceleration": conv(self.acceleration),
            "jerk": conv(self.jerk),
            "position_lower": conv(self.position_lower),
            "position_upper": conv(self.position_upper),
        }


@dataclass(frozen=True)
class LimitedTrajectory:
    """Result of :func:`enforce_limits`.

    Attributes
    ----------
    success : bool
        Every segment was computed.
    status : str
        ``"ok"``, ``"stretched"`` (limits forced longer segments) or ``"failed: ..."``.
    t : ndarray, shape (T,)
    position, velocity, acceleration : ndarray, shape (T, d)
        Sampled from Ruckig's analytic segments.
    duration : float
    nominal_duration : float
        Duration the input asked for.
    segment_durations : ndarray, shape (S,)
    waypoint_indices : ndarray, shape (S + 1,)
        Indices in the input that served as waypoints.
    adjusted_waypoints : int
        How many waypoint targets had to be projected into the limits.
    solve_time : float
        Wall-clock seconds spent in Ruckig.
    reasons : list of str
    """

    success: bool
    status: str
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    duration: float
    nominal_duration: float
    segment_durations: np.ndarray
    waypoint_indices: np.ndarray
    adjusted_waypoints: int
    solve_time: float
    reasons: list[str] = field(default_factory=list)


def _project_target(v: np.ndarray, a: np.ndarray, vmax: np.ndarray, amax: np.ndarray, jmax: np.ndarray):
    """Clip a target (v, a) so Ruckig can reach it without crossing the velocity limit afterwards."""
    v_c = np.clip(v, -0.98 * vmax, 0.98 * vmax)
    a_c = np.clip(a, -0.98 * amax, 0.98 * amax)
    finite_j = np.isfinite(jmax) & np.isfinite(vmax)
    # the velocity reached when braking the acceleration to zero: |v| + a²/(2j) must stay inside v_max
    with np.errstate(invalid="ignore"):
        room = np.where(
            finite_j,
            np.sqrt(np.clip(2.0 * jmax * (0.98 * vmax - np.abs(v_c)), 0.0, None)),
            np.inf,
        )
    # either sign: with a and v alike the velocity overshoots afterwards, with opposite signs it must have
    # been larger before (Ruckig rejects both)
    a_c = np.where(finite_j, np.clip(a_c, -room, room), a_c)
    changed = bool(np.any(np.abs(v_c - v) > 1e-12) or np.any(np.abs(a_c - a) > 1e-12))
    return v_c, a_c, changed


def enforce_limits(
    t: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    acceleration: np.ndarray,
    limits: Limits,
    *,
    stride: int = 5,
    dt: float | None = None,
    end_at_rest: bool = True,
) -> LimitedTrajectory:
    """Make a dense trajectory executable under velocity/acceleration/jerk limits by chaining Ruckig segments.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Increasing sample times of the input.
    position, velocity, acceleration : ndarray, shape (T, d)
        The trajectory to follow (e.g. the MPC solution); its first state is the start state.
    limits : Limits
    stride : int
        Waypoint spacing in input samples.
    dt : float, optional
        Output sample period (default: the input's mean period).
    end_at_rest : bool
        Target zero velocity and acceleration at the last waypoint.

    Returns
    -------
    LimitedTrajectory
        ``success=False`` with the Ruckig error when a segment cannot be computed.
    """
    import time

    t = np.asarray(t, dtype=float)
    position = np.asarray(position, dtype=float)
    velocity = np.asarray(velocity, dtype=float)
    acceleration = np.asarray(acceleration, dtype=float)
    if position.ndim != 2 or t.shape != (position.shape[0],):
        raise ConfigurationError(f"t (T,) and position (T, d) disagree: {t.shape} vs {position.shape}")
    if velocity.shape != position.shape or acceleration.shape != position.shape:
        raise ConfigurationError("velocity and acceleration must have the shape of position")
    if position.shape[0] < 2 or np.any(np.diff(t) <= 0):
        raise ConfigurationError("need at least two samples with strictly increasing times")
    if stride < 1:
        raise ConfigurationError(f"stride must be >= 1, got {stride}")
    T, d = position.shape
    vmax, amax, jmax = limits.arrays(d)
    dt = float(np.mean(np.diff(t))) if dt is None else float(dt)
    if dt <= 0:
        raise ConfigurationError(f"dt must be positive, got {dt}")

    idx = list(range(0, T, stride))
    if idx[-1] != T - 1:
        if T - 1 - idx[-1] < max(1, stride // 2) and len(idx) > 1:
            idx[-1] = T - 1
        else:
            idx.append(T - 1)
    idx_arr = np.asarray(idx)

    otg = ruckig.Ruckig(d)  # degrees of freedom only: never a waypoint capacity (see module docstring)
    inp = ruckig.InputParameter(d)
    inp.max_velocity = vmax.tolist()
    inp.max_acceleration = amax.tolist()
    inp.max_jerk = jmax.tolist()

    v0, a0, _ = _project_target(velocity[0], acceleration[0], vmax, amax, jmax)
    cur_p, cur_v, cur_a = position[0].copy(), v0, a0
    segments: list[ruckig.Trajectory] = []
    durations: list[float] = []
    adjusted = 0
    reasons: list[str] = []
    t0 = time.perf_counter()
    for s in range(len(idx_arr) - 1):
        j = idx_arr[s + 1]
        last = s == len(idx_arr) - 2
        if last and end_at_rest:
            tv, ta, changed = np.zeros(d), np.zeros(d), False
        else:
            tv, ta, changed = _project_target(velocity[j], acceleration[j], vmax, amax, jmax)
        adjusted += int(changed)
        inp.current_position = cur_p.tolist()
        inp.current_velocity = cur_v.tolist()
        inp.current_acceleration = cur_a.tolist()
        inp.target_position = position[j].tolist()
        inp.target_velocity = tv.tolist()
        inp.target_acceleration = ta.tolist()
        inp.minimum_duration = float(t[j] - t[idx_arr[s]])
        traj = ruckig.Trajectory(d)
        try:
            res = otg.calculate(inp, traj)
        except ruckig.RuckigError as exc:
            res, msg = None, str(exc).strip()
        else:
            msg = str(res)
        if res not in (ruckig.Result.Working, ruckig.Result.Finished):
            solve_time = time.perf_counter() - t0
            reasons.append(f"Ruckig could not compute segment {s} (samples {idx_arr[s]}–{j}): {msg}")
            empty = np.zeros((0, d))
            return LimitedTrajectory(
                success=False,
                status=f"failed: {msg}",
                t=np.zeros(0),
                position=empty,
                velocity=empty,
                acceleration=empty,
                duration=float("nan"),
                nominal_duration=float(t[-1] - t[0]),
                segment_durations=np.asarray(durations),
                waypoint_indices=idx_arr,
                adjusted_waypoints=adjusted,
                solve_time=solve_time,
                reasons=reasons,
            )
        segments.append(traj)
        durations.append(float(traj.duration))
        cur_p, cur_v, cur_a = position[j].copy(), tv, ta
    solve_time = time.perf_counter() - t0

    durations_arr = np.asarray(durations)
    starts = np.concatenate([[0.0], np.cumsum(durations_arr)[:-1]])
    total = float(durations_arr.sum())
    n_out = int(np.floor(total / dt + 1e-9)) + 1
    t_out = np.arange(n_out) * dt
    if total - t_out[-1] > 1e-9:
        t_out = np.append(t_out, total)
    pos = np.empty((t_out.size, d))
    vel = np.empty_like(pos)
    acc = np.empty_like(pos)
    seg_of = np.clip(np.searchsorted(starts, t_out, side="right") - 1, 0, len(segments) - 1)
    for i, (tau, sidx) in enumerate(zip(t_out, seg_of)):
        local = min(max(tau - starts[sidx], 0.0), durations_arr[sidx])
        p, v, a = segments[sidx].at_time(local)
        pos[i], vel[i], acc[i] = p, v, a
    nominal = float(t[-1] - t[0])
    stretched = total > nominal + 1e-6
    if stretched:
        reasons.append(
            f"limits lengthened the trajectory from {nominal:.3f} s to {total:.3f} s; raise the limits or "
            "increase duration_scale"
        )
    return LimitedTrajectory(
        success=True,
        status="stretched" if stretched else "ok",
        t=t_out + t[0],
        position=pos,
        velocity=vel,
        acceleration=acc,
        duration=total,
        nominal_duration=nominal,
        segment_durations=durations_arr,
        waypoint_indices=idx_arr,
        adjusted_waypoints=adjusted,
        solve_time=solve_time,
        reasons=reasons,
    )


def position_limit_violations(position: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> list[str]:
    """Human-readable list of axes whose positions leave ``[lower, upper]`` (Ruckig does not check this)."""
    position = np.asarray(position, dtype=float)
    reasons = []
    for axis in range(position.shape[1]):
        lo_v = position[:, axis].min() - lower[axis]
        hi_v = position[:, axis].max() - upper[axis]
        if lo_v < -1e-9:
            reasons.append(f"axis {axis} goes {-lo_v:.3g} below its lower position limit {lower[axis]:.3g}")
        if hi_v > 1e-9:
            reasons.append(f"axis {axis} goes {hi_v:.3g} above its upper position limit {upper[axis]:.3g}")
    return reasons


def limit_violations(
    velocity: np.ndarray,
    acceleration: np.ndarray,
    limits: Limits,
    *,
    jerk: np.ndarray | None = None,
    tol: float = 1e-6,
) -> list[str]:
    """Human-readable list of velocity/acceleration/jerk limits exceeded by more than ``tol`` (relative)."""
    velocity = np.asarray(velocity, dtype=float)
    vmax, amax, jmax = limits.arrays(velocity.shape[1])
    reasons = []
    checks = [("velocity", velocity, vmax), ("acceleration", np.asarray(acceleration, dtype=float), amax)]
    if jerk is not None:
        checks.append(("jerk", np.asarray(jerk, dtype=float), jmax))
    for name, values, bound in checks:
        peak = np.max(np.abs(values), axis=0)
        for axis in np.nonzero(peak > bound * (1 + tol) + 1e-12)[0]:
            reasons.append(f"{name} on axis {axis} reaches {peak[axis]:.4g} > limit {bound[axis]:.4g}")
    return reasons


@dataclass(frozen=True)
class CertifiedTrajectory:
    """Result of :func:`certify_piecewise_cubic`.

    Attributes
    ----------
    success : bool
        Every segment was certified or replaced by a Ruckig profile.
    status : str
        ``"ok"`` (every segment certified), ``"repaired"`` (some replaced, timing kept), ``"stretched"``
        (some replaced and longer) or ``"failed: ..."``.
    t : ndarray, shape (T,)
    position, velocity, acceleration : ndarray, shape (T, d)
    jerk : ndarray, shape (T, d)
        Analytic jerk at the samples (piecewise constant on certified segments, Ruckig's on replaced ones).
    duration, nominal_duration : float
    certified : ndarray of bool, shape (S,)
        Which of the S input segments are sampled from the input polynomial.
    ruckig_durations : ndarray, shape (S,)
        Ruckig's time-optimal duration of each segment (state to state, no minimum duration).
    segment_durations : ndarray, shape (S,)
        Durations in the output (the input's where certified).
    solve_time : float
    reasons : list of str
    """

    success: bool
    status: str
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    duration: float
    nominal_duration: float
    certified: np.ndarray
    ruckig_durations: np.ndarray
    segment_durations: np.ndarray
    solve_time: float
    reasons: list[str] = field(default_factory=list)


def _segment_within_limits(
    v0: np.ndarray, a0: np.ndarray, j: np.ndarray, h: float, vmax: np.ndarray, amax: np.ndarray,
    jmax: np.ndarray, rtol: float,
) -> bool:
    """Whether the constant-jerk piece ``(v0, a0, j)`` over ``[0, h]`` keeps |v|, |a|, |j| within the limits."""
    v1 = v0 + a0 * h + 0.5 * j * h * h
    a1 = a0 + j * h
    ok = np.all(np.abs(j) <= jmax * (1 + rtol)) and np.all(np.abs(a0) <= amax * (1 + rtol))
    ok = ok and np.all(np.abs(a1) <= amax * (1 + rtol))  # acceleration is linear: its ends bound it
    ok = ok and np.all(np.abs(v0) <= vmax * (1 + rtol)) and np.all(np.abs(v1) <= vmax * (1 + rtol))
    if not ok:
        return False
    # velocity is quadratic: its extremum inside the piece, where the acceleration crosses zero
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(np.abs(j) > 0, -a0 / j, -1.0)
    inside = (tau > 0) & (tau < h)
    v_ext = v0 + a0 * tau + 0.5 * j * tau * tau
    if not np.all(~inside | (np.abs(v_ext) <= vmax * (1 + rtol))):
        return False
    # the end state must leave room to brake the acceleration before the velocity limit (a Ruckig profile may
    # have to start there when the next segment is not certified): |v| + a²/(2 j_max) ≤ v_max when a pushes v out
    with np.errstate(invalid="ignore"):
        overshoot = np.where((a1 * v1 > 0) & np.isfinite(jmax), np.abs(v1) + a1 * a1 / (2.0 * jmax), 0.0)
    return bool(np.all(overshoot <= vmax * (1 + rtol)))


def certify_piecewise_cubic(
    t: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    acceleration: np.ndarray,
    jerk: np.ndarray,
    limits: Limits,
    *,
    dt: float,
    rtol: float = 1e-9,
) -> CertifiedTrajectory:
    """Keep a smooth piecewise-cubic trajectory where Ruckig certifies it; replace only the segments it does not.

    The input is the jerk-limited optimiser's exact solution: knot states ``(p_k, v_k, a_k)`` at times ``t_k``
    and a constant jerk ``j_k`` on ``[t_k, t_{k+1}]``.  Segment ``k`` is **certified** when

    1. the piece itself keeps ``|j| ≤ j_max``, ``|a| ≤ a_max`` (linear: checked at both ends) and ``|v| ≤ v_max``
       (quadratic: checked at both ends and at its extremum), and its end state can still brake the
       acceleration before the velocity limit (``|v| + a²/(2j_max) ≤ v_max`` when ``a`` pushes ``v`` outwards),
       so a Ruckig profile starting there can keep the limits, and
    2. Ruckig's time-optimal duration from state ``k`` to state ``k + 1`` under the same limits does not exceed
       the segment's time ``t_{k+1} − t_k`` (Community Ruckig, ``Ruckig(d)``: no waypoint capacity).

    Certified segments are sampled from the piece (so the jerk stays the optimiser's, not bang-bang).  A segment
    that is not certified is replaced by Ruckig's duration-synchronised profile from the current state to the
    next knot state (projected into the limits, see :func:`enforce_limits`) with ``minimum_duration`` set to
    the segment's time: it keeps the timing when the limits allow and is longer otherwise (*stretched*).
    When a replaced segment had to reach a projected target, the next segment starts from that state and is
    replaced as well, until a knot is reached exactly.

    Parameters
    ----------
    t : ndarray, shape (S + 1,)
        Knot times.
    position, velocity, acceleration : ndarray, shape (S + 1, d)
        Knot states.
    jerk : ndarray, shape (S, d)
        Constant jerk of each segment.
    limits : Limits
    dt : float
        Output sample period.
    rtol : float
        Relative tolerance of the limit checks.

    Returns
    -------
    CertifiedTrajectory
        ``success=False`` with Ruckig's error when a replacement cannot be computed.
    """
    import time

    t = np.asarray(t, dtype=float)
    position = np.asarray(position, dtype=float)
    velocity = np.asarray(velocity, dtype=float)
    acceleration = np.asarray(acceleration, dtype=float)
    jerk = np.asarray(jerk, dtype=float)
    if position.ndim != 2 or t.shape != (position.shape[0],) or position.shape[0] < 2:
        raise ConfigurationError(f"t (S+1,) and position (S+1, d) disagree: {t.shape} vs {position.shape}")
    S, d = position.shape[0] - 1, position.shape[1]
    if velocity.shape != position.shape or acceleration.shape != position.shape or jerk.shape != (S, d):
        raise ConfigurationError("velocity/acceleration must be (S+1, d) and jerk (S, d)")
    if np.any(np.diff(t) <= 0) or not dt > 0:
        raise ConfigurationError("knot times must increase strictly and dt must be positive")
    vmax, amax, jmax = limits.arrays(d)
    h = np.diff(t)
    t0 = time.perf_counter()
    otg = ruckig.Ruckig(d)  # degrees of freedom only: never a waypoint capacity (see module docstring)
    inp = ruckig.InputParameter(d)
    inp.max_velocity = vmax.tolist()
    inp.max_acceleration = amax.tolist()
    inp.max_jerk = jmax.tolist()
    traj = ruckig.Trajectory(d)

    def calculate(p0, v0, a0, p1, v1, a1, minimum):
        inp.current_position, inp.current_velocity, inp.current_acceleration = p0, v0, a0
        inp.target_position, inp.target_velocity, inp.target_acceleration = p1, v1, a1
        inp.minimum_duration = minimum
        out = ruckig.Trajectory(d)
        try:
            res = otg.calculate(inp, out)
        except ruckig.RuckigError as exc:
            return None, str(exc).strip()
        if res not in (ruckig.Result.Working, ruckig.Result.Finished):
            return None, str(res)
        return out, ""

    certified = np.zeros(S, dtype=bool)
    ruckig_min = np.full(S, np.nan)
    pl, vl, al = position.tolist(), velocity.tolist(), acceleration.tolist()
    # the piece must actually join its knots (e.g. a goal state pinned to rest exactly, beyond the solver's
    # tolerance): otherwise Ruckig connects them
    hh = h[:, None]
    p_end = position[:-1] + velocity[:-1] * hh + 0.5 * acceleration[:-1] * hh**2 + jerk * hh**3 / 6.0
    v_end = velocity[:-1] + acceleration[:-1] * hh + 0.5 * jerk * hh**2
    a_end = acceleration[:-1] + jerk * hh
    joined = (
        np.all(np.abs(p_end - position[1:]) <= 1e-9, axis=1)
        & np.all(np.abs(v_end - velocity[1:]) <= 1e-9, axis=1)
        & np.all(np.abs(a_end - acceleration[1:]) <= 1e-9, axis=1)
    )
    for k in range(S):
        if not joined[k]:
            continue
        if not _segment_within_limits(velocity[k], acceleration[k], jerk[k], h[k], vmax, amax, jmax, rtol):
            continue
        inp.minimum_duration = None
        inp.current_position, inp.current_velocity, inp.current_acceleration = pl[k], vl[k], al[k]
        inp.target_position, inp.target_velocity, inp.target_acceleration = pl[k + 1], vl[k + 1], al[k + 1]
        try:
            res = otg.calculate(inp, traj)
        except ruckig.RuckigError:
            continue
        if res in (ruckig.Result.Working, ruckig.Result.Finished):
            ruckig_min[k] = float(traj.duration)
            certified[k] = ruckig_min[k] <= h[k] * (1 + 1e-9) + 1e-12

    # replacements: Ruckig profiles where not certified, chained through (projected) knot states
    replaced: dict[int, ruckig.Trajectory] = {}
    durations = h.copy()
    reasons: list[str] = []
    cur = None  # state the next segment must start from when it differs from the knot
    for k in range(S):
        if certified[k] and cur is None:
            continue
        certified[k] = False
        p0, v0, a0 = (position[k], velocity[k], acceleration[k]) if cur is None else cur
        if k == S - 1:
            tv, ta, changed = velocity[k + 1], acceleration[k + 1], False
        else:
            tv, ta, changed = _project_target(velocity[k + 1], acceleration[k + 1], vmax, amax, jmax)
        seg, msg = calculate(
            p0.tolist(), v0.tolist(), a0.tolist(), pl[k + 1], tv.tolist(), ta.tolist(), float(h[k])
        )
        if seg is None:
            reasons.append(f"Ruckig could not compute segment {k} (t = {t[k]:.2f}–{t[k + 1]:.2f} s): {msg}")
            empty = np.zeros((0, d))
            return CertifiedTrajectory(
                False, f"failed: {msg}", np.zeros(0), empty, empty, empty, empty, float("nan"),
                float(t[-1] - t[0]), certified, ruckig_min, durations, time.perf_counter() - t0, reasons,
            )
        replaced[k] = seg
        durations[k] = float(seg.duration)
        cur = (position[k + 1].copy(), tv, ta) if changed else None
    solve_time = time.perf_counter() - t0

    starts = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
    total = float(durations.sum())
    n_out = int(np.floor(total / dt + 1e-9)) + 1
    t_out = np.arange(n_out) * dt
    if total - t_out[-1] > 1e-9:
        t_out = np.append(t_out, total)
    seg_of = np.clip(np.searchsorted(starts, t_out, side="right") - 1, 0, S - 1)
    tau = np.clip(t_out - starts[seg_of], 0.0, durations[seg_of])[:, None]
    p0, v0, a0, jj = position[seg_of], velocity[seg_of], acceleration[seg_of], jerk[seg_of]
    pos = p0 + v0 * tau + 0.5 * a0 * tau**2 + jj * tau**3 / 6.0
    vel = v0 + a0 * tau + 0.5 * jj * tau**2
    acc = a0 + jj * tau
    jrk = jj.copy()
    for k, seg in replaced.items():
        for i in np.nonzero(seg_of == k)[0]:
            local = min(max(float(t_out[i] - starts[k]), 0.0), durations[k])
            p, v, a = seg.at_time(local)
            pos[i], vel[i], acc[i] = p, v, a
            # jerk from the profile's piecewise-constant jerk: a central difference of its acceleration
            e = 1e-6 * max(durations[k], 1e-9)
            lo, hi = max(local - e, 0.0), min(local + e, durations[k])
            jrk[i] = (np.asarray(seg.at_time(hi)[2]) - np.asarray(seg.at_time(lo)[2])) / max(hi - lo, 1e-15)
    # the last sample is the last knot exactly (rounding of the sum of durations)
    if S - 1 not in replaced:
        pos[-1], vel[-1], acc[-1] = position[-1], velocity[-1], acceleration[-1]
    nominal = float(t[-1] - t[0])
    stretched = total > nominal + 1e-6
    if stretched:
        reasons.append(
            f"limits lengthened the trajectory from {nominal:.3f} s to {total:.3f} s; raise the limits or "
            "increase duration_scale"
        )
    status = "stretched" if stretched else ("repaired" if replaced else "ok")
    return CertifiedTrajectory(
        True, status, t_out + t[0], pos, vel, acc, jrk, total, nominal, certified, ruckig_min, durations,
        solve_time, reasons,
    )
