"""Covariance-weighted tracking MPC (CasADi): one formulation, two uses.

The optimal-control problem over a horizon of ``N`` steps of length ``Δt`` is

.. math::

    \\min_{x, u, s} \\; \\sum_{k=0}^{N} (x_k - r_k)^T W_k (x_k - r_k)
        + \\sum_{k=0}^{N-1} u_k^T R u_k + (u_k - u_{k-1})^T R_Δ (u_k - u_{k-1}) + ρ \\mathbf{1}^T s

subject to ``x_0 = x̂``, ``x_{k+1} = f(x_k, u_k)``, ``x^-_k ≤ x_k ≤ x^+_k``, ``u^- ≤ u_k ≤ u^+``,
``|u_k − u_{k−1}| ≤ Δu^+`` (the jerk limit times ``Δt``) and half-spaces ``g_{j,k}ᵀ x_k ≥ h_{j,k}``
(linearised obstacles). ``W_k`` holds the **inverse learned covariance** ``(Σ_k + λI)⁻¹`` on the position
block, so the controller is stiff where the demonstrations agree and compliant where they vary; position
bounds and obstacle half-spaces arrive already tightened by ``z_{1−ε}√(aᵀΣ_ka)`` (see :mod:`planning.risk`).
With a slack penalty ``ρ`` the state bounds and half-spaces become soft (``ρ‖s‖₁ + 10⁴‖s‖²``; exact for large
ρ) — used by the closed-loop controller, which must return a command after a disturbance.

Uses:

- :func:`solve_trajectory` — the full horizon at once, for generation;
- :class:`RecedingHorizonController` — a fixed short horizon re-solved at every call, warm-started from the
  shifted previous solution (``reset()``, ``control(t, state) -> command``).

Models: :class:`DoubleIntegrator` (UAV and Cartesian arm, state ``[p, v]``, input acceleration; exact
discretisation), :class:`TripleIntegrator` (generation under jerk limits: state ``[p, v, a]``, input jerk),
:class:`JointDoubleIntegrator` (arm in joint space; Cartesian tracking and obstacles enter via the FK
Jacobian, see :func:`joint_space_tracking`), :class:`KinematicBicycle` (car, state ``[x, y, θ, v]``, input
``[a, δ]``, RK4). The problem is built once per (model, horizon, step, half-space slots) as a CasADi ``qpsol``
(linear models: OSQP, qrqp, proxqp or HiGHS) or ``nlpsol`` (IPOPT, the bicycle) with the data as parameters
and the bounds as numeric arguments (``Opti`` parameters cannot hold ``inf`` bounds), and cached. Solver
choice by measurement (STACK.md and benchmarks/profile_planning.py): OSQP for the controller (warm, tolerance
1e-4) and for unobstructed generation; qrqp first for generation with obstacles (see
:func:`solve_trajectory`); qrqp failed on limit-saturated problems ("failed to calculate search direction"),
proxqp and HiGHS were slower.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import casadi as ca
import numpy as np

from core.errors import ConfigurationError, InfeasibleRequestError
from planning.risk import regularised_precision, risk_per_sample, z_quantile

__all__ = [
    "DoubleIntegrator",
    "JointDoubleIntegrator",
    "TripleIntegrator",
    "KinematicBicycle",
    "TrackingWeights",
    "TrackingProblem",
    "MPCResult",
    "TrackingMPC",
    "get_formulation",
    "solve_trajectory",
    "cartesian_tracking_problem",
    "joint_space_tracking",
    "RecedingHorizonController",
    "lqr_finite_horizon",
]

log = logging.getLogger(__name__)

QP_SOLVERS = ("osqp", "qrqp", "proxqp", "highs")
#: OSQP settings of the receding-horizon controller (a command is due every step; see
# RecedingHorizonController)
CONTROLLER_OSQP: dict = {"eps_abs": 1e-4, "eps_rel": 1e-4}
#: quadratic weight on the slacks (with the L1 weight ρ): a pure L1 slack made OSQP take up to 1 s per step
SLACK_QUADRATIC = 1e4
#: iteration cap of qrqp in solve_trajectory's "auto" mode before falling back to OSQP
QRQP_MAX_ITER = 60


# ----------------------------------------------------------------------------------------------------------
# models


@dataclass(frozen=True)
class IntegratorChain:
    """``n_dims``-D chain of ``order`` integrators: state ``[p, ṗ, …, p⁽ᵒʳᵈᵉʳ⁻¹⁾]``, input ``p⁽ᵒʳᵈᵉʳ⁾`` (n_dims).

    Exact zero-order-hold discretisation (the Taylor series terminates): block (i, j) of A is Δt^(j−i)/(j−i)! for
    j ≥ i, block i of B is Δt^(order−i)/(order−i)!.
    """

    n_dims: int = 3
    linear = True
    order: ClassVar[int] = 2
    name: ClassVar[str] = "integrator_chain"

    @property
    def nx(self) -> int:
        return self.order * self.n_dims

    @property
    def nu(self) -> int:
        return self.n_dims

    @property
    def position_indices(self) -> tuple[int, ...]:
        return tuple(range(self.n_dims))

    @property
    def key(self) -> tuple:
        return (self.name, self.n_dims)

    def matrices(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Discrete ``(A, B)``: A (nx, nx), B (nx, nu)."""
        n, r = self.n_dims, self.order
        eye = np.eye(n)
        A = np.zeros((r * n, r * n))
        B = np.zeros((r * n, n))
        for i in range(r):
            for j in range(i, r):
                A[i * n : (i + 1) * n, j * n : (j + 1) * n] = dt ** (j - i) / math.factorial(j - i) * eye
            B[i * n : (i + 1) * n] = dt ** (r - i) / math.factorial(r - i) * eye
        return A, B

    def step(self, x, u, dt: float):
        """One discrete step; works on numpy arrays and CasADi symbols."""
        A, B = self.matrices(dt)
        return ca.mtimes(A, x) + ca.mtimes(B, u) if isinstance(x, ca.MX | ca.SX) else A @ x + B @ u


@dataclass(frozen=True)
class DoubleIntegrator(IntegratorChain):
    """``n_dims``-D double integrator: state ``[p, v]`` (2·n_dims), input acceleration (n_dims).

    ``p⁺ = p + Δt v + ½Δt² u``, ``v⁺ = v + Δt u``.
    """

    order: ClassVar[int] = 2
    name: ClassVar[str] = "double_integrator"


@dataclass(frozen=True)
class TripleIntegrator(IntegratorChain):
    """``n_dims``-D triple integrator: state ``[p, v, a]`` (3·n_dims), input jerk (n_dims).

    Used for trajectory *generation* under jerk limits: the solution is piecewise cubic with bounded jerk and
    continuous acceleration, i.e. exactly a profile Ruckig can reproduce segment by segment.
    ``p⁺ = p + Δt v + ½Δt² a + ⅙Δt³ j``, ``v⁺ = v + Δt a + ½Δt² j``, ``a⁺ = a + Δt j``.
    """

    order: ClassVar[int] = 3
    name: ClassVar[str] = "triple_integrator"


@dataclass(frozen=True)
class JointDoubleIntegrator(DoubleIntegrator):
    """Joint-space double integrator of an arm: state ``[q, q̇]`` (2·n_joints), input ``q̈``.

    Cartesian costs and obstacles are mapped into joint space with the FK Jacobian by
    :func:`joint_space_tracking` (``robots.kinematics`` provides FK and Jacobians).
    """

    n_dims: int = 7
    name: ClassVar[str] = "joint_double_integrator"


