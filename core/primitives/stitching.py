"""Phase primitives concatenated at the decoded boundaries into one C¹ trajectory (Sec 2.4.1, 3.11).

Every model here is fitted from M demonstrations (positions + boundaries, Sec 2.3.3) and generates on any set of
semantic coordinates (phase k, s) for given phase durations D_k (the training means times a duration scale).
Time velocities are ``dy/dt = (dy/ds) / D_k``.

- :class:`StitchedProMP` — one Gaussian over the weights of *all* phases, ``W = [w_0, …, w_{N−1}]``, learned from
  the per-demonstration fits (so the covariance between phases is the data's).  Continuity is imposed exactly by
  conditioning this Gaussian (Eq 25 with zero noise) on the linear constraints

      Ψ_k(1) w_k − Ψ_{k+1}(0) w_{k+1} = 0,   Ψ'_k(1) w_k / D_k − Ψ'_{k+1}(0) w_{k+1} / D_{k+1} = 0,

  so the mean, every sample, and every conditioned version are C¹ at the boundaries, and the position covariance
  is *equal* on both sides of a boundary (the two expressions are the same random variable).  Σ_y is pooled over
  phases, so the noise term does not jump either.  Start, goal and via-points are further Eq 25 conditionings on
  the joint Gaussian, so a via-point in one phase reshapes the neighbouring phases coherently.
- :class:`StitchedGMR` — one GMR per phase, fitted on the phase's samples extended by ``blend`` (a fraction of the
  phase) into its neighbours; around each boundary the two phases' conditional means and covariances are blended
  over ±``blend``·min(D_k, D_{k+1}) with the quintic smoothstep q(u) = 10u³ − 15u⁴ + 6u⁵ (q' = q'' = 0 at both
  ends), which makes the mean C² and the covariance continuous; the covariance changes across the window only by
  the difference the two phases' data show at the boundary.
- :class:`StitchedDMP` — one DMP per phase (Eq 21–22), τ_k = D_k, fitted to the GMR mean of the phase (the paper's
  initialisation); the state is carried across boundaries (x continuous, and z rescaled by τ_{k+1}/τ_k so that
  ẋ = z/τ is continuous: C¹).  Uncertainty by Monte Carlo: per demonstration the vector
  θ = [x_0, ẋ_0, g_0 … g_{N−1}, W] is fitted (forcing weights in units of the nominal amplitude), θ ~ N(θ̄, Σ_θ)
  is centred on the GMR-initialised θ̄ (Σ_θ: sample covariance plus a ridge relative to each coordinate's
  variance), conditioned exactly on a given start/goal (Eq 25, partitioned form), sampled ``n_samples`` times and
  rolled out with the forcing amplitudes of the planned (mean) starts and goals; the reported covariance is
  diagonal (per-dimension MC variance).
- :class:`PiecewiseLinear` — the baseline of Sec 3.11: straight lines between the mean boundary positions (C⁰, no
  uncertainty).

Constraints that a model cannot impose natively (positions on GMR; via-points on DMP) are applied as a smooth
residual correction: the residuals at the constrained times (and zero at an unconstrained start/end) are joined by
minimum-jerk quintic transitions, which keeps the trajectory C² where it was and passes each point exactly; the
covariance is then left as the unconstrained model's (conservative).

Predictive inflation: with ``predictive=True`` (default) every covariance is multiplied by the variance factor κ
of the model's :class:`~core.primitives.calibration.RegionCalibration` (``calibration_``, set by
:func:`core.skill.learn.learn_skill`: cross-validated on the training demonstrations or the Student-t one), or —
for a model fitted on its own or read from an older file — by :func:`~core.primitives.promp.predictive_inflation`
(M), the finite-sample Student-t correction documented there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg

from core.alignment import phase_spans, sample_phase, semantic_to_time
from core.errors import ConfigurationError, NotFittedError
from core.primitives.calibration import RegionCalibration, calibration_from_dict, variance_factor
from core.primitives.dmp import DMP
from core.primitives.gmr import GMR
from core.primitives.promp import (
    _psd_sqrt,
    condition_gaussian,
    fit_weights,
    gaussian_basis,
)

__all__ = [
    "Constraint",
    "Rollout",
    "StitchedProMP",
    "StitchedGMR",
    "StitchedDMP",
    "PiecewiseLinear",
    "primitive_from_dict",
    "PRIMITIVES",
]


@dataclass(frozen=True)
class Constraint:
    """A position or time-velocity observation at semantic coordinate (phase, s).

    ``value`` is (d,); NaN entries leave that dimension free.  ``noise`` is the observation variance (0 = exact).
    """

    phase: int
    s: float
    value: np.ndarray
    derivative: int = 0
    noise: float = 0.0


@dataclass(frozen=True)
class Rollout:
    """A generated trajectory at the query points: mean, velocity, acceleration (T, d), covariance (T, d, d)."""

    mean: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    covariance: np.ndarray


def _check_queries(phase: np.ndarray, s: np.ndarray, n_phases: int) -> tuple[np.ndarray, np.ndarray]:
    k = np.asarray(phase).reshape(-1).astype(np.int64)
    sv = np.asarray(s, dtype=float).reshape(-1)
    if k.shape != sv.shape:
        raise ConfigurationError(f"{k.size} phase indices for {sv.size} fractions")
    if k.size and (k.min() < 0 or k.max() >= n_phases):
        raise ConfigurationError(f"phase indices must be in [0, {n_phases - 1}]")
    return k, sv


def _check_durations(durations: np.ndarray, n_phases: int) -> np.ndarray:
    d = np.asarray(durations, dtype=float).reshape(-1)
    if d.size != n_phases or np.any(~np.isfinite(d)) or np.any(d <= 0):
        raise ConfigurationError(f"need {n_phases} positive phase durations, got {d.tolist()}")
    return d


def _phase_nodes(n_samples: int, boundaries: np.ndarray, k: int, margin: float, max_nodes: int) -> np.ndarray:
    """s values covering [−margin, 1 + margin] at (at most) the demonstration's native resolution."""
    starts, ends = phase_spans(n_samples, boundaries)
    native = max(int(ends[k] - starts[k]), 1)  # a one-sample final phase still gets two (equal) nodes
    per_unit = min(native, max(int(max_nodes) - 1, 1))
    lo, hi = -float(margin), 1.0 + float(margin)
    return np.linspace(lo, hi, int(math.ceil(per_unit * (hi - lo))) + 1)


