"""UAV-Sim (Sec 3.2, Domain A): a point-mass multirotor flown by simulated pilots at 100 Hz.

Each pilot (a :class:`~benchmarks.domains.common.SubjectStyle`: tempo, hesitation, overshoot, tremor) plans a
schedule of waypoints and dwells in their own clock, warped monotonically into physical time (exponent drawn in
[0.9, 1.1] per flight), and tracks it with a PD law on a point mass disturbed by wind gusts.  Yaw is flown by a
first-order heading-hold that turns into the direction of horizontal travel; it is recorded as the ``yaw`` channel.

Tasks (six phases each, the paper's N* = 6):

- ``"delivery"`` (take-off–lift–cruise–drop): take-off (climb to ≈1.5 m), hover (Gamma dwell with station-keeping
  drift), lift-cruise (climb to ≈3 m while flying ≈9 m), loiter over the drop zone (bimodal dwell: short or long,
  with an occasional backtrack correction), drop (descend to ≈0.8 m), hold (Gamma dwell).
- ``"gates"`` (gate-pass–loiter–gate-pass): gate-pass 1, loiter (bimodal), gate-pass 2 (with a turn),
  hover (Gamma), backtrack (a short return move), hold (Gamma).

At the default sizes a delivery flight lasts ≈28 s, i.e. T ≈ 2800–2900 samples (the paper's Table 2 size).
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

__all__ = ["uav", "PHASES"]

PHASES = {
    "delivery": ("take-off", "hover", "lift-cruise", "loiter", "drop", "hold"),
    "gates": ("gate-pass-1", "loiter", "gate-pass-2", "hover", "backtrack", "hold"),
}

HOVER = DwellLaw("gamma", mean=4.0, shape=7.0, minimum=1.0)
LOITER = DwellLaw("bimodal", mean=2.5, long_mean=7.0, p_long=0.45, shape=9.0, minimum=1.0)
HOLD = DwellLaw("gamma", mean=3.5, shape=6.0, minimum=1.0)
MAX_CORRECTION_SPEED = 0.8  # m/s, peak speed of a repositioning move inside a dwell


def _drift(rng: np.random.Generator, style: SubjectStyle, duration: float, scale: float, p: float) -> tuple:
    """With probability ``p`` (raised by hesitation) one small station-keeping / backtrack correction in a dwell.

    The correction goes out and back along two minimum-jerk halves of ``length`` seconds each; its offset is capped
    so that the peak speed 1.875·|offset|/length stays below ``MAX_CORRECTION_SPEED``.
    """
    if rng.random() >= p + 0.5 * style.hesitation:
        return ()
    offset = rng.normal(0.0, scale, size=3)
    offset[2] *= 0.3
    length = float(min(0.8, 0.2 * duration))
    cap = MAX_CORRECTION_SPEED * length / 1.875
    norm = float(np.linalg.norm(offset))
    if norm > cap:
        offset *= cap / norm
    return ((offset, float(rng.uniform(0.15, 0.55)), length),)


def _delivery(rng: np.random.Generator, style: SubjectStyle, start: np.ndarray) -> list[Move | Dwell]:
    tempo = style.tempo * rng.uniform(0.93, 1.07)
    h1 = rng.uniform(1.3, 1.7)
    h2 = rng.uniform(2.7, 3.3)
    heading = rng.uniform(-0.35, 0.35)
    dist = rng.uniform(8.0, 10.0)
    p1 = start + np.array([0.0, 0.0, h1])
    p2 = np.array([start[0] + dist * np.cos(heading), start[1] + dist * np.sin(heading), h2])
    p3 = p2 + np.array([0.0, 0.0, rng.uniform(0.7, 1.0) - h2])
    hover = HOVER.sample(rng) * tempo
    loiter = LOITER.sample(rng) * tempo
    hold = HOLD.sample(rng) * tempo
    return [
        Move(p1, 3.0 * tempo, "take-off"),
        Dwell(hover, _drift(rng, style, hover, 0.10, 0.3), "hover"),
        Move(p2, 9.0 * tempo, "lift-cruise"),
        Dwell(loiter, _drift(rng, style, loiter, 0.25, 0.4), "loiter"),
        Move(p3, 3.0 * tempo, "drop"),
        Dwell(hold, (), "hold"),
    ]


def _gates(rng: np.random.Generator, style: SubjectStyle, start: np.ndarray) -> list[Move | Dwell]:
    tempo = style.tempo * rng.uniform(0.93, 1.07)
    base = start + np.array([0.0, 0.0, 2.0])
    g1 = base + np.array([rng.uniform(5.5, 6.5), rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)])
    turn = rng.uniform(1.2, 1.8)
    g2 = g1 + rng.uniform(5.0, 6.0) * np.array([np.cos(turn), np.sin(turn), 0.0])
    back = g2 + rng.uniform(1.5, 2.2) * np.array([-np.cos(turn), -np.sin(turn), 0.0])
    loiter = LOITER.sample(rng) * tempo
    hover = HOVER.sample(rng) * tempo
    hold = HOLD.sample(rng) * tempo
    return [
        Move(g1, 6.0 * tempo, "gate-pass-1"),
        Dwell(loiter, _drift(rng, style, loiter, 0.25, 0.4), "loiter"),
        Move(g2, 6.0 * tempo, "gate-pass-2"),
        Dwell(hover, _drift(rng, style, hover, 0.10, 0.3), "hover"),
        Move(back, 2.5 * tempo, "backtrack"),
        Dwell(hold, (), "hold"),
    ]


def _yaw(reference: np.ndarray, dt: float, yaw0: float) -> np.ndarray:
    """Heading-hold pilot: yaw relaxes (τ = 0.6 s) towards the horizontal direction of travel when moving."""
    vel = np.gradient(reference[:, :2], dt, axis=0)
    speed = np.linalg.norm(vel, axis=1)
    desired = np.arctan2(vel[:, 1], vel[:, 0])
    yaw = np.empty(reference.shape[0])
    yaw[0] = yaw0
    alpha = dt / 0.6
    for i in range(1, yaw.size):
        target = desired[i] if speed[i] > 0.3 else yaw[i - 1]
        err = (target - yaw[i - 1] + np.pi) % (2 * np.pi) - np.pi
        yaw[i] = yaw[i - 1] + alpha * err
    return yaw


def uav(
    *,
    n_subjects: int = 6,
    demos_per_subject: int = 4,
    rate: float = 100.0,
    task: str = "delivery",
    noise: float = 0.003,
    drop_fraction: float = 0.03,
    wind: float = 0.15,
    seed: int = 0,
) -> DomainData:
    """Simulate UAV-Sim.

    Parameters
    ----------
    n_subjects, demos_per_subject : int
        6 × 4 = 24 flights by default (the paper's M = 24).
    rate : float
        Sampling rate in Hz (100 in the paper).
    task : {"delivery", "gates"}
    noise : float
        Position sensor noise (m, white).
    drop_fraction : float
        Fraction of samples lost; even-numbered flights record them as NaN rows, odd-numbered ones as missing
        timestamps.
    wind : float
        Standard deviation of the gust acceleration (m/s², correlation time 1.5 s).
    seed : int

    Returns
    -------
    DomainData
        Positions (x, y, z) in metres, channel ``yaw`` (rad), subjects ``"pilot-<k>"``.
    """
    if task not in PHASES:
        raise ConfigurationError(f"unknown UAV task {task!r}; use one of {sorted(PHASES)}")
    if rate <= 0 or n_subjects < 1 or demos_per_subject < 1:
        raise ConfigurationError("rate, n_subjects and demos_per_subject must be positive")
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    styles = draw_styles(n_subjects, rng, tremor_scale=0.25, bandwidth=(6.0, 12.0))
    make = _delivery if task == "delivery" else _gates
    demos, bounds, subjects, cleans, infos = [], [], [], [], []
    for s, style in enumerate(styles):
        for j in range(demos_per_subject):
            k = len(demos)
            start = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.0])
            schedule = make(rng, style, start)
            gamma = float(rng.uniform(0.9, 1.1))
            ref, _, b = render_schedule(start, schedule, dt, warp_exponent=gamma, style=style, rng=rng)
            pos = track(ref, dt, style, rng, disturbance=wind)
            if task == "delivery":
                pos[:, 2] = np.maximum(pos[:, 2], 0.0)  # the ground
            yaw = _yaw(pos, dt, float(rng.uniform(-0.2, 0.2)))
            demo = observe(
                pos,
                dt,
                rng,
                noise=noise,
                drop_fraction=drop_fraction,
                drop_mode="nan" if k % 2 == 0 else "timestamps",
                channels={"yaw": yaw},
                channel_noise={"yaw": 0.005},
                name=f"uav-{task}-s{s}-d{j}",
            )
            demos.append(demo)
            bounds.append(b)
            subjects.append(f"pilot-{s}")
            cleans.append(pos)
            infos.append(
                {
                    "warp_exponent": gamma,
                    "style": style,
                    "dwell_s": tuple(float(p.duration) for p in schedule if isinstance(p, Dwell)),
                    "task": task,
                }
            )
    return DomainData(
        name="UAV-Sim" if task == "delivery" else "UAV-Sim (gates)",
        demos=tuple(demos),
        boundaries=tuple(bounds),
        dt=dt,
        n_phases=len(PHASES[task]),
        phase_names=PHASES[task],
        subjects=tuple(subjects),
        clean=tuple(cleans),
        info=tuple(infos),
        metadata={
            "rate_hz": rate,
            "task": task,
            "seed": seed,
            "noise_m": noise,
            "drop_fraction": drop_fraction,
            "wind": wind,
            "observations": "position (x, y, z) m + yaw channel",
        },
        units="m",
    )
