"""Cadence planning: from a learned Skill to an executable trajectory (risk, MPC, OMPL, Ruckig).

Modules
-------
risk         envelopes, Mahalanobis deviations, chance-constraint tightening ``z_{1−ε}·√(aᵀΣa)``
coverage     leave-one-out coverage of the 2σ regions, per axis and joint, under small-sample calibrations
reference    request validation (``PlanRequest`` with its ``seed``), obstacles (``Sphere``, ``Box``), the reference
mpc          covariance-weighted tracking MPC (CasADi): full-horizon optimisation and receding-horizon control
ompl_budget  reproducible OMPL solves: re-seeded per solve, iteration budgets, a reported wall-clock cap
ompl_planner detours around obstacles with OMPL (Mahalanobis objective), in worker processes
limits       velocity/acceleration/jerk limits with Community Ruckig (chained state-to-state segments)
scoring      the one scoring function (plan()'s checks, the service's /risk)
arm          the Panda's whole-arm planner as stages: collision checks, null-space posture, joint-space
             detours, knot repair
stages       the pipeline of plan(): ``PlanState`` through reject → grid → detours → optimise → limits → score → arm
executable   ``plan(skill, request) -> ExecutableTrajectory``, ``PlanOptions``

Public names are imported lazily so that ``import planning`` stays cheap (CasADi/OMPL load on first use).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "plan": "planning.executable",
    "plan_reference": "planning.executable",
    "plot_plan": "planning.executable",
    "PlanOptions": "planning.executable",
    "ExecutableTrajectory": "planning.executable",
    "RiskSummary": "planning.executable",
    "PlanRequest": "planning.reference",
    "Sphere": "planning.reference",
    "Box": "planning.reference",
    "Reference": "planning.reference",
    "Limits": "planning.limits",
    "MPCResult": "planning.mpc",
    "RecedingHorizonController": "planning.mpc",
    "solve_trajectory": "planning.mpc",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'planning' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return __all__
