"""A time-aware joint-space detour: the search runs in joints × time, for the windows the time-free search cannot
solve.

The time-free search of :mod:`planning.arm.ompl_detour` does not know when a state is reached, so every state keeps
the largest chance margin of the samples it replaces (:func:`planning.arm.collision.bounding_spread`) and the path
is placed on the window's samples afterwards (:func:`planning.arm.retime.retime`).  Two things go wrong with that:

- where the learned covariance grows along the window (the hammer skill: a tool margin of 3 mm at the start, 15 cm
  three seconds later), no configuration near the start keeps the colliding samples' margin — the window has
  no valid end to start from although the start itself keeps its own margin by centimetres;
- the path is as fast as the window is short: a reconfiguration of the elbow squeezed into a 1 s window runs the
  joints at several times their velocity limits.

Here a state is ``(q, τ)``, ``τ`` the time since the window's start: a state keeps the chance margin of **the
samples around its own time** (``S̄_k = bounding_spread(S_{k−1}, S_k, S_{k+1})``, ``k`` the nearest sample) and,
with the full pose, the tool within ``hold`` of the orientation planned for that time; a motion
``(q₁, τ₁) → (q₂, τ₂)`` is valid only forward in time (``τ₂ > τ₁``) at joint speeds ``|Δq_j| ≤ f·q̇̄_j·Δτ`` (``f``
the ``speed_fraction`` of the joint velocity limit, the rest left for the blends and the smoothing) with the tool
within its Cartesian velocity limit, each dense sub-step checked with the margin of its own time.  The search is a
bidirectional RRT in joints × time (:class:`_TimedRRT`: the start tree grows forward, the goal tree backward,
samples drawn only where the speed bound can still reach both ends), seeded and bounded by a work budget; its path
is shortcut greedily (the farthest state reachable by a valid motion, deterministic), its corners blended by
parabolas within a fraction of the joint and tool acceleration limits (:func:`blended`), and sampled at the
window's times — the time-parameterisation comes from the search, within the velocity limits by construction.
(``σ = c·τ``, ``c`` the mean joint speed bound, is the time coordinate the shortcut's states carry.)

:func:`timed_window` finds the window's ends by each sample's own margin, and widens the window (more time for the
same reconfiguration) when a search fails; the duration of the plan never changes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from planning.arm.collision import ArmCollisionChecker, bounding_spread
from planning.ompl_budget import SolveOutcome, WorkBudget

__all__ = ["TimedSearch", "blended", "local_spreads", "shortcut", "solve_timed_detour", "timed_window"]


def local_spreads(spreads: np.ndarray) -> np.ndarray:
    """``S̄_k ⪰ S_{k−1}, S_k, S_{k+1}`` for every sample (:func:`bounding_spread` of the three; two at the ends).

    A configuration reached at a time between two samples keeps the margin of both of them with the nearest
    sample's ``S̄``.

    Parameters
    ----------
    spreads : ndarray, shape (K, 3, 3)

    Returns
    -------
    ndarray, shape (K, 3, 3)
    """
    S = np.asarray(spreads, dtype=float)
    K = S.shape[0]
    return np.array([bounding_spread(S[max(k - 1, 0) : min(k + 2, K)]) for k in range(K)])


@dataclass(frozen=True)
class TimedSearch:
    """One window's time-aware search problem.

    Attributes
    ----------
    checker : ArmCollisionChecker
    times : ndarray, shape (K,)
        The window's sample times (s), increasing.
    q_start, q_goal : ndarray, shape (nq,)
        The configurations at ``times[0]`` and ``times[-1]``.
    margin : float
        Deterministic clearance (m) of every state (the window's margin plus the planner's buffer).
    spreads : ndarray, shape (K, 3, 3)
        ``S_k = z_k²Σ_k`` of each sample (:func:`local_spreads` is applied inside).
    lower, upper, velocity_limit : ndarray, shape (nq,)
        Joint position bounds and velocity limits (rad, rad/s).
    speed_fraction : float
        ``f``: motions keep ``|q̇_j| ≤ f·q̇̄_j``.
    motion_resolution : float
        Dense sub-steps of a motion: no arm point moves more than this (m) between checked configurations.
    rotations : ndarray, shape (K, 3, 3) or None
        Planned tool orientations (the full pose): a state keeps the tool within ``hold`` of its own time's.
    hold : float
        rad.
    acceleration_limit : ndarray, shape (nq,) or None
        Joint acceleration limits (rad/s²): the path's corners are blended within ``acceleration_fraction`` of
        them (:func:`blended`; ``None``: not blended).
    acceleration_fraction : float
    tool_velocity, tool_acceleration : ndarray, shape (3,) or None
        The tool's Cartesian limits per axis (m/s, m/s²; ``inf`` or ``None``: none): motions keep the tool within
        ``tool_speed_fraction`` of its velocity limit between their sub-steps, and the corners' blends within
        ``tool_acceleration_fraction`` of its acceleration limit (``J(q_i)(w − u) / 2h``, the tool Jacobian at
        the corner).
    tool_speed_fraction, tool_acceleration_fraction : float
    """

    checker: ArmCollisionChecker
    times: np.ndarray
    q_start: np.ndarray
    q_goal: np.ndarray
    margin: float
    spreads: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    speed_fraction: float = 0.5
    motion_resolution: float = 0.02
    rotations: np.ndarray | None = None
    hold: float = float(np.radians(6.0))
    acceleration_limit: np.ndarray | None = None
    acceleration_fraction: float = 0.5
    tool_velocity: np.ndarray | None = None
    tool_acceleration: np.ndarray | None = None
    tool_speed_fraction: float = 0.9
    tool_acceleration_fraction: float = 0.5

    @property
    def vmax(self) -> np.ndarray:
        return float(self.speed_fraction) * np.asarray(self.velocity_limit, dtype=float)

    @property
    def time_scale(self) -> float:
        """``c`` (rad/s): one second of the search's time axis weighs like the mean joint speed bound."""
        return float(np.mean(self.vmax))

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def sampling_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint bounds of the states reachable within the speed bound from ``q_start`` at 0 and to ``q_goal``
        at ``D``: ``(q_a + q_b ∓ v̄D) / 2`` intersected with the joint limits (and always containing both ends)."""
        qa, qb, v, D = self.q_start, self.q_goal, self.vmax, self.duration
        lo = np.maximum(self.lower, 0.5 * (qa + qb - v * D))
        hi = np.minimum(self.upper, 0.5 * (qa + qb + v * D))
        lo = np.minimum(lo, np.minimum(qa, qb))
        hi = np.maximum(hi, np.maximum(qa, qb))
        return lo, hi


class _Validity:
    """State and motion validity of a :class:`TimedSearch` (also used by the shortcut)."""

    def __init__(self, problem: TimedSearch) -> None:
        from robots.kinematics import ArmKinematics

        self.p = problem
        self.nq = problem.checker.nq
        self.local = local_spreads(problem.spreads)
        self.tau = np.asarray(problem.times, dtype=float) - float(problem.times[0])
        self.c = problem.time_scale
        self.vmax = problem.vmax
        self.lever = problem.checker.capsules.lever
        self.rot = None if problem.rotations is None else np.asarray(problem.rotations, dtype=float)
        self.cos_hold = float(np.cos(problem.hold))
        tv = problem.tool_velocity
        self.tool_vmax = None
        if tv is not None and np.all(np.isfinite(np.asarray(tv, dtype=float))):
            self.tool_vmax = float(problem.tool_speed_fraction) * np.asarray(tv, dtype=float)
        self.arm = ArmKinematics.panda() if (self.rot is not None or self.tool_vmax is not None) else None

    def nearest(self, tau: np.ndarray) -> np.ndarray:
        """Index of the sample nearest each time ``tau`` (s since the window's start)."""
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        j = np.clip(np.searchsorted(self.tau, tau), 1, self.tau.size - 1)
        return np.where(tau - self.tau[j - 1] <= self.tau[j] - tau, j - 1, j)

    def _held(self, Q: np.ndarray, ks: np.ndarray) -> bool:
        if self.rot is None:
            return True
        assert self.arm is not None
        for q, k in zip(Q, ks):
            cos = (float(np.einsum("ij,ij->", self.rot[k], self.arm.fk(q).rotation)) - 1.0) / 2.0
            if cos < self.cos_hold:
                return False
        return True

    def state(self, x: np.ndarray) -> bool:
        q, tau = x[: self.nq], x[self.nq] / self.c
        if np.any(q < self.p.lower) or np.any(q > self.p.upper) or tau < -1e-12 or tau > self.tau[-1] + 1e-12:
            return False
        k = self.nearest(tau)
        if not self._held(q[None], k):
            return False
        return bool(self.p.checker.clearance_one(q, self.p.margin, self.local[int(k[0])]) > 0.0)

    def motion(self, x1: np.ndarray, x2: np.ndarray) -> bool:
        q1, q2 = x1[: self.nq], x2[: self.nq]
        dtau = (x2[self.nq] - x1[self.nq]) / self.c
        if not dtau > 0.0:
            return False  # forward in time only
        dq = q2 - q1
        if np.any(np.abs(dq) > self.vmax * dtau * (1.0 + 1e-9)):
            return False
        steps = max(1, int(np.ceil(float(np.abs(dq) @ self.lever) / self.p.motion_resolution)))
        frac = np.arange(1, steps + 1)[:, None] / steps
        dense = q1 + frac * dq
        if np.any(dense < self.p.lower - 1e-12) or np.any(dense > self.p.upper + 1e-12):
            return False
        ks = self.nearest(x1[self.nq] / self.c + frac[:, 0] * dtau)
        if not self._held(dense, ks):
            return False
        if self.tool_vmax is not None:  # the tool's Cartesian velocity between the sub-steps
            assert self.arm is not None
            P = self.arm.tool_positions(np.vstack([q1, dense]))
            if np.any(np.abs(np.diff(P, axis=0)) > self.tool_vmax * (dtau / steps)):
                return False
        return bool(np.all(self.p.checker.clearance(dense, self.p.margin, self.local[ks]) > 0.0))


def shortcut(path: np.ndarray, motion_valid) -> np.ndarray:
    """Greedy shortcut: from each kept state, the farthest later state a valid motion reaches (deterministic).

    Parameters
    ----------
    path : ndarray, shape (n, d)
        A path whose consecutive motions are valid.
    motion_valid : callable ``(x1, x2) -> bool``

    Returns
    -------
    ndarray, shape (m, d)
        A sub-sequence of ``path`` with the same ends, ``m ≤ n``, every motion valid.
    """
    path = np.asarray(path, dtype=float)
    keep = [0]
    i, n = 0, path.shape[0]
    while i < n - 1:
        j = n - 1
        while j > i + 1 and not motion_valid(path[i], path[j]):
            j -= 1
        keep.append(j)
        i = j
    return path[keep]


def solve_timed_detour(
    problem: TimedSearch, *, budget: WorkBudget, seed: int
) -> tuple[np.ndarray | None, str, SolveOutcome]:
    """Search ``(q, τ)`` from ``(q_start, 0)`` to ``(q_goal, D)``; return ``(joints at the window's times (K, nq) or
    None, status, outcome)``.

    A bidirectional RRT in joints × time (:class:`_TimedRRT`); its path is shortcut (:func:`shortcut`) and
    interpolated linearly in time at ``times``: the first and last joints equal ``q_start`` and ``q_goal``, and
    their finite-difference velocities keep ``f·q̇̄`` (linear pieces within the bound, sampled).
    """
    check = _Validity(problem)
    started = time.perf_counter()
    rrt = _TimedRRT(check, problem, np.random.default_rng([int(seed), 7331]))
    path, iterations, capped = rrt.solve(int(budget.max_iterations), started + float(budget.time_cap))
    stopped = "time cap" if capped else ("planner" if path is not None or iterations == 0 else "iterations")
    outcome = SolveOutcome("Exact solution" if path is not None else "no solution", int(iterations),
                           time.perf_counter() - started, bool(capped), stopped)  # fmt: skip
    if path is None:
        return None, outcome.status, outcome
    nq, c = check.nq, check.c
    states = shortcut(path, check.motion)
    limit = None if problem.acceleration_limit is None else problem.acceleration_fraction * problem.acceleration_limit
    tool = None
    ta = problem.tool_acceleration
    if ta is not None and np.all(np.isfinite(np.asarray(ta, dtype=float))):
        from robots.kinematics import ArmKinematics

        arm = ArmKinematics.panda()
        tool = (lambda q: arm.jacobian(q)[:3], problem.tool_acceleration_fraction * np.asarray(ta, dtype=float))
    joints = blended(states[:, :nq], states[:, nq] / c, check.tau, limit, tool)
    joints[0], joints[-1] = problem.q_start[:nq], problem.q_goal[:nq]
    return joints, outcome.status, outcome


def blended(Q: np.ndarray, tau: np.ndarray, at: np.ndarray, acceleration: np.ndarray | None, tool=None) -> np.ndarray:
    """The piecewise-linear joint path ``Q`` (n, nq) at times ``tau`` (n,), its inner corners blended by parabolas,
    sampled at the times ``at``.

    At corner ``i`` the velocity turns from ``u`` to ``w``; the blend spans ``[τ_i − h, τ_i + h]`` with
    ``h = max_j |w_j − u_j| / (2 ā_j)`` (at most half of either segment) and constant acceleration
    ``(w − u) / (2h)``: ``q(τ) = q_i + u(τ − τ_i) + (w − u)(τ − τ_i + h)² / (4h)``, on the incoming line at
    ``τ_i − h`` and on the outgoing one at ``τ_i + h`` with velocity ``w`` (C¹), and never faster than the faster
    segment.  ``acceleration=None``: the linear path itself.  ``tool = (jacobian(q) -> (3, nq), ā_tool (3,))``
    lengthens a blend until the tool's acceleration ``J(q_i)(w − u) / 2h`` keeps ``ā_tool`` too.
    """
    Q, tau, at = np.asarray(Q, float), np.asarray(tau, float), np.asarray(at, float)
    out = np.column_stack([np.interp(at, tau, Q[:, j]) for j in range(Q.shape[1])])
    if acceleration is None or Q.shape[0] < 3:
        return out
    seg = np.diff(tau)
    vel = np.diff(Q, axis=0) / seg[:, None]
    for i in range(1, Q.shape[0] - 1):
        u, w = vel[i - 1], vel[i]
        need = float((np.abs(w - u) / (2.0 * acceleration)).max())
        if tool is not None:
            need = max(need, float((np.abs(tool[0](Q[i]) @ (w - u)) / (2.0 * tool[1])).max()))
        h = min(need, 0.5 * seg[i - 1], 0.5 * seg[i])
        if h <= 0.0:
            continue
        inside = np.abs(at - tau[i]) < h
        x = at[inside] - tau[i]
        out[inside] = Q[i] + np.outer(x, u) + np.outer((x + h) ** 2 / (4.0 * h), w - u)
    return out


class _TimedRRT:
    """A bidirectional RRT in joints × time whose edges run forward in time within the speed bound.

    The start tree grows forward from ``(q_a, 0)``, the goal tree backward from ``(q_b, D)``, in turn.  A sample
    is drawn where the speed bound can still reach both ends (``τ`` uniform, then each joint uniform in
    ``[max(q_a − v̄τ, q_b − v̄(D − τ)), min(q_a + v̄τ, q_b + v̄(D − τ))]`` within the joint limits); a tree grows
    from its nearest node (joint distance) that reaches the sample within the speed bound — else from the node
    needing the least speed, the sample pulled into that node's reach — by at most ``step`` of the window's
    duration; each new node is then joined to the other tree's nearest node it can reach within the bound.  The
    generator is seeded by the caller: the same problem and seed give the same path.
    """

    def __init__(self, check: _Validity, problem: TimedSearch, rng: np.random.Generator, step: float = 0.125):
        self.check, self.rng, self.nq = check, rng, check.nq
        self.qa, self.qb = np.asarray(problem.q_start, float)[: self.nq], np.asarray(problem.q_goal, float)[: self.nq]
        self.D, self.v = check.tau[-1], check.vmax
        self.lower, self.upper = np.asarray(problem.lower, float), np.asarray(problem.upper, float)
        self.step = float(step) * self.D
        c = check.c
        # trees: (q, σ) rows, parents
        self.nodes = [np.concatenate([self.qa, [0.0]])[None], np.concatenate([self.qb, [c * self.D]])[None]]
        self.parents: list[list[int]] = [[-1], [-1]]

    def _sample(self) -> np.ndarray:
        tau = float(self.rng.uniform(0.0, self.D))
        lo = np.maximum.reduce([self.lower, self.qa - self.v * tau, self.qb - self.v * (self.D - tau)])
        hi = np.minimum.reduce([self.upper, self.qa + self.v * tau, self.qb + self.v * (self.D - tau)])
        q = lo + self.rng.uniform(size=self.nq) * np.maximum(hi - lo, 0.0)
        return np.concatenate([q, [self.check.c * tau]])

    def _reach(self, tree: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per node of ``tree``: the time from it to ``x`` (positive in the tree's direction) and the largest
        joint speed the straight motion needs, as a fraction of the bound (``inf`` where the time is not)."""
        X = self.nodes[tree]
        c = self.check.c
        dtau = (x[self.nq] - X[:, self.nq]) / c if tree == 0 else (X[:, self.nq] - x[self.nq]) / c
        need = (np.abs(X[:, : self.nq] - x[: self.nq]) / self.v).max(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            use = np.where(dtau > 1e-9, need / np.maximum(dtau, 1e-12), np.inf)
        return dtau, use

    def _extend(self, tree: int, x: np.ndarray) -> int | None:
        """Grow ``tree`` towards ``x``; the new node's index, or ``None``."""
        X = self.nodes[tree]
        dtau, use = self._reach(tree, x)
        reach = np.flatnonzero(use <= 1.0)
        if reach.size:
            d = np.linalg.norm(X[reach, : self.nq] - x[: self.nq], axis=1)
            n = int(reach[np.argmin(d)])
        else:
            if not np.isfinite(use).any():
                return None
            n = int(np.argmin(use))
            # pull the sample into the node's reach: each joint within v̄·Δτ of the node
            lim = self.v * dtau[n]
            x = x.copy()
            x[: self.nq] = X[n, : self.nq] + np.clip(x[: self.nq] - X[n, : self.nq], -lim, lim)
        frac = min(1.0, self.step / max(float(dtau[n]), 1e-12))
        new = X[n] + frac * (x - X[n])
        if not self.check.state(new):
            return None
        ok = self.check.motion(X[n], new) if tree == 0 else self.check.motion(new, X[n])
        if not ok:
            return None
        self.nodes[tree] = np.vstack([X, new])
        self.parents[tree].append(n)
        return self.nodes[tree].shape[0] - 1

    def _join(self, tree: int, i: int) -> int | None:
        """Join node ``i`` of ``tree`` to the other tree's nearest node it reaches within the bound."""
        x = self.nodes[tree][i]
        other = 1 - tree
        _, use = self._reach(other, x)  # from the other tree's nodes to x, in that tree's direction
        reach = np.flatnonzero(use <= 1.0)
        if reach.size == 0:
            return None
        Y = self.nodes[other]
        j = int(reach[np.argmin(np.linalg.norm(Y[reach, : self.nq] - x[: self.nq], axis=1))])
        ok = self.check.motion(x, Y[j]) if tree == 0 else self.check.motion(Y[j], x)
        return j if ok else None

    def _branch(self, tree: int, i: int) -> np.ndarray:
        rows = []
        while i >= 0:
            rows.append(self.nodes[tree][i])
            i = self.parents[tree][i]
        return np.array(rows)

    def solve(self, max_iterations: int, deadline: float) -> tuple[np.ndarray | None, int, bool]:
        """``(path (n, nq + 1) from start to goal or None, iterations, capped by the wall-clock deadline)``."""
        if np.any(np.abs(self.qb - self.qa) > self.v * self.D * (1.0 + 1e-9)):
            return None, 0, False  # the window is too short for the speed bound
        if not (self.check.state(self.nodes[0][0]) and self.check.state(self.nodes[1][0])):
            return None, 0, False  # an end keeps not its own time's margin
        if self.check.motion(self.nodes[0][0], self.nodes[1][0]):
            return np.vstack([self.nodes[0][0], self.nodes[1][0]]), 0, False
        for it in range(1, int(max_iterations) + 1):
            if time.perf_counter() > deadline:
                return None, it, True
            tree = (it - 1) % 2
            i = self._extend(tree, self._sample())
            if i is None:
                continue
            j = self._join(tree, i)
            if j is None:
                continue
            a, b = (i, j) if tree == 0 else (j, i)
            return np.vstack([self._branch(0, a)[::-1], self._branch(1, b)]), it, False
        return None, int(max_iterations), False


def timed_window(bad: np.ndarray, ok_end, window: list[int], low: int, high: int, widen: int) -> list[int] | None:
    """The window of the colliding samples ``bad`` inside ``window``, padded by ``widen`` samples each side and
    moved out until ``ok_end(k)`` holds at both ends, within ``[low, high]``; ``None`` when an end finds no valid
    sample there."""
    idx = np.flatnonzero(bad[window[0] : window[1] + 1]) + window[0]
    if idx.size == 0:
        return None
    a, b = max(low, int(idx[0]) - widen), min(high, int(idx[-1]) + widen)
    while a > low and not ok_end(a):
        a -= 1
    while b < high and not ok_end(b):
        b += 1
    if not (ok_end(a) and ok_end(b)):
        return None
    return [a, b]
