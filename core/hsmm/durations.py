"""Duration families p_i(d) on d = 1..D_max, truncated and renormalised, with their M-steps (Eq 17).

Every family is held as an (N, D_max) log-pmf matrix ``log_dur`` (column d − 1 is log p_i(d)); what differs is
how the M-step turns the expected duration counts η_i(d) = Σ_t ξ_{t,d}(·, i) (Eq 16) into new parameters.

=================  ====================================  =====================================================
family             p_i(d) ∝ (d = 1..D_max)               M-step
=================  ====================================  =====================================================
``nonparametric``  free pmf                              closed form p_i(d) = η_i(d) / Σ_d' η_i(d')  (Eq 17)
``gaussian``       exp(−(d − μ)² / 2σ²)                  exact weighted ML (see below)
``gamma``          d^(k−1) exp(−d / θ)                   exact weighted ML
``poisson``        λ^(d−1) / (d − 1)!   (shifted by 1)   exact weighted ML
``geometric``      ρ^(d−1)   (an HMM with self-loop ρ)   exact weighted ML
=================  ====================================  =====================================================

"Discretised" means the density evaluated at the integers and renormalised over 1..D_max (not CDF
differences), so every parametric family is an exponential family on a finite support: log p(d) = h(d) +
θ·s(d) − A(θ), with sufficient statistics s(d) = (d, d²) for the Gaussian, (log d, d) for the Gamma and d − 1
for Poisson and geometric.  For an exponential family the weighted maximum-likelihood M-step is *moment
matching*: E_θ[s(d)] = Σ_d η(d) s(d) / Σ_d η(d), and A is convex, so we solve it by damped Newton on θ
(gradient E_θ[s] − s̄, Hessian Cov_θ[s]) started from the untruncated closed form.  Because the truncation is
built into A, this is the exact M-step of the truncated family, which keeps EM monotone (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.special import gammaln

from core.errors import ConfigurationError

__all__ = ["FAMILIES", "DurationModel", "n_free_duration_parameters"]


def logsumexp(a: np.ndarray, axis: int | None = None, keepdims: bool = False) -> np.ndarray:
    """Log-sum-exp (Eq 18); plain numpy because this sits in the Newton loop of every M-step."""
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out if keepdims else (np.squeeze(out, axis=axis) if axis is not None else out.reshape(()))


FAMILIES = ("nonparametric", "gaussian", "gamma", "poisson", "geometric")
_N_PARAMS = {"gaussian": 2, "gamma": 2, "poisson": 1, "geometric": 1}


def n_free_duration_parameters(family: str, max_duration: int, min_duration: int = 1) -> int:
    """Free parameters of one state's duration pmf (D_max − D_min for the nonparametric pmf)."""
    if family == "nonparametric":
        return max_duration - min_duration
    return _N_PARAMS[family]


