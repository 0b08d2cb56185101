"""AV-Sim (Sec 3.2, Domain B): a kinematic-bicycle car turning left at a signalised intersection, 10 Hz.

The car (wheelbase L = 2.7 m, first-order actuator lags on acceleration and steering) is driven by a closed-loop
driver: a speed controller tracks the phase's target speed, a pure-pursuit steering law follows the lane centre,
and a state machine switches phases on events — braking starts when the remaining distance to the stop line falls
under the driver's comfortable braking distance, the wait ends when the light turns green (a bimodal dwell: the
light was about to change, or a full red cycle) plus a reaction time, the turn starts when the car reaches the
arc, ends when the heading is within 3° of the exit lane.  The ground truth is the sample at which the driver's
state machine switched.

Phases (N = 6): approach (cruise), slow-down (brake to the stop line), wait (stopped), pull-off (accelerate into
the intersection), turn (the 90° arc), exit (straighten and accelerate).

Drivers: half are *expert controllers* (tuned automatic drivers: smooth, precise, short reactions), half are human
*tele-operators* (reaction delays, coloured steering noise, quantised pedal inputs, hesitant pull-off).  Time
variability comes from each driver's cruise speed, deceleration, reaction time and the dwell law; explicit
power-law warps are applied by the Table 7 perturbations (:func:`benchmarks.domains.common.time_warp`).

Observations: positions (x, y) in metres and the heading θ (rad) as the ``heading`` channel — or, with
``heading_in_positions=True``, the (x, y, θ) triple as positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from benchmarks.domains.common import DomainData, DwellLaw, observe
from core.errors import ConfigurationError

__all__ = ["av", "PHASES", "Driver"]

PHASES = ("approach", "slow-down", "wait", "pull-off", "turn", "exit")
WHEELBASE = 2.7
LIGHT = DwellLaw("bimodal", mean=2.5, long_mean=9.0, p_long=0.5, shape=6.0, minimum=0.8)


@dataclass(frozen=True)
class Driver:
    """One driver (an expert controller or a tele-operator)."""

    kind: str
    cruise: float  # m/s
    decel: float  # comfortable braking deceleration, m/s²
    accel: float  # comfortable acceleration, m/s²
    turn_speed: float  # m/s through the arc
    reaction: float  # s, added to the light's change before pulling off
    lookahead: float  # s of pure-pursuit preview (times speed)
    steer_noise: float  # rad, std of coloured steering noise
    pedal_step: float  # m/s², quantisation of the pedal command (0 = continuous)
    lag: float  # s, actuator time constant


def _draw_driver(kind: str, rng: np.random.Generator) -> Driver:
    if kind == "expert":
        return Driver(
            kind,
            cruise=rng.uniform(9.0, 11.0),
            decel=rng.uniform(2.0, 2.6),
            accel=rng.uniform(1.6, 2.0),
            turn_speed=rng.uniform(4.5, 5.5),
            reaction=rng.uniform(0.2, 0.4),
            lookahead=rng.uniform(0.8, 1.0),
            steer_noise=0.002,
            pedal_step=0.0,
            lag=0.25,
        )
    return Driver(
        kind,
        cruise=rng.uniform(7.5, 12.0),
        decel=rng.uniform(1.4, 3.2),
        accel=rng.uniform(1.0, 2.4),
        turn_speed=rng.uniform(3.5, 6.0),
        reaction=rng.uniform(0.5, 1.2),
        lookahead=rng.uniform(0.6, 1.2),
        steer_noise=rng.uniform(0.01, 0.03),
        pedal_step=rng.uniform(0.2, 0.5),
        lag=rng.uniform(0.3, 0.5),
    )


def _lane(approach: float, radius: float, entry: float, exit_len: float) -> np.ndarray:
    """Lane centre as a dense polyline (K, 2): straight along +x to the stop line (x = 0), on to the arc entry
    (x = entry), a left quarter circle of ``radius``, then straight along +y."""
    s1 = np.linspace(-approach, entry, int((approach + entry) / 0.1) + 1)
    straight = np.stack([s1, np.zeros_like(s1)], axis=1)
    phi = np.linspace(0.0, math.pi / 2, int(radius * math.pi / 2 / 0.1) + 1)[1:]
    arc = np.stack([entry + radius * np.sin(phi), radius * (1 - np.cos(phi))], axis=1)
    s3 = np.linspace(0.1, exit_len, int(exit_len / 0.1))
    out = np.stack([np.full_like(s3, entry + radius), radius + s3], axis=1)
    return np.concatenate([straight, arc, out])


def _drive(
    driver: Driver,
    rng: np.random.Generator,
    dt: float,
    *,
    approach: float,
    radius: float,
    entry: float,
    exit_len: float,
    light: float,
    n_sub: int = 10,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Simulate one drive; returns states (T, 4) [x, y, θ, v] sampled every dt, boundaries (5,), controls, info."""
    lane = _lane(approach, radius, entry, exit_len)
    seg = np.linalg.norm(np.diff(lane, axis=0), axis=1)
    arclen = np.concatenate([[0.0], np.cumsum(seg)])
    h = dt / n_sub
    x, y, th = -approach, rng.normal(0.0, 0.15), rng.normal(0.0, 0.01)
    v = driver.cruise * rng.uniform(0.95, 1.05)
    a_act, d_act = 0.0, 0.0
    phase, t, idx = 0, 0.0, 0
    boundaries: list[int] = []
    wait_until = math.inf
    hesitate = driver.kind == "teleop" and rng.random() < 0.5
    steer_noise = 0.0
    phi_noise = math.exp(-h / 0.4)
    states = []
    step = 0
    exit_y = radius + exit_len - 3.0
    while True:
        if step % n_sub == 0:
            states.append((x, y, th, v))
            k = len(states) - 1
            # ---- the driver's state machine, evaluated at the sample instants
            new = phase
            if phase == 0 and -x <= v * v / (2 * driver.decel) + 0.5:
                new = 1
            elif phase == 1 and v < 0.05:
                new = 2
                wait_until = t + light + driver.reaction
            elif phase == 2 and t >= wait_until:
                new = 3
            elif phase == 3 and x >= entry:
                new = 4
            elif phase == 4 and th >= math.pi / 2 - math.radians(3.0):
                new = 5
            if new != phase:
                boundaries.append(k)
                phase = new
            if phase == 5 and y >= exit_y:
                break
            if k > 5000:
                raise RuntimeError("AV simulation did not finish")  # pragma: no cover - a modelling bug
        # ---- speed controller
        if phase == 0:
            a_cmd = 0.8 * (driver.cruise - v)
        elif phase == 1:
            remaining = max(-x, 0.05)
            a_cmd = -min(v * v / (2 * remaining), 2.0 * driver.decel)
        elif phase == 2:
            a_cmd = -1.0 if v > 0 else 0.0
        elif phase == 3:
            target = driver.turn_speed * (0.6 if hesitate and x < entry * 0.5 else 1.0)
            a_cmd = min(driver.accel, 1.2 * (target - v))
        elif phase == 4:
            a_cmd = 1.0 * (driver.turn_speed - v)
        else:
            a_cmd = min(driver.accel, 0.8 * (driver.cruise - v))
        if driver.pedal_step > 0:
            a_cmd = driver.pedal_step * round(a_cmd / driver.pedal_step)
        # ---- pure pursuit on the lane
        lo = max(idx - 5, 0)
        near = lo + int(np.argmin(np.hypot(lane[lo : lo + 80, 0] - x, lane[lo : lo + 80, 1] - y)))
        idx = max(idx, near)
        look = max(2.5, driver.lookahead * v)
        j = int(np.searchsorted(arclen, arclen[idx] + look))
        j = min(j, lane.shape[0] - 1)
        gx, gy = lane[j]
        alpha = math.atan2(gy - y, gx - x) - th
        d_cmd = math.atan2(2 * WHEELBASE * math.sin(alpha), look)
        steer_noise = phi_noise * steer_noise + rng.normal(
            0.0, driver.steer_noise * math.sqrt(1 - phi_noise**2)
        )
        d_cmd = float(np.clip(d_cmd + steer_noise, -0.6, 0.6))
        # ---- actuators and the kinematic bicycle (explicit Euler on the fine step)
        a_act += h / driver.lag * (a_cmd - a_act)
        d_act += h / driver.lag * (d_cmd - d_act)
        x += h * v * math.cos(th)
        y += h * v * math.sin(th)
        th += h * v / WHEELBASE * math.tan(d_act)
        v = max(0.0, v + h * a_act)
        t += h
        step += 1
    info = {"light_s": light, "hesitant_pull_off": hesitate, "driver": driver}
    return np.array(states), np.array(boundaries, dtype=np.int64), lane, info


