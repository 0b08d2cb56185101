"""Gaussian mixture model over (s, y) and Gaussian mixture regression (Sec 2.4.2, Eq 23).

The joint density ``p(x, y) = Σ_k π_k N([x; y]; μ_k, Σ_k)`` (Eq 23; x is the input — the phase fraction s — and
y the d-dimensional position) is fitted by EM (our own, full covariances, k-means++ initialisation from
scikit-learn; scikit-learn's ``GaussianMixture`` was 10–50× slower on these small problems because of its
per-iteration overhead) on standardised columns, with a covariance floor ``covariance_floor`` added to the
diagonal in standardised units at every M-step.  The number of components K is chosen by BIC over
1..``max_components`` unless given (the sweep stops once ``bic_patience`` consecutive sizes fail to improve on
the best).  Parameters are mapped back to data units exactly (an affine map of a Gaussian).

Regression is our own and batched over a whole vector of inputs.  With Σ_k partitioned into xx, xy, yx, yy blocks,

    h_k(x)  = π_k N(x; μ_k^x, Σ_k^xx) / Σ_j π_j N(x; μ_j^x, Σ_j^xx)             (responsibilities)
    m_k(x)  = μ_k^y + A_k (x − μ_k^x),   A_k = Σ_k^yx (Σ_k^xx)⁻¹
    C_k     = Σ_k^yy − A_k Σ_k^xy
    μ̂(x)    = Σ_k h_k m_k(x)
    Σ̂(x)    = Σ_k h_k (C_k + (m_k − μ̂)(m_k − μ̂)ᵀ)
    ∂μ̂/∂x   = Σ_k h_k A_k + Σ_k h_k (m_k − μ̂)(g_k − ḡ)ᵀ,  g_k = −(Σ_k^xx)⁻¹ (x − μ_k^x), ḡ = Σ_k h_k g_k

(the analytic gradient of Sec 2.4.2).  All inverses are Cholesky solves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from core.errors import ConfigurationError, NotFittedError

__all__ = ["GMR", "GMRPrediction", "log_gaussian"]


def logsumexp(a: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    """log Σ exp(a) along ``axis`` (max-shifted; scipy's version costs ~0.5 ms per call on these sizes)."""
    top = np.max(a, axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    out = np.log(np.sum(np.exp(a - top), axis=axis, keepdims=True)) + top
    return out if keepdims else np.squeeze(out, axis=axis)


def log_gaussian(z: np.ndarray, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """log N(z_i; μ_k, Σ_k) for every row and component, (n, K), by batched Cholesky factors."""
    f = z.shape[1]
    chol = np.linalg.cholesky(covs)  # (K, f, f), lower
    diff = z.T[None] - means[:, :, None]  # (K, f, n)
    white = np.linalg.solve(chol, diff)  # L⁻¹ (z − μ)
    log_det = np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)  # ½ log|Σ|
    return (-0.5 * (np.sum(white**2, axis=1) + f * np.log(2 * np.pi)) - log_det[:, None]).T


def _m_step(z: np.ndarray, resp: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n, f = z.shape
    nk = resp.sum(axis=0) + 10 * np.finfo(float).eps
    means = resp.T @ z / nk[:, None]
    covs = np.empty((nk.size, f, f))
    for k in range(nk.size):
        diff = z - means[k]
        covs[k] = (resp[:, k, None] * diff).T @ diff / nk[k] + floor * np.eye(f)  # covariance floor
    return nk / n, means, covs


def _fit_em(
    z: np.ndarray, k: int, floor: float, max_iter: int, n_init: int, seed: int, tol: float = 1e-4
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], float]:
    """EM for a full-covariance GMM on standardised data; returns ((π, μ, Σ), total log-likelihood).

    Each of ``n_init`` starts assigns every sample to its nearest k-means++ centre (seeded), then alternates M- and
    E-steps until the mean log-likelihood changes by less than ``tol``; the best start is kept.  The likelihood is
    that of the returned parameters.
    """
    from sklearn.cluster import kmeans_plusplus

    n = z.shape[0]
    best: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], float] | None = None
    for start in range(max(1, n_init)):
        if k == 1:
            resp = np.ones((n, 1))
        else:
            centres, _ = kmeans_plusplus(z, k, random_state=seed + start)
            labels = np.argmin(((z[:, None, :] - centres[None]) ** 2).sum(axis=2), axis=1)
            resp = np.zeros((n, k))
            resp[np.arange(n), labels] = 1.0
        previous = -np.inf
        total = -np.inf
        params = _m_step(z, resp, floor)
        for _ in range(max(1, max_iter)):
            log_w = np.log(params[0])[None] + log_gaussian(z, params[1], params[2])  # Eq (23), per component
            log_norm = logsumexp(log_w, axis=1, keepdims=True)
            total = float(log_norm.sum())
            if abs(total - previous) < tol * n:
                break
            previous = total
            resp = np.exp(log_w - log_norm)
            params = _m_step(z, resp, floor)
        if best is None or total > best[1]:
            best = (params, total)
    if best is None:  # pragma: no cover - n_init ≥ 1
        raise ConfigurationError("n_init must be at least 1")
    return best


