"""Cadence planning: from a learned Skill to an executable trajectory (risk, MPC, OMPL, Ruckig).

Modules
-------
risk         envelopes, Mahalanobis deviations, chance-constraint tightening ``z_{1−ε}·√(aᵀΣa)``
reference    request validation, obstacles (``Sphere``, ``Box``), the Skill's conditioned reference
mpc          covariance-weighted tracking MPC (CasADi): full-horizon optimisation and receding-horizon control
ompl_planner detours around obstacles with OMPL (Mahalanobis objective), in worker processes
limits       velocity/acceleration/jerk limits with Community Ruckig (chained state-to-state segments)
executable   ``plan(skill, request) -> ExecutableTrajectory``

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