def av(
    *,
    n_subjects: int = 8,
    demos_per_subject: int = 4,
    rate: float = 10.0,
    noise: float = 0.05,
    heading_noise: float = 0.005,
    drop_fraction: float = 0.03,
    heading_in_positions: bool = False,
    seed: int = 1,
) -> DomainData:
    """Simulate AV-Sim.

    Parameters
    ----------
    n_subjects, demos_per_subject : int
        8 × 4 = 32 drives by default (the paper's M = 32); subjects alternate expert controller / tele-operator.
    rate : float
        Sampling rate in Hz (10 in the paper).
    noise : float
        Localisation noise on x, y (m).
    heading_noise : float
        Heading noise (rad).
    drop_fraction : float
        Fraction of samples lost (NaN rows on even drives, missing timestamps on odd ones).
    heading_in_positions : bool
        Put θ into the positions as a third column instead of the ``heading`` channel.
    seed : int

    Returns
    -------
    DomainData
    """
    if rate <= 0 or n_subjects < 1 or demos_per_subject < 1:
        raise ConfigurationError("rate, n_subjects and demos_per_subject must be positive")
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    drivers = [_draw_driver("expert" if s % 2 == 0 else "teleop", rng) for s in range(n_subjects)]
    demos, bounds, subjects, cleans, infos = [], [], [], [], []
    for s, driver in enumerate(drivers):
        for j in range(demos_per_subject):
            k = len(demos)
            states, b, _, info = _drive(
                driver,
                rng,
                dt,
                approach=rng.uniform(70.0, 100.0),
                radius=rng.uniform(7.0, 9.0),
                entry=rng.uniform(5.0, 7.0),
                exit_len=rng.uniform(30.0, 40.0),
                light=LIGHT.sample(rng),
            )
            if b.size != len(PHASES) - 1:
                raise RuntimeError(f"AV drive reached {b.size + 1} phases")  # pragma: no cover
            xy, heading = states[:, :2], states[:, 2]
            if heading_in_positions:
                pos = states[:, :3]
                demo = observe(
                    pos,
                    dt,
                    rng,
                    noise=(noise, noise, heading_noise),
                    drop_fraction=drop_fraction,
                    drop_mode="nan" if k % 2 == 0 else "timestamps",
                    name=f"av-{driver.kind}-s{s}-d{j}",
                )
            else:
                pos = xy
                demo = observe(
                    pos,
                    dt,
                    rng,
                    noise=noise,
                    drop_fraction=drop_fraction,
                    drop_mode="nan" if k % 2 == 0 else "timestamps",
                    channels={"heading": heading},
                    channel_noise={"heading": heading_noise},
                    name=f"av-{driver.kind}-s{s}-d{j}",
                )
            demos.append(demo)
            bounds.append(b)
            subjects.append(f"{driver.kind}-{s}")
            cleans.append(pos)
            infos.append({**info, "kind": driver.kind, "speed": states[:, 3].copy()})
    return DomainData(
        name="AV-Sim",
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
            "observations": "(x, y, θ)" if heading_in_positions else "(x, y) m + heading channel (rad)",
        },
        units="m",
    )
