"""Covariance-weighted tracking MPC: LQR closed form, tightened constraints, receding-horizon control."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.errors import ConfigurationError
from planning.limits import Limits
from planning.mpc import (
    DoubleIntegrator,
    KinematicBicycle,
    RecedingHorizonController,
    TrackingMPC,
    TripleIntegrator,
    cartesian_tracking_problem,
    constraint_violation,
    lqr_finite_horizon,
)
from planning.reference import Sphere
from planning.risk import sphere_halfspaces

SEED = 4242
TIGHT = {"eps_abs": 1e-10, "eps_rel": 1e-10}


def _reference(N: int, dt: float, scale: float = 0.05):
    t = np.arange(N + 1) * dt
    mean = np.column_stack([np.sin(t), np.cos(t) - 1.0, 0.2 * t])
    sig = scale * (1.0 + np.sin(2 * t) ** 2)
    cov = np.einsum("t,ij->tij", sig**2, np.eye(3))
    return t, mean, cov


def _kkt_solution(A, B, Q, R, x0, x_ref):
    """Dense equality-constrained QP solved through its KKT system (independent of the Riccati code)."""
    N = len(Q) - 1
    nx, nu = B.shape
    n = (N + 1) * nx + N * nu
    H = np.zeros((n, n))
    g = np.zeros(n)
    xi = lambda k: slice(k * nx, (k + 1) * nx)  # noqa: E731
    ui = lambda k: slice((N + 1) * nx + k * nu, (N + 1) * nx + (k + 1) * nu)  # noqa: E731
    for k in range(N + 1):
        H[xi(k), xi(k)] = 2 * Q[k]
        g[xi(k)] = -2 * Q[k] @ x_ref[k]
    for k in range(N):
        H[ui(k), ui(k)] = 2 * R
    rows = []
    rhs = []
    E0 = np.zeros((nx, n))
    E0[:, xi(0)] = np.eye(nx)
    rows.append(E0)
    rhs.append(x0)
    for k in range(N):
        E = np.zeros((nx, n))
        E[:, xi(k + 1)] = -np.eye(nx)
        E[:, xi(k)] = A
        E[:, ui(k)] = B
        rows.append(E)
        rhs.append(np.zeros(nx))
    Aeq = np.vstack(rows)
    beq = np.concatenate(rhs)
    K = np.block([[H, Aeq.T], [Aeq, np.zeros((Aeq.shape[0], Aeq.shape[0]))]])
    sol = np.linalg.solve(K, np.concatenate([-g, beq]))
    z = sol[:n]
    return z[: (N + 1) * nx].reshape(N + 1, nx), z[(N + 1) * nx :].reshape(N, nu)


def test_riccati_equals_kkt() -> None:
    rng = np.random.default_rng(SEED)
    A, B = DoubleIntegrator(2).matrices(0.1)
    Q = [np.diag(rng.uniform(0.1, 5, 4)) for _ in range(11)]
    R = 0.01 * np.eye(2)
    x0 = rng.normal(size=4)
    x_ref = rng.normal(size=(11, 4))
    x1, u1 = lqr_finite_horizon(A, B, Q, R, x0, x_ref)
    x2, u2 = _kkt_solution(A, B, Q, R, x0, x_ref)
    np.testing.assert_allclose(u1, u2, atol=1e-9)
    np.testing.assert_allclose(x1, x2, atol=1e-9)


@pytest.mark.parametrize("solver", ["osqp", "qrqp"])
def test_unconstrained_mpc_equals_lqr(solver: str) -> None:
    N, dt = 30, 0.1
    _, mean, cov = _reference(N, dt)
    pb = cartesian_tracking_problem(np.zeros(6), mean, cov, dt)
    pb = dataclasses.replace(pb, rate_weight=np.zeros(3))  # LQR has no input-rate term
    mpc = TrackingMPC(
        DoubleIntegrator(3), N, dt, solver=solver, solver_options=TIGHT if solver == "osqp" else None
    )
    res = mpc.solve(pb)
    assert res.success, res.status
    A, B = DoubleIntegrator(3).matrices(dt)
    x_lqr, u_lqr = lqr_finite_horizon(A, B, list(pb.weights), np.diag(pb.input_weight), pb.x0, pb.x_ref)
    scale = np.abs(u_lqr).max()
    np.testing.assert_allclose(res.u, u_lqr, atol=1e-5 * scale)
    np.testing.assert_allclose(res.x, x_lqr, atol=1e-5)
    # the weights really are the regularised inverse covariance
    np.testing.assert_allclose(pb.weights[3, :3, :3] @ (cov[3] + 1e-4 * np.eye(3)), np.eye(3), atol=1e-9)


def test_constrained_solution_satisfies_every_tightened_constraint() -> None:
    N, dt = 40, 0.1
    t, mean, cov = _reference(N, dt)
    ob = Sphere(mean[20] + np.array([0.05, 0.0, 0.0]), 0.15)
    lin = mean + np.array([0.0, 0.0, 0.4]) * np.exp(-((t - 2.0) ** 2))[:, None]  # pass above
    n, h, margin = ob.halfspaces(lin, cov, 0.05)
    lim = Limits(velocity=1.2, acceleration=2.0, jerk=8.0)
    pb = cartesian_tracking_problem(
        np.zeros(6),
        mean,
        cov,
        dt,
        limits=lim,
        halfspaces=(n[None], h[None]),
        terminal_velocity_zero=True,
        velocity=np.gradient(mean, t, axis=0),
    )
    res = TrackingMPC(DoubleIntegrator(3), N, dt, n_halfspaces=1, solver="osqp", solver_options=TIGHT).solve(
        pb
    )
    assert res.success, res.status
    assert res.max_violation < 1e-6
    p, v, u = res.x[:, :3], res.x[:, 3:], res.u
    assert np.all(np.einsum("ki,ki->k", n[1:], p[1:]) >= h[1:] - 1e-6)
    # hence outside the inflated sphere with the chance-constraint margin
    assert np.all(np.linalg.norm(p[1:] - np.asarray(ob.center), axis=1) >= ob.radius + margin[1:] - 1e-6)
    assert np.abs(v).max() <= 1.2 + 1e-6 and np.abs(u).max() <= 2.0 + 1e-6
    assert np.abs(np.diff(np.vstack([np.zeros(3), u]), axis=0)).max() <= 8.0 * dt + 1e-6
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-6)
    # the obstacle is active: the unconstrained solution goes through it
    free = TrackingMPC(DoubleIntegrator(3), N, dt, solver="osqp").solve(
        cartesian_tracking_problem(np.zeros(6), mean, cov, dt)
    )
    assert np.min(np.linalg.norm(free.x[:, :3] - np.asarray(ob.center), axis=1)) < ob.radius


def test_clearance_grows_with_covariance() -> None:
    N, dt = 30, 0.1
    t, mean, _ = _reference(N, dt)
    ob = Sphere(mean[15], 0.1)
    lin = mean + np.array([0.0, 0.0, 0.3])
    clearances = []
    for s in (0.01, 0.03, 0.06):
        cov = np.tile(s**2 * np.eye(3), (N + 1, 1, 1))
        n, h, _ = ob.halfspaces(lin, cov, 0.05)
        pb = cartesian_tracking_problem(np.zeros(6), mean, cov, dt, halfspaces=(n[None], h[None]))
        res = TrackingMPC(
            DoubleIntegrator(3), N, dt, n_halfspaces=1, solver="osqp", solver_options=TIGHT
        ).solve(pb)
        assert res.success
        clearances.append(np.min(np.linalg.norm(res.x[1:, :3] - np.asarray(ob.center), axis=1)) - ob.radius)
    assert clearances[0] < clearances[1] < clearances[2]
    # the clearance is the tightening z·σ (the constraint is active)
    np.testing.assert_allclose(clearances, 1.6448536 * np.array([0.01, 0.03, 0.06]), rtol=0.05)


def test_stiff_where_demonstrations_agree() -> None:
    """An unreachable reference is followed more closely where the learned variance is small."""
    N, dt = 40, 0.1
    t = np.arange(N + 1) * dt
    mean = np.column_stack([np.where(t > 0.5, 1.0, 0.0), np.zeros_like(t), np.zeros_like(t)])  # a step
    sig = np.where(t < 2.0, 0.3, 0.01)
    cov = np.einsum("t,ij->tij", sig**2, np.eye(3))
    pb = cartesian_tracking_problem(np.zeros(6), mean, cov, dt, limits=Limits(acceleration=1.0))
    res = TrackingMPC(DoubleIntegrator(3), N, dt, solver="osqp").solve(pb)
    err = np.abs(res.x[:, 0] - mean[:, 0])
    assert err[(t > 2.5)].max() < 0.25 * err[(t > 0.5) & (t < 2.0)].max()


def test_triple_integrator_respects_jerk_and_acceleration() -> None:
    N, dt = 30, 0.1
    _, mean, cov = _reference(N, dt)
    lim = Limits(velocity=1.0, acceleration=1.0, jerk=3.0)
    pb = cartesian_tracking_problem(np.zeros(9), mean, cov, dt, limits=lim, order=3)
    res = TrackingMPC(TripleIntegrator(3), N, dt, solver="osqp", solver_options=TIGHT).solve(pb)
    assert res.success and res.max_violation < 1e-6
    assert np.abs(res.u).max() <= 3.0 + 1e-6
    assert np.abs(res.x[:, 6:]).max() <= 1.0 + 1e-6
    # the discrete model is the exact integral of a piecewise-constant jerk
    A, B = TripleIntegrator(3).matrices(dt)
    np.testing.assert_allclose(res.x[1:], res.x[:-1] @ A.T + res.u @ B.T, atol=1e-8)


def test_failed_solve_is_reported_not_replaced() -> None:
    N, dt = 10, 0.1
    _, mean, cov = _reference(N, dt)
    pb = cartesian_tracking_problem(np.zeros(6), mean, cov, dt, limits=Limits(acceleration=0.1))
    lower = pb.x_lower.copy()
    lower[1:, 0] = 5.0  # 5 m away after one step with 0.1 m/s²: infeasible
    res = TrackingMPC(DoubleIntegrator(3), N, dt, solver="osqp").solve(dataclasses.replace(pb, x_lower=lower))
    assert not res.success
    assert "infeasible" in res.status.lower()
    assert res.max_violation > 1.0 or not np.all(np.isfinite(res.x))


def test_problem_shapes_are_checked() -> None:
    _, mean, cov = _reference(10, 0.1)
    pb = cartesian_tracking_problem(np.zeros(6), mean, cov, 0.1)
    with pytest.raises(ConfigurationError, match="x_ref"):
        TrackingMPC(DoubleIntegrator(3), 12, 0.1).solve(pb)
    with pytest.raises(ConfigurationError, match="nonlinear"):
        TrackingMPC(KinematicBicycle(), 10, 0.1, solver="osqp")


def test_receding_horizon_uav_tracks_reference_in_closed_loop() -> None:
    dt_sim, T = 0.05, 4.0
    t, mean, cov = _reference(int(T / dt_sim), dt_sim)
    ctrl = RecedingHorizonController(
        t,
        mean,
        cov,
        model=DoubleIntegrator(3),
        horizon=20,
        dt=0.05,
        limits=Limits(velocity=3.0, acceleration=5.0, jerk=50.0),
    )
    rng = np.random.default_rng(SEED)
    x = np.concatenate([mean[0] + np.array([0.1, -0.1, 0.05]), np.zeros(3)])
    A, B = DoubleIntegrator(3).matrices(dt_sim)
    errs = []
    for k, tk in enumerate(t[:-1]):
        u = ctrl.control(tk, x)
        assert u.shape == (3,) and np.abs(u).max() <= 5.0 + 1e-6
        x = A @ x + B @ u + np.concatenate([np.zeros(3), rng.normal(0, 0.005, 3)])
        errs.append(np.linalg.norm(x[:3] - mean[k + 1]))
    assert ctrl.stats.solves == len(t) - 1 and ctrl.stats.failures == 0
    assert np.mean(errs[-20:]) < 0.05 < errs[0]
    ctrl.reset()
    assert ctrl.stats.solves == 0 and ctrl.last_result is None


def test_receding_horizon_avoids_obstacle() -> None:
    dt = 0.05
    t = np.arange(81) * dt
    mean = np.column_stack([t, np.zeros_like(t), np.ones_like(t)])
    cov = np.tile(0.02**2 * np.eye(3), (t.size, 1, 1))
    ob = Sphere([2.0, 0.05, 1.0], 0.3)
    ctrl = RecedingHorizonController(
        t, mean, cov, horizon=25, dt=dt, obstacles=[ob], risk=0.05, limits=Limits(acceleration=4.0)
    )
    A, B = DoubleIntegrator(3).matrices(dt)
    x = np.concatenate([mean[0], [1.0, 0.0, 0.0]])
    dmin = np.inf
    for tk in t[:-1]:
        x = A @ x + B @ ctrl.control(tk, x)
        dmin = min(dmin, float(ob.signed_distance(x[:3][None])[0]))
    assert dmin > 0.0
    assert ctrl.last_result.success


def test_receding_horizon_bicycle_converges_to_lane() -> None:
    dt = 0.1
    t = np.arange(61) * dt
    mean = np.column_stack([5.0 * t, np.zeros_like(t)])
    cov = np.tile(0.1**2 * np.eye(2), (t.size, 1, 1))
    model = KinematicBicycle(wheelbase=2.7)
    ctrl = RecedingHorizonController(
        t,
        mean,
        cov,
        model=model,
        horizon=15,
        dt=dt,
        limits=Limits(velocity=10.0, acceleration=3.0),
        max_steering=0.5,
    )
    x = np.array([0.0, 1.0, 0.0, 5.0])  # 1 m off the lane
    for tk in t[:40]:
        cmd = ctrl.control(tk, x)
        assert cmd.shape == (2,) and abs(cmd[1]) <= 0.5 + 1e-6
        x = model.step(x, cmd, dt)
    assert abs(x[1]) < 0.2
    assert abs(x[3] - 5.0) < 0.5


def test_constraint_violation_measures_dynamics() -> None:
    _, mean, cov = _reference(5, 0.1)
    pb = cartesian_tracking_problem(np.zeros(6), mean, cov, 0.1)
    x = np.zeros((6, 6))
    u = np.zeros((5, 3))
    assert constraint_violation(DoubleIntegrator(3), 0.1, pb, x, u) == 0.0
    x[3, 0] = 0.5
    assert constraint_violation(DoubleIntegrator(3), 0.1, pb, x, u) == pytest.approx(0.5)


def test_sphere_halfspaces_shape_for_controller() -> None:
    pts = np.zeros((4, 3)) + [1.0, 0.0, 0.0]
    n, h, m = sphere_halfspaces(pts, np.tile(np.eye(3) * 0.01, (4, 1, 1)), np.zeros(3), 0.5, 0.05)
    assert n.shape == (4, 3) and h.shape == (4,) and m.shape == (4,)


def test_joint_space_tracking_follows_cartesian_mean_through_fk() -> None:
    from planning.mpc import JointDoubleIntegrator, joint_space_tracking
    from robots.kinematics import ArmKinematics

    arm = ArmKinematics.panda()
    N, dt = 20, 0.1
    t = np.arange(N + 1) * dt
    s = t / t[-1]
    mean = np.array([0.45, -0.1, 0.45]) + (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None] * np.array(
        [0.0, 0.2, 0.05]
    )
    cov = np.tile(1e-4 * np.eye(3), (N + 1, 1, 1))
    jt = arm.cartesian_to_joint(t, mean)
    q_ref = jt.q + 0.01  # a deliberately offset linearisation point
    pb = joint_space_tracking(arm, q_ref, mean, cov, dt, x0=np.concatenate([jt.q[0], np.zeros(arm.nq)]))
    res = TrackingMPC(JointDoubleIntegrator(arm.nq), N, dt, solver="osqp").solve(pb)
    assert res.success, res.status
    q = res.x[:, : arm.nq]
    err = np.linalg.norm(arm.tool_positions(q) - mean, axis=1)
    assert err.max() < 0.01  # linearised at an offset point, still within 1 cm through the real FK
    assert arm.within_limits(q)
    assert np.all(np.abs(res.x[:, arm.nq :]) <= arm.velocity_limit + 1e-6)


def test_the_cached_qp_layout_gives_the_arrays_of_the_scipy_conversions() -> None:
    """_QPLayout places the values into a structure built once; OSQP must get exactly what
    triu(csc(H)) and vstack([csc(A), I]) give (values, row indices, column pointers, explicit zeros too)."""
    from scipy import sparse

    from planning.mpc import TripleIntegrator, get_formulation

    rng = np.random.default_rng(3)
    for model, nh in ((DoubleIntegrator(2), 0), (TripleIntegrator(3), 2)):
        solver = get_formulation(model, 12, 0.1, n_halfspaces=nh, solver="osqp")._solver
        p = rng.normal(size=solver._fn.size_in(0))
        H, _, A, _, _ = solver._fn(p)
        H_old = sparse.csc_matrix(H.sparse())
        expected = (H_old, sparse.triu(H_old, format="csc"),
                    sparse.vstack([sparse.csc_matrix(A.sparse()), sparse.identity(solver.n_w, format="csc")],
                                  format="csc"))  # fmt: skip
        got = solver._layout.matrices(np.asarray(H.nonzeros(), float), np.asarray(A.nonzeros(), float))
        for old, new in zip(expected, got):
            assert old.shape == new.shape
            np.testing.assert_array_equal(old.indptr, new.indptr)
            np.testing.assert_array_equal(old.indices, new.indices)
            np.testing.assert_array_equal(old.data, new.data)