def _quintic(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q(u) = 10u³ − 15u⁴ + 6u⁵ on [0, 1] (clipped outside) and its first two derivatives."""
    u = np.clip(u, 0.0, 1.0)
    return (10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 * (1 - u) ** 2, 60 * u * (1 - u) * (1 - 2 * u))


def residual_correction(
    t: np.ndarray, knots: np.ndarray, residuals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offset δ(t) through ``residuals`` at ``knots`` with minimum-jerk transitions (C², flat at every knot).

    Parameters
    ----------
    t : ndarray (T,)
    knots : ndarray (K,)  increasing times
    residuals : ndarray (K, d)

    Returns
    -------
    offset, d_offset, dd_offset : ndarray (T, d)   δ, dδ/dt, d²δ/dt²; constant before the first and after the last knot.
    """
    tv = np.asarray(t, dtype=float).reshape(-1)
    kn = np.asarray(knots, dtype=float).reshape(-1)
    r = np.asarray(residuals, dtype=float)
    off = np.repeat(r[:1], tv.size, axis=0)
    d1 = np.zeros_like(off)
    d2 = np.zeros_like(off)
    for j in range(kn.size - 1):
        span = kn[j + 1] - kn[j]
        if span <= 0:
            continue
        sel = tv > kn[j]
        u = (tv[sel] - kn[j]) / span
        q, dq, ddq = _quintic(u)
        delta = r[j + 1] - r[j]
        off[sel] = r[j] + q[:, None] * delta
        d1[sel] = dq[:, None] * delta / span
        d2[sel] = ddq[:, None] * delta / span**2
    return off, d1, d2


def _apply_position_constraints(
    t: np.ndarray, rollout: Rollout, constraints: Sequence[Constraint], durations: np.ndarray,
    evaluate: Any, total: float,
) -> Rollout:
    """Residual correction for position constraints (see the module docstring)."""
    pos = [c for c in constraints if c.derivative == 0]
    if any(c.derivative != 0 for c in constraints):
        raise ConfigurationError("this primitive accepts position constraints only; velocity conditioning needs ProMP")
    if not pos:
        return rollout
    times = np.array([float(semantic_to_time(durations, np.array([c.phase]), np.array([c.s]))[0]) for c in pos])
    at = evaluate(times)  # (K, d) model positions at the constrained times
    res = np.stack([np.where(np.isnan(c.value), 0.0, c.value - at[i]) for i, c in enumerate(pos)])
    d = res.shape[1]
    kn, rs = list(times), list(res)
    if min(kn) > 1e-12 * max(total, 1.0):
        kn.insert(0, 0.0)
        rs.insert(0, np.zeros(d))
    if max(kn) < total * (1 - 1e-12):
        kn.append(total)
        rs.append(np.zeros(d))
    order = np.argsort(kn, kind="stable")
    off, d1, d2 = residual_correction(t, np.asarray(kn)[order], np.stack(rs)[order])
    return Rollout(rollout.mean + off, rollout.velocity + d1, rollout.acceleration + d2, rollout.covariance)


# ====================================================================================================== ProMP
class StitchedProMP:
    """A ProMP over all phases with exact C¹ continuity at the boundaries (see the module docstring).

    Parameters
    ----------
    n_basis : int
        Basis functions per phase and dimension.
    width, ridge, cov_reg, noise_floor : float
        As in :class:`~core.primitives.promp.ProMP`.
    continuity : {"c1", "c0", "none"}
        Which boundary constraints to impose.
    predictive : bool
        Multiply covariances by the finite-sample inflation c(M).
    max_nodes : int
        Cap on samples per phase and demonstration used in the fits.
    localisation : float or None
        Length of the covariance taper as a fraction of the total duration (default 0.25; None = the raw sample
        covariance), see :meth:`_localise`.

    Attributes (after :meth:`fit`)
    ------------------------------
    mean_ : ndarray (N·d·B,)             weight mean after the continuity constraints.
    cov_ : ndarray (N·d·B, N·d·B)
    noise_ : ndarray (d,)                Σ_y diagonal (pooled over phases).
    durations_ : ndarray (N,)            mean phase durations (s) the velocity constraints use.
    n_phases_, n_dims_, n_demos_ : int
    """

    kind = "promp"

    def __init__(
        self,
        n_basis: int = 12,
        *,
        width: float = 1.0,
        ridge: float = 1e-6,
        cov_reg: float = 1e-4,
        noise_floor: float = 1e-8,
        continuity: str = "c1",
        predictive: bool = True,
        max_nodes: int = 400,
        localisation: float | None = 0.25,
    ) -> None:
        self.n_basis = n_basis
        self.width = width
        self.ridge = ridge
        self.cov_reg = cov_reg
        self.noise_floor = noise_floor
        self.continuity = continuity
        self.predictive = predictive
        self.max_nodes = max_nodes
        self.localisation = localisation

    @property
    def _block(self) -> int:
        return int(self.n_dims_) * int(self.n_basis)

    def fit(
        self, positions: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], durations: np.ndarray
    ) -> StitchedProMP:
        """Fit from demonstrations (T_m, d) and their boundaries (N−1,); ``durations`` (N,) are the mean durations."""
        if self.continuity not in ("c1", "c0", "none"):
            raise ConfigurationError(f"continuity must be 'c1', 'c0' or 'none', got {self.continuity!r}")
        pos = [np.asarray(p, dtype=float) for p in positions]
        n_phases = int(np.asarray(boundaries[0]).size) + 1
        self.durations_ = _check_durations(durations, n_phases)
        d = pos[0].shape[1]
        residuals, demo_nodes = [], []
        for p, b in zip(pos, boundaries):
            nodes = []
            for k in range(n_phases):
                s = _phase_nodes(p.shape[0], np.asarray(b), k, 0.0, self.max_nodes)
                y = sample_phase(p, b, k, s)
                (phi,) = gaussian_basis(s, self.n_basis, self.width)
                residuals.append(fit_weights(phi, y, self.ridge)[1])  # unconstrained per-phase fit: Σ_y
                nodes.append((phi, y))
            demo_nodes.append(nodes)
        all_r = np.concatenate(residuals)
        dof = max(all_r.shape[0] - len(residuals) * int(self.n_basis), 1)
        var_y = np.concatenate(pos).var(axis=0)
        noise = np.maximum((all_r**2).sum(axis=0) / dof, self.noise_floor * np.maximum(var_y, 1e-300))
        self.n_phases_, self.n_dims_, self.n_demos_ = n_phases, d, len(pos)
        self.calibration_: RegionCalibration | None = None
        rows = self._continuity_rows()
        null = np.eye(n_phases * d * int(self.n_basis)) if rows is None else linalg.null_space(rows)
        weights = self._constrained_weights(demo_nodes, rows, null)
        w_arr = np.stack(weights)
        mean = w_arr.mean(axis=0)
        sample = np.cov(w_arr, rowvar=False, ddof=1) if w_arr.shape[0] > 1 else np.zeros((null.shape[0],) * 2)
        if self.localisation is not None and w_arr.shape[0] > 1:
            sample = self._localise(sample, null)
        eps = float(self.cov_reg) * max(float(np.trace(sample)) / null.shape[1], float(noise.mean()), 1e-300)
        cov = sample + eps * (null @ null.T)  # the ridge lives in the constraint null space too
        self.noise_ = noise
        self.weights_ = w_arr
        self.mean_, self.cov_ = mean, 0.5 * (cov + cov.T)
        return self

    def _constrained_weights(
        self, demo_nodes: list[list[tuple[np.ndarray, np.ndarray]]], rows: np.ndarray | None, null: np.ndarray
    ) -> list[np.ndarray]:
        """Constrained ridge fit per demonstration: W_m = argmin ‖Φ W − y‖² + λ‖W‖² subject to A W = 0, so every
        W_m (hence μ_W and the sample covariance) satisfies the continuity constraints exactly.

        It equals W_m = N (Nᵀ G N + λ I)⁻¹ Nᵀ b with N an orthonormal basis of null(A) (NᵀN = I), λ = ridge ×
        mean diag(Nᵀ G N), but is solved without the dense (n × n) reduced system: G is block diagonal (one
        Φ_kᵀΦ_k block per phase and axis), so H = G + λI is inverted block by block and the constraints enter
        through the small Schur complement Q H⁻¹ Qᵀ, Q an orthonormal basis of A's rows (the KKT system of the
        same problem).  O(N d B³ + n r²) per demonstration instead of O(n³), n = N d B, r = rank A.
        """
        b, d = int(self.n_basis), int(self.n_dims_)
        projector = null @ null.T  # N Nᵀ: trace(Nᵀ G N) = Σ_blocks ⟨G_blk, P_blk⟩
        q = None if rows is None else linalg.orth(rows.T).T  # (r, n), orthonormal rows spanning A's row space
        out = []
        for nodes in demo_nodes:
            grams = [phi.T @ phi for phi, _ in nodes]  # (B, B) per phase, the same for every axis
            rhs = np.concatenate([(phi.T @ y).T.reshape(-1) for phi, y in nodes])  # phase-major, then axis
            trace = sum(
                float(np.sum(g * projector[k * d * b + j * b : k * d * b + (j + 1) * b,
                                           k * d * b + j * b : k * d * b + (j + 1) * b]))
                for k, g in enumerate(grams) for j in range(d)
            )
            lam = float(self.ridge) * trace / null.shape[1]
            factors = [linalg.cho_factor(g + lam * np.eye(b), lower=True) for g in grams]

            def solve(x: np.ndarray, factors: list = factors) -> np.ndarray:  # H⁻¹ x, x (n,) or (n, c)
                y = np.empty_like(x)
                for k, f in enumerate(factors):
                    for j in range(d):
                        sl = slice(k * d * b + j * b, k * d * b + (j + 1) * b)
                        y[sl] = linalg.cho_solve(f, x[sl])
                return y

            w = solve(rhs)
            if q is not None and q.shape[0]:
                hq = solve(np.ascontiguousarray(q.T))  # H⁻¹ Qᵀ (n, r)
                mu = linalg.solve(q @ hq, q @ w, assume_a="pos")
                w = w - hq @ mu
            out.append(w)
        return out

    def _localise(self, sample: np.ndarray, null: np.ndarray) -> np.ndarray:
        """Covariance localisation: S ∘ C projected back onto the continuity null space.

        With M demonstrations the sample covariance S of the weights has rank ≤ M − 1, and its long-range entries
        (start ↔ goal) are mostly sampling noise: conditioning on a new goal would then move the start through
        spurious correlations, and conditioning on start and goal would collapse the band everywhere.  As in
        ensemble Kalman filters, we taper S by the Schur product with a Gaussian correlation
        C_ij = exp(−½ (u_i − u_j)² / L²) of the basis centres' positions u on the stitched timeline (seconds on the
        mean durations), L = ``localisation`` × total duration.  The taper leaves the diagonal — each basis weight's
        variance, hence the band's width — unchanged (the projection changes it only where boundary constraints
        couple neighbouring weights); the Schur product of two PSD matrices is PSD; the projector P = N Nᵀ onto the
        null space of the continuity rows keeps every boundary constraint exact.
        """
        length = float(self.localisation) if self.localisation is not None else 0.0
        if not (math.isfinite(length) and length > 0):
            raise ConfigurationError(f"localisation must be a positive fraction of the duration or None, got {length}")
        b, d = int(self.n_basis), int(self.n_dims_)
        starts = np.concatenate([[0.0], np.cumsum(self.durations_)[:-1]])
        centres = np.linspace(0.0, 1.0, b)
        u = np.concatenate([np.tile(starts[k] + centres * self.durations_[k], d) for k in range(self.n_phases_)])
        scale = length * float(np.sum(self.durations_))
        taper = np.exp(-0.5 * ((u[:, None] - u[None, :]) / scale) ** 2)
        proj = null @ null.T
        local = proj @ (sample * taper) @ proj
        return 0.5 * (local + local.T)

    def _check(self) -> None:
        if not hasattr(self, "mean_"):
            raise NotFittedError("this StitchedProMP is not fitted; call fit(positions, boundaries, durations)")

    def _row(self, phase: int, s: float, derivative: int, dim: int, scale: float = 1.0) -> np.ndarray:
        """One row of H: d^derivative y_dim / ds^derivative at (phase, s), times ``scale``."""
        mats = gaussian_basis(np.array([float(s)]), self.n_basis, self.width, derivatives=derivative)
        row = np.zeros(self.n_phases_ * self._block)
        start = phase * self._block + dim * int(self.n_basis)
        row[start : start + int(self.n_basis)] = mats[derivative][0] * scale
        return row

    def _continuity_rows(self) -> np.ndarray | None:
        if self.continuity == "none" or self.n_phases_ == 1:
            return None
        rows = []
        orders = (0, 1) if self.continuity == "c1" else (0,)
        for k in range(self.n_phases_ - 1):
            for order in orders:
                sl = 1.0 / self.durations_[k] ** order
                sr = 1.0 / self.durations_[k + 1] ** order
                for j in range(self.n_dims_):
                    rows.append(self._row(k, 1.0, order, j, sl) - self._row(k + 1, 0.0, order, j, sr))
        return np.stack(rows)

    def _constraint_rows(
        self, constraints: Sequence[Constraint], durations: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rows, values, noise = [], [], []
        for c in constraints:
            if c.derivative not in (0, 1):
                raise ConfigurationError(f"constraint derivative must be 0 or 1, got {c.derivative}")
            val = np.asarray(c.value, dtype=float).reshape(-1)
            if val.size != self.n_dims_:
                raise ConfigurationError(f"constraint value has {val.size} entries; the skill has {self.n_dims_} dims")
            scale = 1.0 / durations[c.phase] ** c.derivative
            for j in range(self.n_dims_):
                if np.isnan(val[j]):
                    continue
                rows.append(self._row(int(c.phase), float(c.s), c.derivative, j, scale))
                values.append(val[j])
                noise.append(max(float(c.noise), 0.0))
        return np.asarray(rows), np.asarray(values), np.asarray(noise)

    def condition(
        self, constraints: Sequence[Constraint], durations: np.ndarray | None = None
    ) -> StitchedProMP:
        """A new model conditioned on position/velocity constraints (Eq 25); ``durations`` convert time velocities."""
        self._check()
        dur = self.durations_ if durations is None else _check_durations(durations, self.n_phases_)
        rows, values, noise = self._constraint_rows(constraints, dur)
        new = StitchedProMP.__new__(StitchedProMP)
        new.__dict__.update({k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()})
        if rows.size:
            level = float(np.mean(self.noise_))
            r = np.diag(np.maximum(noise, 1e-12 * level))
            new.mean_, new.cov_ = condition_gaussian(self.mean_, self.cov_, rows, values, r)
        return new

    def _evaluate(
        self, phase: np.ndarray, s: np.ndarray, durations: np.ndarray, mean: np.ndarray, cov: np.ndarray | None
    ) -> Rollout:
        n, d, b = phase.size, self.n_dims_, int(self.n_basis)
        out = [np.zeros((n, d)) for _ in range(3)]
        covariance = np.zeros((n, d, d))
        for k in np.unique(phase):
            sel = phase == k
            mats = gaussian_basis(s[sel], b, self.width, derivatives=2)
            blk = slice(int(k) * self._block, (int(k) + 1) * self._block)
            mu = mean[blk].reshape(d, b)
            for i, order in enumerate((0, 1, 2)):
                out[i][sel] = mats[order] @ mu.T / durations[k] ** order
            if cov is not None:
                # Ψ Σ_w Ψᵀ per sample as two matrix products (einsum's generic path was the cost of generate)
                ck = cov[blk, blk].reshape(d, b, d, b).transpose(1, 0, 2, 3).reshape(b, d * d * b)
                left = (mats[0] @ ck).reshape(-1, d * d, b)  # Σ_b φ_b Σ[i b, j c], (n, d·d, B)
                covariance[sel] = np.matmul(left, mats[0][:, :, None])[:, :, 0].reshape(-1, d, d)
        if cov is not None:
            covariance += np.diag(self.noise_)[None]
            if self.predictive:
                covariance *= variance_factor(self.calibration_, self.n_demos_)
        return Rollout(out[0], out[1], out[2], covariance)

    def generate(
        self, phase: np.ndarray, s: np.ndarray, durations: np.ndarray | None = None,
        constraints: Sequence[Constraint] = (),
    ) -> Rollout:
        """Mean, velocity, acceleration (analytic) and covariance at (phase, s) under ``constraints``."""
        self._check()
        k, sv = _check_queries(phase, s, self.n_phases_)
        dur = self.durations_ if durations is None else _check_durations(durations, self.n_phases_)
        model = self.condition(constraints, dur) if constraints else self
        return model._evaluate(k, sv, dur, model.mean_, model.cov_)

    def sample(
        self, phase: np.ndarray, s: np.ndarray, n_samples: int = 1, *,
        random_state: int | np.random.Generator | None = 0,
    ) -> np.ndarray:
        """Trajectories drawn from the weight distribution (no observation noise), shape (n_samples, T, d)."""
        self._check()
        k, sv = _check_queries(phase, s, self.n_phases_)
        rng = np.random.default_rng(random_state)
        factor = _psd_sqrt(self.cov_)
        draws = self.mean_ + rng.standard_normal((int(n_samples), factor.shape[1])) @ factor.T
        return np.stack([self._evaluate(k, sv, self.durations_, w, None).mean for w in draws])

    def to_dict(self) -> dict[str, Any]:
        self._check()
        return {
            "kind": self.kind,
            "params": {"n_basis": int(self.n_basis), "width": float(self.width), "ridge": float(self.ridge),
                       "cov_reg": float(self.cov_reg), "noise_floor": float(self.noise_floor),
                       "continuity": self.continuity, "predictive": bool(self.predictive),
                       "max_nodes": int(self.max_nodes),
                       "localisation": None if self.localisation is None else float(self.localisation)},
            "mean": self.mean_.tolist(), "cov": self.cov_.tolist(), "noise": self.noise_.tolist(),
            "weights": self.weights_.tolist(), "durations": self.durations_.tolist(),
            "n_phases": int(self.n_phases_), "n_dims": int(self.n_dims_), "n_demos": int(self.n_demos_),
            "calibration": None if self.calibration_ is None else self.calibration_.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StitchedProMP:
        obj = cls(**data["params"])
        obj.mean_ = np.asarray(data["mean"], dtype=float)
        obj.cov_ = np.asarray(data["cov"], dtype=float)
        obj.noise_ = np.asarray(data["noise"], dtype=float)
        obj.weights_ = np.asarray(data["weights"], dtype=float)
        obj.durations_ = np.asarray(data["durations"], dtype=float)
        obj.n_phases_, obj.n_dims_, obj.n_demos_ = int(data["n_phases"]), int(data["n_dims"]), int(data["n_demos"])
        obj.calibration_ = calibration_from_dict(data.get("calibration"))
        return obj


# ====================================================================================================== GMR
class StitchedGMR:
    """One GMR per phase, blended C² across boundaries (see the module docstring).

    Parameters
    ----------
    max_components : int
        Largest K tried by BIC in each phase.
    n_components : int or "bic"
    covariance_floor : float
        EM covariance floor (standardised units).
    blend : float
        Half-width of the blending window as a fraction of the shorter adjacent phase, in (0, 0.5].
    predictive : bool
        Multiply covariances by c(M).
    max_nodes : int
        Cap on samples per phase and demonstration in the EM data.
    random_state : int

    Attributes (after :meth:`fit`)
    ------------------------------
    phases_ : list of GMR (N,)
    durations_ : ndarray (N,)
    n_phases_, n_dims_, n_demos_ : int
    """

    kind = "gmr"

    def __init__(
        self,
        max_components: int = 6,
        *,
        n_components: int | str = "bic",
        covariance_floor: float = 1e-4,
        blend: float = 0.1,
        predictive: bool = True,
        max_nodes: int = 60,
        random_state: int = 0,
    ) -> None:
        self.max_components = max_components
        self.n_components = n_components
        self.covariance_floor = covariance_floor
        self.blend = blend
        self.predictive = predictive
        self.max_nodes = max_nodes
        self.random_state = random_state

    def fit(
        self, positions: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], durations: np.ndarray
    ) -> StitchedGMR:
        """Fit one GMM per phase on (s, y) pooled over demonstrations."""
        if not 0 < self.blend <= 0.5:
            raise ConfigurationError(f"blend must be in (0, 0.5], got {self.blend}")
        pos = [np.asarray(p, dtype=float) for p in positions]
        n_phases = int(np.asarray(boundaries[0]).size) + 1
        self.durations_ = _check_durations(durations, n_phases)
        self.phases_ = []
        for k in range(n_phases):
            xs, ys = [], []
            for p, b in zip(pos, boundaries):
                s = _phase_nodes(p.shape[0], np.asarray(b), k, self.blend, self.max_nodes)
                xs.append(s)
                ys.append(sample_phase(p, b, k, s))
            gmr = GMR(self.n_components, max_components=self.max_components,
                      covariance_floor=self.covariance_floor, random_state=self.random_state)
            self.phases_.append(gmr.fit(np.concatenate(xs), np.concatenate(ys)))
        self.n_phases_, self.n_dims_, self.n_demos_ = n_phases, pos[0].shape[1], len(pos)
        self.calibration_: RegionCalibration | None = None
        return self

    def _check(self) -> None:
        if not hasattr(self, "phases_"):
            raise NotFittedError("this StitchedGMR is not fitted; call fit(positions, boundaries, durations)")

    def _blend_weights(self, t: np.ndarray, durations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ω_k(t) and dω_k/dt, each (N, T): a partition of unity with quintic ramps at the boundaries."""
        n = self.n_phases_
        offsets = np.concatenate([[0.0], np.cumsum(durations)])
        half = float(self.blend) * np.minimum(durations[:-1], durations[1:])  # (N-1,)
        ramps, dramps = [], []
        for j in range(n - 1):
            q, dq, _ = _quintic((t - (offsets[j + 1] - half[j])) / (2 * half[j]))
            ramps.append(q)
            dramps.append(dq / (2 * half[j]))
        w = np.ones((n, t.size))
        dw = np.zeros((n, t.size))
        for k in range(n):
            left = ramps[k - 1] if k > 0 else np.ones(t.size)
            dleft = dramps[k - 1] if k > 0 else np.zeros(t.size)
            right = 1.0 - ramps[k] if k < n - 1 else np.ones(t.size)
            dright = -dramps[k] if k < n - 1 else np.zeros(t.size)
            w[k] = left * right
            dw[k] = dleft * right + left * dright
        return w, dw

    def _mean_velocity_cov(
        self, t: np.ndarray, durations: np.ndarray, with_cov: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        offsets = np.concatenate([[0.0], np.cumsum(durations)])
        w, dw = self._blend_weights(t, durations)
        d = self.n_dims_
        mean = np.zeros((t.size, d))
        vel = np.zeros((t.size, d))
        cov = np.zeros((t.size, d, d))
        for k, gmr in enumerate(self.phases_):
            sel = w[k] > 0
            sel |= dw[k] != 0
            if not sel.any():
                continue
            s = (t[sel] - offsets[k]) / durations[k]
            pred = gmr.predict(s, gradient=True)
            grad = pred.gradient if pred.gradient is not None else np.zeros(pred.mean.shape + (1,))
            mean[sel] += w[k, sel, None] * pred.mean
            vel[sel] += w[k, sel, None] * grad[:, :, 0] / durations[k] + dw[k, sel, None] * pred.mean
            if with_cov:
                cov[sel] += w[k, sel, None, None] * pred.covariance
        if with_cov and self.predictive:
            cov *= variance_factor(self.calibration_, self.n_demos_)
        return mean, vel, cov

    def generate(
        self, phase: np.ndarray, s: np.ndarray, durations: np.ndarray | None = None,
        constraints: Sequence[Constraint] = (),
    ) -> Rollout:
        """Blended GMR mean, velocity (analytic), acceleration (central difference of the velocity), covariance."""
        self._check()
        k, sv = _check_queries(phase, s, self.n_phases_)
        dur = self.durations_ if durations is None else _check_durations(durations, self.n_phases_)
        t = semantic_to_time(dur, k, sv)
        total = float(dur.sum())
        mean, vel, cov = self._mean_velocity_cov(t, dur)
        h = 1e-4 * float(dur.min())
        _, vp, _ = self._mean_velocity_cov(t + h, dur, with_cov=False)
        _, vm, _ = self._mean_velocity_cov(t - h, dur, with_cov=False)
        base = Rollout(mean, vel, (vp - vm) / (2 * h), cov)
        return _apply_position_constraints(
            t, base, constraints, dur, lambda tt: self._mean_velocity_cov(tt, dur, with_cov=False)[0], total
        )

    def to_dict(self) -> dict[str, Any]:
        self._check()
        return {
            "kind": self.kind,
            "params": {"max_components": int(self.max_components),
                       "n_components": self.n_components if isinstance(self.n_components, str)
                       else int(self.n_components),
                       "covariance_floor": float(self.covariance_floor), "blend": float(self.blend),
                       "predictive": bool(self.predictive), "max_nodes": int(self.max_nodes),
                       "random_state": int(self.random_state)},
            "phases": [g.to_dict() for g in self.phases_], "durations": self.durations_.tolist(),
            "n_phases": int(self.n_phases_), "n_dims": int(self.n_dims_), "n_demos": int(self.n_demos_),
            "calibration": None if self.calibration_ is None else self.calibration_.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StitchedGMR:
        obj = cls(**data["params"])
        obj.phases_ = [GMR.from_dict(g) for g in data["phases"]]
        obj.durations_ = np.asarray(data["durations"], dtype=float)
        obj.n_phases_, obj.n_dims_, obj.n_demos_ = int(data["n_phases"]), int(data["n_dims"]), int(data["n_demos"])
        obj.calibration_ = calibration_from_dict(data.get("calibration"))
        return obj


# ====================================================================================================== DMP
class StitchedDMP:
    """Chained per-phase DMPs, initialised from the GMR mean, with Monte-Carlo uncertainty.

    Parameters
    ----------
    n_basis : int
        Basis functions per phase and dimension.
    alpha_z, alpha_s : float
        DMP gains (β_z = α_z / 4).
    n_samples : int
        Monte-Carlo rollouts for the covariance.
    cov_reg : float
        Ridge on Σ_θ relative to each coordinate's own variance (Σ_θ = S + cov_reg · diag(S)).
    predictive : bool
        Multiply the MC covariance by c(M).
    gmr_options : dict, optional
        Options of the :class:`StitchedGMR` that provides the initialisation.
    random_state : int
        Seed of the MC draws (each :meth:`generate` call uses the same seed, so it is deterministic).

    Attributes (after :meth:`fit`)
    ------------------------------
    phases_ : list of DMP (N,)
    theta_mean_, theta_cov_ : ndarray (P,), (P, P)   P = 2d + N·d + N·d·B, layout [x0, ẋ0, g_0..g_{N−1}, W].
    durations_ : ndarray (N,)
    """

    kind = "dmp"

    def __init__(
        self,
        n_basis: int = 25,
        *,
        alpha_z: float = 25.0,
        alpha_s: float = 4.0,
        n_samples: int = 64,
        cov_reg: float = 1e-4,
        predictive: bool = True,
        gmr_options: dict[str, Any] | None = None,
        random_state: int = 0,
    ) -> None:
        self.n_basis = n_basis
        self.alpha_z = alpha_z
        self.alpha_s = alpha_s
        self.n_samples = n_samples
        self.cov_reg = cov_reg
        self.predictive = predictive
        self.gmr_options = gmr_options
        self.random_state = random_state

    def fit(
        self, positions: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], durations: np.ndarray,
        gmr: StitchedGMR | None = None,
    ) -> StitchedDMP:
        """Fit the nominal DMPs on the GMR mean (``gmr`` or a fresh one) and the MC parameter distribution."""
        pos = [np.asarray(p, dtype=float) for p in positions]
        n_phases = int(np.asarray(boundaries[0]).size) + 1
        dur = _check_durations(durations, n_phases)
        if gmr is None:
            gmr = StitchedGMR(**(self.gmr_options or {})).fit(pos, boundaries, dur)
        d = pos[0].shape[1]
        sigma = np.linspace(0.0, 1.0, 200)
        self.phases_ = []
        nominal_goals = []
        for k in range(n_phases):
            target = gmr.generate(np.full(sigma.size, k), sigma, dur).mean
            dmp = DMP(self.n_basis, alpha_z=self.alpha_z, alpha_s=self.alpha_s).fit(target, sigma)
            self.phases_.append(dmp)
            nominal_goals.append(dmp.goal_)
        first = self.phases_[0]
        theta_bar = np.concatenate(
            [first.start_, first.start_velocity_ / dur[0], np.concatenate(nominal_goals)]
            + [p.weights_.reshape(-1) for p in self.phases_]
        )
        thetas = []
        for p, b in zip(pos, boundaries):
            goals, ws = [], []
            x0 = v0 = None
            for k, dmp in enumerate(self.phases_):
                nodes = _phase_nodes(p.shape[0], np.asarray(b), k, 0.0, 200)
                y = sample_phase(p, b, k, nodes)
                if k == 0:
                    x0 = y[0]
                    v0 = np.gradient(y, nodes, axis=0, edge_order=2)[0] / dur[0]
                # Forcing in units of the nominal amplitude: the weight spread is then the spread of the forcing
                # itself (a demonstration's own g − x₀ can be tiny or change sign, which would blow it up).
                ws.append(dmp.fit_weights(y, nodes, dmp.amplitude_).reshape(-1))
                goals.append(y[-1])
            if x0 is None or v0 is None:  # pragma: no cover - the loop always visits phase 0
                raise ConfigurationError("a DMP skill needs at least one phase")
            thetas.append(np.concatenate([x0, v0, np.concatenate(goals)] + ws))
        th = np.stack(thetas)
        centred = th - th.mean(axis=0) + theta_bar
        # θ mixes positions (m), velocities and forcing weights (large): a ridge relative to each coordinate's own
        # variance, not an isotropic one.
        sample = np.cov(centred, rowvar=False, ddof=1) if centred.shape[0] > 1 else np.zeros((th.shape[1],) * 2)
        diag = np.diag(sample)
        floor = 1e-12 * max(float(diag.mean()), 1e-300)
        cov = sample + np.diag(float(self.cov_reg) * diag + floor)
        self.theta_mean_, self.theta_cov_ = theta_bar, cov
        self.durations_ = dur
        self.n_phases_, self.n_dims_, self.n_demos_ = n_phases, d, len(pos)
        self.calibration_: RegionCalibration | None = None
        return self

    def _check(self) -> None:
        if not hasattr(self, "phases_"):
            raise NotFittedError("this StitchedDMP is not fitted; call fit(positions, boundaries, durations)")

    def _unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        d, n, b = self.n_dims_, self.n_phases_, int(self.n_basis)
        x0, v0 = theta[:, :d], theta[:, d : 2 * d]
        goals = theta[:, 2 * d : 2 * d + n * d].reshape(-1, n, d)
        w = theta[:, 2 * d + n * d :].reshape(-1, n, d, b)
        return x0, v0, goals, w

    def _chain(
        self, theta: np.ndarray, phase: np.ndarray, s: np.ndarray, durations: np.ndarray,
        plan: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Roll out S parameter vectors (S, P) through all phases; states at the queries, each (S, T, d).

        ``plan`` (P,) — default the mean of ``theta`` — fixes the forcing amplitudes (planned start and goal).
        """
        x0, v0, goals, w = self._unpack(theta)
        plan_x0, _, plan_goals, _ = self._unpack(theta.mean(axis=0, keepdims=True) if plan is None else plan[None])
        n_roll, t_len, d = theta.shape[0], phase.size, self.n_dims_
        out = [np.zeros((n_roll, t_len, d)) for _ in range(3)]
        x, v = x0, v0 * self.durations_[0]  # σ-velocity of phase 0 (invariant under a uniform time scaling)
        for k, dmp in enumerate(self.phases_):
            sel = np.flatnonzero(phase == k)
            query = np.concatenate([s[sel], [1.0]])
            # Eq 22's amplitude from the planned start and goal of the phase, the same for every draw.
            start_k = plan_x0[0] if k == 0 else plan_goals[0, k - 1]
            amp = dmp.amplitude_for(start_k, plan_goals[0, k])
            roll = dmp.rollout(query, start=x, goal=goals[:, k], start_velocity=v, weights=w[:, k], amplitude=amp)
            tau = durations[k]
            out[0][:, sel] = roll.position[:, :-1]
            out[1][:, sel] = roll.velocity[:, :-1] / tau
            out[2][:, sel] = roll.acceleration[:, :-1] / tau**2
            x = roll.position[:, -1]
            if k + 1 < self.n_phases_:
                v = roll.velocity[:, -1] * durations[k + 1] / tau  # z rescaled: ẋ continuous (C¹)
        return out[0], out[1], out[2]

    def generate(
        self, phase: np.ndarray, s: np.ndarray, durations: np.ndarray | None = None,
        constraints: Sequence[Constraint] = (),
    ) -> Rollout:
        """Nominal rollout of the (start/goal-conditioned) mean parameters, MC per-dimension covariance."""
        self._check()
        k, sv = _check_queries(phase, s, self.n_phases_)
        dur = self.durations_ if durations is None else _check_durations(durations, self.n_phases_)
        d, n = self.n_dims_, self.n_phases_
        mean, cov = self.theta_mean_, self.theta_cov_
        fixed: dict[int, float] = {}
        for c in constraints:
            val = np.asarray(c.value, dtype=float).reshape(-1)
            if c.derivative == 0 and c.phase == 0 and c.s == 0.0:
                idx = list(range(d))
            elif c.derivative == 0 and c.phase == n - 1 and c.s == 1.0:
                idx = list(range(2 * d + (n - 1) * d, 2 * d + n * d))
            else:
                continue
            for j, i in enumerate(idx):
                if not np.isnan(val[j]):
                    fixed[i] = float(val[j])
        # Exact conditioning on coordinates of θ (Eq 25 with zero noise, partitioned form): the fixed entries
        # take their values in every draw, the free ones follow their conditional Gaussian.
        a = np.array(sorted(fixed), dtype=np.int64)
        free = np.setdiff1d(np.arange(mean.size), a)
        mean = mean.copy()
        if a.size:
            factor_aa = linalg.cho_factor(cov[np.ix_(a, a)] + 1e-12 * np.diag(np.diag(cov)[a]), lower=True)
            resid = np.array([fixed[i] for i in a]) - mean[a]
            cross = cov[np.ix_(free, a)]
            mean[free] = mean[free] + cross @ linalg.cho_solve(factor_aa, resid)
            mean[a] = [fixed[i] for i in a]
            cov_free = cov[np.ix_(free, free)] - cross @ linalg.cho_solve(factor_aa, cross.T)
        else:
            cov_free = cov
        nominal = self._chain(mean[None], k, sv, dur)
        rng = np.random.default_rng(self.random_state)
        factor = _psd_sqrt(cov_free)
        draws = np.repeat(mean[None], int(self.n_samples), axis=0)
        draws[:, free] += rng.standard_normal((int(self.n_samples), factor.shape[1])) @ factor.T
        mc = self._chain(draws, k, sv, dur, plan=mean)[0]
        var = mc.var(axis=0, ddof=1) if mc.shape[0] > 1 else np.zeros_like(nominal[0][0])
        if self.predictive:
            var = var * variance_factor(self.calibration_, self.n_demos_)
        base = Rollout(nominal[0][0], nominal[1][0], nominal[2][0], var[:, :, None] * np.eye(d)[None])
        t = semantic_to_time(dur, k, sv)
        # A DMP reaches its goal only approximately and has no via-points: every position constraint goes through
        # the residual correction (the start's residual is zero, the goal's is the small DMP end error).
        fix = list(constraints)

        def evaluate(times: np.ndarray) -> np.ndarray:
            kk = np.clip(np.searchsorted(np.cumsum(dur), times, side="left"), 0, n - 1)
            ss = np.clip((times - np.concatenate([[0.0], np.cumsum(dur)])[kk]) / dur[kk], 0.0, 1.0)
            return self._chain(mean[None], kk, ss, dur)[0][0]

        return _apply_position_constraints(t, base, fix, dur, evaluate, float(dur.sum()))

    def to_dict(self) -> dict[str, Any]:
        self._check()
        return {
            "kind": self.kind,
            "params": {"n_basis": int(self.n_basis), "alpha_z": float(self.alpha_z), "alpha_s": float(self.alpha_s),
                       "n_samples": int(self.n_samples), "cov_reg": float(self.cov_reg),
                       "predictive": bool(self.predictive), "gmr_options": self.gmr_options,
                       "random_state": int(self.random_state)},
            "phases": [p.to_dict() for p in self.phases_],
            "theta_mean": self.theta_mean_.tolist(), "theta_cov": self.theta_cov_.tolist(),
            "durations": self.durations_.tolist(),
            "n_phases": int(self.n_phases_), "n_dims": int(self.n_dims_), "n_demos": int(self.n_demos_),
            "calibration": None if self.calibration_ is None else self.calibration_.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StitchedDMP:
        obj = cls(**data["params"])
        obj.phases_ = [DMP.from_dict(p) for p in data["phases"]]
        obj.theta_mean_ = np.asarray(data["theta_mean"], dtype=float)
        obj.theta_cov_ = np.asarray(data["theta_cov"], dtype=float)
        obj.durations_ = np.asarray(data["durations"], dtype=float)
        obj.n_phases_, obj.n_dims_, obj.n_demos_ = int(data["n_phases"]), int(data["n_dims"]), int(data["n_demos"])
        obj.calibration_ = calibration_from_dict(data.get("calibration"))
        return obj


# ====================================================================================================== linear
class PiecewiseLinear:
    """Baseline: straight segments between the mean boundary positions (C⁰; zero covariance)."""

    kind = "linear"

    def fit(
        self, positions: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], durations: np.ndarray
    ) -> PiecewiseLinear:
        pos = [np.asarray(p, dtype=float) for p in positions]
        n_phases = int(np.asarray(boundaries[0]).size) + 1
        self.durations_ = _check_durations(durations, n_phases)
        knots = []
        for p, b in zip(pos, boundaries):
            starts, ends = phase_spans(p.shape[0], b)
            knots.append(p[np.concatenate([starts, ends[-1:]])])
        self.knots_ = np.mean(knots, axis=0)  # (N+1, d)
        self.n_phases_, self.n_dims_, self.n_demos_ = n_phases, pos[0].shape[1], len(pos)
        return self

    def generate(
        self, phase: np.ndarray, s: np.ndarray, durations: np.ndarray | None = None,
        constraints: Sequence[Constraint] = (),
    ) -> Rollout:
        if not hasattr(self, "knots_"):
            raise NotFittedError("this PiecewiseLinear is not fitted")
        k, sv = _check_queries(phase, s, self.n_phases_)
        dur = self.durations_ if durations is None else _check_durations(durations, self.n_phases_)
        a, b = self.knots_[k], self.knots_[k + 1]
        mean = a + sv[:, None] * (b - a)
        vel = (b - a) / dur[k][:, None]
        d = self.n_dims_
        base = Rollout(mean, vel, np.zeros_like(mean), np.zeros((k.size, d, d)))
        t = semantic_to_time(dur, k, sv)

        def evaluate(times: np.ndarray) -> np.ndarray:
            kk = np.clip(np.searchsorted(np.cumsum(dur), times, side="left"), 0, self.n_phases_ - 1)
            ss = np.clip((times - np.concatenate([[0.0], np.cumsum(dur)])[kk]) / dur[kk], 0.0, 1.0)
            return self.knots_[kk] + ss[:, None] * (self.knots_[kk + 1] - self.knots_[kk])

        return _apply_position_constraints(t, base, constraints, dur, evaluate, float(dur.sum()))


PRIMITIVES: dict[str, type] = {"promp": StitchedProMP, "gmr": StitchedGMR, "dmp": StitchedDMP}


def primitive_from_dict(data: dict[str, Any]) -> StitchedProMP | StitchedGMR | StitchedDMP:
    """Rebuild a stitched primitive from its ``to_dict`` payload (dispatch on ``"kind"``)."""
    kind = data.get("kind")
    if kind not in PRIMITIVES:
        raise ConfigurationError(f"unknown primitive kind {kind!r}; expected one of {sorted(PRIMITIVES)}")
    return PRIMITIVES[kind].from_dict(data)  # type: ignore[no-any-return, attr-defined]