def _design(family: str, d_max: int, d_min: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Base measure h (D,) and sufficient statistics S (D, p) on 1..D_max (scaled for conditioning)."""
    d = np.arange(1, d_max + 1, dtype=float)
    x = d / d_max
    h = np.where(d >= d_min, 0.0, -np.inf)  # durations below D_min are impossible
    if family == "gaussian":
        return h, np.column_stack([x, x * x])
    if family == "gamma":
        return h, np.column_stack([np.log(d), x])
    if family == "poisson":
        return h - gammaln(d), (d - 1.0)[:, None]
    if family == "geometric":
        return h, (d - 1.0)[:, None]
    raise ConfigurationError(f"duration must be one of {FAMILIES}, got {family!r}")


def _initial_natural(family: str, mean: float, var: float, d_max: int) -> np.ndarray:
    """Untruncated closed-form parameters from a mean and variance of d, as natural parameters θ."""
    mean = max(mean, 1.0 + 1e-6)
    var = max(var, 1e-2)
    if family == "gaussian":
        mu, s2 = mean / d_max, var / d_max**2
        return np.array([mu / s2, -0.5 / s2])
    if family == "gamma":
        shape = max(mean * mean / var, 1e-3)
        scale = var / mean
        return np.array([shape - 1.0, -d_max / scale])
    if family == "poisson":
        return np.array([np.log(max(mean - 1.0, 1e-3))])
    rho = min(max(1.0 - 1.0 / mean, 1e-6), 1.0 - 1e-9)  # geometric
    return np.array([np.log(rho)])


@njit(cache=True, nogil=True)
def _objective(h, S, sbar, theta):  # pragma: no cover - compiled
    """f(θ) = A(θ) − θ·s̄ and the pmf p_θ on the support."""
    lp = h + S @ theta
    m = lp.max()
    z = np.exp(lp - m)
    total = z.sum()
    return m + np.log(total) - theta @ sbar, z / total


@njit(cache=True, nogil=True)
def _fit_natural(h, S, sbar, theta0):  # pragma: no cover - compiled
    """Moment matching E_θ[s] = s̄ by damped Newton (Armijo backtracking) on the convex f(θ) = A(θ) − θ·s̄."""
    theta = theta0.copy()
    p_dim = theta.shape[0]
    f0, prob = _objective(h, S, sbar, theta)
    for _ in range(100):
        mean = prob @ S
        grad = mean - sbar
        if np.max(np.abs(grad)) < 1e-12:
            break
        centred = S - mean
        cov = (centred * prob[:, None]).T @ centred + 1e-12 * np.eye(p_dim)
        if p_dim == 1:
            step = grad / cov[0, 0]
        else:
            det = cov[0, 0] * cov[1, 1] - cov[0, 1] * cov[1, 0]
            if det <= 0.0:
                step = grad.copy()
            else:
                step = np.empty(2)
                step[0] = (cov[1, 1] * grad[0] - cov[0, 1] * grad[1]) / det
                step[1] = (cov[0, 0] * grad[1] - cov[1, 0] * grad[0]) / det
        slope = grad @ step
        lam = 1.0
        accepted = False
        while lam > 1e-12:
            cand = theta - lam * step
            f1, p1 = _objective(h, S, sbar, cand)
            if np.isfinite(f1) and f1 <= f0 - 1e-4 * lam * slope:
                accepted = True
                break
            lam *= 0.5
        if not accepted:
            break
        theta, f0, prob = cand, f1, p1
    return theta


@dataclass
class DurationModel:
    """Per-state duration distributions of one family on D_min..D_max (zero probability below D_min).

    Attributes
    ----------
    family : str
    max_duration : int
        D_max.
    params : ndarray (N, p) or (N, D_max)
        Natural parameters θ for the parametric families, the pmf itself for ``nonparametric``.
    min_duration : int
        D_min ≥ 1, the shortest possible dwell (1: no restriction).
    """

    family: str
    max_duration: int
    params: np.ndarray
    min_duration: int = 1

    @property
    def n_states(self) -> int:
        return int(self.params.shape[0])

    def log_pmf(self) -> np.ndarray:
        """The (N, D_max) log-pmf matrix, each row normalised over 1..D_max."""
        if self.family == "nonparametric":
            with np.errstate(divide="ignore"):
                return np.log(self.params / self.params.sum(axis=1, keepdims=True))
        h, S = _design(self.family, self.max_duration, self.min_duration)
        lp = h[None, :] + self.params @ S.T
        return lp - logsumexp(lp, axis=1, keepdims=True)

    @classmethod
    def from_moments(
        cls, family: str, means: np.ndarray, stds: np.ndarray, max_duration: int, min_duration: int = 1
    ) -> DurationModel:
        """A model whose state i matches a discretised Gaussian of mean ``means[i]`` and std ``stds[i]``.

        Used for initialisation: the Gaussian pmf serves as expected counts η for the family's own M-step, so
        every family starts from the closest member to the same smooth prior (a raw histogram of a few initial
        segment lengths would give the nonparametric pmf zeros that EM can never leave).
        """
        if family not in FAMILIES:
            raise ConfigurationError(f"duration must be one of {FAMILIES}, got {family!r}")
        d = np.arange(1, max_duration + 1, dtype=float)
        eta = np.exp(-0.5 * ((d[None, :] - means[:, None]) / stds[:, None]) ** 2)
        eta = np.maximum(eta, 1e-300)
        eta[:, : min_duration - 1] = 0.0
        n = len(means)
        if family == "nonparametric":
            init = eta / eta.sum(axis=1, keepdims=True)
        else:
            init = np.stack(
                [
                    _initial_natural(family, float(means[i]), float(stds[i]) ** 2, max_duration)
                    for i in range(n)
                ]
            )
        model = cls(family, int(max_duration), init, int(min_duration))
        return model.m_step(eta)

    def m_step(self, eta: np.ndarray) -> DurationModel:
        """New parameters from expected duration counts ``eta`` (N, D_max) (Eq 17); empty states kept."""
        params = self.params.copy()
        mass = eta.sum(axis=1)
        if self.family == "nonparametric":
            for i in np.flatnonzero(mass > 0):
                params[i] = eta[i] / mass[i]  # Eq (17): p_i(d) = Σ_t ξ_{t,d}(i) / Σ_{t,d'} ξ_{t,d'}(i)
            return DurationModel(self.family, self.max_duration, params, self.min_duration)
        h, S = _design(self.family, self.max_duration, self.min_duration)
        for i in np.flatnonzero(mass > 0):
            sbar = (eta[i] / mass[i]) @ S  # weighted moments of the sufficient statistics
            params[i] = _fit_natural(h, np.ascontiguousarray(S), sbar, params[i].copy())
        return DurationModel(self.family, self.max_duration, params, self.min_duration)

    def moments(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation (N,) of each state's truncated pmf, in samples."""
        p = np.exp(self.log_pmf())
        d = np.arange(1, self.max_duration + 1, dtype=float)
        mean = p @ d
        var = np.maximum(p @ d**2 - mean**2, 0.0)
        return mean, np.sqrt(var)

    def describe(self, i: int) -> dict[str, float | list[float]]:
        """Human parameters of state i: Gaussian (mu, sigma), Gamma (shape, scale), Poisson (lam, shift),
        geometric (p_continue), nonparametric (pmf) — in samples, before truncation to 1..D_max."""
        th = self.params[i]
        d_max = self.max_duration
        if self.family == "gaussian":
            if th[1] < 0:
                s2 = -0.5 / th[1]
                return {"mu": float(th[0] * s2 * d_max), "sigma": float(np.sqrt(s2) * d_max)}
            return {"mu": float("inf"), "sigma": float("inf")}
        if self.family == "gamma":
            scale = float(-d_max / th[1]) if th[1] < 0 else float("inf")
            return {"shape": float(th[0] + 1.0), "scale": scale}
        if self.family == "poisson":
            return {"lam": float(np.exp(th[0])), "shift": 1.0}
        if self.family == "geometric":
            return {"p_continue": float(np.exp(th[0]))}
        return {"pmf": [float(x) for x in self.params[i] / self.params[i].sum()]}

    def sample(self, i: int, rng: np.random.Generator) -> int:
        """One duration d ∈ 1..D_max of state i."""
        p = np.exp(self.log_pmf()[i])
        return int(rng.choice(self.max_duration, p=p / p.sum())) + 1
