"""Orientation of a phase-structured skill: per-phase models in the tangent space of the phase's mean rotation.

For phase k the training orientations of every demonstration are expressed as rotation vectors around the phase's
intrinsic mean rotation R̄_k (:func:`core.rotations.karcher_mean`): R = R̄_k · exp(r), r = log(R̄_kᵀ R) ∈ R³
(body frame of R̄_k; q and −q give the same r).  A ProMP (Eq 24–25) or a GMR (Eq 23) over (s, r) models the phase,
exactly as the positions are modelled, and a generated orientation is R(s) = R̄_k · exp(r̂(s)).

Stitching (C¹).  At the boundary τ between phases k and k+1 the two phase models give R_a = R_k(1) and
R_b = R_{k+1}(0) with body angular velocities ω_a, ω_b.  In the chart around B = R_a, y(t) = log(Bᵀ R(t)), the
left curve a(t) and the right curve b(t) are corrected over a window of half-width h = ``blend`` · min(D_k, D_{k+1})
on each side::

    y(t) = a(t) + H_a(t)   (left),    y(t) = b(t) − H_b(t)   (right),
    H(u) = (Δ₀/2) p₀(u) ± (h Δ₁/2) p₁(u),   Δ₀ = b(τ) − a(τ) = log(R_aᵀ R_b),   Δ₁ = ḃ(τ) − ȧ(τ),

with u running from 0 at the window's outer end to 1 at τ, p₀(u) = 10u³ − 15u⁴ + 6u⁵ and p₁(u) = −4u³ + 7u⁴ − 3u⁵
(p(0) = p'(0) = p''(0) = 0; p₀(1) = 1, p₀'(1) = 0; p₁(1) = 0, p₁'(1) = 1; p''(1) = 0), so the value and the first
derivative of y — hence R(t) and ω(t) — agree on both sides of τ and the correction joins each phase's own curve
C² at the window's outer end.  ȧ = J_r(a)⁻¹ ω (:func:`core.rotations.right_jacobian_inverse`).

Uncertainty.  The tangent covariance Σ_r(s) of the phase model (ProMP ``Ψ Σ_w Ψᵀ + Σ_y``, GMR ``Σ̂(s)``, times the
Student-t inflation c(M) as for the positions) is mapped to the body frame of the generated mean,
Σ_δ = J_r(r̄) Σ_r J_r(r̄)ᵀ (first order: R̄ exp(r̄ + ε) ≈ R̄ exp(r̄) exp(J_r(r̄) ε)), and blended across a boundary
window as the convex mix (1 − p₀(u)/2)·Σ_own + p₀(u)/2·Σ_other(τ), which is continuous at τ (both sides give the
average of the two) and stays positive semi-definite.  The factor c(M) is the calibrated variance factor κ when
the model carries a :class:`~core.primitives.calibration.RegionCalibration` (``calibration_``).  The angular envelope is
z·σ per body axis in degrees and a joint radius: the radius of the ball that encloses the confidence ellipsoid,
√(χ²₃(c) λ_max(Σ_δ)) (conservative: the ball holds at least the confidence c of the mass).

Goal orientation.  The last phase is conditioned on r(1) = log(R̄_{N−1}ᵀ R_goal): exactly (Eq 25) for the ProMP,
by the minimum-jerk residual correction of :func:`core.primitives.stitching.residual_correction` for the GMR; the
last boundary window ends before s = 1, so the generated end orientation is the requested one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats
from scipy.spatial.transform import Rotation

from core.alignment import phase_spans, sample_phase
from core.errors import ConfigurationError, DemonstrationError, NotFittedError
from core.primitives.calibration import RegionCalibration, calibration_from_dict, variance_factor
from core.primitives.gmr import GMR
from core.primitives.promp import ProMP
from core.primitives.stitching import _phase_nodes, residual_correction
from core.rotations import karcher_mean, relative_rotvec, right_jacobian, right_jacobian_inverse, sign_continuous

__all__ = ["OrientationRollout", "PhaseOrientationModel", "angular_envelope"]

#: Largest angle (rad) of a training orientation from its phase's mean; beyond it the chart is not trusted.
MAX_CHART_ANGLE = 0.9 * np.pi


@dataclass(frozen=True)
class OrientationRollout:
    """Orientations generated at n semantic coordinates.

    Attributes
    ----------
    quaternions : ndarray (n, 4)          unit quaternions x, y, z, w (canonical sign at the first sample, then
                                          sign-continuous).
    angular_velocity : ndarray (n, 3)     world-frame angular velocity (rad/s).
    covariance : ndarray (n, 3, 3)        covariance of the body-frame deviation δ, R_true = R exp(δ) (rad²).
    """

    quaternions: np.ndarray
    angular_velocity: np.ndarray
    covariance: np.ndarray


def _p0(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """p₀(u) = 10u³ − 15u⁴ + 6u⁵ and p₀'(u)."""
    return 10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 - 60 * u**3 + 30 * u**4


