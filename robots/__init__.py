"""Cadence robots: Pinocchio kinematics, MuJoCo models and closed-loop simulation.

Modules (imported lazily, so ``import robots`` does not load Pinocchio or MuJoCo):

- :mod:`robots.kinematics` — :class:`ArmKinematics` (Panda, UR5): FK, Jacobians, DLS IK with joint limits,
  Cartesian → joint trajectories under velocity/acceleration limits, reachability reports;
- :mod:`robots.base` — the plant interface :class:`RobotModel`, obstacles; :mod:`robots.models` —
  :func:`make_robot` (imports point base ← uav/car/panda ← models: no cycle);
- :mod:`robots.uav`, :mod:`robots.car`, :mod:`robots.panda` — the three MuJoCo plants (and the Panda's joint
  controllers);
- :mod:`robots.simulation` — :class:`Controller` protocol, :class:`SimulationOptions`, :func:`simulate`,
  :class:`SimulationReport`, :func:`plot_report`, :func:`render_frame`.

``robots`` imports only ``core``; the MPC controllers are built by ``planning.closed_loop``.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ArmKinematics": "robots.kinematics",
    "RobotModel": "robots.models",
    "make_robot": "robots.models",
    "UAVModel": "robots.uav",
    "CarModel": "robots.car",
    "PandaModel": "robots.panda",
    "JointTrackingController": "robots.panda",
    "Controller": "robots.simulation",
    "Reference": "robots.simulation",
    "SimulationOptions": "robots.simulation",
    "SimulationReport": "robots.simulation",
    "simulate": "robots.simulation",
    "plot_report": "robots.simulation",
    "render_frame": "robots.simulation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'robots' has no attribute {name!r}")
