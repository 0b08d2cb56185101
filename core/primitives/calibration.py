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
    each fold and the fold's demonstrations are read against it.  The held-out errors come from models of
    ``n_j < n`` demonstrations and must be carried to the model of all n:

    - **per axis**: the q-quantile of ``|e_i| / σ̂_i`` (all samples and axes), each error carried by the ratio
      ``a_t(n)/a_t(n_j)`` of the Student-t band ``a_t(n) = t_{n−1}((1+q)/2)·√(1 + 1/n)``, is ``z_q·√κ``.
      Measured and not kept: carrying them instead by their own fitted law (``c·F_{1,k}`` of the squares, one
      dof per demonstration, as the joint region is) brought the six-demonstration dev cuts' orientation bands
      closer to nominal, but the ML fit on every (sample, axis) value took UAV-sized ``learn_skill`` over its
      300 MB peak-RSS goal (the figures are in issue 13's notes); a fit on a thinned sample would be the next step;
    - **joint**: the squared Mahalanobis distances ``m² = eᵀ Σ̂⁻¹ e`` of all held-out samples are fitted, by
      maximum likelihood, with the distribution a Gaussian predictive with an estimated covariance gives them:
      ``m² ~ c·F_{d,k}`` — Hotelling's T², a multivariate t in e — with its *own* scale c and degrees of
      freedom ``k = ν − d + 1`` (:func:`fit_scaled_f`; for a sample covariance of ``n_j`` draws
      ``ν = n_j − 1``, ``k = n_j − d``, ``c = (1 + 1/n_j)·dν/k``).  Every further demonstration adds one degree
      of freedom to the covariance, so the model of n has ``ν' = ν + (n − n_j)`` and its q-quantile is
      ``c·(1 + 1/n)/(1 + 1/n_j)·(ν'/ν)·(k/k')·F_{d,k'}(q)`` (:func:`joint_quantile`) = ``κ·r²``.

    Why the joint statistic needs its own distribution and its own carry: the per-axis variances of a primitive
    fitted on a few demonstrations are estimated well, but its thinnest directions — where the demonstrations
    hardly differ and the covariance is close to its noise floor — are estimated from the same few deviations,
    and underestimated; ``m²`` is dominated by them.  Its tail can be far heavier than ``χ²_d`` and it shrinks
    faster with n than a per-axis band does (Hotelling's F against Student's t).  On the simulator dev seeds the
    fitted k of the position models was 2.4–8.2 on seed 0 (M = 10, ``n_j`` = 8) and 7 to ∞ (the Gaussian shape)
    on seeds 1 and 2 (M = 13, 15); of the orientation models 9–40.  The former joint threshold — the empirical
    q-quantile of ``m²`` carried by the *per-axis* ratio squared, one factor for both statements — kept the
    excess of the smaller models: the joint region covered 96.7 % (ProMP) / 97.0 % (GMR) of the dev seeds'
    positions and, on the hammer data (n = 5, ``n_j`` = 4), 98.3 % / 99.2 %; an exact Hotelling carry with the
    raw counts instead over-shrinks a regularised ``Σ̂``.  The fitted k measures how much of Hotelling's effect
    the primitive's own ``Σ̂`` has; on Gaussian draws with the sample covariance it recovers Hotelling's region
    exactly (tests).  Neither statement is tuned to a data set; it needs n ≥ 3.

    What no calibration removes: the held-out errors of one demonstration are strongly correlated in time, so a
    leave-one-out coverage is in effect a mean over M demonstrations — one whose whole trajectory lies outside
    takes ``T_j/ΣT`` (≈ 1/M) off, and with M = 6 the joint figure moves in steps of several percent.  The
    coverage report's six-demonstration dev cuts (the first and the last six of each dev suite) show how much:
    one cut's joint position figure ranged 82–100 % while the six pooled gave 93.9 % (ProMP) / 94.5 % (GMR) —
    a single set of six (the hammer data) measures its joint region to several percent, not to one.  At that
    size (a fold's model of n = 5, its inner models of ``n_j`` = 4, ``n_j − d`` = 1) the one-dof carry is a
    large step — the pooled quantile of the positions' distances is 10³–10⁴ at 4 demonstrations and 10²–10³ at
    5 — and was checked against measuring the step inside each fold (:mod:`benchmarks.calibration_study`:
    models of n − 2 = 3 against n − 1 = 4, n more fits per calibration).  For positions it cannot be read off:
    a model of 3 demonstrations is degenerate in 3-D (quantile 10⁴–10⁵), the F law's dof gain between the two
    levels comes out zero or negative (no shrink beyond the mean's), and the region then covered 97.8 % (ProMP)
    / 95.7 % (GMR) against the one-dof carry's 93.9 / 94.5 (a geometric extrapolation of the two quantiles
    70 / 60 %); for the regularised orientation models it moved the pooled joint figures from 96.5 / 96.0 to
    96.2 / 95.7 % (``docs/calibration_study.json``).  Not worth tripling the calibration's fits for that, nor
    sound where the smaller models are degenerate: the one-dof carry stays.

    How well the joint region is calibrated is measured over many dev suites by ``python -m
    benchmarks.calibration_study --wide orientation-twist --seeds 0-29 [--cuts]`` (dev seeds only; its figures are
    in issue 13's notes, not here).  Most held-out demonstrations lie wholly inside the ellipsoid or wholly
    outside it, so a suite's joint figure varies far more than its sample count suggests: a report's few suites
    (and the hammer's six demonstrations) cannot resolve the band, and a derivation tuned to one of them would be
    tuned to noise.  A lighter-tailed extension of the family and the empirical quantile in place of the fitted
    one were measured there and not kept.

    ``MAX_FOLDS`` (12) caps the cost at twelve extra fits per model (a leave-one-out at M = 24 cost 8 s of CPU
    in ``learn_skill`` on UAV-Sim, against 0.3 s for the one fit); up to 12 demonstrations it is a
    leave-one-out.

The held-out demonstration of a leave-one-out evaluation is never used: inside each fold the calibration is
computed from that fold's training demonstrations only (:func:`planning.coverage.loo_coverage`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize, special

from core.errors import ConfigurationError

__all__ = ["Q2", "METHODS", "MAX_FOLDS", "RegionCalibration", "student_t_band", "hotelling_r2", "normalised_errors",
           "student_t_calibration", "cross_validated_calibration", "fold_assignment", "calibrate",
           "calibration_from_dict", "variance_factor", "fit_scaled_f", "joint_quantile"]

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


#: bounds of the fitted F's denominator degrees of freedom k (k = 10⁵ is χ²_d to four digits)
K_MIN, K_MAX = 0.05, 1e5


def _f_loglik(theta: np.ndarray, x: np.ndarray, d: int) -> tuple[float, np.ndarray]:
    """Mean log-likelihood of ``x ~ c·F_{d,k}`` at ``θ = (log c, log k)`` and its gradient in θ."""
    c, k = math.exp(float(theta[0])), math.exp(float(theta[1]))
    y = x / c
    g = d * y / k
    log1p = np.log1p(g)
    w = g / (1.0 + g)
    h = 0.5 * d
    const = special.gammaln(h + 0.5 * k) - special.gammaln(h) - special.gammaln(0.5 * k) + h * math.log(d / k)
    ll = const + (h - 1.0) * np.log(y) - (h + 0.5 * k) * log1p - math.log(c)
    d_logc = float(np.mean(-h + (h + 0.5 * k) * w))
    dconst = 0.5 * special.digamma(h + 0.5 * k) - 0.5 * special.digamma(0.5 * k) - h / k
    d_k = dconst - 0.5 * log1p + (h + 0.5 * k) * w / k
    return float(np.mean(ll)), np.array([d_logc, k * float(np.mean(d_k))])


def fit_scaled_f(m2: np.ndarray, d: int) -> tuple[float, float]:
    """Maximum-likelihood ``(c, k)`` of squared Mahalanobis distances ``m² ~ c·F_{d,k}`` (Hotelling's T² family).

    ``c·F_{d,k}`` is the law of ``eᵀ Σ̂⁻¹ e`` when ``e`` is Gaussian and ``Σ̂`` a Wishart estimate of its
    covariance (up to scale) with ``ν = k + d − 1`` degrees of freedom; ``k → ∞`` is ``c/d·χ²_d``.  The samples
    are taken as independent (a composite likelihood: the samples of one demonstration are not, which widens the
    estimate's spread, not its centre).  ``k`` is kept in ``[K_MIN, K_MAX]``.

    Parameters
    ----------
    m2 : ndarray (N,)   non-negative distances (N ≥ 2, not all zero).
    d : int             dimension of the vectors they come from.
    """
    x = np.asarray(m2, dtype=float).ravel()
    d = int(d)
    if d < 1:
        raise ConfigurationError(f"dimension must be ≥ 1, got {d}")
    if x.size < 2 or not np.all(np.isfinite(x)) or np.any(x < 0):
        raise ConfigurationError(f"need at least 2 finite non-negative distances, got {x.size}")
    med = float(np.median(x))
    if not med > 0:
        raise ConfigurationError("the held-out distances are (mostly) zero: no spread to fit")
    x = np.maximum(x, 1e-12 * med)  # an exact zero has density 0 or ∞ (d ≠ 2), not information
    k0 = 10.0
    theta0 = np.array([math.log(med / float(special.fdtri(d, k0, 0.5))), math.log(k0)])
    res = optimize.minimize(lambda t: tuple(-v for v in _f_loglik(t, x, d)), theta0, jac=True, method="L-BFGS-B",
                            bounds=[(None, None), (math.log(K_MIN), math.log(K_MAX))])
    c, k = math.exp(float(res.x[0])), math.exp(float(res.x[1]))
    if not (math.isfinite(c) and c > 0):
        raise ConfigurationError("the F fit of the held-out distances failed")
    return c, k


def joint_quantile(c: float, k: float, d: int, n: int, n_j: float, confidence: float = Q2) -> float:
    """q-quantile of ``m²`` for a model of n demonstrations, from the fit ``m² ~ c·F_{d,k}`` of models of ``n_j``.

    With ``ν = k + d − 1`` and ``c = (1 + 1/n_j)·s·dν/k`` (s: the scale of the primitive's ``Σ̂`` against the
    true covariance), n demonstrations give ``ν' = ν + (n − n_j)``, ``k' = k + (n − n_j)`` and the quantile
    ``s·(1 + 1/n)·dν'/k'·F_{d,k'}(q)``.  With ``n = n_j`` it is the fitted distribution's own quantile.
    """
    conf = _check_confidence(confidence)
    if n_j > n or n_j < 1:
        raise ConfigurationError(f"a held-out model has 1..n demonstrations, got n_j = {n_j} for n = {n}")
    nu = k + d - 1
    k2, nu2 = k + (n - n_j), nu + (n - n_j)
    scale = c * (1.0 + 1.0 / n) / (1.0 + 1.0 / n_j) * (nu2 / nu) * (k / k2)
    return float(scale * special.fdtri(d, k2, conf))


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
    joint_dof : float or None    ν of the joint statistic's law ``∝ F_{d, ν−d+1}`` (Student-t: n − 1; the
                                 cross-validated fit's carried ν'); None (stored before it existed, or no
                                 Hotelling region): the Gaussian ``χ²_d`` shape.
    """

    method: str
    n_demos: int
    n_dims: int
    confidence: float
    variance_factor: float
    joint_r2: float
    joint_dof: float | None = None

    @property
    def joint_radius(self) -> float:
        """r, the Mahalanobis radius of the joint region in σ units of the calibrated covariance."""
        return math.sqrt(self.joint_r2)

    def joint_r2_at(self, confidence: float) -> float:
        """r² at another confidence: the calibrated r² scaled by the ratio of the quantiles of the joint
        statistic's law — ``F_{d, ν−d+1}`` with ``joint_dof`` ν, else ``χ²_d`` — exact at the calibrated
        confidence (the Student-t calibration: Hotelling's at every confidence)."""
        c = _check_confidence(confidence)
        if abs(c - self.confidence) < 1e-12:
            return self.joint_r2
        d = self.n_dims
        if self.joint_dof is not None and math.isfinite(self.joint_dof):
            k = self.joint_dof - d + 1
            return self.joint_r2 * float(special.fdtri(d, k, c) / special.fdtri(d, k, self.confidence))
        return self.joint_r2 * float(_chi2_ppf(c, d) / _chi2_ppf(self.confidence, d))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"method": self.method, "n_demos": int(self.n_demos), "n_dims": int(self.n_dims),
                               "confidence": float(self.confidence), "variance_factor": float(self.variance_factor),
                               "joint_r2": float(self.joint_r2)}
        if self.joint_dof is not None:
            out["joint_dof"] = float(self.joint_dof)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RegionCalibration:
        return cls(method=str(data["method"]), n_demos=int(data["n_demos"]), n_dims=int(data["n_dims"]),
                   confidence=float(data["confidence"]), variance_factor=float(data["variance_factor"]),
                   joint_r2=float(data["joint_r2"]),
                   joint_dof=None if data.get("joint_dof") is None else float(data["joint_dof"]))


def student_t_calibration(n: int, d: int, confidence: float = Q2) -> RegionCalibration:
    """The exact Gaussian predictive (module docstring); with n ≤ d the joint radius is the χ²_d one in ``Σ``."""
    c = _check_confidence(confidence)
    n, d = int(n), int(d)
    if n < 2:
        return RegionCalibration("student-t", n, d, c, 1.0, _chi2_ppf(c, d))
    kappa = (student_t_band(n, c) / _z(c)) ** 2
    if n > d:
        return RegionCalibration("student-t", n, d, c, float(kappa), hotelling_r2(n, d, c) / kappa, float(n - 1))
    return RegionCalibration("student-t", n, d, c, float(kappa), _chi2_ppf(c, d))


def cross_validated_calibration(
    errors: Sequence[tuple[np.ndarray, np.ndarray, int]], n: int, confidence: float = Q2
) -> RegionCalibration:
    """Factors from held-out errors of models fitted on subsets of the n demonstrations (module docstring).

    Parameters
    ----------
    errors : sequence of (error (T_j, d), plug-in covariance (T_j, d, d), n_j)
        One triple per held-out training demonstration, read against a model fitted on n_j < n of the others
        (n − 1 in a leave-one-out).  Per axis each one's normalised errors are carried to a model of n
        demonstrations by the Student-t ratio ``a_t(n)/a_t(n_j)`` before the quantile is taken; jointly the
        distances of all of them are fitted with ``c·F_{d,k}`` (:func:`fit_scaled_f`) and carried by
        :func:`joint_quantile` from the mean ``n_j`` (the folds differ by at most one demonstration).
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
    axis, joint, sizes = [], [], []
    a_n = student_t_band(n, c)
    for e, cov, n_j in errors:
        if not 2 <= int(n_j) < n:
            raise ConfigurationError(f"a held-out error needs a model of 2..{n - 1} demonstrations, got {n_j}")
        za, m2 = normalised_errors(e, cov)
        axis.append(za.ravel() * (a_n / student_t_band(int(n_j), c)))
        joint.append(m2)
        sizes.append(np.full(m2.size, float(n_j)))
    d = int(np.asarray(errors[0][0]).shape[1])
    q_axis = float(np.quantile(np.concatenate(axis), c))
    kappa = (q_axis / _z(c)) ** 2
    scale, k = fit_scaled_f(np.concatenate(joint), d)
    n_mean = float(np.mean(np.concatenate(sizes)))
    q_joint = joint_quantile(scale, k, d, n, n_mean, c)
    nu = k + d - 1 + (n - n_mean)
    return RegionCalibration("cross-validated", n, d, c, float(kappa), float(q_joint / kappa), float(nu))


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
