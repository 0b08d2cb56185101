"""Probabilistic Movement Primitive over one phase (Sec 2.4.3, Eq 24–25).

A d-dimensional trajectory y(s), s ∈ [0, 1], is modelled as ``y(s) = Ψ(s) w + ε`` (Eq 24) with
``w ~ N(μ_w, Σ_w)`` and ``ε ~ N(0, Σ_y)``.  ``Ψ(s)`` is the (d, d·B) block-diagonal matrix with the row
``φ(s)ᵀ`` of B normalised Gaussian basis functions on its diagonal, so w is laid out dimension-major
(``w[j*B:(j+1)*B]`` are the weights of dimension j) and the full Σ_w carries the cross-dimension covariance.

Fitting (closed form under the Gaussian assumption):

1. per demonstration m, ridge least squares ``w_m = (ΦᵀΦ + λ I)⁻¹ Φᵀ y_m`` per dimension, with
   ``λ = ridge · mean(diag ΦᵀΦ)`` (the ``ridge`` regulariser, relative so it does not depend on sample count);
2. ``μ_w = mean_m w_m`` and ``Σ_w = S + ε I`` where S is the unbiased sample covariance (ddof = 1) and
   ``ε = cov_reg · max(tr S / (dB), σ̄²_y)`` (the ``cov_reg`` regulariser: a ridge relative to the average weight
   variance, floored by the observation-noise level so a single demonstration still gives a proper Gaussian);
3. Σ_y = diag of the pooled residual variance of the per-demo fits (dof-corrected), floored at
   ``noise_floor · var(y)`` per dimension.

Predictive distribution of a *new* demonstration (what a leave-one-out band must cover): the plug-in
``N(Ψ μ_w, Ψ Σ_w Ψᵀ + Σ_y)`` ignores that μ_w and Σ_w were estimated from M draws.  With a Gaussian population the
exact predictive of one coordinate is a Student-t with ν = M − 1 degrees of freedom and scale ``(1 + 1/M)·σ²``.
:func:`predictive_inflation` returns the variance factor c(M) that makes the nominal band mean ± 2σ have the
Gaussian coverage 95.45 % under that Student-t::

    c(M) = (1 + 1/M) · (t_ν(q) / z(q))²,   q = Φ(2) = 0.97725,

which tends to 1 as M grows (c(6) ≈ 1.62, c(24) ≈ 1.13).  The estimator applies it when ``predictive=True``.

Conditioning (Eq 25) on a linear observation ``H w = g`` with noise R — positions ``H = Ψ(s)``, velocities
``H = Ψ'(s)`` (derivative with respect to s) — uses Cholesky solves and returns a new :class:`ProMP`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import linalg, special

from core.errors import ConfigurationError, NotFittedError

__all__ = [
    "gaussian_basis",
    "block_features",
    "condition_gaussian",
    "predictive_inflation",
    "fit_weights",
    "ProMP",
]

_Q2 = float(special.ndtr(2.0))


def predictive_inflation(n_demos: int) -> float:
    """Variance factor c(M) turning a plug-in Gaussian band into a finite-sample predictive band.

    ``c(M) = (1 + 1/M) (t_{M−1}(q) / z(q))²`` with q = Φ(2): the mean ± 2·sqrt(c σ²) interval of a Student-t
    predictive with ν = M − 1 covers a new draw with probability 95.45 %.  Returns 1 for M < 2 (no spread to
    correct: the caller's band is then only the regulariser's and the noise's).
    """
    m = int(n_demos)
    if m < 2:
        return 1.0
    ratio = float(special.stdtrit(m - 1, _Q2)) / 2.0
    return (1.0 + 1.0 / m) * ratio * ratio


def gaussian_basis(
    s: np.ndarray, n_basis: int, width: float = 1.0, *, derivatives: int = 0
) -> tuple[np.ndarray, ...]:
    """Normalised Gaussian basis functions over s and their derivatives with respect to s.

    ``g_i(s) = exp(−(s − c_i)² / (2 h²))`` with centres ``c_i = linspace(0, 1, B)`` and ``h = width / (B − 1)``;
    ``φ_i = g_i / Σ_j g_j``.  Values outside [0, 1] are allowed (the basis extrapolates smoothly).

    Parameters
    ----------
    s : ndarray (n,)
    n_basis : int
        B ≥ 2.
    width : float
        Bandwidth in units of the centre spacing.
    derivatives : int
        0, 1 or 2: how many derivative matrices to return besides φ.

    Returns
    -------
    tuple of ndarray (n, B)
        ``(φ,)``, ``(φ, φ')`` or ``(φ, φ', φ'')``.
    """
    b = int(n_basis)
    if b != n_basis or b < 2:
        raise ConfigurationError(f"n_basis must be an integer ≥ 2, got {n_basis}")
    if not width > 0:
        raise ConfigurationError(f"basis width must be positive, got {width}")
    if derivatives not in (0, 1, 2):
        raise ConfigurationError(f"derivatives must be 0, 1 or 2, got {derivatives}")
    sv = np.asarray(s, dtype=float).reshape(-1)
    centres = np.linspace(0.0, 1.0, b)
    h2 = (float(width) / (b - 1)) ** 2
    diff = sv[:, None] - centres[None, :]  # (n, B)
    expo = -0.5 * diff**2 / h2
    g = np.exp(expo - expo.max(axis=1, keepdims=True))  # common factor cancels in the ratio
    # flush the far tails (the largest entry of every row is 1, so this is far below rounding): products of
    # such values with covariance entries are subnormal numbers, which made one 216×216 @ 216×12 product in
    # conditioning take 8 ms instead of 0.03 ms
    g[g < 1e-150] = 0.0
    big_g = g.sum(axis=1, keepdims=True)
    phi = g / big_g
    if derivatives == 0:
        return (phi,)
    dg = -diff / h2 * g
    d_big_g = dg.sum(axis=1, keepdims=True)
    dphi = dg / big_g - g * d_big_g / big_g**2
    if derivatives == 1:
        return phi, dphi
    ddg = (diff**2 / h2**2 - 1.0 / h2) * g
    dd_big_g = ddg.sum(axis=1, keepdims=True)
    ddphi = (
        ddg / big_g
        - 2.0 * dg * d_big_g / big_g**2
        - g * dd_big_g / big_g**2
        + 2.0 * g * d_big_g**2 / big_g**3
    )
    return phi, dphi, ddphi


def block_features(phi: np.ndarray, n_dims: int) -> np.ndarray:
    """Ψ for every row of φ: shape (n, d, d·B), block-diagonal with φ(s)ᵀ per dimension (dimension-major w)."""
    n, b = phi.shape
    out = np.zeros((n, n_dims, n_dims * b))
    for j in range(n_dims):
        out[:, j, j * b : (j + 1) * b] = phi
    return out


def condition_gaussian(
    mean: np.ndarray, cov: np.ndarray, h: np.ndarray, value: np.ndarray, noise: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior of ``w ~ N(mean, cov)`` given ``h w + e = value``, ``e ~ N(0, noise)`` (Eq 25).

    Parameters
    ----------
    mean : ndarray (D,)
    cov : ndarray (D, D)
    h : ndarray (k, D)
    value : ndarray (k,)
    noise : ndarray (k, k)
        Observation covariance; may be singular (exact constraints) as long as ``h cov hᵀ + noise`` is positive
        definite.

    Returns
    -------
    mean, cov : ndarray (D,), (D, D)
        New arrays; the inputs are not modified.
    """
    # only the weights the observations touch (a start/goal row spans one phase's basis): smaller products,
    # which also stay below the size at which OpenBLAS wakes its thread pool (measured at ~5–8 ms a call on a
    # loaded 2-core machine, against 0.03 ms single-threaded)
    cols = np.flatnonzero(np.any(h != 0, axis=0))
    h_c = h[:, cols]
    sh = cov[:, cols] @ h_c.T  # Σ_w Φ_T, (D, k)
    gram = h_c @ sh[cols] + noise  # Φ_Tᵀ Σ_w Φ_T + Σ_ε
    gram = 0.5 * (gram + gram.T)
    # numpy's LAPACK for these k×k solves: scipy's triangular solves with D right-hand sides were measured at
    # 15–40 ms (instead of 0.02 ms) once other native thread pools (CasADi, OMPL) were loaded in the process
    try:
        chol = np.linalg.cholesky(gram)
    except np.linalg.LinAlgError:
        raise ConfigurationError(
            "conditioning failed: the constrained quantities have (numerically) zero variance under the model; "
            "give a positive observation noise or drop a redundant constraint"
        ) from None
    half = np.linalg.solve(chol, sh.T)  # L⁻¹ Φ_Tᵀ Σ_w, (k, D)
    gain = np.linalg.solve(chol.T, half).T  # K_T = Σ_w Φ_T (Φ_Tᵀ Σ_w Φ_T + Σ_ε)⁻¹, (D, k)
    new_mean = mean + gain @ (value - h_c @ mean[cols])  # Eq (25), mean
    new_cov = cov - gain @ sh.T  # Eq (25), Σ_w − K_T Φ_Tᵀ Σ_w
    new_cov = 0.5 * (new_cov + new_cov.T)
    return new_mean, new_cov


def fit_weights(phi: np.ndarray, y: np.ndarray, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """Ridge least squares of one demonstration: weights (d·B,) dimension-major and residuals (n, d).

    ``w = (ΦᵀΦ + λ I)⁻¹ Φᵀ y`` with ``λ = ridge · mean(diag ΦᵀΦ)``, solved by Cholesky.
    """
    gram = phi.T @ phi
    lam = float(ridge) * float(np.mean(np.diag(gram)))
    factor = linalg.cho_factor(gram + lam * np.eye(gram.shape[0]), lower=True)
    coef = linalg.cho_solve(factor, phi.T @ y)  # (B, d)
    return coef.T.reshape(-1), y - phi @ coef


def _psd_sqrt(cov: np.ndarray) -> np.ndarray:
    """A factor L with L Lᵀ = cov for a symmetric PSD matrix (eigendecomposition; tolerates rank deficiency)."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


class ProMP:
    """ProMP of one phase over s ∈ [0, 1] (Eq 24–25).

    Parameters
    ----------
    n_basis : int
        B, basis functions per dimension.
    width : float
        Basis bandwidth in units of the centre spacing.
    ridge : float
        Relative ridge of the per-demonstration least squares (see the module docstring).
    cov_reg : float
        Relative ridge added to Σ_w.
    noise_floor : float
        Floor of Σ_y relative to the per-dimension data variance.

    Attributes (after :meth:`fit`)
    ------------------------------
    mean_w_ : ndarray (d·B,)
    cov_w_ : ndarray (d·B, d·B)
    noise_ : ndarray (d, d)        Σ_y (diagonal).
    weights_ : ndarray (M, d·B)    per-demonstration weights.
    n_demos_, n_dims_ : int
    """

    def __init__(
        self,
        n_basis: int = 12,
        *,
        width: float = 1.0,
        ridge: float = 1e-6,
        cov_reg: float = 1e-4,
        noise_floor: float = 1e-8,
    ) -> None:
        self.n_basis = n_basis
        self.width = width
        self.ridge = ridge
        self.cov_reg = cov_reg
        self.noise_floor = noise_floor

    # ------------------------------------------------------------------ fitting
    def fit(self, s: Sequence[np.ndarray], y: Sequence[np.ndarray]) -> ProMP:
        """Fit (μ_w, Σ_w, Σ_y) from M demonstrations of this phase.

        Parameters
        ----------
        s : sequence of ndarray (n_m,)
            In-phase fractions of each demonstration's samples.
        y : sequence of ndarray (n_m, d)
            Positions at those fractions.

        Returns
        -------
        self
        """
        if len(s) != len(y) or not s:
            raise ConfigurationError(
                f"ProMP.fit needs as many s arrays as y arrays, at least one (got {len(s)}, {len(y)})"
            )
        for name, value, low in (("ridge", self.ridge, 0.0), ("cov_reg", self.cov_reg, 0.0),
                                 ("noise_floor", self.noise_floor, 0.0)):
            if not (value >= low and math.isfinite(value)):
                raise ConfigurationError(f"ProMP {name} must be a finite number ≥ {low}, got {value}")
        ys = [np.asarray(v, dtype=float) for v in y]
        ys = [v[:, None] if v.ndim == 1 else v for v in ys]
        d = ys[0].shape[1]
        if any(v.shape[1] != d for v in ys):
            raise ConfigurationError("every demonstration must have the same number of dimensions")
        weights, residuals = [], []
        for sm, ym in zip(s, ys):
            sv = np.asarray(sm, dtype=float).reshape(-1)
            if sv.shape[0] != ym.shape[0]:
                raise ConfigurationError(f"{sv.shape[0]} phase values for {ym.shape[0]} samples")
            if sv.shape[0] < 2:
                raise ConfigurationError("each demonstration needs at least 2 samples in the phase")
            (phi,) = gaussian_basis(sv, self.n_basis, self.width)
            w, r = fit_weights(phi, ym, self.ridge)
            weights.append(w)
            residuals.append(r)
        w_arr = np.stack(weights)
        n_total = sum(r.shape[0] for r in residuals)
        dof = max(n_total - len(residuals) * int(self.n_basis), 1)
        all_y = np.concatenate(ys)
        noise_var = (np.concatenate(residuals) ** 2).sum(axis=0) / dof
        noise_var = np.maximum(noise_var, self.noise_floor * np.maximum(all_y.var(axis=0), 1e-300))
        self.mean_w_, self.cov_w_ = _weight_gaussian(w_arr, self.cov_reg, float(noise_var.mean()))
        self.noise_ = np.diag(noise_var)
        self.weights_ = w_arr
        self.n_demos_ = len(weights)
        self.n_dims_ = d
        return self

    def _check(self) -> None:
        if not hasattr(self, "mean_w_"):
            raise NotFittedError("this ProMP is not fitted; call fit(s, y) first")

    # ------------------------------------------------------------------ evaluation
    def features(self, s: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Ψ(s) (derivative 0) or Ψ'(s) = dΨ/ds (derivative 1) or Ψ''(s); shape (n, d, d·B)."""
        self._check()
        mats = gaussian_basis(s, self.n_basis, self.width, derivatives=derivative)
        return block_features(mats[derivative], self.n_dims_)

    def mean(self, s: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Mean of y (or of its s-derivative) at s, shape (n, d)."""
        return self.features(s, derivative) @ self.mean_w_  # Eq (24): E[y(s)] = Ψ(s) μ_w

    def covariance(
        self, s: np.ndarray, *, derivative: int = 0, noise: bool = True, predictive: bool = False
    ) -> np.ndarray:
        """Covariance of y at s, shape (n, d, d).

        ``Ψ Σ_w Ψᵀ`` (+ Σ_y when ``noise`` and derivative 0), times :func:`predictive_inflation` (M) when
        ``predictive``.
        """
        psi = self.features(s, derivative)
        cov = np.einsum("nij,jk,nlk->nil", psi, self.cov_w_, psi)  # Eq (24): Ψ Σ_w Ψᵀ (+ Σ_y below)
        if noise and derivative == 0:
            cov = cov + self.noise_[None]
        if predictive:
            cov = cov * predictive_inflation(self.n_demos_)
        return cov

    def std(self, s: np.ndarray, *, predictive: bool = False) -> np.ndarray:
        """Per-dimension standard deviation of y at s (noise included), shape (n, d)."""
        return np.sqrt(np.diagonal(self.covariance(s, predictive=predictive), axis1=1, axis2=2))

    # ------------------------------------------------------------------ conditioning and sampling
    def condition(
        self,
        s: float,
        value: np.ndarray,
        *,
        derivative: int = 0,
        noise: float | np.ndarray | None = None,
        dims: Sequence[int] | None = None,
    ) -> ProMP:
        """A new ProMP conditioned on ``y(s) = value`` (derivative 0) or ``dy/ds(s) = value`` (derivative 1), Eq 25.

        Parameters
        ----------
        s : float
            Phase fraction of the observation.
        value : ndarray (k,)
            Observed values of the dimensions ``dims`` (all d by default).
        derivative : int
            0 for a position, 1 for a velocity with respect to s (multiply a time velocity by the phase duration).
        noise : float or ndarray (k, k), optional
            Observation covariance Σ_ε; a float is an isotropic variance.  Defaults to 1e-10 × the mean noise
            variance (an effectively exact constraint).
        dims : sequence of int, optional
            Observed dimensions.
        """
        self._check()
        idx = list(range(self.n_dims_)) if dims is None else [int(j) for j in dims]
        h = self.features(np.array([float(s)]), derivative)[0][idx]
        val = np.asarray(value, dtype=float).reshape(-1)
        if val.shape[0] != len(idx):
            raise ConfigurationError(f"condition value has {val.shape[0]} entries for {len(idx)} dimensions")
        r = _noise_matrix(noise, len(idx), float(np.mean(np.diag(self.noise_))))
        mean, cov = condition_gaussian(self.mean_w_, self.cov_w_, h, val, r)
        new = ProMP(self.n_basis, width=self.width, ridge=self.ridge, cov_reg=self.cov_reg,
                    noise_floor=self.noise_floor)
        new.mean_w_, new.cov_w_ = mean, cov
        new.noise_ = self.noise_.copy()
        new.weights_ = self.weights_.copy()
        new.n_demos_, new.n_dims_ = self.n_demos_, self.n_dims_
        return new

    def sample(
        self, s: np.ndarray, n_samples: int = 1, *, random_state: int | np.random.Generator | None = 0,
        noise: bool = False,
    ) -> np.ndarray:
        """Trajectories drawn from the weight distribution, shape (n_samples, n, d) (+ Σ_y noise if ``noise``)."""
        self._check()
        rng = np.random.default_rng(random_state)
        factor = _psd_sqrt(self.cov_w_)
        w = self.mean_w_ + rng.standard_normal((int(n_samples), factor.shape[1])) @ factor.T
        psi = self.features(s)
        out = np.einsum("nij,mj->mni", psi, w)
        if noise:
            out = out + rng.standard_normal(out.shape) * np.sqrt(np.diag(self.noise_))
        return out


def _noise_matrix(noise: float | np.ndarray | None, k: int, default_scale: float) -> np.ndarray:
    if noise is None:
        return np.eye(k) * max(1e-10 * default_scale, 1e-300)
    arr = np.asarray(noise, dtype=float)
    if arr.ndim == 0:
        if not arr >= 0:
            raise ConfigurationError(f"observation noise must be ≥ 0, got {float(arr)}")
        return np.eye(k) * float(arr)
    if arr.shape == (k,):
        return np.diag(arr)
    if arr.shape != (k, k):
        raise ConfigurationError(f"observation noise must be a scalar, ({k},) or ({k}, {k}); got {arr.shape}")
    return arr


def _weight_gaussian(w: np.ndarray, cov_reg: float, noise_level: float) -> tuple[np.ndarray, np.ndarray]:
    """μ_w and regularised Σ_w from per-demonstration weights (M, D)."""
    mean = w.mean(axis=0)
    dim = w.shape[1]
    sample = np.cov(w, rowvar=False, ddof=1).reshape(dim, dim) if w.shape[0] > 1 else np.zeros((dim, dim))
    eps = float(cov_reg) * max(float(np.trace(sample)) / dim, noise_level, 1e-300)
    return mean, sample + eps * np.eye(dim)
