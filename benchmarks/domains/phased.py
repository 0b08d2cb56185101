"""Phase-structured task suites with widened motion: the families segmentation is chosen and reported on.

Each suite is one task demonstrated M = 8–16 times in 3-D: stationary phases — *still* (hold a pose) or *work*
(an in-place periodic motion of a few cm, as wiping or stirring, optionally pressing with a force) — alternate with
curved *transport* moves between them.  Some families also split a stationary phase by a channel alone (a press
that only the force shows, a gripper that closes or opens, a turn of the tool in place that only its orientation
shows).  Everything a fitted model could latch onto is randomised per task, per demonstration
or per move:

- velocity profile of every move: minimum jerk, trapezoidal (constant-acceleration ramps over 10–35 % of the
  move), asymmetric bell (Beta-shaped speed, fast rise and long fall or the reverse), abrupt (speed steps up within
  a few tens of ms);
- geometry: stationary sites 0.15–0.6 m apart, transports bent sideways by a quadratic Bézier control point;
  every demonstration translated by up to ±15 cm and each of its sites moved by a further ~3 cm;
- timing: per-phase durations drawn around task-level means (CV 0.15–0.35), a tempo factor per demonstration,
  a monotone power time warp, hesitations (a move that slows down half-way);
- sensor: 10–100 Hz, white noise 0.3–3 mm plus slow drift, 0–10 % dropped samples (NaN rows or missing
  timestamps).

Ground truth (the boundary definition of ``core.segmentation``): a dwell → move boundary is the first sample at
which the move has covered ``settle`` = 2 % of its distance, a move → dwell boundary the first sample at which it
has covered 98 %; a channel-only boundary is the first sample at which the channel has made 2 % of its change.
``onsets`` holds the other instant of every boundary (0 % and 100 %: the mathematical onset and arrival) so that
every report can score both.

Dev seeds (``DEV_SEEDS``) are for choosing; test seeds are drawn at report time (:func:`draw_test_seeds`) and
nothing is chosen on them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from core.demos import Demonstration
from core.errors import ConfigurationError
from core.rotations import rotation_exp

__all__ = ["FAMILIES", "DEV_SEEDS", "PhasedSuite", "phased_suite", "draw_test_seeds", "move_progress"]

PROFILES = ("minjerk", "trapezoid", "asymmetric", "abrupt")

# family → generator settings.  "profiles": which velocity profiles moves draw from; "work": probability that a
# stationary phase is in-place work; "channel": probability of one channel-only boundary; "rate": Hz range;
# "drop": dropped-sample fraction range; "noise": white-noise σ range (m); "split_by": what alone shows the
# channel-only boundary — "force" (a press, default), "gripper" (the gripper closes or opens, and stays so) or
# "orientation" (the tool turns in place by 25–90° about a random axis; the demonstrations then carry
# orientations, which also turn along every move).
FAMILIES: dict[str, dict[str, Any]] = {
    "minjerk-still": dict(profiles=("minjerk",), work=0.0, channel=0.0, rate=(50, 50), drop=(0.0, 0.02)),
    "trapezoid-still": dict(profiles=("trapezoid",), work=0.0, channel=0.0, rate=(100, 100), drop=(0.0, 0.02)),
    "asymmetric-still": dict(profiles=("asymmetric",), work=0.0, channel=0.0, rate=(20, 30), drop=(0.0, 0.03)),
    "abrupt-still": dict(profiles=("abrupt",), work=0.0, channel=0.0, rate=(40, 60), drop=(0.0, 0.03)),
    "work-minjerk": dict(profiles=("minjerk",), work=0.7, channel=0.0, rate=(80, 100), drop=(0.0, 0.03)),
    "work-mixed": dict(profiles=PROFILES, work=0.6, channel=0.0, rate=(25, 40), drop=(0.0, 0.05)),
    "channel-press": dict(profiles=PROFILES, work=0.3, channel=1.0, rate=(60, 100), drop=(0.0, 0.03)),
    "mixed-10hz": dict(profiles=PROFILES, work=0.3, channel=0.0, rate=(10, 12), drop=(0.0, 0.03)),
    "noisy-dropout": dict(
        profiles=("abrupt", "trapezoid"), work=0.5, channel=0.0, rate=(40, 60), drop=(0.06, 0.10), noise=(2e-3, 3e-3)
    ),
    "tempo-warp": dict(profiles=PROFILES, work=0.3, channel=0.0, rate=(30, 50), drop=(0.0, 0.03), warp=(0.7, 1.4)),
    "gripper-toggle": dict(
        profiles=PROFILES, work=0.2, channel=1.0, split_by="gripper", rate=(30, 60), drop=(0.0, 0.03)
    ),
    "orientation-twist": dict(
        profiles=PROFILES, work=0.0, channel=1.0, split_by="orientation", rate=(40, 80), drop=(0.0, 0.03)
    ),
}
DEV_SEEDS = (0, 1, 2)


def draw_test_seeds(n: int = 2, *, entropy: int | None = None) -> tuple[list[int], int]:
    """Fresh test seeds (≥ 10 000, never a dev seed) and the entropy they came from (record it to reproduce)."""
    ss = np.random.SeedSequence(entropy)
    seeds = [int(s) for s in np.random.default_rng(ss).integers(10_000, 2**31 - 1, size=n)]
    return seeds, int(ss.entropy)  # type: ignore[arg-type]


@dataclass(frozen=True, eq=False)
class PhasedSuite:
    """One simulated task: demonstrations, true N, boundaries at the documented instant and at the other one."""

    name: str
    demos: tuple[Demonstration, ...]
    n_phases: int
    boundaries: tuple[np.ndarray, ...]
    onsets: tuple[np.ndarray, ...]
    dt: float
    kinds: tuple[str, ...]
    info: dict[str, Any] = field(default_factory=dict)


def move_progress(s: np.ndarray, profile: str, shape: float) -> np.ndarray:
    """Progress 0 → 1 of a move over its normalised time s ∈ [0, 1] for one velocity profile.

    ``shape`` is the profile's free parameter: the ramp fraction (trapezoid), the Beta exponent ratio
    (asymmetric; < 1 rises fast and falls slowly), the step time constant as a fraction of the move (abrupt).
    """
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    grid = np.linspace(0.0, 1.0, 2001)
    if profile == "minjerk":
        return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
    if profile == "trapezoid":
        r = shape
        speed = np.minimum(1.0, np.minimum(grid / r, (1.0 - grid) / r))
    elif profile == "asymmetric":
        a, b = (2.0, 2.0 / shape) if shape < 1 else (2.0 * shape, 2.0)
        speed = grid**a * (1.0 - grid) ** b
    elif profile == "abrupt":
        tau = shape
        speed = (1.0 - np.exp(-grid / tau)) * (1.0 - np.exp(-(1.0 - grid) / tau))
    else:
        raise ConfigurationError(f"unknown velocity profile {profile!r}; use one of {PROFILES}")
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))])
    return np.interp(s, grid, dist / dist[-1])


def _bezier(a: np.ndarray, c: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Quadratic Bézier a → b with control c, re-parameterised by arc length so u is the covered fraction."""
    g = np.linspace(0.0, 1.0, 401)[:, None]
    pts = (1 - g) ** 2 * a + 2 * (1 - g) * g * c + g**2 * b
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    arc /= arc[-1]
    return np.stack([np.interp(u, arc, pts[:, j]) for j in range(pts.shape[1])], axis=1)