@dataclass(frozen=True)
class KinematicBicycle:
    """Kinematic bicycle: state ``[x, y, θ, v]``, input ``[a, δ]`` (acceleration, steering angle).

    ``ẋ = v cos θ, ẏ = v sin θ, θ̇ = v tan(δ)/L, v̇ = a``, integrated with one RK4 step per ``Δt``.
    """

    wheelbase: float = 2.7
    linear = False
    nx = 4
    nu = 2
    position_indices = (0, 1)

    @property
    def key(self) -> tuple:
        return ("kinematic_bicycle", float(self.wheelbase))

    def _f(self, x, u):
        if isinstance(x, ca.MX | ca.SX):
            return ca.vertcat(
                x[3] * ca.cos(x[2]), x[3] * ca.sin(x[2]), x[3] * ca.tan(u[1]) / self.wheelbase, u[0]
            )
        return np.array(
            [x[3] * np.cos(x[2]), x[3] * np.sin(x[2]), x[3] * np.tan(u[1]) / self.wheelbase, u[0]]
        )

    def step(self, x, u, dt: float):
        """One RK4 step; works on numpy arrays and CasADi symbols."""
        k1 = self._f(x, u)
        k2 = self._f(x + 0.5 * dt * k1, u)
        k3 = self._f(x + 0.5 * dt * k2, u)
        k4 = self._f(x + dt * k3, u)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


Model = DoubleIntegrator | TripleIntegrator | KinematicBicycle


# ----------------------------------------------------------------------------------------------------------
# problem data and results


@dataclass(frozen=True)
class TrackingWeights:
    """Weights of the tracking cost.

    Attributes
    ----------
    position : float
        Multiplies the precision ``(Σ_k + λI)⁻¹`` on the position block.
    regularisation : float
        ``λ`` (m²): caps the stiffness where the learned covariance collapses (a conditioned goal).
    velocity : float
        Weight on velocity tracking (identity).
    terminal : float
        Multiplier of the last stage's weights.
    input : float
        ``R = input·I``.
    input_rate : float
        ``R_Δ = input_rate·I`` (penalises jerk).
    heading, speed : float
        Bicycle only: weights on ``θ`` and ``v`` tracking.
    slack : float or None
        L1 penalty ``ρ`` making bounds and half-spaces soft; ``None`` keeps them hard.
    """

    position: float = 1.0
    regularisation: float = 1e-4
    velocity: float = 0.05
    terminal: float = 10.0
    input: float = 1e-3
    input_rate: float = 1e-2
    heading: float = 0.5
    speed: float = 0.5
    slack: float | None = None


@dataclass(frozen=True)
class TrackingProblem:
    """Numeric data of one solve.  Shapes: ``N`` steps, ``nx`` states, ``nu`` inputs, ``n_h`` half-spaces.

    Attributes
    ----------
    x0 : ndarray, shape (nx,)
    x_ref : ndarray, shape (N + 1, nx)
    weights : ndarray, shape (N + 1, nx, nx)
        Symmetric positive semi-definite ``W_k``.
    x_lower, x_upper : ndarray, shape (N + 1, nx)
        State bounds (``±inf`` where free), already tightened.
    u_lower, u_upper : ndarray, shape (nu,)
    du_max : ndarray, shape (nu,)
        Bound on ``|u_k − u_{k−1}|`` (``inf`` where free).
    u_prev : ndarray, shape (nu,)
        Input applied before the horizon (for the rate terms at ``k = 0``).
    input_weight, rate_weight : ndarray, shape (nu,)
        Diagonals of ``R`` and ``R_Δ``.
    halfspace_normals : ndarray, shape (n_h, N + 1, nx)
    halfspace_offsets : ndarray, shape (n_h, N + 1)
        ``g_{j,k}ᵀ x_k ≥ h_{j,k}``; an inactive slot has ``g = 0, h = −1``.
    """

    x0: np.ndarray
    x_ref: np.ndarray
    weights: np.ndarray
    x_lower: np.ndarray
    x_upper: np.ndarray
    u_lower: np.ndarray
    u_upper: np.ndarray
    du_max: np.ndarray
    u_prev: np.ndarray
    input_weight: np.ndarray
    rate_weight: np.ndarray
    halfspace_normals: np.ndarray
    halfspace_offsets: np.ndarray

    @property
    def horizon(self) -> int:
        return self.x_ref.shape[0] - 1

    @property
    def n_halfspaces(self) -> int:
        return self.halfspace_normals.shape[0]


@dataclass(frozen=True)
class MPCResult:
    """Outcome of one solve.

    Attributes
    ----------
    success : bool
        The solver reported success.
    status : str
        The solver's return status, in words.
    cost : float
        Objective value (``nan`` when the solver failed before producing one).
    solve_time : float
        Wall-clock seconds of the solve call (not counting the one-off build).
    iterations : int
    x : ndarray, shape (N + 1, nx)
    u : ndarray, shape (N, nu)
    max_violation : float
        Largest violation of any (hard, tightened) constraint at the returned point, measured in numpy.
    solver : str
    """

    success: bool
    status: str
    cost: float
    solve_time: float
    iterations: int
    x: np.ndarray
    u: np.ndarray
    max_violation: float
    solver: str
    slack_used: float = 0.0
    #: the solver's multipliers ``(lam_x, lam_g)`` — pass them back as ``warm_duals`` to warm-start the next
    #: solve of the same sequence (never taken implicitly from another caller's solve: determinism)
    duals: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)


def _summarise(message: str, limit: int = 200) -> str:
    message = " ".join(str(message).split())
    return message if len(message) <= limit else message[:limit] + " …"


# ----------------------------------------------------------------------------------------------------------
# the formulation


class _QPLayout:
    """The sparse structure of one QP formulation, built once: ``H`` (full, for the cost), its upper triangle
    ``P`` (what OSQP takes) and ``[A; I]`` (the constraint rows, then the variable bounds), all CSC with sorted
    indices — the very arrays ``scipy.sparse.triu(csc(H))`` and ``vstack([csc(A), identity])`` give, explicit
    zeros included, so OSQP gets bit-identical input.  Per call only the values are placed (CasADi's
    ``nonzeros()`` are in the same column-compressed order).  Saves the scipy conversions (~0.8 ms a solve)."""

    def __init__(self, h_sparsity, a_sparsity, n_w: int) -> None:
        h_col, h_row = np.asarray(h_sparsity.colind(), dtype=np.int64), np.asarray(h_sparsity.row(), dtype=np.int64)
        a_col, a_row = np.asarray(a_sparsity.colind(), dtype=np.int64), np.asarray(a_sparsity.row(), dtype=np.int64)
        self.n_w, self.n_g = int(n_w), int(a_sparsity.size1())
        self.h = (h_row, h_col)
        col_of = np.repeat(np.arange(n_w), np.diff(h_col))
        self.upper = h_row <= col_of
        self.p_row = h_row[self.upper]
        self.p_col = np.concatenate([[0], np.cumsum(np.bincount(col_of[self.upper], minlength=n_w))])
        # [A; I]: per column, A's rows (all < n_g) then the identity's row n_g + j
        per_col = np.diff(a_col) + 1
        self.c_col = np.concatenate([[0], np.cumsum(per_col)])
        self.eye_at = self.c_col[1:] - 1
        self.a_at = np.setdiff1d(np.arange(int(self.c_col[-1])), self.eye_at, assume_unique=True)
        self.c_row = np.empty(int(self.c_col[-1]), dtype=np.int64)
        self.c_row[self.a_at] = a_row
        self.c_row[self.eye_at] = self.n_g + np.arange(n_w)

    def matrices(self, h_values: np.ndarray, a_values: np.ndarray):
        """``(H, P, [A; I])`` as scipy CSC matrices with the given values."""
        from scipy import sparse

        n, m = self.n_w, self.n_g
        H = sparse.csc_matrix((h_values, self.h[0], self.h[1]), shape=(n, n))
        P = sparse.csc_matrix((h_values[self.upper], self.p_row, self.p_col), shape=(n, n))
        data = np.empty(self.c_row.size)
        data[self.a_at] = a_values
        data[self.eye_at] = 1.0
        C = sparse.csc_matrix((data, self.c_row, self.c_col), shape=(m + n, n))
        return H, P, C


