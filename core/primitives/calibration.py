"""Small-sample calibration of a learned predictive: the factors that make its regions cover a new demonstration.

A primitive fitted on n demonstrations gives, per sample, a mean ``μ`` and a *plug-in* covariance ``Σ̂`` (ProMP
``Ψ Σ_w Ψᵀ + Σ_y``, GMR ``Σ̂(s)``, in the tangent space for orientations).  Two statements are made about a new
demonstration ``x`` of the same task at the same semantic coordinate, both at one nominal confidence ``q`` (by
default that of ±2σ, ``Q2 = 95.45 %``):

- **per axis**: ``|x_i − μ_i| ≤ z_q · σ_i`` with ``z_q = Φ⁻¹((1 + q)/2)`` (= 2 at ``Q2``) and the calibrated
  covariance ``Σ = κ Σ̂``;
- **joint**: ``(x − μ)ᵀ Σ⁻¹ (x − μ) ≤ r²`` — the ellipsoid of the full calibrated covariance.

:class:`RegionCalibration` holds ``κ`` (the variance factor) and ``r²`` (the joint radius², in units of ``Σ``).
Two derivations, neither tuned to a data set:

``"student-t"`` — the exact predictive of a new draw when the n demonstrations are i.i.d. Gaussian and ``Σ̂`` is
    their unbiased sample covariance: per axis the Student-t band ``t_{n−1}((1+q)/2)·√(1 + 1/n)·σ̂``, jointly
    Hotelling's prediction ellipsoid ``d(n−1)(n+1)/(n(n−d))·F_{d,n−d}(q)`` in ``Σ̂`` (needs ``n > d``).  Then
    ``κ = (1 + 1/n)·(t_{n−1}/z_q)²`` — the long-standing :func:`~core.primitives.promp.predictive_inflation` —
    and ``r² = Hotelling / κ``.

``"cross-validated"`` — the factors are learned from the training demonstrations themselves: the n are split
    into ``K = min(n, MAX_FOLDS)`` interleaved folds (K = n: a leave-one-out), the primitive is refitted without
    each fold and the fold's demonstrations are read against it.  A held-out error of a model fitted on ``n_j``
    is carried to a model fitted on all n by the ratio ``a_t(n)/a_t(n_j)`` of the Student-t band
    ``a_t(n) = t_{n−1}((1+q)/2)·√(1 + 1/n)`` (squared for the joint statistic: one variance factor for both
    statements, the whole ``Σ̂`` is the same estimate); the ``q``-quantiles of the carried ``|e_i| / σ̂_i`` (all
    samples and axes) and ``eᵀ Σ̂⁻¹ e`` (all samples) are the per-axis half-width ``z_q·√κ`` and the joint
    ``κ·r²``.  This holds whatever ``Σ̂`` is — a regularised basis projection, a mixture's conditional
    covariance, a heteroscedastic noise pooled over phases — because it measures the primitive's own errors;
    it needs n ≥ 3.  ``MAX_FOLDS`` (12) caps the cost at twelve extra fits per model (a leave-one-out at M = 24
    cost 8 s of CPU in ``learn_skill`` on UAV-Sim, against 0.3 s for the one fit); up to 12 demonstrations it is
    a leave-one-out.  The carry is the per-axis one, and it matters little only while ``n − n_j`` is small next
    to ``n``: with six folds (``n = 9``, ``n_j = 7–8``) the joint region covered 99.8 % on a dev suite where
    the leave-one-out gave 97.2 % (Hotelling's ratio for the joint statistic shrinks far more, but with
    ``n − d`` of 1–2 it is dominated by the F tail a regularised ``Σ̂`` does not have: 70 % on the hammer
    data in an earlier session).

The held-out demonstration of a leave-one-out evaluation is never used: inside each fold the calibration is
computed from that fold's training demonstrations only (:func:`planning.coverage.loo_coverage`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import special

from core.errors import ConfigurationError

__all__ = ["Q2", "METHODS", "MAX_FOLDS", "RegionCalibration", "student_t_band", "hotelling_r2", "normalised_errors",
           "student_t_calibration", "cross_validated_calibration", "fold_assignment", "calibrate",
           "calibration_from_dict", "variance_factor"]

#: nominal confidence of the "2σ" region, P(|Z| ≤ 2)
Q2 = float(special.ndtr(2.0) - special.ndtr(-2.0))
METHODS = ("student-t", "cross-validated")
#: most folds of the cross-validated calibration: a skill pays at most this many extra fits of each model
MAX_FOLDS = 12


def _check_confidence(confidence: float) -> float:
    c = float(confidence)
    if not (math.isfinite(c) and 0.0 < c < 1.0):
        raise ConfigurationError(f"confidence must be in (0, 1), got {confidence}")
    return c


def _chi2_ppf(q: float, d: int) -> float:
    """The χ²_d quantile through the ufunc (``scipy.stats`` argument checking costs more than the evaluation)."""
    return float(special.chdtri(d, 1.0 - q))


def _z(confidence: float) -> float:
    return float(special.ndtri(0.5 + 0.5 * confidence))


def student_t_band(n: int, confidence: float = Q2) -> float:
    """Half-width ``t_{n−1}((1+q)/2)·√(1 + 1/n)`` (in sample standard deviations) of the Gaussian prediction
    interval for a new draw after n draws (n ≥ 2)."""
    n = int(n)
    if n < 2:
        raise ConfigurationError(f"a prediction interval needs at least 2 demonstrations, got {n}")
    c = _check_confidence(confidence)
    return float(special.stdtrit(n - 1, 0.5 + 0.5 * c)) * math.sqrt(1.0 + 1.0 / n)


def hotelling_r2(n: int, d: int, confidence: float = Q2) -> float:
    """Radius² of Hotelling's prediction ellipsoid in the sample covariance: ``d(n−1)(n+1)/(n(n−d))·F_{d,n−d}(q)``.

    Exact for a new draw of ``N(μ, Σ)`` after n draws (sample mean, unbiased sample covariance); needs n > d.
    """
    n, d = int(n), int(d)
    if d < 1:
        raise ConfigurationError(f"dimension must be ≥ 1, got {d}")
    if n <= d:
        raise ConfigurationError(f"Hotelling's prediction ellipsoid needs more demonstrations than dimensions "
                                 f"(n = {n}, d = {d})")
    c = _check_confidence(confidence)
    return d * (n - 1) * (n + 1) / (n * (n - d)) * float(special.fdtri(d, n - d, c))


def normalised_errors(error: np.ndarray, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``|e_i| / σ_i`` (T, d) and squared Mahalanobis distances ``eᵀ Σ⁻¹ e`` (T,) of errors (T, d) under Σ (T, d, d)."""
    e = np.asarray(error, dtype=float)
    cov = np.asarray(covariance, dtype=float)
    if e.ndim != 2 or cov.shape != e.shape + (e.shape[1],):
        raise ConfigurationError(f"errors (T, d) and covariances (T, d, d) expected, got {e.shape} and {cov.shape}")
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    var = np.diagonal(cov, axis1=1, axis2=2)
    if not np.all(np.isfinite(cov)) or np.any(var <= 0):
        raise ConfigurationError("covariances must be finite with positive variances")
    try:
        chol = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ConfigurationError("a covariance is not positive definite") from None
    white = np.linalg.solve(chol, e[..., None])[..., 0]
    return np.abs(e) / np.sqrt(var), np.einsum("ti,ti->t", white, white)


