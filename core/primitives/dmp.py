"""Dynamic Movement Primitive of one phase (Sec 2.4.1, Eq 21–22).

Per dimension, with the phase duration τ and normalised time σ = t / τ ∈ [0, 1] (so d/dt = (1/τ) d/dσ),

    τ ż = α_z (β_z (g − x) − z) + f(c),   τ ẋ = z,   τ ċ = −α_s c          (Eq 21)
    f(c) = (Σ_i w_i ψ_i(c) / Σ_i ψ_i(c)) · a,   ψ_i(c) = exp(−h_i (c − c_i)²)   (Eq 22)

where c = exp(−α_s σ) ∈ (0, 1] is the canonical phase.  Eliminating τ gives the σ-domain form used here,
``x'' = α_z (β_z (g − x) − x') + f`` (primes: d/dσ), so the learned weights do not depend on τ and a rollout with a
different τ is a pure time scaling (velocities scale with 1/τ, accelerations with 1/τ²).

Amplitude a: Eq 22 uses a = g − x_0, which makes the forcing term scale with a new start and goal but is
ill-conditioned when the phase starts and ends at nearly the same coordinate.  A dimension with
|g − x_0| < ``scale_threshold`` × (its range over the phase) uses a fixed amplitude instead (that range) — its
shape is then reproduced unscaled.  The choice is stored per dimension in ``scaled_``.

Weights are fitted by ridge least squares on the target forcing ``f* = x'' − α_z (β_z (g − x) − x')``
(derivatives by second-order finite differences in σ).  Rollouts integrate the linear second-order system exactly
over each step with the forcing held at its mid-step value (zero-order hold; the discrete transition matrix is a
2 × 2 matrix exponential), vectorised over any number of parameter samples.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from core.errors import ConfigurationError, NotFittedError

__all__ = ["DMP", "DMPRollout"]


@dataclass(frozen=True)
class DMPRollout:
    """States of S rollouts at n values of σ.

    Attributes
    ----------
    sigma : ndarray (n,)
    position : ndarray (S, n, d)
    velocity : ndarray (S, n, d)       d/dσ (divide by τ for a time derivative).
    acceleration : ndarray (S, n, d)   d²/dσ² (divide by τ²).
    """

    sigma: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


@functools.lru_cache(maxsize=64)
def _zoh_cached(alpha_z: float, beta_z: float, step: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    a_mat = np.array([[0.0, 1.0], [-alpha_z * beta_z, -alpha_z]])
    # Transition expm(A h) and the zero-order-hold input ∫_0^h expm(A u) du · [0, 1]ᵀ, via one augmented exponential.
    aug = np.zeros((3, 3))
    aug[:2, :2] = a_mat
    aug[1, 2] = 1.0
    full = linalg.expm(aug * step)
    return tuple(full[:2, :2].reshape(-1)), tuple(full[:2, 2])


def _zoh(alpha_z: float, beta_z: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of x'' = −α_z β_z x − α_z x' + u over a step h (pure function of the gains)."""
    trans, gain = _zoh_cached(float(alpha_z), float(beta_z), float(step))
    return np.array(trans).reshape(2, 2), np.array(gain)