@dataclass(frozen=True)
class GMRPrediction:
    """Conditional distribution p(y | x) at n inputs.

    Attributes
    ----------
    mean : ndarray (n, d)
    covariance : ndarray (n, d, d)
    gradient : ndarray (n, d, p) or None   ∂μ̂/∂x.
    responsibilities : ndarray (n, K)
    """

    mean: np.ndarray
    covariance: np.ndarray
    gradient: np.ndarray | None
    responsibilities: np.ndarray


class GMR:
    """GMM over (x, y) with BIC-selected K, and batched Gaussian mixture regression of y on x.

    Parameters
    ----------
    n_components : int or "bic"
        K, or ``"bic"`` to choose it among 1..``max_components`` by the Bayesian information criterion.
    max_components : int
        Largest K tried by BIC (also capped so every component has at least ``n_features + 2`` samples).
    covariance_floor : float
        Added to the diagonal of every covariance in standardised units (EM's ``reg_covar``).
    n_init, max_iter : int
        EM restarts and iterations per fit.
    random_state : int
        Seed of the EM initialisation.
    bic_patience : int
        The BIC sweep stops once this many consecutive sizes failed to improve on the best K.

    Attributes (after :meth:`fit`)
    ------------------------------
    weights_ : ndarray (K,)
    means_ : ndarray (K, p + d)
    covariances_ : ndarray (K, p + d, p + d)      data units.
    n_components_ : int
    bic_ : dict[int, float]                          BIC per K tried.
    n_inputs_, n_outputs_ : int                      p and d.
    """

    def __init__(
        self,
        n_components: int | str = "bic",
        *,
        max_components: int = 8,
        covariance_floor: float = 1e-4,
        n_init: int = 1,
        max_iter: int = 200,
        random_state: int = 0,
        bic_patience: int = 2,
    ) -> None:
        self.n_components = n_components
        self.bic_patience = bic_patience
        self.max_components = max_components
        self.covariance_floor = covariance_floor
        self.n_init = n_init
        self.max_iter = max_iter
        self.random_state = random_state

    def fit(self, x: np.ndarray, y: np.ndarray) -> GMR:
        """Fit the joint mixture by EM.

        Parameters
        ----------
        x : ndarray (n,) or (n, p)
            Inputs (the phase fraction s).
        y : ndarray (n, d)
            Outputs (positions).
        """
        xa = np.asarray(x, dtype=float)
        xa = xa[:, None] if xa.ndim == 1 else xa
        ya = np.asarray(y, dtype=float)
        ya = ya[:, None] if ya.ndim == 1 else ya
        if xa.shape[0] != ya.shape[0]:
            raise ConfigurationError(f"GMR.fit: {xa.shape[0]} inputs for {ya.shape[0]} outputs")
        if not self.covariance_floor > 0:
            raise ConfigurationError(f"covariance_floor must be positive, got {self.covariance_floor}")
        data = np.concatenate([xa, ya], axis=1)
        n, f = data.shape
        centre = data.mean(axis=0)
        scale = data.std(axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        z = (data - centre) / scale
        cap = max(1, min(int(self.max_components), n // (f + 2)))
        if self.n_components == "bic":
            candidates = list(range(1, cap + 1))
        else:
            k = int(self.n_components)  # type: ignore[arg-type]
            if k != self.n_components or k < 1:
                raise ConfigurationError(f"n_components must be a positive integer or 'bic', got {self.n_components!r}")
            if k > n:
                raise ConfigurationError(f"n_components={k} exceeds the {n} samples; lower it")
            candidates = [k]
        best: tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        bics: dict[int, float] = {}
        n_free = {k: k * f + k * f * (f + 1) // 2 + k - 1 for k in candidates}
        for k in candidates:
            params, log_lik = _fit_em(z, k, float(self.covariance_floor), int(self.max_iter), int(self.n_init),
                                      int(self.random_state))
            bics[k] = -2.0 * log_lik + n_free[k] * np.log(n)  # BIC with full covariances
            if best is None or bics[k] < bics[best[0]]:
                best = (k, params)
            elif k >= best[0] + self.bic_patience:
                break  # BIC has not improved for ``bic_patience`` sizes in a row
        if best is None:  # pragma: no cover - candidates is never empty
            raise ConfigurationError("no mixture size to try; raise max_components")
        weights_z, means_z, covs_z = best[1]
        d_scale = np.diag(scale)
        self.weights_ = weights_z
        self.means_ = centre + means_z * scale
        self.covariances_ = np.einsum("ij,kjl,lm->kim", d_scale, covs_z, d_scale)
        self.n_components_ = int(best[0])
        self.bic_ = bics
        self.n_inputs_ = xa.shape[1]
        self.n_outputs_ = ya.shape[1]
        self._prepare()
        return self

    def _prepare(self) -> None:
        """Cache the per-component regression matrices A_k, C_k and the input Cholesky factors."""
        p = self.n_inputs_
        cov = self.covariances_
        self._chol_xx = np.stack([linalg.cholesky(c[:p, :p], lower=True) for c in cov])
        self._gain = np.stack(
            [linalg.cho_solve((l_xx, True), c[:p, p:]).T for l_xx, c in zip(self._chol_xx, cov)]
        )  # A_k = Σ_yx Σ_xx⁻¹, (K, d, p)
        self._cond_cov = np.stack([c[p:, p:] - a @ c[:p, p:] for a, c in zip(self._gain, cov)])  # C_k
        self._cond_cov = 0.5 * (self._cond_cov + np.transpose(self._cond_cov, (0, 2, 1)))
        self._log_det_xx = 2.0 * np.log(np.diagonal(self._chol_xx, axis1=1, axis2=2)).sum(axis=1)

    def _check(self) -> None:
        if not hasattr(self, "weights_"):
            raise NotFittedError("this GMR is not fitted; call fit(x, y) first")

    def predict(self, x: np.ndarray, *, gradient: bool = False) -> GMRPrediction:
        """Conditional mean and covariance (and optionally ∂μ̂/∂x) at every row of ``x``.

        Parameters
        ----------
        x : ndarray (n,) or (n, p)
        gradient : bool
            Also return the Jacobian of the conditional mean, shape (n, d, p).
        """
        self._check()
        p = self.n_inputs_
        xa = np.asarray(x, dtype=float)
        xa = xa[:, None] if xa.ndim == 1 else xa
        if xa.shape[1] != p:
            raise ConfigurationError(f"GMR.predict expects inputs with {p} columns, got {xa.shape[1]}")
        mu_x = self.means_[:, :p]  # (K, p)
        mu_y = self.means_[:, p:]  # (K, d)
        diff = xa[:, None, :] - mu_x[None]  # (n, K, p)
        # Whitened residuals L⁻¹ (x − μ) per component, batched over inputs.
        white = np.stack(
            [linalg.solve_triangular(l_xx, diff[:, k].T, lower=True).T for k, l_xx in enumerate(self._chol_xx)],
            axis=1,
        )  # (n, K, p)
        log_gauss = -0.5 * (np.sum(white**2, axis=2) + self._log_det_xx[None] + p * np.log(2 * np.pi))
        log_h = np.log(self.weights_)[None] + log_gauss
        log_h = log_h - logsumexp(log_h, axis=1, keepdims=True)
        h = np.exp(log_h)  # (n, K)
        m = mu_y[None] + np.einsum("kdp,nkp->nkd", self._gain, diff)  # m_k(x), (n, K, d)
        mean = np.einsum("nk,nkd->nd", h, m)
        dev = m - mean[:, None, :]
        cov = np.einsum("nk,kde->nde", h, self._cond_cov) + np.einsum("nk,nkd,nke->nde", h, dev, dev)
        grad = None
        if gradient:
            g = -np.stack(
                [linalg.cho_solve((l_xx, True), diff[:, k].T).T for k, l_xx in enumerate(self._chol_xx)], axis=1
            )  # (n, K, p)
            g_bar = np.einsum("nk,nkp->np", h, g)
            grad = np.einsum("nk,kdp->ndp", h, self._gain) + np.einsum(
                "nk,nkd,nkp->ndp", h, dev, g - g_bar[:, None, :]
            )
        return GMRPrediction(mean=mean, covariance=cov, gradient=grad, responsibilities=h)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, object]:
        """Fitted parameters as plain lists (exact round trip through JSON)."""
        self._check()
        return {
            "n_components": self.n_components if isinstance(self.n_components, str) else int(self.n_components),
            "max_components": int(self.max_components),
            "covariance_floor": float(self.covariance_floor),
            "n_init": int(self.n_init),
            "max_iter": int(self.max_iter),
            "random_state": int(self.random_state),
            "bic_patience": int(self.bic_patience),
            "weights": self.weights_.tolist(),
            "means": self.means_.tolist(),
            "covariances": self.covariances_.tolist(),
            "bic": {str(k): v for k, v in self.bic_.items()},
            "n_inputs": int(self.n_inputs_),
            "n_outputs": int(self.n_outputs_),
        }

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> GMR:
        """Inverse of :meth:`to_dict`."""
        obj = cls(
            data["n_components"],  # type: ignore[arg-type]
            max_components=int(data["max_components"]),  # type: ignore[call-overload]
            covariance_floor=float(data["covariance_floor"]),  # type: ignore[arg-type]
            n_init=int(data["n_init"]),  # type: ignore[call-overload]
            max_iter=int(data["max_iter"]),  # type: ignore[call-overload]
            random_state=int(data["random_state"]),  # type: ignore[call-overload]
            bic_patience=int(data.get("bic_patience", 2)),  # type: ignore[call-overload]
        )
        obj.weights_ = np.asarray(data["weights"], dtype=float)
        obj.means_ = np.asarray(data["means"], dtype=float)
        obj.covariances_ = np.asarray(data["covariances"], dtype=float)
        obj.n_components_ = int(obj.weights_.size)
        obj.bic_ = {int(k): float(v) for k, v in dict(data["bic"]).items()}  # type: ignore[call-overload]
        obj.n_inputs_ = int(data["n_inputs"])  # type: ignore[call-overload]
        obj.n_outputs_ = int(data["n_outputs"])  # type: ignore[call-overload]
        obj._prepare()
        return obj
