"""Simulation speed profile: closed-loop executions per domain, timed, with real-time factors.

- UAV: a 10 s flight with the receding-horizon MPC in the loop (double integrator, 20 Hz, N = 20);
- car: a 10 s drive with the kinematic-bicycle MPC in the loop (IPOPT, 20 Hz);
- Panda: a 10 s joint-space execution with the computed-torque controller (200 Hz control, 1 kHz physics).

Targets: UAV faster than real time, Panda ≥ 10× real time.  Real-time factors are given against wall-clock
time and against the process's CPU time (on a shared, oversubscribed machine the wall-clock figure also
counts other processes).  ``quick=True`` shortens every run to 3 s (a smoke test; the paths shrink so that
accelerations stay the same).  Run ``python -m benchmarks.profile_simulation [--quick] [--json PATH] [--figures DIR]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from planning.closed_loop import build_controller, check
from robots.kinematics import ArmKinematics
from robots.models import make_robot
from robots.simulation import Reference, SimulationOptions, plot_report

__all__ = ["profile_simulation", "figures", "print_table", "main", "uav_reference", "car_reference", "panda_reference"]


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def uav_reference(duration: float) -> Reference:
    """A figure-eight-like flight of ``duration`` seconds at 20 Hz (starts and ends at rest).

    The size scales with the squared duration (2 m × 1 m for 10 s), so every duration needs the same
    accelerations.
    """
    t = np.linspace(0.0, duration, int(round(duration * 20)) + 1)
    s = _min_jerk(t / duration)
    phase = 2 * np.pi * s
    k = (duration / 10.0) ** 2
    P = np.stack([2.0 * k * np.sin(phase), 1.0 * k * np.sin(2 * phase), 1.0 + 0.5 * k * s], axis=1)
    std = 0.05 + 0.05 * np.sin(np.pi * t / duration)[:, None] * np.ones(3)
    return Reference(t=t, position=P, velocity=np.gradient(P, t, axis=0), std=std)


def car_reference(duration: float) -> Reference:
    """An S-bend drive of ``duration`` seconds at 20 Hz: 40 m long with ±3 m swerves for 10 s.

    Length scales with ``(duration/10)²`` (same accelerations), swerves with its square (same curvature, which
    must stay above the car's 4.9 m turning radius).
    """
    t = np.linspace(0.0, duration, int(round(duration * 20)) + 1)
    s = _min_jerk(t / duration)
    k = (duration / 10.0) ** 2
    P = np.stack([40.0 * k * s, 3.0 * k**2 * np.sin(2 * np.pi * s)], axis=1)
    return Reference(t=t, position=P, velocity=np.gradient(P, t, axis=0), std=np.full_like(P, 0.3))


def panda_reference(duration: float) -> Reference:
    """A tool-frame circle in front of the Panda (10 cm radius for 10 s, scaling with ``(duration/10)²``),
    converted to joints by the warm-started IK at 80 % of the joint acceleration limits (headroom for the
    feedback)."""
    arm = ArmKinematics.panda()
    t = np.linspace(0.0, duration, int(round(duration * 50)) + 1)
    s = _min_jerk(t / duration)
    phase = 2 * np.pi * s
    k = (duration / 10.0) ** 2
    offset = np.stack([0.1 * np.sin(phase), 0.1 * (1 - np.cos(phase)), 0.05 * np.sin(2 * phase)], axis=1)
    P = arm.tool_position(arm.home) + k * offset
    jt = arm.cartesian_to_joint(t, P, acceleration_scale=0.8)
    return Reference(
        t=t,
        position=P,
        velocity=np.gradient(P, t, axis=0),
        std=np.full_like(P, 0.003),
        joints=jt.q,
        joint_velocities=jt.velocity,
    )


def _summary(report, build_time: float) -> dict:
    return {
        "simulated_time": report.simulated_time,
        "wall_time": report.wall_time,
        "real_time_factor": report.real_time_factor,
        "reference_build_time": build_time,
        "control_rate": report.control_rate,
        "success": report.success,
        "tracking_rmse": report.tracking_rmse,
        "max_deviation": report.max_deviation,
        "inside_envelope": report.inside_envelope,
        "reasons": report.reasons,
    }


def profile_simulation(quick: bool = False, figures: str | Path | None = None) -> dict:
    """Time one closed-loop run per domain.

    Parameters
    ----------
    quick : bool
        3 s runs instead of 10 s.
    figures : str or Path, optional
        Directory for the trajectory-vs-envelope PNGs (created if needed).

    Returns
    -------
    dict
        Per domain (``"uav"``, ``"car"``, ``"panda"``): simulated, wall and CPU time, real-time factors,
        success and tracking figures, MPC solve statistics; plus ``"targets"`` (pass/fail of the speed
        targets, wall-clock and CPU).
    """
    duration = 3.0 if quick else 10.0
    builders = {"uav": uav_reference, "car": car_reference, "panda": panda_reference}
    out: dict = {"duration": duration}
    reports = {}
    for name, build in builders.items():
        t0 = time.perf_counter()
        ref = build(duration)
        build_time = time.perf_counter() - t0
        controller = build_controller(ref, make_robot(name))
        cpu0 = time.process_time()
        report = check(ref, name, options=SimulationOptions(settle_time=0.5), controller=controller)
        cpu = time.process_time() - cpu0
        reports[name] = report
        out[name] = _summary(report, build_time)
        out[name].update(cpu_time=cpu, cpu_real_time_factor=report.simulated_time / cpu if cpu > 0 else None)
        mpc = getattr(controller, "mpc", None)
        if mpc is not None and mpc.stats.solve_times:
            times = np.asarray(mpc.stats.solve_times)
            out[name].update(
                mpc_solves=int(times.size),
                mpc_failures=int(mpc.stats.failures),
                mpc_mean_solve_time=float(times.mean()),
                mpc_max_solve_time=float(times.max()),
            )
    out["targets"] = {
        "uav_faster_than_real_time": out["uav"]["real_time_factor"] > 1.0,
        "panda_at_least_10x_real_time": out["panda"]["real_time_factor"] >= 10.0,
        "uav_faster_than_real_time_cpu": (out["uav"]["cpu_real_time_factor"] or 0.0) > 1.0,
        "panda_at_least_10x_real_time_cpu": (out["panda"]["cpu_real_time_factor"] or 0.0) >= 10.0,
    }
    if figures is not None:
        directory = Path(figures)
        directory.mkdir(parents=True, exist_ok=True)
        out["figures"] = [str(plot_report(r, directory / f"closed_loop_{n}.png")) for n, r in reports.items()]
        # The UAV again with a 0.3 s, 6 N sideways push half way: how far it goes and how fast it comes back.
        push = SimulationOptions(
            settle_time=0.5, push_time=0.5 * duration, push_force=(0.0, 6.0, 0.0), push_duration=0.3
        )
        pushed = check(uav_reference(duration), "uav", options=push)
        out["uav_push"] = {
            "push_deviation": pushed.push_deviation,
            "recovery_time": pushed.recovery_time,
            "goal_reached": pushed.goal_reached,
            "collisions": pushed.collisions,
        }
        title = (
            f"uav, 6 N push at t={push.push_time:g} s: deviation {pushed.push_deviation * 100:.1f} cm, "
            f"recovered after {pushed.recovery_time or float('nan'):.2f} s"
        )
        out["figures"].append(str(plot_report(pushed, directory / "closed_loop_uav_push.png", title=title)))
    return out


def figures(quick: bool = False) -> dict:
    """The part's figures for ``cadence bench profile --out`` (:func:`profile_simulation`, no PNGs)."""
    logging.basicConfig(level=logging.ERROR)
    return profile_simulation(quick=quick)


def print_table(result: dict) -> int:
    """Print the part's table from :func:`figures`' dict; 0 when the speed targets are met, else 1."""
    for name in ("uav", "car", "panda"):
        r = result[name]
        print(
            f"{name:6s} {r['simulated_time']:5.1f} s simulated in {r['wall_time']:6.2f} s  "
            f"→ {r['real_time_factor']:6.1f}× real time ({r['cpu_real_time_factor']:6.1f}× per CPU second)  "
            f"(control {r['control_rate']:.0f} Hz, "
            f"rmse {r['tracking_rmse'] * 1000:.1f} mm, inside 2σ {r['inside_envelope']:.0%}, "
            f"success {r['success']})"
        )
        if "mpc_mean_solve_time" in r:
            print(
                f"       MPC: {r['mpc_solves']} solves, mean {r['mpc_mean_solve_time'] * 1000:.1f} ms, "
                f"max {r['mpc_max_solve_time'] * 1000:.1f} ms, {r['mpc_failures']} failures"
            )
    for target, ok in result["targets"].items():
        print(f"{target}: {'yes' if ok else 'NO'}")
    return 0 if all(result["targets"].values()) else 1


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: print the profile (and optionally save JSON / figures); 0 when targets are met."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 s runs instead of 10 s")
    parser.add_argument("--json", type=Path, help="write the result as JSON")
    parser.add_argument("--figures", type=Path, help="directory for trajectory/envelope PNGs")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    result = profile_simulation(quick=args.quick, figures=args.figures)
    code = print_table(result)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return code


if __name__ == "__main__":
    raise SystemExit(main())
