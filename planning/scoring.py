"""One scoring function: a trajectory against the learned distribution, its obstacles and its limits.

:func:`score` is what :func:`planning.plan` checks its output with (and re-checks after a joint-space arm
change), what the service's ``/risk`` scoring calls, and therefore what makes ``/risk`` and ``/trajectories``
give the same verdict on the same trajectory.  It maps the trajectory's time onto the reference (the plan may be
stretched by the limits: time is scaled to the reference's duration), takes the per-sample risk ``ε_k`` of the
request, the tool clearance of the robot, and runs :func:`score_trajectory`:

- deviation from the learned mean (Mahalanobis, per sample and per phase) and the ``k``-σ envelope;
- the obstacle chance constraints, tightened at ``ε_k`` (``z_{1−ε}√(nᵀΣn)`` plus the clearance);
- the velocity/acceleration/jerk limits (jerk by finite differences) and the position bounds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import special

from planning.limits import Limits, limit_violations, position_limit_violations
from planning.reference import Box, PlanRequest, Reference, Sphere
from planning.risk import (
    deviation_summary,
    halfspace_violation_probability,
    probability_outside_ellipsoid,
    risk_per_sample,
)

__all__ = [
    "RiskSummary",
    "Score",
    "score",
    "score_trajectory",
    "reference_limit_use",
    "tool_clearance",
    "ARM_CLEARANCE",
]

#: deterministic clearance (m) every arm shape keeps beyond its chance margin (absorbs joint tracking error)
ARM_CLEARANCE = 0.01


def tool_clearance(request: PlanRequest, clearance: float = 0.0) -> float:
    """Deterministic clearance (m) of the planned point, so that the robot's body (not only the point) is clear.

    - ``"panda"`` with obstacles: the arm's own clearance plus the least the hand reaches beyond the tool point
      (:func:`planning.arm.tool_point_clearance`; the whole arm is then checked separately);
    - ``"uav"``: the quadrotor's collision sphere (:data:`robots.uav.BODY_RADIUS`);
    - otherwise ``clearance`` alone (the car's footprint is not modelled here).
    """
    if request.robot == "panda" and request.obstacles:
        from planning.arm import tool_point_clearance

        return float(clearance) + tool_point_clearance(ARM_CLEARANCE)
    if request.robot == "uav":
        from robots.uav import BODY_RADIUS

        return float(clearance) + BODY_RADIUS
    return float(clearance)


@dataclass(frozen=True)
class RiskSummary:
    """Risk of an executable trajectory with respect to the learned distribution and the obstacles.

    Attributes
    ----------
    max_mahalanobis, mean_mahalanobis : float
        Deviation of the planned positions from the learned mean.
    per_phase_max_mahalanobis : dict[int, float]
    fraction_inside_envelope : float
        Share of samples inside the per-dimension ``envelope_k``-σ envelope (every axis inside its band).
    fraction_inside_joint_region : float
        Share of samples whose whole position lies in the joint ellipsoid ``(x − μ)ᵀΣ⁻¹(x − μ) ≤ χ²_d(q)`` of
        the same confidence ``q = P(|Z| ≤ envelope_k)`` — the statement about the position as a whole, which
        the per-axis band does not make.
    envelope_k : float
    max_probability_outside_envelope : float
        Largest per-sample probability that a realisation ``N(x_k, Σ_k)`` leaves the ellipsoid of the same
        confidence as the envelope (non-central χ²).
    max_violation_probability : float
        Largest per-sample probability of crossing any obstacle (linearised, union over obstacles).  The
        tightening ``z_{1−ε}√(nᵀΣn)`` enforces *individual* chance constraints: for every sample and obstacle
        separately, ``P(nᵀx < b) ≤ ε`` for the half-space linearised at the sample — not a joint statement
        over the trajectory.
    total_violation_probability : float
        Union bound over samples and obstacles (conservative; capped at 1): a bound on the probability that
        the trajectory crosses some obstacle somewhere.
    min_clearance : float
        Smallest (signed distance − required tightened margin) over obstacles and samples; ≥ 0 means every
        chance constraint holds (``inf`` without obstacles).
    risk : float
        The largest requested ``ε``.
    max_mahalanobis_t : float
        When (s, on the trajectory's time) the largest deviation occurs.
    reference_limit_use : float
        How much of the request's limits the *reference itself* needs: the largest of ``|v|/v_max``,
        ``|a|/a_max`` and ``|j|/j_max`` over its samples and axes (jerk by finite differences of its
        acceleration, which at the ends steps from the plan's rest: a reference that starts or ends with an
        acceleration needs that step's jerk); ``nan`` without limits.  Above 1 the learned (conditioned) mean
        cannot be followed within the limits, and a deviation from it there — measured against a covariance
        that conditioning on the start and the goal shrinks to millimetres at the ends — is forced by the
        limits, not chosen.
    reference_limit_use_t : float
        When (s, on the reference's time) the reference needs that much.
    """

    max_mahalanobis: float
    mean_mahalanobis: float
    per_phase_max_mahalanobis: dict[int, float]
    fraction_inside_envelope: float
    envelope_k: float
    max_probability_outside_envelope: float
    max_violation_probability: float
    total_violation_probability: float
    min_clearance: float
    risk: float
    fraction_inside_joint_region: float = float("nan")
    max_mahalanobis_t: float = float("nan")
    reference_limit_use: float = float("nan")
    reference_limit_use_t: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {
            "max_mahalanobis": _finite(self.max_mahalanobis),
            "mean_mahalanobis": _finite(self.mean_mahalanobis),
            "per_phase_max_mahalanobis": {
                str(k): _finite(v) for k, v in self.per_phase_max_mahalanobis.items()
            },
            "fraction_inside_envelope": _finite(self.fraction_inside_envelope),
            "fraction_inside_joint_region": _finite(self.fraction_inside_joint_region),
            "envelope_k": _finite(self.envelope_k),
            "max_probability_outside_envelope": _finite(self.max_probability_outside_envelope),
            "max_violation_probability": _finite(self.max_violation_probability),
            "total_violation_probability": _finite(self.total_violation_probability),
            "min_clearance": _finite(self.min_clearance),
            "risk": _finite(self.risk),
            "max_mahalanobis_t": _finite(self.max_mahalanobis_t),
            "reference_limit_use": _finite(self.reference_limit_use),
            "reference_limit_use_t": _finite(self.reference_limit_use_t),
        }


def _finite(value: float) -> float | None:
    """JSON-safe float: ``None`` for NaN/inf."""
    value = float(value)
    return value if np.isfinite(value) else None



def score_trajectory(
    t: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    acceleration: np.ndarray,
    reference_mean: np.ndarray,
    covariance: np.ndarray,
    phase: np.ndarray,
    eps: np.ndarray,
    obstacles: Sequence[Sphere | Box],
    *,
    clearance: float,
    envelope_k: float,
    risk_level: float,
    limits: Limits | None = None,
    violations: list[dict[str, Any]] | None = None,
    ground: float | None = None,
    per_sample: dict[str, np.ndarray] | None = None,
) -> tuple[RiskSummary, list[str]]:
    """Risk summary and checks of a trajectory against the learned distribution, its obstacles and its limits.

    Deviation from the learned mean (Mahalanobis, per sample and per phase), the k-σ envelope, the obstacle chance
    constraints tightened at the per-sample risk ``eps``, and the velocity/acceleration/jerk (finite differences)
    and position limits.  :func:`plan` scores its output with it, and scores it again after a joint-space arm
    detour has changed the tool path.

    Parameters
    ----------
    t : ndarray (T,)
    position, velocity, acceleration, reference_mean : ndarray (T, d)
    covariance : ndarray (T, d, d)
    phase : ndarray (T,) int
    eps : ndarray (T,)                  admitted violation probability per sample
    obstacles : sequence of Sphere or Box
    clearance, envelope_k, risk_level : float
    limits : Limits, optional
    ground : float, optional
        Height of the ground plane (m), a UAV's ``PlanRequest.ground``: every sample's z must be at or above
        ``min(ground, z_0, z_T)`` (the plan never goes deeper than its own ends).
    violations : list, optional
        When given, one dict per violated check is appended (``constraint``, ``count`` of samples or axes,
        ``first_t``, ``max_probability`` for obstacles) — the same checks as ``reasons``, for ``/risk``.
    per_sample : dict, optional
        When given, filled with the per-sample arrays the summary was made of: ``mahalanobis``,
        ``probability_outside`` (of the envelope's ellipsoid) and ``inside_envelope`` (so :func:`score` need
        not compute them again).

    Returns
    -------
    risk : RiskSummary
    reasons : list of str               every violated check, in words (empty when all hold)
    """
    d = position.shape[1]
    reasons: list[str] = []
    if limits is not None:
        jerk = np.diff(acceleration, axis=0) / np.diff(t)[:, None] if t.size > 1 else None
        lo_b, hi_b = limits.position_bounds(d)
        for text in limit_violations(velocity, acceleration, limits, jerk=jerk, tol=1e-3) + (
            position_limit_violations(position, lo_b, hi_b)
        ):
            reasons.append(text)
            if violations is not None:
                violations.append({"constraint": text, "count": 1})
    if ground is not None and position.shape[1] == 3:
        ground = float(min(ground, position[0, 2], position[-1, 2]))  # planning.reference.ground_floor
        below = position[:, 2] < ground - 1e-9
        if below.any():
            k = int(np.argmin(position[:, 2]))
            text = (f"the trajectory goes {ground - position[k, 2]:.3g} m below the ground (z = {ground:g} m) at "
                    f"t = {t[k]:.2f} s ({int(below.sum())} samples)")  # fmt: skip
            reasons.append(text)
            if violations is not None:
                violations.append({"constraint": f"ground z >= {ground:g}", "count": int(below.sum()),
                                   "first_t": float(t[below][0])})  # fmt: skip
    min_clear = np.inf
    p_viol = np.zeros(t.size)
    for j, ob in enumerate(obstacles):
        n, off, margin = ob.halfspaces(position, covariance, eps, clearance=clearance)
        slack = np.einsum("ij,ij->i", n, position) - off
        min_clear = min(min_clear, float(slack.min()))
        p_j = halfspace_violation_probability(position, covariance, n, off - margin - clearance)
        if slack.min() < -1e-6:
            k = int(np.argmin(slack))
            reasons.append(
                f"obstacle {j}: the tightened clearance is violated by {-slack.min():.3g} at t = {t[k]:.2f} s"
            )
            if violations is not None:
                bad = slack < -1e-6
                violations.append({
                    "constraint": f"obstacles[{j}] chance constraint (risk {float(np.max(eps)):g})",
                    "count": int(bad.sum()), "first_t": float(t[bad][0]), "max_probability": float(p_j.max()),
                })  # fmt: skip
        p_viol += p_j
    std = np.sqrt(np.clip(np.diagonal(covariance, axis1=1, axis2=2), 0.0, None))
    dev = deviation_summary(position, reference_mean, covariance, phase, regularisation=1e-9)
    inside = np.all(np.abs(position - reference_mean) <= envelope_k * std + 1e-9, axis=1)
    conf_ell = float(special.chdtr(1, envelope_k**2))
    p_out = probability_outside_ellipsoid(position, reference_mean, covariance + 1e-9 * np.eye(d), conf_ell)
    m2 = dev.per_sample**2  # the same mahalanobis(…, regularisation=1e-9), squared
    inside_joint = m2 <= float(special.chdtri(d, 1.0 - conf_ell))  # χ²_d quantile at the band's confidence
    risk = RiskSummary(
        max_mahalanobis=dev.max,
        mean_mahalanobis=dev.mean,
        per_phase_max_mahalanobis=dev.per_phase_max,
        fraction_inside_envelope=float(inside.mean()),
        envelope_k=float(envelope_k),
        max_probability_outside_envelope=float(p_out.max()),
        max_violation_probability=float(np.minimum(1.0, p_viol).max()) if len(obstacles) else 0.0,
        total_violation_probability=float(min(1.0, p_viol.sum())) if len(obstacles) else 0.0,
        min_clearance=float(min_clear),
        risk=float(risk_level),
        fraction_inside_joint_region=float(inside_joint.mean()),
        max_mahalanobis_t=float(t[int(np.argmax(m2))]) if t.size else float("nan"),
    )
    if per_sample is not None:
        per_sample.update(mahalanobis=dev.per_sample, probability_outside=p_out, inside_envelope=inside)
    return risk, reasons


@dataclass(frozen=True)
class Score:
    """:func:`score`'s answer.

    Attributes
    ----------
    risk : RiskSummary
    reasons : list of str
        Every violated check, in words (empty: the trajectory is acceptable).
    violations : list of dict
        The same checks, structured (``constraint``, ``count``, ``first_t``, ``max_probability``).
    reference_mean : ndarray, shape (T, d)
    covariance : ndarray, shape (T, d, d)
    phase : ndarray of int, shape (T,)
    eps : ndarray, shape (T,)
    mahalanobis : ndarray, shape (T,)
    probability_outside : ndarray, shape (T,)
        Probability that a realisation ``N(x_k, Σ_k)`` leaves the ellipsoid of the envelope's confidence.
    inside_envelope : ndarray of bool, shape (T,)
    """

    risk: RiskSummary
    reasons: list[str]
    violations: list[dict[str, Any]]
    reference_mean: np.ndarray
    covariance: np.ndarray
    phase: np.ndarray
    eps: np.ndarray
    mahalanobis: np.ndarray
    probability_outside: np.ndarray
    inside_envelope: np.ndarray

    @property
    def acceptable(self) -> bool:
        return not self.reasons


def _interp(tq: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    flat = values.reshape(values.shape[0], -1)
    out = np.column_stack([np.interp(tq, t, flat[:, j]) for j in range(flat.shape[1])])
    return out.reshape((tq.size,) + values.shape[1:])


def reference_limit_use(ref: Reference, limits: Limits | None) -> tuple[float, float]:
    """``(use, t)``: the largest ``|v|/v_max``, ``|a|/a_max``, ``|j|/j_max`` of the reference over its samples
    and axes, and when (see :attr:`RiskSummary.reference_limit_use`); ``(nan, nan)`` without finite limits."""
    if limits is None or ref.t.size < 2:
        return float("nan"), float("nan")
    v_max, a_max, j_max = limits.arrays(ref.n_dims)
    # the plan starts and ends at rest: the reference's end accelerations are stepped to from zero
    zero, dt = np.zeros((1, ref.n_dims)), float(ref.dt)
    padded = np.vstack([zero, ref.acceleration, zero])
    t_pad = np.concatenate([[ref.t[0] - dt], ref.t, [ref.t[-1] + dt]])
    jerk = np.gradient(padded, t_pad, axis=0)[1:-1]
    ratios = [np.abs(x) / m for x, m in ((ref.velocity, v_max), (ref.acceleration, a_max), (jerk, j_max))
              if np.all(np.isfinite(m))]  # fmt: skip
    if not ratios:
        return float("nan"), float("nan")
    per_sample = np.max([r.max(axis=1) for r in ratios], axis=0)
    k = int(np.argmax(per_sample))
    return float(per_sample[k]), float(ref.t[k])


def score(
    ref: Reference,
    request: PlanRequest,
    t: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray | None = None,
    acceleration: np.ndarray | None = None,
    *,
    clearance: float = 0.0,
    envelope_k: float = 2.0,
) -> Score:
    """Score a trajectory as an answer to ``request`` on the reference ``ref`` (see the module docstring).

    Parameters
    ----------
    ref : Reference
        The request's reference (:func:`planning.reference.build_reference`).
    request : PlanRequest
        Limits, obstacles, risk and robot of the check.
    t : ndarray, shape (T,)
        Strictly increasing; mapped onto the reference's duration.
    position : ndarray, shape (T, d)
    velocity, acceleration : ndarray, shape (T, d), optional
        Default: finite differences (``np.gradient``) of the positions.
    clearance : float
        Deterministic clearance beyond the chance margin (the robot's tool clearance is added).
    envelope_k : float

    Returns
    -------
    Score
    """
    t = np.asarray(t, dtype=float)
    position = np.asarray(position, dtype=float)
    velocity = np.gradient(position, t, axis=0) if velocity is None else np.asarray(velocity, dtype=float)
    if acceleration is None:
        acceleration = np.gradient(velocity, t, axis=0)
    acceleration = np.asarray(acceleration, dtype=float)
    T_ref = ref.t.size
    nominal, total = float(ref.t[-1] - ref.t[0]), float(t[-1] - t[0])
    t_ref_q = ref.t[0] + (t - t[0]) * (nominal / total if total > 0 else 1.0)
    cov = _interp(t_ref_q, ref.t, ref.covariance)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    mean = _interp(t_ref_q, ref.t, ref.mean)
    phase = ref.phase[np.clip(np.searchsorted(ref.t, t_ref_q - 1e-9), 0, T_ref - 1)]
    eps = risk_per_sample(request.risk, phase, t.size)
    eps_ref = risk_per_sample(request.risk, ref.phase, T_ref)
    violations: list[dict[str, Any]] = []
    arrays: dict[str, np.ndarray] = {}
    summary, reasons = score_trajectory(
        t, position, velocity, acceleration, mean, cov, phase, eps, list(request.obstacles),
        clearance=tool_clearance(request, clearance), envelope_k=envelope_k, risk_level=float(np.max(eps_ref)),
        limits=request.limits, violations=violations, ground=request.ground_height(position.shape[1]),
        per_sample=arrays,
    )  # fmt: skip
    use, use_t = reference_limit_use(ref, request.limits)
    summary = dataclasses.replace(summary, reference_limit_use=use, reference_limit_use_t=use_t)
    return Score(
        risk=summary,
        reasons=reasons,
        violations=violations,
        reference_mean=mean,
        covariance=cov,
        phase=phase,
        eps=eps,
        mahalanobis=arrays["mahalanobis"],
        probability_outside=arrays["probability_outside"],
        inside_envelope=arrays["inside_envelope"],
    )