@dataclass(frozen=True)
class RegionCalibration:
    """Variance factor κ (``Σ = κ Σ̂``) and joint radius² ``r²`` (in ``Σ``) of a primitive fitted on ``n_demos``.

    Attributes
    ----------
    method : str                 "student-t" or "cross-validated".
    n_demos, n_dims : int
    confidence : float           the nominal confidence both statements were calibrated at.
    variance_factor : float      κ.
    joint_r2 : float             r², so the joint region is ``(x − μ)ᵀ Σ⁻¹ (x − μ) ≤ r²``.
    """

    method: str
    n_demos: int
    n_dims: int
    confidence: float
    variance_factor: float
    joint_r2: float

    @property
    def joint_radius(self) -> float:
        """r, the Mahalanobis radius of the joint region in σ units of the calibrated covariance."""
        return math.sqrt(self.joint_r2)

    def joint_r2_at(self, confidence: float) -> float:
        """r² at another confidence: the calibrated r² scaled by the ratio of the χ²_d quantiles (exact at the
        calibrated confidence, the Gaussian shape elsewhere)."""
        c = _check_confidence(confidence)
        if abs(c - self.confidence) < 1e-12:
            return self.joint_r2
        return self.joint_r2 * float(_chi2_ppf(c, self.n_dims) / _chi2_ppf(self.confidence, self.n_dims))

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "n_demos": int(self.n_demos), "n_dims": int(self.n_dims),
                "confidence": float(self.confidence), "variance_factor": float(self.variance_factor),
                "joint_r2": float(self.joint_r2)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RegionCalibration:
        return cls(method=str(data["method"]), n_demos=int(data["n_demos"]), n_dims=int(data["n_dims"]),
                   confidence=float(data["confidence"]), variance_factor=float(data["variance_factor"]),
                   joint_r2=float(data["joint_r2"]))