class _FreshOSQP:
    """The tracking QP solved by OSQP with a fresh workspace per call — a drop-in for the CasADi solver.

    CasADi's ``qpsol(..., "osqp")`` keeps one OSQP workspace for all calls: the step size ρ adapted in one
    solve and the iterates carry into the next, so the answer to a problem depended (at the 1e-9 level) on the
    problems solved before it in the process.  Here the QP data ``½wᵀHw + qᵀw``, ``lbg ≤ g₀ + Aw ≤ ubg``,
    ``lbx ≤ w ≤ ubx`` are evaluated from the same CasADi expressions (``H``, ``q``, ``A`` as functions of the
    parameters) and OSQP is set up anew each call: the result depends only on the arguments (and the explicit
    warm start).  Called like a CasADi solver (``x0, lam_x0, lam_g0, p, lbx, ubx, lbg, ubg`` →
    ``x, f, lam_x, lam_g``), with ``stats()``.
    """

    def __init__(self, problem: dict, settings: dict) -> None:
        w, p, f, g = problem["x"], problem["p"], problem["f"], problem["g"]
        zero = ca.DM.zeros(w.shape)
        H = ca.hessian(f, w)[0]
        q = ca.substitute(ca.gradient(f, w), w, zero)
        A = ca.jacobian(g, w)
        self._fn = ca.Function("qp_data", [p], [H, q, A, ca.substitute(g, w, zero), ca.substitute(f, w, zero)])
        self.n_w, self.n_g = int(w.numel()), int(g.numel())
        self.settings = dict(settings)
        self._layout = _QPLayout(self._fn.sparsity_out(0), self._fn.sparsity_out(2), self.n_w)
        self._stats: dict = {}

    def stats(self) -> dict:
        return dict(self._stats)

    def __call__(self, *, p, lbx, ubx, lbg, ubg, x0=None, lam_x0=None, lam_g0=None) -> dict:
        import osqp

        H, q, A, g0, f0 = self._fn(np.asarray(p, dtype=float))
        Hs, P, Aall = self._layout.matrices(np.asarray(H.nonzeros(), float), np.asarray(A.nonzeros(), float))
        q = np.asarray(q, dtype=float).ravel()
        g0 = np.asarray(g0, dtype=float).ravel()
        lo = np.concatenate([np.asarray(lbg, float) - g0, np.asarray(lbx, float)])
        hi = np.concatenate([np.asarray(ubg, float) - g0, np.asarray(ubx, float)])
        lo = np.where(np.isfinite(lo), lo, -np.inf)
        hi = np.where(np.isfinite(hi), hi, np.inf)
        prob = osqp.OSQP(algebra="builtin")  # named: the default probes for osqp_cuda/osqp_mkl on every call
        prob.setup(P, q, Aall, lo, hi, verbose=False, **self.settings)
        if x0 is not None:
            y0 = None
            if lam_g0 is not None and lam_x0 is not None:
                y0 = np.concatenate([np.asarray(lam_g0, float).ravel(), np.asarray(lam_x0, float).ravel()])
            if y0 is not None and y0.size == self.n_g + self.n_w:
                prob.warm_start(x=np.asarray(x0, float).ravel(), y=y0)
            else:
                prob.warm_start(x=np.asarray(x0, float).ravel())
        res = prob.solve(raise_error=False)
        status = str(res.info.status)
        ok = status in ("solved",)
        self._stats = {"success": ok, "return_status": status, "iter_count": int(res.info.iter)}
        x = np.asarray(res.x, dtype=float) if res.x is not None else np.full(self.n_w, np.nan)
        y = np.asarray(res.y, dtype=float) if res.y is not None else np.zeros(self.n_g + self.n_w)
        cost = float(0.5 * x @ (Hs @ x) + q @ x + float(f0))
        return {"x": x, "f": cost, "lam_g": y[: self.n_g], "lam_x": y[self.n_g :]}


