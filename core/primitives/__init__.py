"""Statistical motion primitives per phase over semantic time s ∈ [0, 1] (Sec 2.4), and their stitching.

- :mod:`core.primitives.promp` — :class:`ProMP` (Eq 24–25): Gaussian weights over normalised Gaussian bases,
  closed-form fit with named regularisers, predictive mean/covariance, conditioning on positions and velocities,
  sampling; the finite-sample :func:`predictive_inflation`.
- :mod:`core.primitives.gmr` — :class:`GMR` (Eq 23): EM over (s, y), K by BIC, covariance floor; batched
  conditional mean, covariance and analytic gradient.
- :mod:`core.primitives.dmp` — :class:`DMP` (Eq 21–22): least-squares forcing weights, exact zero-order-hold
  rollouts to a new start and goal, vectorised over parameter samples.
- :mod:`core.primitives.stitching` — the N phases concatenated at the boundaries, C¹ for every primitive:
  :class:`StitchedProMP`, :class:`StitchedGMR`, :class:`StitchedDMP`, :class:`PiecewiseLinear` (baseline).
- :mod:`core.primitives.orientation` — :class:`PhaseOrientationModel`: orientation per phase as a ProMP or GMR in
  the tangent space of the phase's mean rotation, stitched C¹ on SO(3), conditioned on a goal orientation.
- :mod:`core.primitives.calibration` — :class:`RegionCalibration`: the small-sample variance factor κ and the
  joint radius² r² of a model's regions, from the Student-t / Hotelling predictive or cross-validated on the
  training demonstrations.

Notation
--------
=========================  ==========================================================================
symbol                     meaning (shape)
=========================  ==========================================================================
M                          number of demonstrations
N, k                       number of phases; 0-based phase index
d                          position dimensions
s ∈ [0, 1]                 in-phase fraction (semantic time); σ for the DMP's normalised time t / τ
D_k, τ_k                   duration of phase k in seconds (τ_k = D̄_k, the mean, for the DMP)
B                          basis functions per phase and dimension
φ(s) (B,), Ψ(s) (d, d·B)   normalised Gaussian basis; block-diagonal feature matrix (Eq 24)
w (d·B,), W (N·d·B,)       ProMP weights of one phase, dimension-major; of all phases, phase-major
μ_w, Σ_w                   weight mean and covariance
Σ_y (d, d)                 observation noise (diagonal)
H, g, Σ_ε, K_T             observation matrix, observed value, its noise, Kalman gain (Eq 25)
c(M)                       finite-sample predictive variance inflation (Student-t, ν = M − 1)
κ, r²                      calibrated variance factor (Σ = κ Σ̂) and joint radius² (core.primitives.calibration)
π_k, μ_k, Σ_k              GMM weight, mean, covariance of component k over (s, y) (Eq 23)
h_k(s), A_k, C_k           GMR responsibility, regression gain Σ_yx Σ_xx⁻¹, conditional covariance
α_z, β_z, α_s              DMP gains and canonical decay (Eq 21); c = exp(−α_s σ) the canonical phase
x_0, g, a, f(c)            DMP start, goal, forcing amplitude, forcing term (Eq 22)
=========================  ==========================================================================

Every model is fitted by ``fit`` and keeps its fitted state in attributes ending in ``_``; conditioning returns a
new object and no function mutates its inputs.
"""

from core.primitives.dmp import DMP, DMPRollout
from core.primitives.gmr import GMR, GMRPrediction
from core.primitives.orientation import OrientationRollout, PhaseOrientationModel
from core.primitives.promp import ProMP, condition_gaussian, gaussian_basis, predictive_inflation
from core.primitives.stitching import (
    PRIMITIVES,
    Constraint,
    PiecewiseLinear,
    Rollout,
    StitchedDMP,
    StitchedGMR,
    StitchedProMP,
    primitive_from_dict,
)

__all__ = [
    "PhaseOrientationModel",
    "OrientationRollout",
    "ProMP",
    "GMR",
    "GMRPrediction",
    "DMP",
    "DMPRollout",
    "StitchedProMP",
    "StitchedGMR",
    "StitchedDMP",
    "PiecewiseLinear",
    "Constraint",
    "Rollout",
    "PRIMITIVES",
    "primitive_from_dict",
    "condition_gaussian",
    "gaussian_basis",
    "predictive_inflation",
]