def _compose(base: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Rotation vectors of exp(delta) ∘ exp(base) (the turn applied in the world frame), row-wise."""
    delta = np.atleast_2d(np.asarray(delta, dtype=float))
    base = np.broadcast_to(np.asarray(base, dtype=float), delta.shape).copy()
    return np.asarray((Rotation.from_rotvec(delta) * Rotation.from_rotvec(base)).as_rotvec())


def _first_at_or_after(t_event: float, t_grid: np.ndarray) -> int:
    return int(np.searchsorted(t_grid, t_event - 1e-9))


def phased_suite(family: str, seed: int, *, settle: float = 0.02) -> PhasedSuite:
    """Simulate one suite of ``family`` (a key of ``FAMILIES``) from ``seed``.

    Returns a :class:`PhasedSuite`; boundaries index the uniform grid t = k Δt that ``core.demos.prepare`` puts the
    demonstrations on (every demonstration starts at t = 0 and keeps its first and last sample).
    """
    if family not in FAMILIES:
        raise ConfigurationError(f"unknown family {family!r}; use one of {sorted(FAMILIES)}")
    cfg = FAMILIES[family]
    rng = np.random.default_rng([seed, sum(map(ord, family))])
    rate = float(rng.uniform(*cfg["rate"]))
    dt = 1.0 / rate
    n_stationary = int(rng.integers(2, 5))  # 2..4 stationary phases → 3..7 phases with the moves between
    kinds: list[str] = []
    for k in range(n_stationary):
        kinds.append("work" if rng.random() < cfg["work"] else "still")
        if k < n_stationary - 1:
            kinds.append("move")
    split_at = -1
    if rng.random() < cfg["channel"]:
        split_at = int(rng.choice([i for i, kd in enumerate(kinds) if kd != "move"]))
    # task-level structure shared by the demonstrations
    sites = [rng.uniform(-0.3, 0.3, size=3)]
    for _ in range(n_stationary - 1):
        step = rng.normal(size=3)
        step *= rng.uniform(0.15, 0.6) / np.linalg.norm(step)
        sites.append(sites[-1] + step)
    bends = rng.uniform(-0.4, 0.4, size=n_stationary)
    mean_dur = {
        i: float(rng.uniform(0.8, 2.5) if kd == "move" else rng.uniform(0.7, 3.0)) for i, kd in enumerate(kinds)
    }
    work_amp = {i: float(rng.uniform(0.01, 0.04)) for i in range(len(kinds))}
    work_freq = {i: float(rng.uniform(0.8, 3.0)) for i in range(len(kinds))}
    force_level = {i: float(rng.uniform(4.0, 15.0)) for i in range(len(kinds))}
    cv = float(rng.uniform(0.15, 0.35))
    n_demos = int(rng.integers(8, 17))
    noise_range = cfg.get("noise", (3e-4, 2e-3))
    warp_range = cfg.get("warp", (0.85, 1.18))
    split_by = cfg.get("split_by", "force")
    use_force = (cfg["channel"] > 0 and split_by == "force") or cfg["work"] > 0
    # orientation families: each stationary site has its own tool orientation (rotation vectors, rad)
    site_rot = [rng.normal(size=3) * 0.6 for _ in range(n_stationary)] if split_by == "orientation" else []
    twist_axis, twist_angle, grip_close = np.array([0.0, 0.0, 1.0]), 0.0, True  # (the older families draw none)
    if split_by == "orientation":
        twist_axis = rng.normal(size=3)
        twist_axis /= np.linalg.norm(twist_axis)
        twist_angle = float(rng.uniform(np.radians(25), np.radians(90)))
    if split_by == "gripper":
        grip_close = bool(rng.random() < 0.5)

    demos, bounds, onsets = [], [], []
    for m in range(n_demos):
        tempo = float(rng.uniform(0.75, 1.35))
        # per-phase durations (operator clock)
        durs = []
        for i in range(len(kinds)):
            mu = mean_dur[i] * tempo
            shape = 1.0 / cv**2
            durs.append(max(0.35 if kinds[i] == "move" else 0.4, float(rng.gamma(shape, mu / shape))))
        # a channel-only split of a stationary phase: the press starts at a fraction of it
        press_frac = float(rng.uniform(0.35, 0.65))
        edges = np.concatenate([[0.0], np.cumsum(durs)])
        total = float(edges[-1])
        n = int(np.floor(total / dt)) + 1
        t = np.arange(n) * dt
        gamma = float(rng.uniform(*warp_range))
        u = total * (t / total) ** gamma  # operator clock at physical time t
        def to_phys(uu: float, total: float = total, gamma: float = gamma) -> float:
            return float(total * (np.asarray(uu) / total) ** (1.0 / gamma))

        # each demonstration happens somewhere else (±15 cm) and every site moves a few cm on its own
        offset = rng.uniform(-0.15, 0.15, size=3)
        jitter = [s + offset + rng.normal(scale=0.03, size=3) for s in sites]
        pos = np.zeros((n, 3))
        force = np.zeros((n, 3))
        rotvec = np.zeros((n, 3))  # tool orientation as a rotation vector (orientation families)
        demo_rot = [r.copy() for r in site_rot]  # this demonstration's site orientations (the twist changes them)
        gripper = np.full(n, 0.0 if grip_close else 1.0)
        normal = rng.normal(size=3)
        normal /= np.linalg.norm(normal)
        b_demo: list[float] = []
        o_demo: list[float] = []
        site = 0
        for i, kind in enumerate(kinds):
            lo, hi = edges[i], edges[i + 1]
            sel = (u >= lo) & (u < hi) if i < len(kinds) - 1 else (u >= lo)
            s = (u[sel] - lo) / (hi - lo)
            if kind == "move":
                a, b = jitter[site], jitter[site + 1]
                chord = b - a
                side = np.cross(chord, rng.normal(size=3))
                side *= bends[site] * np.linalg.norm(chord) / max(np.linalg.norm(side), 1e-12)
                ctrl = 0.5 * (a + b) + side + rng.normal(scale=0.01, size=3)
                profile = str(rng.choice(cfg["profiles"]))
                shape = {
                    "minjerk": 0.0,
                    "trapezoid": float(rng.uniform(0.1, 0.35)),
                    "asymmetric": float(rng.choice([rng.uniform(0.35, 0.7), rng.uniform(1.4, 2.5)])),
                    "abrupt": float(rng.uniform(0.01, 0.04)),
                }[profile]
                grid_s = np.linspace(0.0, 1.0, 4001)
                prog_grid = move_progress(grid_s, profile, shape)
                if rng.random() < 0.15:  # hesitation: slow down half-way
                    level, width = float(rng.uniform(0.35, 0.65)), float(rng.uniform(0.1, 0.2))
                    warp_s = np.where(grid_s < level, grid_s, level + (grid_s - level) * (1 - width))
                    warp_s = np.interp(grid_s, np.linspace(0, 1, 4001), np.sort(warp_s))
                    prog_grid = move_progress(warp_s / warp_s[-1], profile, shape)
                progress = np.interp(s, grid_s, prog_grid)
                pos[sel] = _bezier(a, ctrl, b, progress)
                if demo_rot:  # the tool turns to the next site's orientation along the move
                    ra, rb = demo_rot[site], demo_rot[site + 1]
                    rotvec[sel] = ra + (rb - ra) * progress[:, None]
                # the instants at which the move has covered settle / 1 − settle of its distance, and 0 / 1
                s_start = float(np.interp(settle, prog_grid, grid_s))
                s_end = float(np.interp(1.0 - settle, prog_grid, grid_s))
                s_0 = float(grid_s[np.flatnonzero(prog_grid > 1e-9)[0] - 1])
                s_1 = float(grid_s[np.flatnonzero(prog_grid < 1 - 1e-9)[-1] + 1])
                b_demo += [float(to_phys(lo + s_start * (hi - lo))), float(to_phys(lo + s_end * (hi - lo)))]
                o_demo += [float(to_phys(lo + s_0 * (hi - lo))), float(to_phys(lo + s_1 * (hi - lo)))]
                site += 1
            else:
                centre = jitter[site]
                block = np.repeat(centre[None, :], int(sel.sum()), axis=0)
                if kind == "work":
                    amp = work_amp[i] * float(rng.uniform(0.8, 1.2))
                    freq = work_freq[i] * float(rng.uniform(0.85, 1.15))
                    tt = (u[sel] - lo)
                    ramp = np.clip(np.minimum(tt, (hi - lo) - tt) / 0.15, 0.0, 1.0)
                    e1 = np.cross(normal, [1.0, 0.0, 0.0])
                    e1 /= max(np.linalg.norm(e1), 1e-12)
                    e2 = np.cross(normal, e1)
                    phase0 = float(rng.uniform(0, 2 * np.pi))
                    circ = np.cos(2 * np.pi * freq * tt + phase0)[:, None] * e1 + 0.6 * np.sin(
                        2 * np.pi * freq * tt + phase0
                    )[:, None] * e2
                    block = block + (amp * ramp)[:, None] * circ
                    if use_force:
                        force[sel] = (force_level[i] * ramp)[:, None] * normal
                pos[sel] = block
                if demo_rot:
                    rotvec[sel] = demo_rot[site]
                if i == split_at:
                    # a change inside this phase that only one channel shows: a smooth ramp of 0.05–0.2 s (a press,
                    # a gripper) or 0.3–1.0 s (a turn of the tool)
                    t0 = lo + press_frac * (hi - lo)
                    width = float(rng.uniform(0.3, 1.0) if split_by == "orientation" else rng.uniform(0.05, 0.2))
                    rise = np.clip((u[sel] - t0) / width, 0.0, 1.0)
                    rise = rise * rise * (3 - 2 * rise)
                    if split_by == "force":
                        force[sel] = force[sel] + (force_level[i] * rise)[:, None] * (-normal)
                    elif split_by == "gripper":
                        gripper[sel] = rise if grip_close else 1.0 - rise
                        after = u >= hi
                        gripper[after] = 1.0 if grip_close else 0.0
                    else:  # the twist composes with the site's orientation and is kept for the rest of the task
                        rotvec[sel] = _compose(demo_rot[site], twist_axis * twist_angle * rise[:, None])
                        for j in range(site, n_stationary):
                            demo_rot[j] = _compose(demo_rot[j], twist_axis[None, :] * twist_angle)[0]
                    frac = np.linspace(0, 1, 2001)
                    smooth = frac * frac * (3 - 2 * frac)
                    b_demo.append(float(to_phys(t0 + width * float(np.interp(settle, smooth, frac)))))
                    o_demo.append(float(to_phys(t0)))
        order = np.argsort(b_demo)  # channel boundaries sit inside a stationary phase: keep them in time order
        b_idx = np.array([_first_at_or_after(b_demo[j], t) for j in order], dtype=np.int64)
        o_idx = np.array([_first_at_or_after(o_demo[j], t) for j in order], dtype=np.int64)
        # sensor: noise, slow drift, force noise, dropped samples
        sigma = float(rng.uniform(*noise_range))
        drift = np.cumsum(rng.normal(scale=sigma * 0.05, size=(n, 3)), axis=0)
        meas = pos + rng.normal(scale=sigma, size=(n, 3)) + drift
        channels = {}
        if use_force:
            channels["force"] = force + rng.normal(scale=0.3, size=(n, 3))
        if split_by == "gripper":
            channels["gripper"] = (gripper + rng.normal(scale=0.01, size=n))[:, None]
        quats = None
        if demo_rot:  # orientation sensor noise ~0.5°
            quats = rotation_exp(rotvec + rng.normal(scale=np.radians(0.5), size=(n, 3)))
        drop = float(rng.uniform(*cfg["drop"]))
        lost = rng.random(n) < drop
        lost[0] = lost[-1] = False
        name = f"{family}-{seed}-{m}"
        if rng.random() < 0.5 and quats is None:  # NaN rows (orientations cannot be NaN: those drop samples)
            meas[lost] = np.nan
            for v in channels.values():
                v[lost] = np.nan
            demos.append(Demonstration(meas, dt=dt, channels=channels, name=name))
        else:
            keep = ~lost
            demos.append(
                Demonstration(
                    meas[keep],
                    timestamps=t[keep],
                    channels={k: v[keep] for k, v in channels.items()},
                    orientations=None if quats is None else quats[keep],
                    name=name,
                )
            )
        bounds.append(b_idx)
        onsets.append(o_idx)
    n_phases = len(kinds) + (1 if split_at >= 0 else 0)
    return PhasedSuite(
        name=f"{family}#{seed}",
        demos=tuple(demos),
        n_phases=n_phases,
        boundaries=tuple(bounds),
        onsets=tuple(onsets),
        dt=dt,
        kinds=tuple(kinds),
        info=dict(family=family, seed=seed, rate=rate, split_at=split_at),
    )