def student_t_calibration(n: int, d: int, confidence: float = Q2) -> RegionCalibration:
    """The exact Gaussian predictive (module docstring); with n ≤ d the joint radius is the χ²_d one in ``Σ``."""
    c = _check_confidence(confidence)
    n, d = int(n), int(d)
    if n < 2:
        return RegionCalibration("student-t", n, d, c, 1.0, _chi2_ppf(c, d))
    kappa = (student_t_band(n, c) / _z(c)) ** 2
    r2 = hotelling_r2(n, d, c) / kappa if n > d else _chi2_ppf(c, d)
    return RegionCalibration("student-t", n, d, c, float(kappa), float(r2))


def cross_validated_calibration(
    errors: Sequence[tuple[np.ndarray, np.ndarray, int]], n: int, confidence: float = Q2
) -> RegionCalibration:
    """Factors from held-out errors of models fitted on subsets of the n demonstrations (module docstring).

    Parameters
    ----------
    errors : sequence of (error (T_j, d), plug-in covariance (T_j, d, d), n_j)
        One triple per held-out training demonstration, read against a model fitted on n_j < n of the others
        (n − 1 in a leave-one-out).  Each one's normalised errors are carried to a model of n demonstrations by
        the Student-t ratio ``a_t(n)/a_t(n_j)`` (squared for the joint statistic) before the quantiles are taken.
    n : int
        Demonstrations of the model being calibrated (n ≥ 3).
    confidence : float
    """
    c = _check_confidence(confidence)
    n = int(n)
    if n < 3:
        raise ConfigurationError(f"the cross-validated calibration needs at least 3 demonstrations, got {n}")
    if not errors:
        raise ConfigurationError("the cross-validated calibration needs held-out errors")
    axis, joint = [], []
    a_n = student_t_band(n, c)
    for e, cov, n_j in errors:
        if not 2 <= int(n_j) < n:
            raise ConfigurationError(f"a held-out error needs a model of 2..{n - 1} demonstrations, got {n_j}")
        za, m2 = normalised_errors(e, cov)
        carry = a_n / student_t_band(int(n_j), c)
        axis.append(za.ravel() * carry)
        joint.append(m2 * carry**2)
    d = int(np.asarray(errors[0][0]).shape[1])
    q_axis = float(np.quantile(np.concatenate(axis), c))
    q_joint = float(np.quantile(np.concatenate(joint), c))
    kappa = (q_axis / _z(c)) ** 2
    return RegionCalibration("cross-validated", n, d, c, float(kappa), float(q_joint / kappa))


def fold_assignment(n: int, max_folds: int = MAX_FOLDS) -> list[list[int]]:
    """The held-out positions of each fold: ``K = min(n, max_folds)`` interleaved folds (position j in fold j mod K);
    K = n is a leave-one-out."""
    n, k = int(n), min(int(n), int(max_folds))
    if k < 2:
        raise ConfigurationError(f"cross-validation needs at least 2 folds, got n = {n}, max_folds = {max_folds}")
    return [list(range(f, n, k)) for f in range(k)]


def calibrate(
    method: str,
    n: int,
    d: int,
    fit_and_read: Callable[[list[int], list[int]], list[tuple[np.ndarray, np.ndarray]]] | None = None,
    confidence: float = Q2,
    max_folds: int = MAX_FOLDS,
) -> RegionCalibration:
    """``method`` for a model of n demonstrations in d dimensions.

    ``fit_and_read(train, held)`` (cross-validated only; positions 0..n−1) fits the plug-in model on ``train``
    and returns the error and covariance of every demonstration of ``held`` read against it.  The folds are
    :func:`fold_assignment`'s.  The cross-validated method falls back to the Student-t one below 3
    demonstrations (no held-out spread to learn from).
    """
    if method not in METHODS:
        raise ConfigurationError(f"calibration must be one of {METHODS}, got {method!r}")
    if method == "student-t" or int(n) < 3:
        return student_t_calibration(n, d, confidence)
    if fit_and_read is None:
        raise ConfigurationError("the cross-validated calibration needs a fit_and_read function")
    errors: list[tuple[np.ndarray, np.ndarray, int]] = []
    for held in fold_assignment(n, max_folds):
        train = [j for j in range(int(n)) if j not in held]
        errors.extend((e, cov, len(train)) for e, cov in fit_and_read(train, held))
    return cross_validated_calibration(errors, n, confidence)


def calibration_from_dict(data: dict[str, Any] | None) -> RegionCalibration | None:
    """:meth:`RegionCalibration.from_dict`, passing None through (models stored before calibrations existed)."""
    return None if data is None else RegionCalibration.from_dict(data)


def variance_factor(calibration: RegionCalibration | None, n_demos: int) -> float:
    """κ of ``calibration``, or the Student-t :func:`~core.primitives.promp.predictive_inflation` (n) without one."""
    if calibration is not None:
        return float(calibration.variance_factor)
    from core.primitives.promp import predictive_inflation

    return predictive_inflation(n_demos)