class TrackingMPC:
    """The CasADi formulation, built once for a model, horizon, step and number of half-spaces.

    Parameters
    ----------
    model : DoubleIntegrator, JointDoubleIntegrator or KinematicBicycle
    horizon : int
        ``N`` steps.
    dt : float
        Step length ``Δt`` (s).
    n_halfspaces : int
        Number of half-space slots (obstacles); unused slots are deactivated per solve.
    solver : {"auto", "osqp", "qrqp", "proxqp", "highs", "ipopt"}
        QP solvers need a linear model; "auto" is OSQP for linear models, IPOPT otherwise.
    solver_options : dict, optional
        Extra settings of the chosen solver: OSQP (e.g. ``{"eps_abs": 1e-4}``) or qrqp (e.g. ``{"max_iter":
        50}``).
    soft : bool
        Add slack variables (L1 penalty given per solve through ``TrackingWeights.slack``).
    """

    def __init__(
        self,
        model: Model,
        horizon: int,
        dt: float,
        *,
        n_halfspaces: int = 0,
        solver: str = "auto",
        soft: bool = False,
        solver_options: dict | None = None,
    ) -> None:
        if horizon < 1:
            raise ConfigurationError(f"horizon must be >= 1, got {horizon}")
        if not (np.isfinite(dt) and dt > 0):
            raise ConfigurationError(f"dt must be positive, got {dt}")
        if solver == "auto":
            solver = "osqp" if model.linear else "ipopt"
        if solver not in QP_SOLVERS + ("ipopt",):
            raise ConfigurationError(f"solver must be 'auto', 'ipopt' or one of {QP_SOLVERS}, got {solver!r}")
        if solver != "ipopt" and not model.linear:
            raise ConfigurationError(f"{type(model).__name__} is nonlinear: use solver='ipopt' (or 'auto')")
        self.model, self.horizon, self.dt = model, int(horizon), float(dt)
        self.n_halfspaces, self.solver, self.soft = int(n_halfspaces), solver, bool(soft)
        self.solver_options = dict(solver_options or {})
        self._build()

    def _build(self) -> None:
        model, N, nx, nu, nh = self.model, self.horizon, self.model.nx, self.model.nu, self.n_halfspaces
        ns_x = N if self.soft else 0  # one slack per stage k ≥ 1 for the state bounds
        ns_h = N * nh if self.soft else 0  # one per stage and half-space
        # decision vector, stage by stage: x0, u0, x1, u1, ..., x_N, then the slacks
        n_w = (N + 1) * nx + N * nu + ns_x + ns_h
        w = ca.SX.sym("w", n_w)
        X = [w[k * (nx + nu) : k * (nx + nu) + nx] for k in range(N + 1)]
        U = [w[k * (nx + nu) + nx : (k + 1) * (nx + nu)] for k in range(N)]
        off = (N + 1) * nx + N * nu
        S_x = w[off : off + ns_x]
        S_h = w[off + ns_x : off + ns_x + ns_h]
        p_ref = ca.SX.sym("ref", nx, N + 1)
        p_w = ca.SX.sym("W", nx, nx * (N + 1))
        p_g = ca.SX.sym("G", nx, max(nh * N, 1))
        p_uprev = ca.SX.sym("uprev", nu)
        p_r = ca.SX.sym("r", nu)
        p_rd = ca.SX.sym("rd", nu)
        p_rho = ca.SX.sym("rho")
        cost = 0
        g_dyn, g_rate, g_xs, g_h = [], [], [], []
        for k in range(N + 1):
            e = X[k] - p_ref[:, k]
            cost = cost + ca.mtimes([e.T, p_w[:, k * nx : (k + 1) * nx], e])
            if k < N:
                g_dyn.append(model.step(X[k], U[k], self.dt) - X[k + 1])
                du = U[k] - (p_uprev if k == 0 else U[k - 1])
                g_rate.append(du)
                cost = cost + ca.sum1(p_r * U[k] ** 2) + ca.sum1(p_rd * du**2)
            if k > 0:
                if self.soft:
                    g_xs.append(ca.vertcat(X[k] + S_x[k - 1], X[k] - S_x[k - 1]))
                for j in range(nh):
                    col = j * N + (k - 1)
                    lhs = ca.mtimes(p_g[:, col].T, X[k])
                    if self.soft:
                        lhs = lhs + S_h[col]
                    g_h.append(lhs)
        if self.soft:
            cost = (
                cost
                + p_rho * (ca.sum1(S_x) + ca.sum1(S_h))
                + SLACK_QUADRATIC * (ca.sumsqr(S_x) + ca.sumsqr(S_h))
            )
        g = ca.vertcat(*g_dyn, *g_rate, *g_xs, *g_h)
        p = ca.vertcat(ca.vec(p_ref), ca.vec(p_w), ca.vec(p_g), p_uprev, p_r, p_rd, p_rho)
        problem = {"x": w, "p": p, "f": cost, "g": g}
        self._problem = problem
        self._solver = self._make_solver()
        self._cost_fn = ca.Function("cost", [w, p], [cost])
        self._sizes = (n_w, len(g_dyn) * nx, len(g_rate) * nu, len(g_xs) * 2 * nx, len(g_h))
        self._off = off

    def _make_solver(self):
        """A CasADi solver instance for the problem built by :meth:`_build` (cheap next to building it)."""
        if self.solver == "osqp":
            return _FreshOSQP(
                self._problem,
                {
                    "eps_abs": 1e-5,
                    "eps_rel": 1e-5,
                    "polishing": True,
                    "polish_refine_iter": 5,
                    "max_iter": 50000,
                    "adaptive_rho_interval": 25,
                    **self.solver_options,
                },
            )
        elif self.solver == "qrqp":
            return ca.qpsol(
                "tracking_mpc",
                "qrqp",
                self._problem,
                {
                    "error_on_fail": False,
                    "print_iter": False,
                    "print_header": False,
                    "print_info": False,
                    "constr_viol_tol": 1e-10,
                    "dual_inf_tol": 1e-10,
                    "max_iter": 5000,
                    **self.solver_options,
                },
            )
        elif self.solver == "proxqp":
            return ca.qpsol(
                "tracking_mpc",
                "proxqp",
                self._problem,
                {"error_on_fail": False, "proxqp": {"eps_abs": 1e-9, "max_iter": 10000}},
            )
        elif self.solver == "highs":
            return ca.qpsol(
                "tracking_mpc", "highs", self._problem, {"error_on_fail": False, "highs": {"output_flag": False}}
            )
        else:
            return ca.nlpsol(
                "tracking_mpc",
                "ipopt",
                self._problem,
                {
                    "print_time": False,
                    "error_on_fail": False,
                    "ipopt": {
                        "print_level": 0,
                        "sb": "yes",
                        "max_iter": 300,
                        "tol": 1e-8,
                        "warm_start_init_point": "yes",
                    },
                },
            )

    def reset(self) -> None:
        """Discard the solver's internal state (OSQP keeps its adapted step size ρ between calls): the next
        solve depends only on its arguments."""
        self._solver = self._make_solver()

    def _unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        N, nx, nu = self.horizon, self.model.nx, self.model.nu
        stages = w[: N * (nx + nu)].reshape(N, nx + nu)
        x = np.vstack([stages[:, :nx], w[N * (nx + nu) : N * (nx + nu) + nx][None]])
        return x, stages[:, nx:].copy(), w[self._off :]

    def _pack(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        N, nx, nu = self.horizon, self.model.nx, self.model.nu
        w = np.zeros(self._sizes[0])
        w[: N * (nx + nu)] = np.hstack([x[:N], u]).ravel()
        w[N * (nx + nu) : N * (nx + nu) + nx] = x[N]
        return w

    def _check(self, pb: TrackingProblem) -> None:
        N, nx, nu = self.horizon, self.model.nx, self.model.nu
        expected = {
            "x0": (pb.x0, (nx,)),
            "x_ref": (pb.x_ref, (N + 1, nx)),
            "weights": (pb.weights, (N + 1, nx, nx)),
            "x_lower": (pb.x_lower, (N + 1, nx)),
            "x_upper": (pb.x_upper, (N + 1, nx)),
            "u_lower": (pb.u_lower, (nu,)),
            "u_upper": (pb.u_upper, (nu,)),
            "du_max": (pb.du_max, (nu,)),
            "u_prev": (pb.u_prev, (nu,)),
            "input_weight": (pb.input_weight, (nu,)),
            "rate_weight": (pb.rate_weight, (nu,)),
            "halfspace_normals": (pb.halfspace_normals, (self.n_halfspaces, N + 1, nx)),
            "halfspace_offsets": (pb.halfspace_offsets, (self.n_halfspaces, N + 1)),
        }
        for name, (value, shape) in expected.items():
            if np.shape(value) != shape:
                raise ConfigurationError(
                    f"TrackingProblem.{name} must have shape {shape}, got {np.shape(value)}"
                )
        for name in ("x0", "x_ref", "weights", "halfspace_normals", "halfspace_offsets", "u_prev"):
            if not np.all(np.isfinite(getattr(pb, name))):
                raise ConfigurationError(f"TrackingProblem.{name} must be finite")
        if np.any(pb.x_lower > pb.x_upper) or np.any(pb.u_lower > pb.u_upper) or np.any(pb.du_max < 0):
            raise ConfigurationError("TrackingProblem bounds are inverted (lower > upper); check the limits")

    def solve(
        self,
        problem: TrackingProblem,
        *,
        warm_start: tuple[np.ndarray, np.ndarray] | None = None,
        slack_penalty: float = 1e4,
        warm_duals: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> MPCResult:
        """Solve once.

        Parameters
        ----------
        problem : TrackingProblem
        warm_start : (x (N + 1, nx), u (N, nu)), optional
            Initial guess (e.g. the previous solution shifted by one step).
        warm_duals : (lam_x, lam_g), optional
            Multipliers of a previous solve of the same sequence (:attr:`MPCResult.duals`); only used with
            ``warm_start``.  The result depends on nothing but the arguments.
        slack_penalty : float
            ``ρ`` when the formulation is soft.

        Returns
        -------
        MPCResult
            ``success=False`` with the solver status when the solve fails; never a substituted guess.
        """
        self._check(problem)
        N, nx, nu, nh = self.horizon, self.model.nx, self.model.nu, self.n_halfspaces
        n_w, n_dyn, n_rate, n_xs, n_h = self._sizes
        G = (
            np.concatenate([problem.halfspace_normals[j, 1:] for j in range(nh)], axis=0).T
            if nh
            else np.zeros((nx, 1))
        )
        p = np.concatenate(
            [
                problem.x_ref.T.ravel(order="F"),
                np.concatenate(list(problem.weights), axis=1).ravel(order="F"),
                G.ravel(order="F"),
                problem.u_prev,
                problem.input_weight,
                problem.rate_weight,
                [slack_penalty],
            ]
        )
        lbx = np.full(n_w, -np.inf)
        ubx = np.full(n_w, np.inf)
        stage = nx + nu
        for k in range(N + 1):
            i0 = k * stage
            if k == 0:
                lbx[i0 : i0 + nx] = problem.x0
                ubx[i0 : i0 + nx] = problem.x0
            elif not self.soft:
                lbx[i0 : i0 + nx] = problem.x_lower[k]
                ubx[i0 : i0 + nx] = problem.x_upper[k]
            if k < N:
                lbx[i0 + nx : i0 + stage] = problem.u_lower
                ubx[i0 + nx : i0 + stage] = problem.u_upper
        if self.soft:
            lbx[self._off :] = 0.0
        lbg = np.zeros(n_dyn + n_rate + n_xs + n_h)
        ubg = np.zeros_like(lbg)
        lbg[n_dyn : n_dyn + n_rate] = -np.tile(problem.du_max, N)
        ubg[n_dyn : n_dyn + n_rate] = np.tile(problem.du_max, N)
        o = n_dyn + n_rate
        if self.soft:
            lo = np.column_stack([problem.x_lower[1:], np.full((N, nx), -np.inf)]).ravel()
            hi = np.column_stack([np.full((N, nx), np.inf), problem.x_upper[1:]]).ravel()
            lbg[o : o + n_xs], ubg[o : o + n_xs] = lo, hi
            o += n_xs
        if nh:
            # g_h is ordered stage-major (k), then half-space j
            lbg[o:] = problem.halfspace_offsets[:, 1:].T.ravel()
            ubg[o:] = np.inf
        args = {"p": p, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
        if warm_start is not None:
            args["x0"] = self._pack(*warm_start)
            if warm_duals is not None and self.solver != "qrqp":
                args["lam_x0"], args["lam_g0"] = warm_duals
        elif self.solver == "ipopt":
            args["x0"] = self._pack(problem.x_ref, np.zeros((N, nu)))
        t0 = time.perf_counter()
        try:
            sol = self._solver(**args)
            error = None
        except RuntimeError as exc:  # CasADi raises on some failures even with error_on_fail=False
            sol, error = None, _summarise(exc)
        solve_time = time.perf_counter() - t0
        stats = self._solver.stats()
        success = bool(stats.get("success", False)) and error is None
        status = str(stats.get("return_status", stats.get("unified_return_status", "unknown")))
        if error is not None:
            status = f"{status}: {error}"
        iterations = int(stats.get("iter_count", -1))
        if sol is None:
            x = np.full((N + 1, nx), np.nan)
            u = np.full((N, nu), np.nan)
            cost, slack_used = float("nan"), 0.0
            duals = None
        else:
            wv = np.asarray(sol["x"]).ravel()
            x, u, slacks = self._unpack(wv)
            cost = float(sol["f"])
            slack_used = float(np.sum(slacks))
            duals = (np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        viol = constraint_violation(self.model, self.dt, problem, x, u)
        return MPCResult(
            success=success,
            status=status,
            cost=cost,
            solve_time=solve_time,
            iterations=iterations,
            x=x,
            u=u,
            max_violation=viol,
            solver=self.solver,
            slack_used=slack_used,
            duals=duals,
        )


def constraint_violation(model: Model, dt: float, pb: TrackingProblem, x: np.ndarray, u: np.ndarray) -> float:
    """Largest violation of the hard constraints of ``pb`` at ``(x, u)``: 0 when all hold, ``inf`` for NaN."""
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        return float("inf")
    v = [float(np.max(np.abs(x[0] - pb.x0)))]
    if model.linear:
        A, B = model.matrices(dt)  # type: ignore[union-attr]
        nxt = x[:-1] @ A.T + u @ B.T
    else:
        nxt = np.array([np.asarray(model.step(x[k], u[k], dt)).ravel() for k in range(len(u))])
    v.append(float(np.max(np.abs(nxt - x[1:]))))
    v.append(float(np.max(pb.x_lower[1:] - x[1:])))
    v.append(float(np.max(x[1:] - pb.x_upper[1:])))
    v.append(float(np.max(pb.u_lower - u)))
    v.append(float(np.max(u - pb.u_upper)))
    du = np.diff(np.vstack([pb.u_prev, u]), axis=0)
    v.append(float(np.max(np.abs(du) - pb.du_max)))
    if pb.n_halfspaces:
        lhs = np.einsum("jkn,kn->jk", pb.halfspace_normals[:, 1:], x[1:])
        v.append(float(np.max(pb.halfspace_offsets[:, 1:] - lhs)))
    return max(0.0, max(v))


_CACHE: OrderedDict[tuple, TrackingMPC] = OrderedDict()
_CACHE_SIZE = 8


def get_formulation(
    model: Model,
    horizon: int,
    dt: float,
    *,
    n_halfspaces: int = 0,
    solver: str = "auto",
    soft: bool = False,
    solver_options: dict | None = None,
) -> TrackingMPC:
    """A cached :class:`TrackingMPC` (building one costs tens to hundreds of ms; solving it, a few ms).

    The cache (LRU, 8 entries, per process) is keyed by the model, horizon, step, number of half-space slots,
    solver and softness. A formulation is not thread-safe: use one per thread (the service plans in worker
    processes).
    """
    opts = tuple(sorted((solver_options or {}).items()))
    key = (model.key, int(horizon), round(float(dt), 9), int(n_halfspaces), solver, bool(soft), opts)
    form = _CACHE.get(key)
    if form is None:
        form = TrackingMPC(
            model,
            horizon,
            dt,
            n_halfspaces=n_halfspaces,
            solver=solver,
            soft=soft,
            solver_options=solver_options,
        )
        _CACHE[key] = form
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return form


def solve_trajectory(
    model: Model,
    problem: TrackingProblem,
    dt: float,
    *,
    solver: str = "auto",
    warm_start: tuple[np.ndarray, np.ndarray] | None = None,
    slack_penalty: float | None = None,
    warm_duals: tuple[np.ndarray, np.ndarray] | None = None,
    try_qrqp: bool = True,
) -> MPCResult:
    """Full-horizon trajectory optimisation with the shared formulation (see the module docstring).

    ``solver="auto"``: without half-spaces OSQP (fastest measured).  With half-spaces (obstacles) qrqp first —
    an exact active-set solver; on the 10 s, 50-step generation problems with active obstacle constraints it
    took 14–31 iterations and was 1.3–4× faster than OSQP (which also stopped 1 % above the optimum) — capped
    at ``QRQP_MAX_ITER`` iterations; when qrqp reports a failure (it can fail to find a search direction on
    degenerate active sets) the same problem is solved again with OSQP, and the result carries qrqp's failure
    in ``status`` (and ``solver="osqp"``).  A caller re-solving a sequence of related problems passes
    ``try_qrqp=False`` after such a failure (:func:`planning.executable.plan` does, within one plan); no state
    is kept between calls, so the answer depends only on the arguments.  Nothing is substituted: if both
    fail, the result is a failure.
    """
    soft = slack_penalty is not None
    rho = 1e4 if slack_penalty is None else slack_penalty
    if solver == "auto" and model.linear and not problem.n_halfspaces:
        solver = "osqp"
    if solver == "auto" and model.linear and not try_qrqp:
        solver = "osqp"
    if solver == "auto" and model.linear:
        first = get_formulation(
            model,
            problem.horizon,
            dt,
            n_halfspaces=problem.n_halfspaces,
            solver="qrqp",
            soft=soft,
            solver_options={"max_iter": QRQP_MAX_ITER},
        ).solve(problem, warm_start=warm_start, slack_penalty=rho)
        if first.success and first.max_violation <= 1e-6:
            return first
        second = get_formulation(
            model, problem.horizon, dt, n_halfspaces=problem.n_halfspaces, solver="osqp", soft=soft
        ).solve(problem, warm_start=warm_start, slack_penalty=rho, warm_duals=warm_duals)
        log.info("qrqp failed (%s); OSQP: %s", first.status, second.status)
        return dataclasses.replace(
            second,
            status=f"{second.status} (after qrqp: {first.status}, violation {first.max_violation:.1e})",
            solve_time=first.solve_time + second.solve_time,
        )
    form = get_formulation(
        model, problem.horizon, dt, n_halfspaces=problem.n_halfspaces, solver=solver, soft=soft
    )
    return form.solve(problem, warm_start=warm_start, slack_penalty=rho, warm_duals=warm_duals)


# ----------------------------------------------------------------------------------------------------------
# building problems from a learned reference


def _bounds_from_limits(n: int, limits, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(v_max, a_max, Δu_max)`` for ``n`` axes from a :class:`planning.limits.Limits` (or None)."""
    if limits is None:
        inf = np.full(n, np.inf)
        return inf, inf, inf
    vmax, amax, jmax = limits.arrays(n)
    return vmax, amax, jmax * dt


def cartesian_tracking_problem(
    x0: np.ndarray,
    mean: np.ndarray,
    covariance: np.ndarray,
    dt: float,
    *,
    velocity: np.ndarray | None = None,
    limits=None,
    limit_scale: float = 1.0,
    halfspaces: tuple[np.ndarray, np.ndarray] | None = None,
    position_lower: np.ndarray | None = None,
    position_upper: np.ndarray | None = None,
    weights: TrackingWeights | None = None,
    u_prev: np.ndarray | None = None,
    terminal_velocity_zero: bool = False,
    order: int = 2,
    acceleration: np.ndarray | None = None,
    terminal_position: np.ndarray | None = None,
) -> TrackingProblem:
    """Tracking problem for a :class:`DoubleIntegrator` (``order=2``) or :class:`TripleIntegrator`
    (``order=3``).

    Parameters
    ----------
    x0 : ndarray, shape (order·d,)
        Initial state ``[p, v]`` (or ``[p, v, a]``).
    mean : ndarray, shape (N + 1, d)
        Reference positions (the learned mean) at the ``N + 1`` stages.
    covariance : ndarray, shape (N + 1, d, d)
        Learned covariance per stage; its regularised inverse weighs position errors.
    dt : float
    velocity : ndarray, shape (N + 1, d), optional
        Reference velocity (zero when absent).
    limits : planning.limits.Limits, optional
        Velocity → state bounds, acceleration → input bounds, jerk → input-rate bounds ``j·Δt``.
    limit_scale : float
        Fraction of the limits given to the optimiser (head-room for the Ruckig stage).
    halfspaces : (normals (n_h, N + 1, d), offsets (n_h, N + 1)), optional
        Position half-spaces ``nᵀp ≥ h``, already tightened.
    position_lower, position_upper : ndarray, shape (N + 1, d), optional
        Tightened position bounds per stage.
    weights : TrackingWeights, optional
    u_prev : ndarray, shape (d,), optional
        Acceleration before the start (zero: start from rest).
    terminal_velocity_zero : bool
        Pin the final velocity (and acceleration) to zero (hard bound).
    order : {2, 3}
        2: input = acceleration (bounded by the acceleration limit, its rate by the jerk limit);
        3: input = jerk (bounded by the jerk limit), acceleration is a bounded state.
    acceleration : ndarray, shape (N + 1, d), optional
        Reference acceleration for ``order=3`` (not weighted; warm start only).
    terminal_position : ndarray, shape (d,), optional
        Pin the final position (hard): the plan ends exactly at the goal or the solve reports infeasibility.

    Returns
    -------
    TrackingProblem
    """
    if order not in (2, 3):
        raise ConfigurationError(f"order must be 2 or 3, got {order}")
    w = TrackingWeights() if weights is None else weights
    mean = np.asarray(mean, dtype=float)
    n1, d = mean.shape
    nx = order * d
    prec = regularised_precision(covariance, w.regularisation) * w.position
    W = np.zeros((n1, nx, nx))
    W[:, :d, :d] = prec
    W[:, d : 2 * d, d : 2 * d] = w.velocity * np.eye(d)
    W[-1] *= w.terminal
    vel = np.zeros_like(mean) if velocity is None else np.asarray(velocity, dtype=float)
    parts = [mean, vel]
    if order == 3:
        parts.append(np.zeros_like(mean) if acceleration is None else np.asarray(acceleration, dtype=float))
    x_ref = np.hstack(parts)
    vmax, amax, dumax = _bounds_from_limits(d, limits, dt)
    vmax, amax, dumax = vmax * limit_scale, amax * limit_scale, dumax * limit_scale
    x_lower = np.full((n1, nx), -np.inf)
    x_upper = np.full((n1, nx), np.inf)
    x_lower[:, d : 2 * d], x_upper[:, d : 2 * d] = -vmax, vmax
    if order == 3:
        x_lower[:, 2 * d :], x_upper[:, 2 * d :] = -amax, amax
    if position_lower is not None:
        x_lower[:, :d] = position_lower
    if position_upper is not None:
        x_upper[:, :d] = position_upper
    if terminal_velocity_zero:
        x_lower[-1, d:] = 0.0
        x_upper[-1, d:] = 0.0
    if terminal_position is not None:
        x_lower[-1, :d] = terminal_position
        x_upper[-1, :d] = terminal_position
    if halfspaces is None:
        G = np.zeros((0, n1, nx))
        h = np.zeros((0, n1))
    else:
        normals, offsets = halfspaces
        G = np.zeros((normals.shape[0], n1, nx))
        G[:, :, :d] = normals
        h = np.asarray(offsets, dtype=float)
    if order == 3:
        u_bound, du_bound = dumax / dt, np.full(d, np.inf)
    else:
        u_bound, du_bound = amax, dumax
    return TrackingProblem(
        x0=np.asarray(x0, dtype=float),
        x_ref=x_ref,
        weights=W,
        x_lower=x_lower,
        x_upper=x_upper,
        u_lower=-u_bound,
        u_upper=u_bound,
        du_max=du_bound,
        u_prev=np.zeros(d) if u_prev is None else np.asarray(u_prev, dtype=float),
        input_weight=np.full(d, w.input),
        rate_weight=np.full(d, w.input_rate),
        halfspace_normals=G,
        halfspace_offsets=h,
    )


def joint_space_tracking(
    kinematics,
    q_ref: np.ndarray,
    mean: np.ndarray,
    covariance: np.ndarray,
    dt: float,
    *,
    halfspaces: tuple[np.ndarray, np.ndarray] | None = None,
    weights: TrackingWeights | None = None,
    joint_regularisation: float = 1e-3,
    x0: np.ndarray | None = None,
) -> TrackingProblem:
    """Tracking problem for a :class:`JointDoubleIntegrator` following a Cartesian learned reference.

    With ``J_k`` the tool Jacobian at ``q_ref,k`` and ``p_k = FK(q_ref,k)``, the Cartesian error is linearised
    as ``FK(q) − μ_k ≈ p_k − μ_k + J_k (q − q_ref,k)``; the cost ``eᵀ(Σ_k + λI)⁻¹e`` becomes a joint-space
    quadratic with weight ``J_kᵀ P_k J_k + λ_q I`` around the joint reference ``q_ref,k − J_k⁺(p_k − μ_k)``,
    and a Cartesian
    half-space ``nᵀp ≥ h`` becomes ``(J_kᵀn)ᵀq ≥ h − nᵀ(p_k − J_k q_ref,k)``.

    Parameters
    ----------
    kinematics : robots.kinematics.ArmKinematics
    q_ref : ndarray, shape (N + 1, nq)
        Joint configurations along the reference (e.g. from ``cartesian_to_joint``).
    mean : ndarray, shape (N + 1, 3)
    covariance : ndarray, shape (N + 1, 3, 3)
    dt : float
    halfspaces : (normals (n_h, N + 1, 3), offsets (n_h, N + 1)), optional
    weights : TrackingWeights, optional
    joint_regularisation : float
        ``λ_q``: keeps the joint weight positive definite (redundant arm).
    x0 : ndarray, shape (2 nq,), optional
        Initial state (default ``[q_ref,0, 0]``).

    Returns
    -------
    TrackingProblem
        Joint velocity/acceleration bounds from the arm's limits, joint position bounds from its range.
    """
    w = TrackingWeights() if weights is None else weights
    q_ref = np.asarray(q_ref, dtype=float)
    n1, nq = q_ref.shape
    nx = 2 * nq
    prec = regularised_precision(covariance, w.regularisation) * w.position
    W = np.zeros((n1, nx, nx))
    x_ref = np.zeros((n1, nx))
    Js, ps = [], []
    for k in range(n1):
        J = kinematics.jacobian(q_ref[k])[:3]
        p = kinematics.tool_position(q_ref[k])
        Js.append(J)
        ps.append(p)
        W[k, :nq, :nq] = J.T @ prec[k] @ J + joint_regularisation * np.eye(nq)
        W[k, nq:, nq:] = w.velocity * np.eye(nq)
        x_ref[k, :nq] = q_ref[k] - np.linalg.lstsq(J, p - mean[k], rcond=None)[0]
    W[-1] *= w.terminal
    if halfspaces is None:
        G, h = np.zeros((0, n1, nx)), np.zeros((0, n1))
    else:
        normals, offsets = halfspaces
        G = np.zeros((normals.shape[0], n1, nx))
        h = np.array(offsets, dtype=float)
        for k in range(n1):
            G[:, k, :nq] = normals[:, k] @ Js[k]
            h[:, k] = offsets[:, k] - normals[:, k] @ (ps[k] - Js[k] @ q_ref[k])
    vmax = np.asarray(kinematics.velocity_limit, dtype=float)
    amax = np.asarray(kinematics.acceleration_limit, dtype=float)
    x_lower = np.tile(np.concatenate([kinematics.lower, -vmax]), (n1, 1))
    x_upper = np.tile(np.concatenate([kinematics.upper, vmax]), (n1, 1))
    return TrackingProblem(
        x0=np.concatenate([q_ref[0], np.zeros(nq)]) if x0 is None else np.asarray(x0, dtype=float),
        x_ref=x_ref,
        weights=W,
        x_lower=x_lower,
        x_upper=x_upper,
        u_lower=-amax,
        u_upper=amax,
        du_max=np.full(nq, np.inf),
        u_prev=np.zeros(nq),
        input_weight=np.full(nq, w.input),
        rate_weight=np.full(nq, w.input_rate),
        halfspace_normals=G,
        halfspace_offsets=h,
    )


def lqr_finite_horizon(
    A: np.ndarray,
    B: np.ndarray,
    Q: Sequence[np.ndarray],
    R: np.ndarray,
    x0: np.ndarray,
    x_ref: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form finite-horizon LQ tracking by backward Riccati recursion (the unconstrained MPC's answer).

    Minimises ``Σ_{k=0}^{N} (x_k − r_k)ᵀQ_k(x_k − r_k) + Σ_{k<N} u_kᵀRu_k`` subject to ``x_{k+1} = Ax_k +
    Bu_k``. Value function ``V_k(x) = xᵀP_kx − 2s_kᵀx + const``; ``P_N = Q_N``, ``s_N = Q_N r_N`` and
    ``K_k = (R + BᵀP_{k+1}B)⁻¹BᵀP_{k+1}A``, ``k_k = (R + BᵀP_{k+1}B)⁻¹Bᵀs_{k+1}``,
    ``P_k = Q_k + AᵀP_{k+1}(A − BK_k)``, ``s_k = Q_kr_k + (A − BK_k)ᵀs_{k+1}``; ``u_k = −K_kx_k + k_k``.

    Parameters
    ----------
    A : ndarray, shape (nx, nx)
    B : ndarray, shape (nx, nu)
    Q : sequence of N + 1 ndarrays, shape (nx, nx)
    R : ndarray, shape (nu, nu)
    x0 : ndarray, shape (nx,)
    x_ref : ndarray, shape (N + 1, nx)

    Returns
    -------
    x : ndarray, shape (N + 1, nx)
    u : ndarray, shape (N, nu)
    """
    N = len(Q) - 1
    P = Q[N].copy()
    s = Q[N] @ x_ref[N]
    gains = []
    for k in range(N - 1, -1, -1):
        H = R + B.T @ P @ B
        K = np.linalg.solve(H, B.T @ P @ A)
        kff = np.linalg.solve(H, B.T @ s)
        Acl = A - B @ K
        P = Q[k] + A.T @ P @ Acl
        P = 0.5 * (P + P.T)
        s = Q[k] @ x_ref[k] + Acl.T @ s
        gains.append((K, kff))
    gains.reverse()
    x = np.zeros((N + 1, A.shape[0]))
    u = np.zeros((N, B.shape[1]))
    x[0] = x0
    for k, (K, kff) in enumerate(gains):
        u[k] = -K @ x[k] + kff
        x[k + 1] = A @ x[k] + B @ u[k]
    return x, u


# ----------------------------------------------------------------------------------------------------------
# receding horizon


def _interp_rows(t_query: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` (T, ...) at ``t_query`` (n,), held constant outside ``t``."""
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((t_query.size, flat.shape[1]))
    for j in range(flat.shape[1]):
        out[:, j] = np.interp(t_query, t, flat[:, j])
    return out.reshape((t_query.size,) + values.shape[1:])


@dataclass
class ControllerStats:
    """Running statistics of a :class:`RecedingHorizonController` (reset by ``reset()``)."""

    solves: int = 0
    failures: int = 0
    solve_times: list[float] = field(default_factory=list)
    last_status: str = ""


class RecedingHorizonController:
    """Receding-horizon tracking controller for the robots.simulation ``Controller`` protocol.

    At every ``control(t, state)`` call the shared formulation is solved over ``horizon`` steps of ``dt``
    against the reference sampled at ``t, t + dt, …`` (held at its end), warm-started from the previous
    solution shifted by one step, and the first input is returned.  Obstacles are linearised at the previous
    predicted positions (the reference on the first call) and tightened by the reference covariance at risk
    ``risk``; bounds and half-spaces are soft (L1 penalty ``weights.slack``, default 1e4) so that a disturbed
    state still yields a command, and the slack actually used is recorded.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Reference times.
    position : ndarray, shape (T, d)
        Reference positions (``d = 3`` for the UAV, ``d = 2`` for the car).
    covariance : ndarray, shape (T, d, d)
        Learned covariance along the reference (weights and tightening).
    velocity : ndarray, shape (T, d), optional
        Reference velocity (finite differences of ``position`` when absent).
    model : DoubleIntegrator or KinematicBicycle
        Defines the state/command: UAV ``[p, v]`` → acceleration (3,); car ``[x, y, θ, v]`` → ``[a, δ]``.
    horizon : int
        Steps (20–30 typical).
    dt : float
        Step length of the prediction (s).
    limits : planning.limits.Limits, optional
        Double integrator: velocity/acceleration/jerk; bicycle: ``acceleration`` bounds ``a``, ``velocity``
        bounds ``v``.
    max_steering : float
        Bicycle steering bound (rad).
    obstacles : sequence of Sphere or Box
    risk : float
        ``ε`` for the tightening.
    weights : TrackingWeights, optional
    solver : str
        ``"auto"`` (qrqp for the double integrator, ipopt for the bicycle), ``"osqp"``, ``"qrqp"``,
        ``"ipopt"``.
    on_failure : {"raise", "hold"}
        What ``control`` does when the solver fails: raise :class:`core.errors.InfeasibleRequestError`, or
        return the previous solution's next input (counted in ``stats.failures``, reported by
        :func:`planning.closed_loop.check` as ``SimulationReport.controller_fallbacks``; logged at DEBUG only).
    solver_options : dict, optional
        Settings of the QP solver; default for OSQP :data:`CONTROLLER_OSQP` (tolerance 1e-4; the returned
        command is clipped to the input bounds, which OSQP may overshoot by ~1e-5).
    """

    def __init__(
        self,
        t: np.ndarray,
        position: np.ndarray,
        covariance: np.ndarray,
        *,
        velocity: np.ndarray | None = None,
        model: Model | None = None,
        horizon: int = 20,
        dt: float = 0.05,
        limits=None,
        max_steering: float = 0.5,
        obstacles: Sequence = (),
        risk: float = 0.05,
        weights: TrackingWeights | None = None,
        solver: str = "auto",
        on_failure: str = "raise",
        solver_options: dict | None = None,
    ) -> None:
        self.t = np.asarray(t, dtype=float)
        self.position = np.asarray(position, dtype=float)
        self.covariance = np.asarray(covariance, dtype=float)
        if self.position.ndim != 2 or self.t.shape != (self.position.shape[0],):
            raise ConfigurationError(
                f"t (T,) and position (T, d) disagree: {self.t.shape}, {self.position.shape}"
            )
        T, d = self.position.shape
        if self.covariance.shape != (T, d, d):
            raise ConfigurationError(
                f"covariance must have shape ({T}, {d}, {d}), got {self.covariance.shape}"
            )
        self.velocity = (
            np.gradient(self.position, self.t, axis=0)
            if velocity is None
            else np.asarray(velocity, dtype=float)
        )
        self.model = DoubleIntegrator(d) if model is None else model
        if isinstance(self.model, KinematicBicycle) and d != 2:
            raise ConfigurationError(f"the bicycle tracks (x, y): position must be (T, 2), got (T, {d})")
        if isinstance(self.model, DoubleIntegrator) and self.model.n_dims != d:
            raise ConfigurationError(f"model has {self.model.n_dims} axes but the reference has {d}")
        if on_failure not in ("raise", "hold"):
            raise ConfigurationError(f"on_failure must be 'raise' or 'hold', got {on_failure!r}")
        z_quantile(risk)
        self.horizon, self.dt, self.limits, self.max_steering = (
            int(horizon),
            float(dt),
            limits,
            float(max_steering),
        )
        self.obstacles, self.risk, self.on_failure = tuple(obstacles), float(risk), on_failure
        self.weights = TrackingWeights(slack=1e4) if weights is None else weights
        self.formulation = get_formulation(
            self.model,
            self.horizon,
            self.dt,
            n_halfspaces=len(self.obstacles),
            solver=solver,
            soft=True,
            solver_options=(
                CONTROLLER_OSQP
                if solver_options is None and self.model.linear and solver in ("auto", "osqp")
                else solver_options
            ),
        )
        self._precision = (
            regularised_precision(self.covariance, self.weights.regularisation) * self.weights.position
        )
        self.stats = ControllerStats()
        self.last_result: MPCResult | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the warm start, the last command and the statistics."""
        self._warm: tuple[np.ndarray, np.ndarray] | None = None
        self._u_prev = np.zeros(self.model.nu)
        self.stats = ControllerStats()
        self.last_result = None

    def _reference(self, t: float):
        tq = t + self.dt * np.arange(self.horizon + 1)
        pos = _interp_rows(tq, self.t, self.position)
        vel = _interp_rows(tq, self.t, self.velocity)
        vel[tq > self.t[-1]] = 0.0
        cov = _interp_rows(tq, self.t, self.covariance)
        prec = _interp_rows(tq, self.t, self._precision)
        return pos, vel, cov, prec

    def build_problem(self, t: float, state: np.ndarray) -> TrackingProblem:
        """The :class:`TrackingProblem` solved at time ``t`` from ``state`` (for tests and diagnostics)."""
        state = np.asarray(state, dtype=float)
        if state.shape != (self.model.nx,):
            raise ConfigurationError(f"state must have shape ({self.model.nx},), got {state.shape}")
        pos, vel, cov, prec = self._reference(float(t))
        n1, d = pos.shape
        nx, w = self.model.nx, self.weights
        W = np.zeros((n1, nx, nx))
        W[:, :d, :d] = prec
        if isinstance(self.model, KinematicBicycle):
            speed = np.linalg.norm(vel, axis=1)
            heading = np.arctan2(vel[:, 1], vel[:, 0])
            heading = np.where(speed > 1e-3, heading, state[2])
            heading = np.unwrap(np.concatenate([[state[2]], heading]))[1:]
            x_ref = np.column_stack([pos, heading, speed])
            W[:, 2, 2], W[:, 3, 3] = w.heading, w.speed
            amax = np.inf if self.limits is None else float(np.min(self.limits.arrays(1)[1]))
            vmax = np.inf if self.limits is None else float(np.min(self.limits.arrays(1)[0]))
            u_lower, u_upper = np.array([-amax, -self.max_steering]), np.array([amax, self.max_steering])
            du = np.full(2, np.inf)
            x_lower = np.tile([-np.inf, -np.inf, -np.inf, -vmax], (n1, 1))
            x_upper = np.tile([np.inf, np.inf, np.inf, vmax], (n1, 1))
        else:
            x_ref = np.hstack([pos, vel])
            W[:, d:, d:] = w.velocity * np.eye(d)
            vmax, amax, du = _bounds_from_limits(d, self.limits, self.dt)
            u_lower, u_upper = -amax, amax
            x_lower = np.tile(np.concatenate([np.full(d, -np.inf), -vmax]), (n1, 1))
            x_upper = np.tile(np.concatenate([np.full(d, np.inf), vmax]), (n1, 1))
        W[-1] *= w.terminal
        n_h = len(self.obstacles)
        G = np.zeros((n_h, n1, nx))
        h = np.zeros((n_h, n1))
        if n_h:
            idx = list(self.model.position_indices)
            lin = pos if self._warm is None else np.vstack([self._warm[0][1:, idx], self._warm[0][-1:, idx]])
            eps = risk_per_sample(self.risk, None, n1)
            for j, obstacle in enumerate(self.obstacles):
                normals, offsets, _ = obstacle.halfspaces(lin, cov, eps)
                G[j][:, idx] = normals
                h[j] = offsets
        return TrackingProblem(
            x0=state,
            x_ref=x_ref,
            weights=W,
            x_lower=x_lower,
            x_upper=x_upper,
            u_lower=u_lower,
            u_upper=u_upper,
            du_max=du,
            u_prev=self._u_prev.copy(),
            input_weight=np.full(self.model.nu, w.input),
            rate_weight=np.full(self.model.nu, w.input_rate),
            halfspace_normals=G,
            halfspace_offsets=h,
        )

    def control(self, t: float, state: np.ndarray) -> np.ndarray:
        """Command for ``state`` at time ``t``: acceleration (3,) for the UAV, ``[a, δ]`` for the car."""
        problem = self.build_problem(t, state)
        warm = None
        if self._warm is not None:
            xw, uw = self._warm
            warm = (np.vstack([xw[1:], xw[-1:]]), np.vstack([uw[1:], uw[-1:]]))
            warm = (np.vstack([problem.x0[None], warm[0][1:]]), warm[1])
        slack = self.weights.slack if self.weights.slack is not None else 1e4
        duals = None if warm is None or self.last_result is None else self.last_result.duals
        result = self.formulation.solve(problem, warm_start=warm, slack_penalty=slack, warm_duals=duals)
        self.last_result = result
        self.stats.solves += 1
        self.stats.solve_times.append(result.solve_time)
        self.stats.last_status = result.status
        if not result.success:
            self.stats.failures += 1
            if self.on_failure == "raise" or self._warm is None:
                raise InfeasibleRequestError(
                    f"MPC solve failed at t={t:.3f} s: {result.status}",
                    [f"receding-horizon solve failed at t={t:.3f} s ({result.status})"],
                )
            # counted (stats.failures → SimulationReport.controller_fallbacks), not logged at every step
            log.debug("MPC solve failed at t=%.3f s (%s); holding the previous plan", t, result.status)
            xw, uw = self._warm
            self._warm = (np.vstack([xw[1:], xw[-1:]]), np.vstack([uw[1:], uw[-1:]]))
            command = self._warm[1][0].copy()
        else:
            self._warm = (result.x, result.u)
            # OSQP's tolerance (1e-4 here) can overshoot an input bound by ~1e-5: the bound is the actuator's
            command = np.clip(result.u[0], problem.u_lower, problem.u_upper)
        self._u_prev = command
        return command