class DMP:
    """One-phase, d-dimensional DMP in normalised time σ ∈ [0, 1].

    Parameters
    ----------
    n_basis : int
        B basis functions per dimension over the canonical phase.
    alpha_z, beta_z : float
        Gains; ``beta_z`` defaults to ``alpha_z / 4`` (critical damping).
    alpha_s : float
        Decay of the canonical system; c runs from 1 to exp(−alpha_s).
    ridge : float
        Relative ridge of the weight least squares.
    scale_threshold : float
        See the module docstring.
    n_steps : int
        Integration steps over σ ∈ [0, 1].

    Attributes (after :meth:`fit`)
    ------------------------------
    weights_ : ndarray (d, B)
    start_, goal_ : ndarray (d,)        x_0 and g of the fitted target.
    start_velocity_ : ndarray (d,)      x'(0) (per unit σ).
    amplitude_ : ndarray (d,)           a of the fitted target.
    scaled_ : ndarray (d,) bool
    """

    def __init__(
        self,
        n_basis: int = 25,
        *,
        alpha_z: float = 25.0,
        beta_z: float | None = None,
        alpha_s: float = 4.0,
        ridge: float = 1e-8,
        scale_threshold: float = 0.1,
        n_steps: int = 500,
    ) -> None:
        self.n_basis = n_basis
        self.alpha_z = alpha_z
        self.beta_z = beta_z
        self.alpha_s = alpha_s
        self.ridge = ridge
        self.scale_threshold = scale_threshold
        self.n_steps = n_steps

    # ------------------------------------------------------------------ basis
    @property
    def _beta(self) -> float:
        return float(self.alpha_z) / 4.0 if self.beta_z is None else float(self.beta_z)

    def basis(self, sigma: np.ndarray) -> np.ndarray:
        """Normalised ψ_i(c(σ)) / Σ_j ψ_j(c(σ)), shape (n, B)."""
        b = int(self.n_basis)
        if b != self.n_basis or b < 2:
            raise ConfigurationError(f"DMP n_basis must be an integer ≥ 2, got {self.n_basis}")
        c = np.exp(-float(self.alpha_s) * np.asarray(sigma, dtype=float).reshape(-1))
        centres = np.exp(-float(self.alpha_s) * np.linspace(0.0, 1.0, b))
        gaps = np.abs(np.diff(centres))
        h = 1.0 / np.concatenate([gaps, gaps[-1:]]) ** 2
        expo = -h[None, :] * (c[:, None] - centres[None, :]) ** 2
        psi = np.exp(expo - expo.max(axis=1, keepdims=True))
        return psi / psi.sum(axis=1, keepdims=True)

    # ------------------------------------------------------------------ fitting
    def _target_forcing(self, y: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, ...]:
        dy = np.gradient(y, sigma, axis=0, edge_order=2)
        ddy = np.gradient(dy, sigma, axis=0, edge_order=2)
        g = y[-1]
        f = ddy - float(self.alpha_z) * (self._beta * (g - y) - dy)  # Eq (21) solved for f
        return f, dy

    def _amplitude(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        span = y.max(axis=0) - y.min(axis=0)
        delta = y[-1] - y[0]
        scaled = np.abs(delta) >= float(self.scale_threshold) * np.maximum(span, 1e-300)
        scaled &= np.abs(delta) > 0
        fixed = np.where(span > 0, span, 1.0)
        return np.where(scaled, delta, fixed), scaled

    def fit(self, y: np.ndarray, sigma: np.ndarray | None = None) -> DMP:
        """Fit the weights to one target trajectory of the phase.

        Parameters
        ----------
        y : ndarray (n, d)
            Target positions at ``sigma``.
        sigma : ndarray (n,), optional
            Increasing normalised times from 0 to 1 (default: equally spaced).
        """
        ya = np.asarray(y, dtype=float)
        ya = ya[:, None] if ya.ndim == 1 else ya
        if ya.shape[0] < 4:
            raise ConfigurationError(f"a DMP needs at least 4 target samples, got {ya.shape[0]}")
        sg = np.linspace(0.0, 1.0, ya.shape[0]) if sigma is None else np.asarray(sigma, dtype=float).reshape(-1)
        if sg.shape[0] != ya.shape[0] or np.any(np.diff(sg) <= 0):
            raise ConfigurationError("sigma must be strictly increasing with one value per target sample")
        amplitude, scaled = self._amplitude(ya)
        self.amplitude_ = amplitude
        self.scaled_ = scaled
        self.weights_ = self.fit_weights(ya, sg, amplitude)
        self.start_ = ya[0].copy()
        self.goal_ = ya[-1].copy()
        self.start_velocity_ = np.gradient(ya, sg, axis=0, edge_order=2)[0]
        return self

    def fit_weights(self, y: np.ndarray, sigma: np.ndarray, amplitude: np.ndarray | None = None) -> np.ndarray:
        """Least-squares weights (d, B) of a target under this DMP's gains (Eq 22), without changing ``self``."""
        ya = np.asarray(y, dtype=float)
        ya = ya[:, None] if ya.ndim == 1 else ya
        amp = self._amplitude(ya)[0] if amplitude is None else np.asarray(amplitude, dtype=float)
        f, _ = self._target_forcing(ya, sigma)
        psi = self.basis(sigma)
        gram = psi.T @ psi
        lam = float(self.ridge) * float(np.mean(np.diag(gram)))
        factor = linalg.cho_factor(gram + lam * np.eye(gram.shape[0]), lower=True)
        return linalg.cho_solve(factor, psi.T @ (f / amp)).T  # (d, B)

    def _check(self) -> None:
        if not hasattr(self, "weights_"):
            raise NotFittedError("this DMP is not fitted; call fit(y) first")

    # ------------------------------------------------------------------ rollout
    def amplitude_for(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """a for a new start and goal: g − x_0 on scaled dimensions, the fitted amplitude elsewhere; (..., d)."""
        self._check()
        return np.where(self.scaled_, np.asarray(goal) - np.asarray(start), self.amplitude_)

    def rollout(
        self,
        sigma: np.ndarray,
        *,
        start: np.ndarray | None = None,
        goal: np.ndarray | None = None,
        start_velocity: np.ndarray | None = None,
        weights: np.ndarray | None = None,
        amplitude: np.ndarray | None = None,
    ) -> DMPRollout:
        """Integrate Eq 21 from σ = 0 and report the state at ``sigma``.

        Parameters
        ----------
        sigma : ndarray (n,)
            Query points in [0, 1] (any order).
        start, goal, start_velocity : ndarray (d,) or (S, d), optional
            x_0, g and x'(0) (per unit σ); default the fitted ones.  Arrays with a leading S run S rollouts.
        weights : ndarray (d, B) or (S, d, B), optional
            Forcing weights; default the fitted ones.
        amplitude : ndarray (d,) or (S, d), optional
            Forcing amplitude a of Eq 22; default :meth:`amplitude_for` (start, goal).
        """
        self._check()
        sq = np.asarray(sigma, dtype=float).reshape(-1)
        x0 = np.atleast_2d(self.start_ if start is None else np.asarray(start, dtype=float))
        g = np.atleast_2d(self.goal_ if goal is None else np.asarray(goal, dtype=float))
        v0 = np.atleast_2d(self.start_velocity_ if start_velocity is None else np.asarray(start_velocity, float))
        w = self.weights_ if weights is None else np.asarray(weights, dtype=float)
        w = w[None] if w.ndim == 2 else w
        n_roll = max(x0.shape[0], g.shape[0], v0.shape[0], w.shape[0])
        d = self.weights_.shape[0]
        x0, g, v0 = (np.broadcast_to(a, (n_roll, d)) for a in (x0, g, v0))
        w = np.broadcast_to(w, (n_roll,) + self.weights_.shape)
        amp = self.amplitude_for(x0, g) if amplitude is None else np.broadcast_to(
            np.asarray(amplitude, dtype=float), (n_roll, d))  # (S, d)
        n = int(self.n_steps)
        step = 1.0 / n
        grid = np.linspace(0.0, 1.0, n + 1)
        mid_psi = self.basis(grid[:-1] + 0.5 * step)  # (n, B)
        forcing = np.einsum("nb,sdb->snd", mid_psi, w) * amp[:, None, :]  # Eq (22), (S, n, d)
        az, bz = float(self.alpha_z), self._beta
        trans, gain = _zoh(az, bz, step)
        pos = np.empty((n_roll, n + 1, d))
        vel = np.empty((n_roll, n + 1, d))
        x, v = x0.copy(), v0.copy()
        pos[:, 0], vel[:, 0] = x, v
        for i in range(n):
            u = az * bz * g + forcing[:, i]
            x, v = (trans[0, 0] * x + trans[0, 1] * v + gain[0] * u,
                    trans[1, 0] * x + trans[1, 1] * v + gain[1] * u)
            pos[:, i + 1], vel[:, i + 1] = x, v
        psi_all = self.basis(grid)
        f_all = np.einsum("nb,sdb->snd", psi_all, w) * amp[:, None, :]
        acc = az * (bz * (g[:, None, :] - pos) - vel) + f_all  # Eq (21)
        # Cubic Hermite interpolation between integration nodes (position from position + velocity, velocity
        # from velocity + acceleration; O(h⁴)), linear for the acceleration; vectorised over rollouts and dims.
        where = np.clip(sq, 0.0, 1.0) * n
        lo = np.minimum(np.floor(where).astype(np.int64), n - 1)
        u = (where - lo)[None, :, None]
        h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2

        def hermite(f: np.ndarray, df: np.ndarray) -> np.ndarray:
            return h00 * f[:, lo] + h10 * step * df[:, lo] + h01 * f[:, lo + 1] + h11 * step * df[:, lo + 1]

        out = [hermite(pos, vel), hermite(vel, acc), acc[:, lo] * (1.0 - u) + acc[:, lo + 1] * u]
        return DMPRollout(sigma=sq, position=out[0], velocity=out[1], acceleration=out[2])

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, object]:
        """Hyperparameters and fitted state as plain lists."""
        self._check()
        return {
            "n_basis": int(self.n_basis), "alpha_z": float(self.alpha_z),
            "beta_z": None if self.beta_z is None else float(self.beta_z), "alpha_s": float(self.alpha_s),
            "ridge": float(self.ridge), "scale_threshold": float(self.scale_threshold), "n_steps": int(self.n_steps),
            "weights": self.weights_.tolist(), "start": self.start_.tolist(), "goal": self.goal_.tolist(),
            "start_velocity": self.start_velocity_.tolist(), "amplitude": self.amplitude_.tolist(),
            "scaled": [bool(v) for v in self.scaled_],
        }

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> DMP:
        """Inverse of :meth:`to_dict`."""
        beta = data["beta_z"]
        obj = cls(
            int(data["n_basis"]), alpha_z=float(data["alpha_z"]),  # type: ignore[call-overload, arg-type]
            beta_z=None if beta is None else float(beta),  # type: ignore[arg-type]
            alpha_s=float(data["alpha_s"]), ridge=float(data["ridge"]),  # type: ignore[arg-type]
            scale_threshold=float(data["scale_threshold"]),  # type: ignore[arg-type]
            n_steps=int(data["n_steps"]),  # type: ignore[call-overload]
        )
        obj.weights_ = np.asarray(data["weights"], dtype=float)
        obj.start_ = np.asarray(data["start"], dtype=float)
        obj.goal_ = np.asarray(data["goal"], dtype=float)
        obj.start_velocity_ = np.asarray(data["start_velocity"], dtype=float)
        obj.amplitude_ = np.asarray(data["amplitude"], dtype=float)
        obj.scaled_ = np.asarray(data["scaled"], dtype=bool)
        return obj
