"""Closed-loop check of a planned trajectory: build the controller, run ``robots.simulation``, report.

This module is the glue between the planner and the simulator (``robots`` never imports ``planning``):

- **UAV** — :class:`planning.mpc.RecedingHorizonController` on the 3-D double integrator (state ``[p, v]``,
  command acceleration ``u``), tracking the trajectory's mean with its covariance; the acceleration is turned
  into a thrust force with gravity compensation using the *nominal* mass, ``f = m̂ (u + g e_z)``, so a mass
  mismatch in the plant really acts as a disturbance;
- **car** — the same controller on the kinematic bicycle (state ``[x, y, θ, v]``, command ``[a, δ]``), with
  the drive force ``m̂ a`` and the steering angle passed to the car's actuators;
- **Panda** — :class:`robots.panda.JointTrackingController` (computed torque on the nominal Pinocchio model)
  on the trajectory's joints (solved with :meth:`robots.kinematics.ArmKinematics.cartesian_to_joint` when the
  trajectory carries none).

A trajectory the planner marked infeasible is never reported as a success, whatever the simulation says.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from core.errors import ConfigurationError
from planning.limits import Limits
from planning.mpc import DoubleIntegrator, KinematicBicycle, RecedingHorizonController
from planning.reference import Box, Sphere
from robots.kinematics import ArmKinematics
from robots.models import RobotModel, make_robot
from robots.panda import JointTrackingController
from robots.simulation import Reference, SimulationOptions, SimulationReport, simulate
from robots.uav import GRAVITY

__all__ = ["check", "build_controller", "ThrustAdapter", "CarAdapter", "UAV_MPC_LIMITS"]

#: Acceleration limits the UAV MPC plans with: |a_i| ≤ 8 m/s² keeps the thrust inside the plant's
#: ``0 ≤ f_z``, ``‖f‖ ≤ 2.5 m g`` envelope (worst case ‖(8, 8, 8 + g)‖ = 21.1 N < 24.5 N at 1 kg).
UAV_MPC_LIMITS = Limits(velocity=4.5, acceleration=8.0)


class ThrustAdapter:
    """UAV controller: MPC acceleration → thrust force with gravity compensation at the nominal mass.

    Parameters
    ----------
    mpc : RecedingHorizonController
        Double-integrator MPC (state ``[p, v]`` (6,), command acceleration (3,)).
    nominal_mass : float
        Mass (kg) assumed by the controller.
    """

    def __init__(self, mpc: RecedingHorizonController, nominal_mass: float) -> None:
        self.mpc = mpc
        self.nominal_mass = float(nominal_mass)

    def reset(self) -> None:
        """Reset the MPC (warm start, statistics)."""
        self.mpc.reset()

    def control(self, t: float, state: np.ndarray) -> np.ndarray:
        """Thrust force (3,) in N."""
        acceleration = self.mpc.control(t, state)
        return self.nominal_mass * (acceleration + np.array([0.0, 0.0, GRAVITY]))


class CarAdapter:
    """Car controller: MPC ``[a, δ]`` → ``[drive force m̂ a, steering angle δ]``.

    Parameters
    ----------
    mpc : RecedingHorizonController
        Kinematic-bicycle MPC (state ``[x, y, θ, v]``).
    nominal_mass : float
        Mass (kg) assumed by the controller.
    """

    def __init__(self, mpc: RecedingHorizonController, nominal_mass: float) -> None:
        self.mpc = mpc
        self.nominal_mass = float(nominal_mass)

    def reset(self) -> None:
        """Reset the MPC."""
        self.mpc.reset()

    def control(self, t: float, state: np.ndarray) -> np.ndarray:
        """``[drive force (N), steering angle (rad)]``."""
        a, delta = self.mpc.control(t, state)
        return np.array([self.nominal_mass * a, delta])


def _covariance(trajectory, ref: Reference, d: int) -> np.ndarray:
    cov = getattr(trajectory, "covariance", None)
    if cov is None and isinstance(trajectory, dict):
        cov = trajectory.get("covariance")
    if cov is not None:
        cov = np.asarray(cov, dtype=float)
        if cov.ndim == 3 and cov.shape[0] == ref.t.size and cov.shape[1] >= d:
            return cov[:, :d, :d].copy()
    return np.einsum("ti,ij->tij", ref.std[:, :d] ** 2, np.eye(d))


def _as_obstacle(obstacle):
    """A planning Sphere/Box (what the MPC linearises) from an object or mapping with the same fields."""
    if isinstance(obstacle, Sphere | Box):
        return obstacle
    get = obstacle.get if isinstance(obstacle, dict) else (lambda k: getattr(obstacle, k, None))
    if get("radius") is not None:
        return Sphere(center=get("center"), radius=get("radius"))
    if get("half_extents") is not None:
        return Box(center=get("center"), half_extents=get("half_extents"))
    raise ConfigurationError(f"obstacle {obstacle!r} is neither a sphere nor a box")


def build_controller(
    trajectory,
    model: RobotModel,
    *,
    limits: Limits | None = None,
    horizon: int = 20,
    dt: float = 0.05,
    risk: float | None = None,
    solver: str = "qrqp",
):
    """The default controller for ``model`` executing ``trajectory``.

    Parameters
    ----------
    trajectory : ExecutableTrajectory or Reference-like
        Needs ``t``, ``position``, ``velocity``, ``std``; uses ``covariance``, ``joints``, ``obstacles`` and
        ``risk`` when present.
    model : RobotModel
        The plant (its nominal mass and limits parameterise the adapters).
    limits : Limits, optional
        Limits for the MPC (UAV default :data:`UAV_MPC_LIMITS`; car: the car's speed/acceleration limits).
    horizon, dt : int, float
        MPC horizon (steps) and step (s).
    risk : float, optional
        Chance-constraint level for obstacle tightening (default: the trajectory's, else 0.05).
    solver : str
        QP solver of the double-integrator MPC (the bicycle always uses ``"auto"``, i.e. IPOPT).

    Returns
    -------
    Controller
    """
    ref = Reference.from_any(trajectory)
    obstacles = tuple(_as_obstacle(o) for o in ref.obstacles)
    if risk is None:
        # ExecutableTrajectory.risk is a RiskSummary whose ``risk`` is the requested ε.
        value = getattr(getattr(trajectory, "risk", None), "risk", None)
        risk = float(value) if isinstance(value, int | float) and 0.0 < value < 1.0 else 0.05
    if model.name == "uav":
        cov = _covariance(trajectory, ref, 3)
        mpc = RecedingHorizonController(
            ref.t,
            ref.position[:, :3],
            cov,
            velocity=ref.velocity[:, :3],
            model=DoubleIntegrator(3),
            horizon=horizon,
            dt=dt,
            limits=limits or UAV_MPC_LIMITS,
            obstacles=obstacles,
            risk=risk,
            solver=solver,
            on_failure="hold",
        )
        return ThrustAdapter(mpc, model.nominal_mass)
    if model.name == "car":
        cov = _covariance(trajectory, ref, 2)
        car_limits = limits or Limits(
            velocity=float(model.velocity_limit[0]), acceleration=0.9 * float(model.acceleration_limit[0])
        )
        mpc = RecedingHorizonController(
            ref.t,
            ref.position[:, :2],
            cov,
            velocity=ref.velocity[:, :2],
            model=KinematicBicycle(wheelbase=model.wheelbase),
            horizon=horizon,
            dt=dt,
            limits=car_limits,
            max_steering=model.max_steer,
            obstacles=obstacles,
            risk=risk,
            on_failure="hold",
        )
        return CarAdapter(mpc, model.nominal_mass)
    if model.name == "panda":
        joints, qd = ref.joints, ref.joint_velocities
        if joints is None:
            jt = ArmKinematics.panda().cartesian_to_joint(ref.t, ref.position[:, :3])
            joints, qd = jt.q, jt.velocity
        return JointTrackingController(ref.t, joints, qd)
    raise ConfigurationError(f"no default controller for robot {model.name!r}")


def check(
    trajectory,
    robot: str | None = None,
    *,
    options: SimulationOptions | None = None,
    controller=None,
    limits: Limits | None = None,
    horizon: int = 20,
    dt: float = 0.05,
    solver: str = "qrqp",
) -> SimulationReport:
    """Execute a planned trajectory in closed loop and report how it went.

    Parameters
    ----------
    trajectory : ExecutableTrajectory (or any object/mapping with ``t``, ``position``, ``velocity``, ``std``)
        What to execute; its ``obstacles`` are placed in the scene and handed to the MPC.
    robot : {"uav", "car", "panda"}, optional
        Default: ``trajectory.robot``.
    options : SimulationOptions, optional
        Noise, push, mass mismatch, control rate, tolerances.
    controller : Controller, optional
        Replaces the default controller of :func:`build_controller`.
    limits : Limits, optional
        MPC limits (see :func:`build_controller`).
    horizon, dt : int, float
        MPC horizon and step; unless ``options.control_rate`` is set, the MPC runs at ``1/dt``.
    solver : str
        MPC solver for the double integrator (``"qrqp"``: OSQP is ~30 % faster on feasible problems but
        hit its iteration limit at ~0.7 s per solve when the goal lies inside an obstacle; the bicycle uses
        IPOPT).

    Returns
    -------
    SimulationReport
        ``success`` is False whenever the planner marked the trajectory infeasible.
    """
    options = SimulationOptions() if options is None else options
    robot = robot or getattr(trajectory, "robot", None)
    if robot is None:
        raise ConfigurationError("check() needs a robot ('uav', 'car' or 'panda')")
    feasible = getattr(trajectory, "feasible", True)
    planner_reasons = list(getattr(trajectory, "reasons", None) or [])
    why = "; ".join(planner_reasons) if planner_reasons else "no reason given"
    t = trajectory.get("t") if isinstance(trajectory, dict) else getattr(trajectory, "t", None)
    if feasible is False and (t is None or np.asarray(t).size < 2):
        # A rejected plan carries no samples: nothing to execute, and certainly no success.
        return SimulationReport.not_executed(str(robot), [f"planner rejected the request ({why})"])
    ref = Reference.from_any(trajectory)
    model = make_robot(
        robot, obstacles=ref.obstacles, mass_scale=options.mass_scale, actuator_limits=options.actuator_limits
    )
    if controller is None:
        controller = build_controller(trajectory, model, limits=limits, horizon=horizon, dt=dt, solver=solver)
    if options.control_rate is None and isinstance(controller, ThrustAdapter | CarAdapter):
        # The MPC is re-solved once per prediction step (zero-order hold in between).
        options = dataclasses.replace(options, control_rate=1.0 / controller.mpc.dt)
    report = simulate(model, ref, controller, options)
    mpc = getattr(controller, "mpc", controller)
    if isinstance(mpc, RecedingHorizonController):
        report = dataclasses.replace(report, controller_fallbacks=int(mpc.stats.failures))
    if feasible is False:
        report = dataclasses.replace(
            report,
            success=False,
            reasons=[f"planner marked the trajectory infeasible ({why})"] + report.reasons,
        )
    return report
