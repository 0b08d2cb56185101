"""Manip-Sim (Sec 3.2, Domain C): a square-nut-like grasp–align–insert task, end-effector position at 50–100 Hz.

A tele-operator (a :class:`~benchmarks.domains.common.SubjectStyle`) drives a Cartesian end effector — the
Cartesian-impedance loop of a 7-DoF arm, modelled as a stiff second-order system per axis tracking the operator's
reference — through six phases with pronounced dwells:

reach (to the nut), grasp (Gamma dwell while the gripper closes, with micro-corrections), transport (lift and carry
to above the peg), align (bimodal dwell of small fine-alignment corrections: the nut either seats at once or needs
re-alignment), insert (slow descent onto the peg), release (Gamma dwell).

The operator's clock is warped monotonically (exponent in [0.9, 1.1]) per demonstration.  The workspace (x ∈
[0.35, 0.65] m, |y| ≤ 0.25 m, z ∈ [0.02, 0.45] m in the robot base frame) lies inside the Franka Panda's reach;
``check_reachability=True`` verifies every way-point by inverse kinematics on the Panda model of
:mod:`robots.kinematics` (Pinocchio).
"""

from __future__ import annotations

import numpy as np

from benchmarks.domains.common import (
    DomainData,
    Dwell,
    DwellLaw,
    Move,
    SubjectStyle,
    draw_styles,
    observe,
    render_schedule,
    track,
)
from core.errors import ConfigurationError

__all__ = ["manip", "PHASES", "HOME"]

PHASES = ("reach", "grasp", "transport", "align", "insert", "release")
HOME = np.array([0.45, 0.0, 0.40])
GRASP = DwellLaw("gamma", mean=2.0, shape=8.0, minimum=0.6)
ALIGN = DwellLaw("bimodal", mean=1.8, long_mean=5.0, p_long=0.4, shape=8.0, minimum=0.6)
RELEASE = DwellLaw("gamma", mean=1.6, shape=6.0, minimum=0.5)


def _corrections(rng: np.random.Generator, duration: float, n: int, scale: float) -> tuple:
    """``n`` small fine-alignment corrections (offset, position in the dwell, half-length) of size ~``scale`` m."""
    out = []
    for i in range(n):
        offset = rng.normal(0.0, scale, size=3)
        offset[2] *= 0.3
        at = (i + rng.uniform(0.2, 0.5)) / max(n, 1) * 0.8
        out.append((offset, float(at), float(min(0.35, 0.12 * duration))))
    return tuple(out)


def _schedule(rng: np.random.Generator, style: SubjectStyle) -> tuple[np.ndarray, list[Move | Dwell]]:
    tempo = style.tempo * rng.uniform(0.93, 1.07)
    start = HOME + rng.normal(0.0, 0.01, size=3)
    nut = np.array([rng.uniform(0.50, 0.60), rng.uniform(-0.20, -0.12), 0.03])
    peg = np.array([rng.uniform(0.45, 0.55), rng.uniform(0.12, 0.20), 0.12])
    seated = peg + np.array([0.0, 0.0, -rng.uniform(0.075, 0.085)])
    grasp = GRASP.sample(rng) * tempo
    align = ALIGN.sample(rng) * tempo
    release = RELEASE.sample(rng) * tempo
    n_align = 1 + int(align > 3.0) + int(rng.random() < style.hesitation)
    return start, [
        Move(nut, 2.8 * tempo, "reach"),
        Dwell(grasp, _corrections(rng, grasp, int(rng.random() < 0.4), 0.002), "grasp"),
        Move(peg, 3.2 * tempo, "transport"),
        Dwell(align, _corrections(rng, align, n_align, 0.004), "align"),
        Move(seated, 1.8 * tempo, "insert"),
        Dwell(release, (), "release"),
    ]


def _check_reachable(points: np.ndarray) -> None:
    """Raise when a way-point is outside the Panda's reach (``robots.kinematics.ArmKinematics.reachability``)."""
    from robots.kinematics import ArmKinematics

    report = ArmKinematics.panda().reachability(np.asarray(points, dtype=float), tolerance=2e-3)
    if not report.all_reachable:
        bad = np.asarray(points)[report.unreachable_indices]
        raise ConfigurationError(
            f"Manip-Sim way-points {np.round(bad, 3).tolist()} are outside the Panda's reach"
        )


def manip(
    *,
    n_subjects: int = 5,
    demos_per_subject: int = 4,
    rate: float = 100.0,
    noise: float = 0.0003,
    drop_fraction: float = 0.03,
    seed: int = 2,
    check_reachability: bool = False,
) -> DomainData:
    """Simulate Manip-Sim.

    Parameters
    ----------
    n_subjects, demos_per_subject : int
        5 × 4 = 20 demonstrations by default (the paper's M = 20).
    rate : float
        Sampling rate in Hz (the paper: 50–100).
    noise : float
        End-effector position noise (m; 0.3 mm by default).
    drop_fraction : float
        Fraction of samples lost (NaN rows on even demonstrations, missing timestamps on odd ones).
    seed : int
    check_reachability : bool
        Check every way-point (start, nut, peg, seated) by IK on the Panda of :mod:`robots.kinematics`.

    Returns
    -------
    DomainData
        Positions in metres (the paper's tables report millimetres).
    """
    if rate <= 0 or n_subjects < 1 or demos_per_subject < 1:
        raise ConfigurationError("rate, n_subjects and demos_per_subject must be positive")
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    styles = draw_styles(n_subjects, rng, tremor_scale=0.03, bandwidth=(12.0, 20.0))
    demos, bounds, subjects, cleans, infos = [], [], [], [], []
    for s, style in enumerate(styles):
        for j in range(demos_per_subject):
            k = len(demos)
            start, schedule = _schedule(rng, style)
            if check_reachability:
                _check_reachable(np.array([start] + [p.target for p in schedule if isinstance(p, Move)]))
            gamma = float(rng.uniform(0.9, 1.1))
            ref, _, b = render_schedule(start, schedule, dt, warp_exponent=gamma, style=style, rng=rng)
            pos = track(ref, dt, style, rng)
            demo = observe(
                pos,
                dt,
                rng,
                noise=noise,
                drop_fraction=drop_fraction,
                drop_mode="nan" if k % 2 == 0 else "timestamps",
                name=f"manip-s{s}-d{j}",
            )
            demos.append(demo)
            bounds.append(b)
            subjects.append(f"operator-{s}")
            cleans.append(pos)
            infos.append(
                {
                    "warp_exponent": gamma,
                    "style": style,
                    "dwell_s": tuple(float(p.duration) for p in schedule if isinstance(p, Dwell)),
                }
            )
    return DomainData(
        name="Manip-Sim",
        demos=tuple(demos),
        boundaries=tuple(bounds),
        dt=dt,
        n_phases=len(PHASES),
        phase_names=PHASES,
        subjects=tuple(subjects),
        clean=tuple(cleans),
        info=tuple(infos),
        metadata={
            "rate_hz": rate,
            "seed": seed,
            "noise_m": noise,
            "drop_fraction": drop_fraction,
            "observations": "end-effector position (x, y, z) m",
        },
        units="m",
    )
