"""Per-phase emissions b_i(o) = Σ_m π_{i,m} N(o | μ_{i,m}, Σ_{i,m}) (Sec 2.3.1) and their M-step (Eq 17).

A single Gaussian is the mixture with one component.  Covariances are ``full`` or ``diag`` and always receive
the diagonal floor δI (``reg_covar``, Sec 2.3.2 "numerical stability").  Log-densities use the Cholesky factor
of each covariance (never its inverse).  The M-step consumes sufficient statistics summed over all
demonstrations (Eq 17): per state and component the responsibility mass n_{i,m} = Σ_t γ_{t,m}(i), the first
moment Σ_t γ_{t,m}(i) o_t and the second moment, all taken about a fixed shift c (the pooled data mean) so
that the covariance Σ = E[(o − c)(o − c)ᵀ] − (μ − c)(μ − c)ᵀ does not lose precision; γ_{t,m}(i) = γ_t(i)
π_{i,m} N(o_t | ·) / b_i(o_t).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import ConfigurationError

__all__ = ["GaussianMixtureEmission", "EmissionStats", "n_free_emission_parameters"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def logsumexp(a: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    """Log-sum-exp (Eq 18) along ``axis`` (plain numpy; scipy's version has a large per-call overhead)."""
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out if keepdims else np.squeeze(out, axis=axis)


def n_free_emission_parameters(n_features: int, n_mix: int, covariance: str) -> int:
    """Free parameters of one state's emission density: means, covariances and mixture weights."""
    cov = n_features * (n_features + 1) // 2 if covariance == "full" else n_features
    return n_mix * (n_features + cov) + (n_mix - 1)


@dataclass
class EmissionStats:
    """Sufficient statistics (Eq 17) accumulated over demonstrations, about the shift ``shift`` (k,)."""

    shift: np.ndarray
    mass: np.ndarray  # (N, K)
    first: np.ndarray  # (N, K, k)
    second: np.ndarray  # (N, K, k, k) full or (N, K, k) diag
    covariance: str = field(default="full")

    @classmethod
    def zeros(
        cls, n_states: int, n_mix: int, n_features: int, covariance: str, shift: np.ndarray
    ) -> EmissionStats:
        shape2 = (
            (n_states, n_mix, n_features, n_features)
            if covariance == "full"
            else (n_states, n_mix, n_features)
        )
        return cls(
            shift=np.asarray(shift, dtype=float),
            mass=np.zeros((n_states, n_mix)),
            first=np.zeros((n_states, n_mix, n_features)),
            second=np.zeros(shape2),
            covariance=covariance,
        )


@dataclass
class GaussianMixtureEmission:
    """Gaussian-mixture emissions for N states with K components each over k features.

    Attributes
    ----------
    weights : ndarray (N, K)
    means : ndarray (N, K, k)
    covars : ndarray (N, K, k, k) for ``full``, (N, K, k) for ``diag``
    covariance : {"full", "diag"}
    reg_covar : float
        Diagonal floor δ added to every covariance.
    """

    weights: np.ndarray
    means: np.ndarray
    covars: np.ndarray
    covariance: str
    reg_covar: float

    @property
    def n_states(self) -> int:
        return int(self.means.shape[0])

    @property
    def n_mix(self) -> int:
        return int(self.means.shape[1])

    @property
    def n_features(self) -> int:
        return int(self.means.shape[2])

    def _precision_cholesky(self) -> np.ndarray:
        """U with Σ⁻¹ = U Uᵀ from the Cholesky factor of Σ: (N, K, k, k), or (N, K, k) for diag."""
        cached = self.__dict__.get("_prec")
        if cached is None:
            cached = self._compute_precision_cholesky()
            self.__dict__["_prec"] = cached
        return cached

    def _compute_precision_cholesky(self) -> np.ndarray:
        if self.covariance == "diag":
            return 1.0 / np.sqrt(self.covars)
        n, m, k = self.means.shape
        out = np.empty((n, m, k, k))
        eye = np.eye(k)
        for i in range(n):
            for c in range(m):
                try:
                    chol = np.linalg.cholesky(self.covars[i, c])
                except np.linalg.LinAlgError:
                    raise ConfigurationError(
                        f"the covariance of state {i}, component {c} is not positive definite; increase "
                        f"reg_covar (now {self.reg_covar:g}) or use covariance='diag'"
                    ) from None
                out[i, c] = np.linalg.solve(chol, eye).T  # L⁻¹ from the triangular factor
        return out

    def log_component(self, X: np.ndarray) -> np.ndarray:
        """log π_{i,m} + log N(o_t | μ_{i,m}, Σ_{i,m}) as (T, N, K) for observations X (T, k)."""
        prec = self._precision_cholesky()
        n, m, k = self.means.shape
        out = np.empty((X.shape[0], n, m))
        with np.errstate(divide="ignore"):
            log_w = np.log(self.weights)
        for i in range(n):
            for c in range(m):
                if self.covariance == "diag":
                    y = (X - self.means[i, c]) * prec[i, c]
                    log_det = np.sum(np.log(prec[i, c]))
                else:
                    y = (X - self.means[i, c]) @ prec[i, c]
                    log_det = np.sum(np.log(np.diag(prec[i, c])))
                out[:, i, c] = log_w[i, c] - 0.5 * (k * _LOG_2PI + np.sum(y * y, axis=1)) + log_det
        return out

    def log_prob(self, X: np.ndarray) -> np.ndarray:
        """log b_i(o_t) as (T, N)."""
        lc = self.log_component(X)
        return lc[:, :, 0] if self.n_mix == 1 else logsumexp(lc, axis=2)

    def accumulate(self, stats: EmissionStats, X: np.ndarray, gamma: np.ndarray) -> None:
        """Add one demonstration's statistics: X (T, k), state posteriors gamma (T, N)."""
        if self.n_mix == 1:
            resp = gamma[:, :, None]
        else:
            lc = self.log_component(X)
            resp = gamma[:, :, None] * np.exp(lc - logsumexp(lc, axis=2, keepdims=True))  # γ_{t,m}(i)
        Xc = X - stats.shift
        stats.mass += resp.sum(axis=0)
        n, m = resp.shape[1], resp.shape[2]
        flat = resp.reshape(resp.shape[0], n * m)  # (T, N·K)
        stats.first += (flat.T @ Xc).reshape(n, m, -1)
        if self.covariance == "full":
            for i in range(n):
                for c in range(m):
                    weighted = Xc * resp[:, i, c : c + 1]
                    stats.second[i, c] += weighted.T @ Xc
        else:
            stats.second += (flat.T @ (Xc * Xc)).reshape(n, m, -1)

    def m_step(self, stats: EmissionStats) -> GaussianMixtureEmission:
        """Eq (17): μ = Σγo / Σγ, Σ = Σγ(o − μ)(o − μ)ᵀ / Σγ + δI, π_{i,m} ∝ n_{i,m}; empty ones kept."""
        weights = self.weights.copy()
        means = self.means.copy()
        covars = self.covars.copy()
        k = self.n_features
        for i in range(self.n_states):
            total = stats.mass[i].sum()
            if total <= 1e-10:
                continue
            weights[i] = np.maximum(stats.mass[i], 1e-300) / total
            for c in range(self.n_mix):
                nk = stats.mass[i, c]
                if nk <= 1e-10:
                    continue
                mc = stats.first[i, c] / nk  # (μ − c)
                means[i, c] = mc + stats.shift  # Eq (17) mean
                if self.covariance == "full":
                    cov = stats.second[i, c] / nk - np.outer(mc, mc)  # Eq (17) covariance
                    cov = 0.5 * (cov + cov.T) + self.reg_covar * np.eye(k)
                else:
                    cov = np.maximum(stats.second[i, c] / nk - mc * mc, 0.0) + self.reg_covar
                covars[i, c] = cov
        return GaussianMixtureEmission(weights, means, covars, self.covariance, self.reg_covar)

    def sample(self, i: int, n: int, rng: np.random.Generator) -> np.ndarray:
        """n draws (n, k) from state i's mixture."""
        comp = rng.choice(self.n_mix, size=n, p=self.weights[i])
        out = np.empty((n, self.n_features))
        for c in range(self.n_mix):
            sel = comp == c
            if not sel.any():
                continue
            cov = self.covars[i, c] if self.covariance == "full" else np.diag(self.covars[i, c])
            chol = np.linalg.cholesky(cov)
            z = rng.standard_normal((int(sel.sum()), self.n_features))
            out[sel] = self.means[i, c] + z @ chol.T
        return out

    @classmethod
    def from_segments(
        cls,
        segments: list[np.ndarray],
        n_mix: int,
        covariance: str,
        reg_covar: float,
    ) -> GaussianMixtureEmission:
        """Initial parameters from the samples assigned to each state (list of (n_i, k) arrays).

        Components of a mixture are initialised by splitting the state's samples into K equal-count groups
        along their first principal direction (deterministic, no extra randomness).
        """
        k = segments[0].shape[1]
        n = len(segments)
        pooled = np.concatenate(segments, axis=0)
        pooled_var = pooled.var(axis=0) + reg_covar
        weights = np.full((n, n_mix), 1.0 / n_mix)
        means = np.empty((n, n_mix, k))
        covars = np.empty((n, n_mix, k, k)) if covariance == "full" else np.empty((n, n_mix, k))
        for i, Y in enumerate(segments):
            if Y.shape[0] == 0:
                Y = pooled
            groups: list[np.ndarray]
            if n_mix == 1 or Y.shape[0] < 2 * n_mix:
                groups = [Y] * n_mix
            else:
                centred = Y - Y.mean(axis=0)
                _, _, vt = np.linalg.svd(centred, full_matrices=False)
                order = np.argsort(centred @ vt[0])
                groups = [Y[idx] for idx in np.array_split(order, n_mix)]
            for c, G in enumerate(groups):
                means[i, c] = G.mean(axis=0)
                if G.shape[0] > k:
                    cov = np.atleast_2d(np.cov(G, rowvar=False, bias=True))
                else:
                    cov = np.diag(pooled_var)
                if covariance == "full":
                    covars[i, c] = cov + reg_covar * np.eye(k)
                else:
                    covars[i, c] = np.diag(cov) + reg_covar
        return cls(weights, means, covars, covariance, reg_covar)
