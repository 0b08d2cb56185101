"""Ruckig limits: finite differences, timing, stretching, position checks, no waypoint capacity."""

from __future__ import annotations

import ast
import pathlib

import numpy as np
import pytest
import ruckig

from core.errors import ConfigurationError
from planning.limits import Limits, enforce_limits, limit_violations, position_limit_violations

SEED = 7
PLANNING = pathlib.Path(__file__).resolve().parents[1] / "planning"


def _wavy(T: float = 4.0, dt: float = 0.02, amp: float = 0.5):
    t = np.arange(0, T + 1e-9, dt)
    s = t / T
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum jerk: rest to rest, zero acceleration at both ends
    p = np.column_stack([2 * mj, amp * np.sin(np.pi * mj) ** 2, 0.3 * mj])
    v = np.gradient(p, t, axis=0)
    a = np.gradient(v, t, axis=0)
    return t, p, v, a


def _fd_check(tr, lim: Limits, tol: float = 1e-6) -> None:
    dt = np.diff(tr.t)
    h = dt[0]
    vmax, amax, jmax = lim.arrays(tr.position.shape[1])
    v_fd = np.diff(tr.position, axis=0) / dt[:, None]
    a_fd = np.diff(tr.position, n=2, axis=0)[:-1] / h**2 if tr.t.size > 3 else None
    j_fd = np.diff(tr.position, n=3, axis=0)[:-1] / h**3
    assert np.all(np.abs(v_fd) <= vmax * (1 + tol) + 1e-9)
    assert np.all(np.abs(a_fd) <= amax * (1 + tol) + 1e-6)
    assert np.all(np.abs(j_fd) <= jmax * (1 + tol) + 1e-3)
    # reported derivatives agree with the finite differences
    np.testing.assert_allclose(v_fd, 0.5 * (tr.velocity[1:] + tr.velocity[:-1]), atol=amax.max() * h)


def test_limits_hold_by_finite_differences_and_timing_is_kept() -> None:
    t, p, v, a = _wavy()
    lim = Limits(velocity=2.0, acceleration=3.0, jerk=20.0)
    tr = enforce_limits(t, p, v, a, lim, stride=5)
    assert tr.success and tr.status == "ok"
    assert tr.duration == pytest.approx(t[-1], abs=1e-9)
    _fd_check(tr, lim)
    np.testing.assert_allclose(tr.position[-1], p[-1], atol=1e-9)
    np.testing.assert_allclose(tr.velocity[-1], 0.0, atol=1e-9)
    # waypoints are passed exactly
    for i in tr.waypoint_indices:
        k = int(np.argmin(np.abs(tr.t - t[i])))
        np.testing.assert_allclose(tr.position[k], p[i], atol=1e-9)
    assert not limit_violations(tr.velocity, tr.acceleration, lim)


def test_tight_limits_stretch_the_trajectory_but_hold() -> None:
    t, p, v, a = _wavy(T=2.0)
    lim = Limits(velocity=[0.5, 0.5, 0.5], acceleration=1.0, jerk=4.0)
    tr = enforce_limits(t, p, v, a, lim, stride=10)
    assert tr.success and tr.status == "stretched"
    assert tr.duration > 2.0 * 1.5
    assert any("lengthened" in r for r in tr.reasons)
    _fd_check(tr, lim)


def test_position_limits_are_checked_separately() -> None:
    t, p, v, a = _wavy()
    lim = Limits(velocity=2.0, acceleration=3.0, jerk=20.0)
    tr = enforce_limits(t, p, v, a, lim)
    reasons = position_limit_violations(tr.position, np.array([-1.0, -1.0, -1.0]), np.array([1.5, 1.0, 1.0]))
    assert len(reasons) == 1 and "axis 0" in reasons[0] and "above" in reasons[0]
    assert not position_limit_violations(tr.position, np.full(3, -5.0), np.full(3, 5.0))


def test_limit_validation() -> None:
    with pytest.raises(ConfigurationError, match="positive"):
        Limits(velocity=-1.0).arrays(3)
    with pytest.raises(ConfigurationError, match="3 entries"):
        Limits(acceleration=[1.0, 2.0]).arrays(3)
    vmax, amax, jmax = Limits(velocity=1.0).arrays(2)
    assert np.all(np.isinf(amax)) and np.all(np.isinf(jmax)) and np.all(vmax == 1.0)


def _ruckig_calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            if name == "Ruckig":
                yield node


def test_planning_never_constructs_ruckig_with_a_waypoint_capacity() -> None:
    """A third argument (or max_number_of_waypoints) would route to Ruckig's cloud API."""
    n_calls = 0
    for path in PLANNING.glob("*.py"):
        source = path.read_text()
        assert "max_number_of_waypoints" not in source, path
        for call in _ruckig_calls(ast.parse(source)):
            n_calls += 1
            assert len(call.args) + len(call.keywords) <= 2, (
                f"{path.name}:{call.lineno} passes a waypoint capacity"
            )
            assert not call.keywords, f"{path.name}:{call.lineno}"
    assert n_calls >= 1  # the guard looks at the real construction site


def test_enforce_limits_constructs_ruckig_with_dofs_only(monkeypatch) -> None:
    seen = []
    real = ruckig.Ruckig

    def spy(*args, **kwargs):
        seen.append((args, kwargs))
        if len(args) > 2 or kwargs:
            raise AssertionError("Ruckig constructed with a waypoint capacity")
        return real(*args)

    monkeypatch.setattr(ruckig, "Ruckig", spy)
    t, p, v, a = _wavy()
    tr = enforce_limits(t, p, v, a, Limits(velocity=2.0, acceleration=3.0, jerk=20.0))
    assert tr.success
    assert seen == [((3,), {})]
