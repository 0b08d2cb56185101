"""Risk arithmetic on a learned trajectory distribution: envelopes, deviations and chance constraints.

Everything here is a pure function of arrays.  A Skill gives, per sample ``k``, a mean ``μ_k`` (d,) and a
covariance ``Σ_k`` (d, d); a planned trajectory gives positions ``x_k``.

Notation
--------
=================  ==========================================================================================
``ε``              risk level: the admitted probability of violating one constraint at one sample
``z_{1−ε}``        standard-normal quantile, ``Φ⁻¹(1 − ε)``
``k``              envelope half-width in standard deviations for a confidence level ``c``:
                   per dimension ``k = Φ⁻¹((1 + c)/2)``, ellipsoidal ``k = √χ²_d⁻¹(c)``
``m_k``            squared Mahalanobis deviation ``(x_k − μ_k)ᵀ Σ_k⁻¹ (x_k − μ_k)``
=================  ==========================================================================================

Chance-constraint tightening (linear constraint, Gaussian state): ``P(aᵀx ≤ b) ≥ 1 − ε`` for
``x ~ N(μ, Σ)`` holds iff ``aᵀμ ≤ b − z_{1−ε}·√(aᵀΣa)``.  A sphere ``‖x − c‖ ≥ r`` is linearised at the mean
with the outward normal ``n = (μ − c)/‖μ − c‖``: ``nᵀ(x − c) ≥ r`` becomes ``nᵀ(μ − c) ≥ r +
z_{1−ε}·√(nᵀΣn)``;
the tangent half-space lies outside the sphere, so the linearised constraint is conservative.

The probability that a sample of ``N(x, Σ)`` leaves the ellipsoidal envelope ``{y: (y − μ)ᵀΣ⁻¹(y − μ) ≤ k²}``
is ``1 − F_{χ'²}(k²; d, λ)`` with the non-central χ² with non-centrality ``λ = (x − μ)ᵀΣ⁻¹(x − μ)``.

Which statement each function makes
-----------------------------------
The covariance a skill hands over is its *calibrated predictive* ``Σ = κ Σ̂`` (:mod:`core.primitives.calibration`):
``κ`` is chosen so that the per-axis band ``μ ± z·σ`` holds the calibration's confidence (that of ±2σ) of a new
demonstration's samples, and the joint ellipsoid of the full ``Σ`` holds the same share with the calibrated radius
``r`` (:meth:`core.skill.Skill.joint_radius`), not the Gaussian ``√χ²_d``.

- :func:`tighten_linear`, :func:`linear_margin`, :func:`sphere_halfspaces`, :func:`box_halfspaces`: **one linear
  constraint at one sample** — ``P(aᵀx ≤ b) ≥ 1 − ε`` for that constraint and sample alone (a marginal statement,
  not a joint one over the constraints, the axes or the samples; :func:`risk_per_sample` splits a trajectory-level
  budget over samples by Boole's inequality).  The quantile is the Gaussian ``z_{1−ε}`` applied to the calibrated
  ``Σ``: exact at the calibrated level, the Gaussian shape assumed at other ``ε``.
- :func:`envelope` with ``joint_radius``: the band is per axis, the ellipsoid ``k_ellipsoidal`` is the joint
  statement about the whole position at one sample; without ``joint_radius`` the ellipsoid is the Gaussian
  ``√χ²_d(c)`` of ``Σ`` (what a known Gaussian would give).
- :func:`probability_outside_ellipsoid`, :func:`probability_outside_box`: the Gaussian probabilities under
  ``N(x, Σ)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import special

from core.errors import ConfigurationError

__all__ = [
    "Envelope",
    "DeviationSummary",
    "z_quantile",
    "sigma_multiplier",
    "envelope",
    "mahalanobis",
    "deviation_summary",
    "probability_outside_ellipsoid",
    "probability_outside_box",
    "risk_per_sample",
    "linear_margin",
    "tighten_linear",
    "sphere_halfspaces",
    "box_halfspaces",
    "halfspace_violation_probability",
    "regularised_precision",
]


# ----------------------------------------------------------------------------------------------------------
# validation helpers


def _check_probability(value: float, name: str, *, open_interval: bool = True) -> float:
    value = float(value)
    if not np.isfinite(value) or not (0.0 < value < 1.0):
        raise ConfigurationError(f"{name} must be a probability strictly between 0 and 1, got {value!r}")
    return value


def _as_trajectory(mean: np.ndarray, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = np.asarray(mean, dtype=float)
    covariance = np.asarray(covariance, dtype=float)
    if mean.ndim != 2:
        raise ConfigurationError(f"mean must be (T, d), got shape {mean.shape}")
    T, d = mean.shape
    if covariance.shape != (T, d, d):
        raise ConfigurationError(f"covariance must be (T, d, d) = ({T}, {d}, {d}), got {covariance.shape}")
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(covariance))):
        raise ConfigurationError("mean and covariance must be finite; remove NaN/inf samples")
    return mean, covariance


def regularised_precision(covariance: np.ndarray, regularisation: float = 1e-6) -> np.ndarray:
    """Inverse of ``Σ_k + λI`` for each sample, computed with Cholesky solves.

    Parameters
    ----------
    covariance : ndarray, shape (T, d, d)
        Symmetric positive semi-definite covariances.
    regularisation : float
        ``λ ≥ 0`` added to the diagonal before inversion.

    Returns
    -------
    ndarray, shape (T, d, d)
        Symmetric precision matrices.
    """
    covariance = np.asarray(covariance, dtype=float)
    if regularisation < 0:
        raise ConfigurationError(f"regularisation must be >= 0, got {regularisation}")
    d = covariance.shape[-1]
    eye = np.eye(d)
    reg = 0.5 * (covariance + np.swapaxes(covariance, -1, -2)) + regularisation * eye
    try:
        chol = np.linalg.cholesky(reg)
    except np.linalg.LinAlgError as exc:
        raise ConfigurationError(
            "covariance is not positive definite after regularisation; increase `regularisation` "
            f"(now {regularisation})"
        ) from exc
    inv_chol = np.linalg.solve(chol, np.broadcast_to(eye, reg.shape))
    return np.swapaxes(inv_chol, -1, -2) @ inv_chol


# ----------------------------------------------------------------------------------------------------------
# envelopes


def z_quantile(risk: float | np.ndarray) -> np.ndarray | float:
    """``z_{1−ε} = Φ⁻¹(1 − ε)`` for a risk level ``ε ∈ (0, 1)`` (scalar or array)."""
    eps = np.asarray(risk, dtype=float)
    if not np.all(np.isfinite(eps)) or np.any(eps <= 0) or np.any(eps >= 1):
        raise ConfigurationError(f"risk must lie strictly between 0 and 1, got {risk!r}")
    z = -special.ndtri(eps)  # Φ⁻¹(1 − ε) = −Φ⁻¹(ε), exact for tiny ε; ~1 µs a call, stats.norm.isf ~300 µs
    return float(z) if z.ndim == 0 else z


def sigma_multiplier(confidence: float, n_dims: int = 1, *, kind: str = "per_dimension") -> float:
    """Half-width ``k`` (in standard deviations) of an envelope holding ``confidence`` of the mass.

    Parameters
    ----------
    confidence : float
        Probability mass inside the envelope, in (0, 1).
    n_dims : int
        Dimension ``d`` (used by the ellipsoidal kind).
    kind : {"per_dimension", "ellipsoidal"}
        ``per_dimension``: two-sided marginal interval, ``k = Φ⁻¹((1 + c)/2)`` (1.96 at 95 %).
        ``ellipsoidal``: Mahalanobis radius, ``k = √χ²_d⁻¹(c)``.
    """
    confidence = _check_probability(confidence, "confidence")
    if kind == "per_dimension":
        return float(special.ndtri(0.5 + 0.5 * confidence))
    if kind == "ellipsoidal":
        if n_dims < 1:
            raise ConfigurationError(f"n_dims must be >= 1, got {n_dims}")
        return float(np.sqrt(special.chdtri(n_dims, 1.0 - confidence)))
    raise ConfigurationError(f"kind must be 'per_dimension' or 'ellipsoidal', got {kind!r}")


@dataclass(frozen=True)
class Envelope:
    """A k-σ envelope around a trajectory distribution.

    Attributes
    ----------
    mean : ndarray, shape (T, d)
    covariance : ndarray, shape (T, d, d)
    std : ndarray, shape (T, d)
        Marginal standard deviations ``√diag Σ_k``.
    lower, upper : ndarray, shape (T, d)
        Per-dimension bounds ``μ ± k_dim·σ``.
    k_per_dimension : float
        Per-dimension multiplier for the confidence level.
    k_ellipsoidal : float
        Mahalanobis radius of the ellipsoid holding the same confidence.
    confidence : float
    t : ndarray, shape (T,) or None
    phase : ndarray, shape (T,) or None
    """

    mean: np.ndarray
    covariance: np.ndarray
    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    k_per_dimension: float
    k_ellipsoidal: float
    confidence: float
    t: np.ndarray | None = None
    phase: np.ndarray | None = None

    def contains(self, positions: np.ndarray, *, kind: str = "per_dimension") -> np.ndarray:
        """Boolean (T,): whether each sample of ``positions`` (T, d) lies inside the envelope."""
        positions = np.asarray(positions, dtype=float)
        if positions.shape != self.mean.shape:
            raise ConfigurationError(f"positions must have shape {self.mean.shape}, got {positions.shape}")
        if kind == "per_dimension":
            return np.all((positions >= self.lower) & (positions <= self.upper), axis=1)
        if kind == "ellipsoidal":
            return mahalanobis(positions, self.mean, self.covariance) <= self.k_ellipsoidal
        raise ConfigurationError(f"kind must be 'per_dimension' or 'ellipsoidal', got {kind!r}")


def envelope(
    mean: np.ndarray,
    covariance: np.ndarray,
    confidence: float = 0.95,
    *,
    t: np.ndarray | None = None,
    phase: np.ndarray | None = None,
    joint_radius: float | None = None,
) -> Envelope:
    """Per-sample envelope ``μ_k ± k·σ_k`` and the ellipsoidal radius for ``confidence``.

    Parameters
    ----------
    mean : ndarray, shape (T, d)
    covariance : ndarray, shape (T, d, d)
    confidence : float
        Mass inside the envelope, e.g. 0.95 (per dimension ``k = 1.96``).
    t, phase : ndarray, shape (T,), optional
        Carried along for plotting and per-phase summaries.
    joint_radius : float, optional
        The calibrated radius of the joint ellipsoid at ``confidence`` (a skill's :meth:`Skill.joint_radius`);
        default: the Gaussian ``√χ²_d(confidence)``.
    """
    mean, covariance = _as_trajectory(mean, covariance)
    std = np.sqrt(np.clip(np.diagonal(covariance, axis1=1, axis2=2), 0.0, None))
    k = sigma_multiplier(confidence, mean.shape[1], kind="per_dimension")
    k_ell = sigma_multiplier(confidence, mean.shape[1], kind="ellipsoidal")
    if joint_radius is not None:
        if not (np.isfinite(joint_radius) and joint_radius > 0):
            raise ConfigurationError(f"joint_radius must be a positive number, got {joint_radius!r}")
        k_ell = float(joint_radius)
    return Envelope(
        mean=mean.copy(),
        covariance=covariance.copy(),
        std=std,
        lower=mean - k * std,
        upper=mean + k * std,
        k_per_dimension=k,
        k_ellipsoidal=k_ell,
        confidence=float(confidence),
        t=None if t is None else np.asarray(t, dtype=float).copy(),
        phase=None if phase is None else np.asarray(phase).copy(),
    )


# ----------------------------------------------------------------------------------------------------------
# deviations


def mahalanobis(
    positions: np.ndarray, mean: np.ndarray, covariance: np.ndarray, *, regularisation: float = 1e-9
) -> np.ndarray:
    """Mahalanobis distance ``√((x_k − μ_k)ᵀ(Σ_k + λI)⁻¹(x_k − μ_k))`` per sample.

    Parameters
    ----------
    positions, mean : ndarray, shape (T, d)
    covariance : ndarray, shape (T, d, d)
    regularisation : float
        ``λ`` added to the diagonal (covariances pinned at a conditioned goal can be singular).

    Returns
    -------
    ndarray, shape (T,)
    """
    mean, covariance = _as_trajectory(mean, covariance)
    positions = np.asarray(positions, dtype=float)
    if positions.shape != mean.shape:
        raise ConfigurationError(f"positions must have shape {mean.shape}, got {positions.shape}")
    d = mean.shape[1]
    reg = 0.5 * (covariance + np.swapaxes(covariance, 1, 2)) + regularisation * np.eye(d)
    try:
        chol = np.linalg.cholesky(reg)
    except np.linalg.LinAlgError as exc:
        raise ConfigurationError(
            f"covariance not positive definite; increase `regularisation` (now {regularisation})"
        ) from exc
    white = np.linalg.solve(chol, (positions - mean)[:, :, None])[:, :, 0]
    return np.sqrt(np.sum(white**2, axis=1))


@dataclass(frozen=True)
class DeviationSummary:
    """Mahalanobis deviation of a trajectory from a distribution, per sample and aggregated.

    Attributes
    ----------
    per_sample : ndarray, shape (T,)
        Distance ``√m_k``.
    max, mean, rms : float
        Aggregates over all samples.
    per_phase_max, per_phase_mean : dict[int, float]
        Aggregates over the samples of each phase (empty without ``phase``).
    """

    per_sample: np.ndarray
    max: float
    mean: float
    rms: float
    per_phase_max: dict[int, float]
    per_phase_mean: dict[int, float]


def deviation_summary(
    positions: np.ndarray,
    mean: np.ndarray,
    covariance: np.ndarray,
    phase: np.ndarray | None = None,
    *,
    regularisation: float = 1e-9,
) -> DeviationSummary:
    """Per-sample Mahalanobis deviation with its maximum, mean and RMS, overall and per phase."""
    dist = mahalanobis(positions, mean, covariance, regularisation=regularisation)
    per_max: dict[int, float] = {}
    per_mean: dict[int, float] = {}
    if phase is not None:
        phase = np.asarray(phase)
        if phase.shape != dist.shape:
            raise ConfigurationError(f"phase must have shape {dist.shape}, got {phase.shape}")
        for k in np.unique(phase):
            sel = dist[phase == k]
            per_max[int(k)] = float(sel.max())
            per_mean[int(k)] = float(sel.mean())
    return DeviationSummary(
        per_sample=dist,
        max=float(dist.max()),
        mean=float(dist.mean()),
        rms=float(np.sqrt(np.mean(dist**2))),
        per_phase_max=per_max,
        per_phase_mean=per_mean,
    )


def probability_outside_ellipsoid(
    positions: np.ndarray,
    mean: np.ndarray,
    covariance: np.ndarray,
    confidence: float = 0.95,
    *,
    regularisation: float = 1e-9,
) -> np.ndarray:
    """Probability that ``y ~ N(x_k, Σ_k)`` falls outside the ``confidence`` ellipsoid around ``μ_k``.

    Exact: ``1 − F_{χ'²}(k²; d, λ_k)``, ``λ_k = m_k`` (non-central χ²).  For ``x_k = μ_k`` this is
    ``1 − confidence``.

    Returns
    -------
    ndarray, shape (T,)
    """
    mean, covariance = _as_trajectory(mean, covariance)
    d = mean.shape[1]
    # scipy.special's ufuncs, not scipy.stats (same values, ~100x less overhead per call on the serving path)
    radius2 = special.chdtri(d, 1.0 - _check_probability(confidence, "confidence"))
    lam = mahalanobis(positions, mean, covariance, regularisation=regularisation) ** 2
    out = np.where(lam > 1e-12, 1.0 - special.chndtr(radius2, d, np.maximum(lam, 1e-12)), special.chdtrc(d, radius2))
    return np.clip(out, 0.0, 1.0)


def probability_outside_box(
    positions: np.ndarray, covariance: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """Upper bound on the probability that ``y ~ N(x_k, Σ_k)`` leaves the box ``[lower_k, upper_k]``.

    Boole's inequality over the ``2d`` faces with the exact marginal tail of each:
    ``min(1, Σ_i Φ((l_i − x_i)/σ_i) + Φ((x_i − u_i)/σ_i))``; exact in one dimension.

    Parameters
    ----------
    positions, lower, upper : ndarray, shape (T, d)
    covariance : ndarray, shape (T, d, d)

    Returns
    -------
    ndarray, shape (T,)
    """
    positions = np.asarray(positions, dtype=float)
    std = np.sqrt(np.clip(np.diagonal(np.asarray(covariance, dtype=float), axis1=1, axis2=2), 1e-300, None))
    tails = special.ndtr((np.asarray(lower) - positions) / std) + special.ndtr((positions - np.asarray(upper)) / std)
    return np.minimum(1.0, tails.sum(axis=1))


# ----------------------------------------------------------------------------------------------------------
# chance constraints


def risk_per_sample(
    risk: float | Sequence[float] | np.ndarray, phase: np.ndarray | None, n_samples: int
) -> np.ndarray:
    """Expand a risk level — one scalar, or one value per phase — to one value per sample.

    Parameters
    ----------
    risk : float or sequence of float
        ``ε`` overall, or ``ε_j`` for phase ``j`` (indexed by the phase labels ``0..N−1``).
    phase : ndarray, shape (T,), optional
        Phase label per sample (required for a per-phase ``risk``).
    n_samples : int

    Returns
    -------
    ndarray, shape (T,)
    """
    eps = np.asarray(risk, dtype=float)
    if eps.ndim == 0:
        z_quantile(eps)
        return np.full(n_samples, float(eps))
    if phase is None:
        raise ConfigurationError("a per-phase risk needs the phase of each sample")
    phase = np.asarray(phase, dtype=int)
    if phase.shape != (n_samples,):
        raise ConfigurationError(f"phase must have shape ({n_samples},), got {phase.shape}")
    if phase.min() < 0 or phase.max() >= eps.size:
        raise ConfigurationError(
            f"risk has {eps.size} per-phase values but the trajectory has phases up to {int(phase.max())}; "
            "give one risk per phase"
        )
    z_quantile(eps)
    return eps[phase]


def linear_margin(a: np.ndarray, covariance: np.ndarray, risk: float | np.ndarray) -> np.ndarray:
    """Tightening ``z_{1−ε}·√(aᵀΣa)`` of a linear constraint ``aᵀx ≤ b``.

    Parameters
    ----------
    a : ndarray, shape (d,) or (T, d)
        Constraint normal (one for all samples, or one per sample).
    covariance : ndarray, shape (T, d, d) or (d, d)
    risk : float or ndarray, shape (T,)
        ``ε`` per sample.

    Returns
    -------
    ndarray, shape (T,) (or scalar array for a single covariance)
    """
    covariance = np.asarray(covariance, dtype=float)
    a = np.asarray(a, dtype=float)
    quad = np.einsum("...i,...ij,...j->...", a, covariance, a)
    return np.asarray(z_quantile(risk)) * np.sqrt(np.clip(quad, 0.0, None))


def tighten_linear(
    a: np.ndarray, b: float | np.ndarray, covariance: np.ndarray, risk: float | np.ndarray
) -> np.ndarray:
    """Deterministic bound for the mean: ``aᵀμ ≤ b − z_{1−ε}√(aᵀΣa)`` ⇔ ``P(aᵀx ≤ b) ≥ 1 − ε``.

    Returns
    -------
    ndarray, shape (T,)
        Tightened right-hand side per sample.
    """
    return np.asarray(b, dtype=float) - linear_margin(a, covariance, risk)


def sphere_halfspaces(
    linearisation_points: np.ndarray,
    covariance: np.ndarray,
    center: np.ndarray,
    radius: float,
    risk: float | np.ndarray,
    *,
    clearance: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chance-constrained sphere avoidance linearised at given points: ``n_kᵀ x ≥ h_k``.

    ``n_k = (p_k − c)/‖p_k − c‖`` and ``h_k = n_kᵀc + r + clearance + z_{1−ε}√(n_kᵀΣ_kn_k)``.  With the
    mean as the linearisation point this is the linearised chance constraint of the module docstring;
    a point at the centre gets an arbitrary (fixed) normal.

    Parameters
    ----------
    linearisation_points : ndarray, shape (T, d)
    covariance : ndarray, shape (T, d, d)
    center : ndarray, shape (d,)
    radius : float
    risk : float or ndarray, shape (T,)
    clearance : float or ndarray, shape (T,)
        Extra deterministic distance added to the radius (per sample when an array).

    Returns
    -------
    normals : ndarray, shape (T, d)
    offsets : ndarray, shape (T,)
    margins : ndarray, shape (T,)
        The covariance part ``z_{1−ε}√(nᵀΣn)`` alone.
    """
    points = np.asarray(linearisation_points, dtype=float)
    center = np.asarray(center, dtype=float)
    diff = points - center
    norm = np.linalg.norm(diff, axis=1)
    fallback = np.zeros(points.shape[1])
    fallback[0] = 1.0
    normals = np.where(norm[:, None] > 1e-12, diff / np.maximum(norm, 1e-12)[:, None], fallback)
    margins = linear_margin(normals, covariance, risk)
    offsets = normals @ center + float(radius) + np.asarray(clearance, dtype=float) + margins
    return normals, offsets, margins


def box_halfspaces(
    linearisation_points: np.ndarray,
    covariance: np.ndarray,
    center: np.ndarray,
    half_extents: np.ndarray,
    risk: float | np.ndarray,
    *,
    clearance: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chance-constrained avoidance of an axis-aligned box, linearised at given points: ``n_kᵀ x ≥ h_k``.

    Outside the box the normal points from the nearest box point to ``p_k`` and the half-space passes through
    that nearest point (a supporting half-space of the convex box); inside, the face of least penetration is
    used.  The offset is then raised by ``clearance + z_{1−ε}√(nᵀΣn)``.

    Returns
    -------
    normals : ndarray, shape (T, d)
    offsets : ndarray, shape (T,)
    margins : ndarray, shape (T,)
    """
    points = np.asarray(linearisation_points, dtype=float)
    center = np.asarray(center, dtype=float)
    half = np.asarray(half_extents, dtype=float)
    rel = points - center
    nearest = np.clip(rel, -half, half)
    diff = rel - nearest
    dist = np.linalg.norm(diff, axis=1)
    normals = np.zeros_like(points)
    support = np.zeros(points.shape[0])
    outside = dist > 1e-12
    normals[outside] = diff[outside] / dist[outside, None]
    support[outside] = np.einsum("ij,ij->i", normals[outside], nearest[outside] + center)
    if np.any(~outside):
        pen = half - np.abs(rel[~outside])
        axis = np.argmin(pen, axis=1)
        sign = np.where(rel[~outside, axis] >= 0, 1.0, -1.0)
        idx = np.nonzero(~outside)[0]
        normals[idx, axis] = sign
        support[idx] = sign * (center[axis] + sign * half[axis])
    margins = linear_margin(normals, covariance, risk)
    return normals, support + np.asarray(clearance, dtype=float) + margins, margins


def halfspace_violation_probability(
    positions: np.ndarray, covariance: np.ndarray, normals: np.ndarray, offsets: np.ndarray
) -> np.ndarray:
    """``P(n_kᵀ y < h_k)`` for ``y ~ N(x_k, Σ_k)`` — the probability a realisation crosses the half-space.

    ``Φ((h_k − n_kᵀx_k)/√(n_kᵀΣ_kn_k))``; 0 or 1 for a degenerate (zero-variance) direction.

    Parameters
    ----------
    positions, normals : ndarray, shape (T, d)
    covariance : ndarray, shape (T, d, d)
    offsets : ndarray, shape (T,)
        Un-tightened offsets (the physical constraint, e.g. ``nᵀc + r``).

    Returns
    -------
    ndarray, shape (T,)
    """
    positions = np.asarray(positions, dtype=float)
    normals = np.asarray(normals, dtype=float)
    slack = np.einsum("ij,ij->i", normals, positions) - np.asarray(offsets, dtype=float)
    sd = np.sqrt(np.clip(np.einsum("ti,tij,tj->t", normals, covariance, normals), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        p = special.ndtr(-slack / sd)
    return np.where(sd > 1e-15, p, (slack < 0).astype(float))