def _p1(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """p₁(u) = −4u³ + 7u⁴ − 3u⁵ and p₁'(u)."""
    return -4 * u**3 + 7 * u**4 - 3 * u**5, -12 * u**2 + 28 * u**3 - 15 * u**4


def _promp_to_dict(model: ProMP) -> dict[str, Any]:
    return {"n_basis": int(model.n_basis), "width": float(model.width), "ridge": float(model.ridge),
            "cov_reg": float(model.cov_reg), "noise_floor": float(model.noise_floor),
            "mean_w": model.mean_w_.tolist(), "cov_w": model.cov_w_.tolist(), "noise": model.noise_.tolist(),
            "weights": model.weights_.tolist(), "n_demos": int(model.n_demos_), "n_dims": int(model.n_dims_)}


def _promp_from_dict(data: dict[str, Any]) -> ProMP:
    model = ProMP(int(data["n_basis"]), width=float(data["width"]), ridge=float(data["ridge"]),
                  cov_reg=float(data["cov_reg"]), noise_floor=float(data["noise_floor"]))
    model.mean_w_ = np.asarray(data["mean_w"], dtype=float)
    model.cov_w_ = np.asarray(data["cov_w"], dtype=float)
    model.noise_ = np.asarray(data["noise"], dtype=float)
    model.weights_ = np.asarray(data["weights"], dtype=float)
    model.n_demos_, model.n_dims_ = int(data["n_demos"]), int(data["n_dims"])
    return model


class PhaseOrientationModel:
    """Per-phase tangent-space orientation model, stitched C¹ (see the module docstring).

    Parameters
    ----------
    kind : {"promp", "gmr"}
    n_basis : int
        ProMP basis functions per phase and axis.
    max_components : int
        Largest GMR K tried by BIC.
    blend : float
        Half-width of the stitching window as a fraction of the shorter adjacent phase, in (0, 0.5).
    predictive : bool
        Multiply covariances by c(M) (:func:`core.primitives.promp.predictive_inflation`).
    random_state : int
        Seed of the GMR's EM.

    Attributes (after :meth:`fit`)
    ------------------------------
    means_ : ndarray (N, 4)      phase mean rotations R̄_k (canonical-sign quaternions).
    models_ : list of ProMP or GMR (N,)
    n_phases_, n_demos_ : int
    """

    def __init__(
        self,
        kind: str = "promp",
        *,
        n_basis: int = 8,
        max_components: int = 4,
        blend: float = 0.2,
        predictive: bool = True,
        random_state: int = 0,
    ) -> None:
        self.kind = kind
        self.n_basis = n_basis
        self.max_components = max_components
        self.blend = blend
        self.predictive = predictive
        self.random_state = random_state

    # ------------------------------------------------------------------ fitting
    def fit(
        self, orientations: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], durations: np.ndarray
    ) -> PhaseOrientationModel:
        """Fit from unit quaternions (T_m, 4) per demonstration and their boundaries (N − 1,).

        ``durations`` (N,) are the mean phase durations (s) of the generation timeline; they are not needed by
        the fit itself and are checked for consistency only.
        """
        if self.kind not in ("promp", "gmr"):
            raise ConfigurationError(f"orientation model kind must be 'promp' or 'gmr', got {self.kind!r}")
        if not 0 < float(self.blend) < 0.5:
            raise ConfigurationError(f"blend must be in (0, 0.5), got {self.blend}")
        quats = [np.asarray(q, dtype=float) for q in orientations]
        if len(quats) < 2 or len(quats) != len(boundaries):
            raise DemonstrationError(
                f"an orientation model needs ≥ 2 demonstrations with boundaries (got {len(quats)} and "
                f"{len(boundaries)})"
            )
        n_phases = int(np.asarray(boundaries[0]).size) + 1
        if np.asarray(durations).size != n_phases:
            raise ConfigurationError(f"{np.asarray(durations).size} durations for {n_phases} phases")
        means: list[np.ndarray] = []
        models: list[ProMP | GMR] = []
        for k in range(n_phases):
            spans = [phase_spans(q.shape[0], b) for q, b in zip(quats, boundaries)]
            rows = np.concatenate([q[st[k] : en[k] + 1] for q, (st, en) in zip(quats, spans)])
            mean = karcher_mean(rows)
            charts = [relative_rotvec(mean, q) for q in quats]
            xs, ys = [], []
            margin = 0.0 if self.kind == "promp" else float(self.blend)
            for chart, b in zip(charts, boundaries):
                s = _phase_nodes(chart.shape[0], np.asarray(b), k, margin, 400)
                y = sample_phase(chart, b, k, s)
                angle = float(np.linalg.norm(y, axis=1).max())
                if angle > MAX_CHART_ANGLE:
                    raise DemonstrationError(
                        f"phase {k}: an orientation lies {np.degrees(angle):.0f}° from the phase's mean rotation; "
                        "the tangent-space model needs < 162°; use more phases or check the quaternions"
                    )
                xs.append(s)
                ys.append(y)
            if self.kind == "promp":
                models.append(ProMP(int(self.n_basis)).fit(xs, ys))
            else:
                models.append(GMR("bic", max_components=int(self.max_components),
                                  random_state=int(self.random_state)).fit(np.concatenate(xs), np.concatenate(ys)))
            means.append(mean)
        self.means_ = np.stack(means)
        self.models_ = models
        self.n_phases_, self.n_demos_ = n_phases, len(quats)
        self.calibration_: RegionCalibration | None = None
        return self

    def _check(self) -> None:
        if not hasattr(self, "models_"):
            raise NotFittedError("this PhaseOrientationModel is not fitted; call fit(orientations, boundaries, ...)")

    # ------------------------------------------------------------------ evaluation
    def goal_tangent(self, goal: np.ndarray) -> np.ndarray:
        """r(1) of the last phase for a goal quaternion (4,): log(R̄_{N−1}ᵀ R_goal)."""
        self._check()
        g = np.asarray(goal, dtype=float).reshape(-1)
        if g.size != 4 or not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-9:
            raise ConfigurationError(f"goal_orientation must be a quaternion [x, y, z, w] of non-zero norm, got {g}")
        return relative_rotvec(self.means_[-1], g / np.linalg.norm(g))[0]

    def _phase(self, k: int, s: np.ndarray, duration: float, goal_r: np.ndarray | None,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tangent mean r (n, 3), time derivative ṙ (n, 3) and covariance Σ_r (n, 3, 3) of phase k at s."""
        model = self.models_[k]
        scale = variance_factor(self.calibration_, self.n_demos_) if self.predictive else 1.0
        if isinstance(model, ProMP):
            m = model if goal_r is None else model.condition(1.0, goal_r)
            r, dr = m.mean(s), m.mean(s, derivative=1) / duration
            cov = m.covariance(s) * scale
            return r, dr, cov
        pred = model.predict(s, gradient=True)
        r = pred.mean
        assert pred.gradient is not None
        dr = pred.gradient[:, :, 0] / duration
        if goal_r is not None:  # residual correction: passes r(1) = goal exactly, flat (C²) elsewhere
            end = model.predict(np.array([1.0])).mean[0]
            resid = np.stack([np.zeros(3), goal_r - end])
            off, doff, _ = residual_correction(np.asarray(s, dtype=float), np.array([0.0, 1.0]), resid)
            r, dr = r + off, dr + doff / duration
        return r, dr, pred.covariance * scale

    def generate(
        self, phase: np.ndarray, s: np.ndarray, durations: np.ndarray, goal: np.ndarray | None = None
    ) -> OrientationRollout:
        """Orientations at semantic coordinates (phase (n,), s (n,)) for phase durations (N,) in seconds.

        ``phase`` must be non-decreasing (a time grid, :func:`core.alignment.time_grid`), so the stitching
        windows are applied in time order.
        """
        self._check()
        k_arr = np.asarray(phase, dtype=np.int64).reshape(-1)
        s_arr = np.asarray(s, dtype=float).reshape(-1)
        dur = np.asarray(durations, dtype=float).reshape(-1)
        if k_arr.shape != s_arr.shape or dur.size != self.n_phases_ or np.any(dur <= 0):
            raise ConfigurationError("generate needs phase and s of one length and N positive durations")
        if k_arr.size and (k_arr.min() < 0 or k_arr.max() >= self.n_phases_):
            raise ConfigurationError(f"phase indices must be in [0, {self.n_phases_ - 1}]")
        goal_r = None if goal is None else self.goal_tangent(goal)
        n = k_arr.size
        r = np.zeros((n, 3))
        dr = np.zeros((n, 3))
        cov_r = np.zeros((n, 3, 3))
        last = self.n_phases_ - 1
        for k in range(self.n_phases_):
            sel = k_arr == k
            if sel.any():
                goal_k = goal_r if k == last else None
                r[sel], dr[sel], cov_r[sel] = self._phase(k, s_arr[sel], float(dur[k]), goal_k)
        # Per sample: R = R̄_k exp(r), body ω = J_r(r) ṙ, body-frame covariance J Σ_r Jᵀ.
        jr = right_jacobian(r)
        rot = [Rotation.from_quat(self.means_[k]) for k in range(self.n_phases_)]
        quats = np.empty((n, 4))
        for k in range(self.n_phases_):
            sel = np.flatnonzero(k_arr == k)
            if sel.size:
                quats[sel] = (rot[k] * Rotation.from_rotvec(r[sel])).as_quat()
        omega_b = np.einsum("nij,nj->ni", jr, dr)
        cov = np.einsum("nij,njk,nlk->nil", jr, cov_r, jr)
        for k in range(self.n_phases_ - 1):
            self._stitch(k, k_arr, s_arr, dur, quats, omega_b, cov, goal_r if k + 1 == last else None)
        rot_all = Rotation.from_quat(quats)
        omega_w = rot_all.apply(omega_b)
        return OrientationRollout(quaternions=sign_continuous(quats), angular_velocity=omega_w,
                                  covariance=0.5 * (cov + cov.swapaxes(1, 2)))

    def _end_state(self, k: int, s: float, duration: float, goal_r: np.ndarray | None,
                   ) -> tuple[Rotation, np.ndarray, np.ndarray]:
        r, dr, c = self._phase(k, np.array([s]), duration, goal_r)
        jr = right_jacobian(r[0])
        return (Rotation.from_quat(self.means_[k]) * Rotation.from_rotvec(r[0]), jr @ dr[0], jr @ c[0] @ jr.T)

    def _stitch(self, k: int, k_arr: np.ndarray, s_arr: np.ndarray, dur: np.ndarray, quats: np.ndarray,
                omega_b: np.ndarray, cov: np.ndarray, goal_next: np.ndarray | None) -> None:
        """The C¹ correction of the boundary between phases k and k+1, in place (module docstring)."""
        h = float(self.blend) * float(min(dur[k], dur[k + 1]))
        rot_a, w_a, cov_a = self._end_state(k, 1.0, float(dur[k]), None)
        rot_b, w_b, cov_b = self._end_state(k + 1, 0.0, float(dur[k + 1]), goal_next)
        base_inv = rot_a.inv()
        b0 = (base_inv * rot_b).as_rotvec()  # Δ₀ (a(τ) = 0)
        delta1 = right_jacobian_inverse(b0) @ w_b - w_a  # ḃ(τ) − ȧ(τ), ȧ(τ) = J_r(0)⁻¹ ω_a = ω_a
        left = np.flatnonzero((k_arr == k) & ((1.0 - s_arr) * dur[k] < h))
        right = np.flatnonzero((k_arr == k + 1) & (s_arr * dur[k + 1] < h))
        for idx, sign, u in (
            (left, 1.0, 1.0 - (1.0 - s_arr[left]) * dur[k] / h),
            (right, -1.0, 1.0 - s_arr[right] * dur[k + 1] / h),
        ):
            if idx.size == 0:
                continue
            # u: 0 at the window's outer end, 1 at τ; time runs with u on the left, against it on the right.
            p0, dp0 = _p0(u)
            p1, dp1 = _p1(u)
            corr = 0.5 * (p0[:, None] * b0 + sign * h * p1[:, None] * delta1)
            dcorr = 0.5 * (dp0[:, None] * b0 + sign * h * dp1[:, None] * delta1) / h * sign  # d/dt
            own = base_inv * Rotation.from_quat(quats[idx])
            y0 = own.as_rotvec()  # a(t) or b(t) in the chart of B = R_a
            ydot0 = np.einsum("nij,nj->ni", right_jacobian_inverse(y0), omega_b[idx])
            y = y0 + sign * corr
            ydot = ydot0 + sign * dcorr
            quats[idx] = (rot_a * Rotation.from_rotvec(y)).as_quat()
            omega_b[idx] = np.einsum("nij,nj->ni", right_jacobian(y), ydot)
            other = cov_b if sign > 0 else cov_a
            # a convex mix (PSD) reaching the two sides' average at τ: adding ½p₀(other − own at τ) to the own
            # covariance went negative where the own covariance was below its value at τ (NaN σ on a simulator)
            w_other = 0.5 * p0[:, None, None]
            cov[idx] = (1.0 - w_other) * cov[idx] + w_other * other[None]

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        self._check()
        return {
            "kind": self.kind, "n_basis": int(self.n_basis), "max_components": int(self.max_components),
            "blend": float(self.blend), "predictive": bool(self.predictive), "random_state": int(self.random_state),
            "means": self.means_.tolist(), "n_phases": int(self.n_phases_), "n_demos": int(self.n_demos_),
            "calibration": None if self.calibration_ is None else self.calibration_.to_dict(),
            "models": [_promp_to_dict(m) if isinstance(m, ProMP) else m.to_dict() for m in self.models_],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PhaseOrientationModel:
        obj = cls(str(data["kind"]), n_basis=int(data["n_basis"]), max_components=int(data["max_components"]),
                  blend=float(data["blend"]), predictive=bool(data["predictive"]),
                  random_state=int(data["random_state"]))
        obj.means_ = np.asarray(data["means"], dtype=float)
        obj.n_phases_, obj.n_demos_ = int(data["n_phases"]), int(data["n_demos"])
        obj.calibration_ = calibration_from_dict(data.get("calibration"))
        obj.models_ = [_promp_from_dict(m) if obj.kind == "promp" else GMR.from_dict(m) for m in data["models"]]
        return obj


def angular_envelope(
    covariance: np.ndarray, confidence: float, *, joint_r2: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis half-widths (n, 3) and joint radius (n,), in degrees, of body-frame deviations (n, 3, 3).

    Half-width z·σ_i with z = Φ⁻¹((1 + c)/2); radius √(r² · λ_max) — the ball around the joint ellipsoid
    δᵀ Σ⁻¹ δ ≤ r², with r² the calibrated ``joint_r2`` (:class:`~core.primitives.calibration.RegionCalibration`)
    or, without one, the Gaussian χ²₃(c).
    """
    c = float(confidence)
    if not 0.0 < c < 1.0:
        raise ConfigurationError(f"confidence must be in (0, 1), got {confidence}")
    z = float(stats.norm.ppf(0.5 * (1.0 + c)))
    var = np.clip(np.diagonal(covariance, axis1=1, axis2=2), 0.0, None)
    lam = np.clip(np.linalg.eigvalsh(0.5 * (covariance + covariance.swapaxes(1, 2)))[:, -1], 0.0, None)
    r2 = float(stats.chi2.ppf(c, 3)) if joint_r2 is None else float(joint_r2)
    radius = np.sqrt(r2 * lam)
    return np.degrees(z * np.sqrt(var)), np.degrees(radius)
