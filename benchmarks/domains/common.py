"""Shared machinery of the domain simulators: simulated operators, dwell laws, plants, sensors, perturbations.

A demonstration is produced the way a real one is: an *operator* (a person with a style, or an expert controller)
decides when each phase of the task starts and what it aims for, and drives a *dynamic model* (a point mass, a
vehicle, an end effector) that lags, overshoots and is disturbed; a *sensor* then samples the model's state with
noise and drops samples.  The ground-truth phase boundaries are the samples at which the operator switched phase —
its intent, recorded by the simulator, not something read back from the trajectory.

Notation (the paper's Sec 3.2): M demonstrations, T_m samples each on a uniform grid of period Δt (``dt``),
N phases, boundary τ_k^(m) = index of the first sample of phase k + 1 in demonstration m (k = 1..N−1).

Pieces
------
- :class:`SubjectStyle` — tempo, hesitation, overshoot (damping ratio and feed-forward), smoothness (tremor);
  :func:`draw_styles` draws a population of subjects.
- :class:`DwellLaw` — non-geometric dwell-time laws: ``gamma`` and ``bimodal`` (a two-component gamma mixture,
  the "loiter" law), plus ``fixed``.
- :func:`render_schedule` — turns a schedule of moves and dwells in the operator's own clock u into a reference
  trajectory on the physical grid, through a monotone power warp u = T (t / T)^γ.
- :func:`track` — the plant: a per-axis second-order system driven by a PD operator with partial feed-forward,
  exact zero-order-hold discretisation, coloured tremor/disturbance.
- :func:`observe` — the sensor: white noise, dropped samples as NaN rows or as missing timestamps.
- :class:`DomainData` — what every simulator returns.
- :func:`time_warp`, :func:`add_noise`, :func:`drop_samples` — the Table 7 perturbations of a finished suite.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

import numpy as np
from scipy.linalg import expm

from core.demos import Demonstration
from core.errors import ConfigurationError

__all__ = [
    "DomainData",
    "SubjectStyle",
    "draw_styles",
    "DwellLaw",
    "Move",
    "Dwell",
    "render_schedule",
    "track",
    "observe",
    "demo_grid",
    "time_warp",
    "add_noise",
    "drop_samples",
    "minimum_jerk",
    "stroke",
]


# --------------------------------------------------------------------------------------------------- data


def _frozen(a: np.ndarray, dtype: Any = None) -> np.ndarray:
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class DomainData:
    """A simulated suite: demonstrations with ground-truth phase boundaries.

    Attributes
    ----------
    name : str
        Suite name (``"UAV-Sim"``, ...).
    demos : tuple of Demonstration
        The recorded demonstrations (noisy, with dropped samples).
    boundaries : tuple of ndarray (N−1,) int
        Per demonstration, the index of the first sample of phases 2..N on the demonstration's uniform grid of
        period ``dt`` (the grid :func:`core.demos.prepare` puts it on).
    dt : float
        Sample period in seconds.
    n_phases : int
        N.
    phase_names : tuple of str
        Names of the N phases.
    subjects : tuple of str
        Subject (operator) id of each demonstration — the unit of leave-one-subject-out splits.
    clean : tuple of ndarray (T_m, d)
        The noise-free, drop-free plant positions on the same grid (for diagnostics and figures).
    info : tuple of mapping
        Per-demonstration simulation facts (warp exponent, dwell times, operator kind, ...).
    metadata : mapping
        Suite-level facts (rate, seed, units, task, ...).
    units : str
        Length unit of the positions (``"m"``).
    """

    name: str
    demos: tuple[Demonstration, ...]
    boundaries: tuple[np.ndarray, ...]
    dt: float
    n_phases: int
    phase_names: tuple[str, ...]
    subjects: tuple[str, ...]
    clean: tuple[np.ndarray, ...]
    info: tuple[Mapping[str, Any], ...]
    metadata: Mapping[str, Any] = field(default_factory=dict)
    units: str = "m"

    def __post_init__(self) -> None:
        m = len(self.demos)
        for label, seq in (
            ("boundaries", self.boundaries),
            ("subjects", self.subjects),
            ("clean", self.clean),
            ("info", self.info),
        ):
            if len(seq) != m:
                raise ConfigurationError(f"DomainData: {len(seq)} {label} for {m} demonstrations")
        object.__setattr__(self, "boundaries", tuple(_frozen(b, np.int64) for b in self.boundaries))
        object.__setattr__(self, "clean", tuple(_frozen(c, float) for c in self.clean))
        object.__setattr__(self, "info", tuple(MappingProxyType(dict(i)) for i in self.info))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))
        for b, demo in zip(self.boundaries, self.demos):
            n = _grid_length(demo, self.dt)
            if b.shape != (self.n_phases - 1,):
                raise ConfigurationError(f"{demo.name}: {b.size} boundaries for {self.n_phases} phases")
            if b.size and (np.any(np.diff(b) <= 0) or b[0] <= 0 or b[-1] >= n):
                raise ConfigurationError(
                    f"{demo.name}: boundaries {b.tolist()} not increasing inside (0, {n})"
                )

    def __len__(self) -> int:
        return len(self.demos)

    @property
    def n_demos(self) -> int:
        """M."""
        return len(self.demos)

    @property
    def lengths(self) -> np.ndarray:
        """T_m of each demonstration on the uniform grid, shape (M,)."""
        return np.array([_grid_length(d, self.dt) for d in self.demos])

    def subset(self, indices: Sequence[int]) -> DomainData:
        """The suite restricted to the demonstrations ``indices`` (in that order)."""
        idx = [int(i) for i in indices]
        return replace(
            self,
            demos=tuple(self.demos[i] for i in idx),
            boundaries=tuple(self.boundaries[i] for i in idx),
            subjects=tuple(self.subjects[i] for i in idx),
            clean=tuple(self.clean[i] for i in idx),
            info=tuple(self.info[i] for i in idx),
        )


def _grid_length(demo: Demonstration, dt: float) -> int:
    if demo.timestamps is None:
        return demo.n_samples
    ts = demo.timestamps
    return int(math.floor((ts[-1] - ts[0]) / dt + 1e-9)) + 1


# --------------------------------------------------------------------------------------------------- operators


@dataclass(frozen=True)
class SubjectStyle:
    """How one operator drives the plant.

    Attributes
    ----------
    tempo : float
        Multiplies every planned move and dwell duration (> 1 is slower).
    hesitation : float
        Probability that a move is interrupted by a short pause (a velocity dip inside a phase).
    damping : float
        Damping ratio ζ of the operator–plant loop; < 1 overshoots at arrival.
    bandwidth : float
        Natural frequency ω_n (rad/s) of the loop; lower lags more.
    feedforward : float
        Fraction of the reference acceleration fed forward (1 = perfect anticipation; less lags and overshoots).
    tremor : float
        Standard deviation (m/s²) of the coloured acceleration noise the operator injects (smoothness).
    ramp : float
        Seconds the operator takes to get up to (and down from) cruising speed in a move (smoothness); a move
        shorter than 2.5 ramps becomes a bell-shaped stroke.
    """

    tempo: float = 1.0
    hesitation: float = 0.0
    damping: float = 0.8
    bandwidth: float = 10.0
    feedforward: float = 1.0
    tremor: float = 0.0
    ramp: float = 0.8


def draw_styles(
    n: int,
    rng: np.random.Generator,
    *,
    tremor_scale: float = 0.2,
    bandwidth: tuple[float, float] = (7.0, 14.0),
) -> list[SubjectStyle]:
    """Draw ``n`` subjects: tempo ∈ [0.8, 1.25], hesitation ∈ [0, 0.35], ζ ∈ [0.45, 0.95], feed-forward ∈ [0.6, 1],
    ramp ∈ [0.4, 1.2] s.

    Parameters
    ----------
    n : int
        Number of subjects.
    rng : numpy.random.Generator
    tremor_scale : float
        Upper end of the tremor standard deviation (m/s²); each subject draws uniformly in [0.2, 1]·tremor_scale.
    bandwidth : (float, float)
        Range of the loop natural frequency ω_n (rad/s).
    """
    styles = []
    for _ in range(int(n)):
        styles.append(
            SubjectStyle(
                tempo=float(rng.uniform(0.8, 1.25)),
                hesitation=float(rng.uniform(0.0, 0.35)),
                damping=float(rng.uniform(0.45, 0.95)),
                bandwidth=float(rng.uniform(*bandwidth)),
                feedforward=float(rng.uniform(0.6, 1.0)),
                tremor=float(rng.uniform(0.2, 1.0) * tremor_scale),
                ramp=float(rng.uniform(0.4, 1.2)),
            )
        )
    return styles


@dataclass(frozen=True)
class DwellLaw:
    """A non-geometric dwell-time law (seconds).

    ``kind="gamma"``: Gamma(shape, scale = mean / shape) — unimodal, light-tailed, never geometric for shape > 1.
    ``kind="bimodal"``: with probability ``p_long`` a Gamma with mean ``long_mean``, else one with mean ``mean``
    (both with ``shape``) — the loiter / traffic-light law.  ``kind="fixed"``: always ``mean``.
    Samples are clipped below at ``minimum``.
    """

    kind: str = "gamma"
    mean: float = 1.0
    shape: float = 6.0
    long_mean: float = 0.0
    p_long: float = 0.0
    minimum: float = 0.2

    def __post_init__(self) -> None:
        if self.kind not in ("gamma", "bimodal", "fixed"):
            raise ConfigurationError(f"unknown dwell law {self.kind!r}; use 'gamma', 'bimodal' or 'fixed'")
        if self.mean <= 0 or self.shape <= 0:
            raise ConfigurationError("dwell mean and shape must be positive")
        if self.kind == "bimodal" and (self.long_mean <= 0 or not 0 < self.p_long < 1):
            raise ConfigurationError("a bimodal dwell needs long_mean > 0 and 0 < p_long < 1")

    def sample(self, rng: np.random.Generator) -> float:
        """One dwell time in seconds."""
        if self.kind == "fixed":
            return max(self.mean, self.minimum)
        mean = self.mean
        if self.kind == "bimodal" and rng.random() < self.p_long:
            mean = self.long_mean
        return max(float(rng.gamma(self.shape, mean / self.shape)), self.minimum)


@dataclass(frozen=True)
class Move:
    """Phase: move to ``target`` (d,) in ``duration`` seconds of operator time along a :func:`stroke` whose ramp
    is the subject's (a bell-shaped minimum-jerk stroke when no style is given)."""

    target: np.ndarray
    duration: float
    name: str = "move"


@dataclass(frozen=True)
class Dwell:
    """Phase: hold position for ``duration`` seconds; ``corrections`` are small (offset (d,), at fraction, length
    s) repositioning moves inside the dwell (hover drift, backtrack, fine alignment) that are not phase changes."""

    duration: float
    corrections: tuple[tuple[np.ndarray, float, float], ...] = ()
    name: str = "dwell"


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """The minimum-jerk progress 10 s³ − 15 s⁴ + 6 s⁵ on s ∈ [0, 1] (clipped outside)."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def _ramp_integral(x: np.ndarray) -> np.ndarray:
    """∫₀ˣ (10 y³ − 15 y⁴ + 6 y⁵) dy = 2.5 x⁴ − 3 x⁵ + x⁶ on [0, 1] (equals 0.5 at x = 1)."""
    x = np.clip(x, 0.0, 1.0)
    return x**4 * (2.5 - 3.0 * x + x**2)


def stroke(s: np.ndarray, ramp: float) -> np.ndarray:
    """Progress 0 → 1 of a move whose speed rises along a minimum-jerk ramp over a fraction ``ramp`` ∈ (0, 0.5]
    of the move, cruises, and falls symmetrically (a smoothed trapezoid; ``ramp = 0.5`` is a bell)."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    rho = float(np.clip(ramp, 1e-3, 0.5))
    out = np.where(
        s < rho,
        rho * _ramp_integral(s / rho),
        np.where(s > 1.0 - rho, (1.0 - rho) - rho * _ramp_integral((1.0 - s) / rho), 0.5 * rho + (s - rho)),
    )
    return out / (1.0 - rho)


def _move_progress(s: np.ndarray, ramp: float, pause: tuple[float, float] | None) -> np.ndarray:
    """Progress 0 → 1 over s ∈ [0, 1]; with ``pause = (level, width)`` the operator halts at ``level`` for a
    fraction ``width`` of the move (two strokes around a plateau) — a hesitation."""
    if pause is None:
        return stroke(s, ramp)
    level, width = pause
    first = (1.0 - width) * level
    second = 1.0 - first - width
    out = np.empty_like(s)
    a = s < first
    b = (s >= first) & (s < first + width)
    c = s >= first + width
    out[a] = level * stroke(s[a] / first, min(0.5, ramp / level))
    out[b] = level
    out[c] = level + (1.0 - level) * stroke((s[c] - first - width) / second, min(0.5, ramp / (1.0 - level)))
    return out


def render_schedule(
    start: np.ndarray,
    schedule: Sequence[Move | Dwell],
    dt: float,
    *,
    warp_exponent: float = 1.0,
    style: SubjectStyle | None = None,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The operator's reference on the physical grid and its phase boundaries.

    Each schedule entry is one phase, timed in the operator's clock u.  Physical time t relates to it by the
    monotone power warp u = T (t / T)^γ with T the planned total (end points fixed), so phase k starts at
    t_k = T (u_k / T)^{1/γ} and the boundary is the first sample with t ≥ t_k.

    Parameters
    ----------
    start : ndarray (d,)
        Initial position.
    schedule : sequence of Move | Dwell
        The N phases, durations already scaled by the subject's tempo.
    dt : float
        Sample period.
    warp_exponent : float
        γ of the warp (1 = no warp).
    style : SubjectStyle, optional
        Used for hesitations inside moves (probability ``style.hesitation``).
    rng : numpy.random.Generator, optional
        Needed when ``style.hesitation > 0``.

    Returns
    -------
    reference : ndarray (T, d)
    times : ndarray (T,)
    boundaries : ndarray (N−1,) int
    """
    start = np.asarray(start, dtype=float).reshape(-1)
    durations = np.array([p.duration for p in schedule], dtype=float)
    if np.any(durations <= 0):
        raise ConfigurationError("every phase needs a positive duration")
    u_edges = np.concatenate([[0.0], np.cumsum(durations)])
    total = float(u_edges[-1])
    n = int(math.floor(total / dt)) + 1
    t = np.arange(n) * dt
    u = total * (t / total) ** warp_exponent  # u = T (t/T)^γ
    t_edges = total * (u_edges / total) ** (1.0 / warp_exponent)
    boundaries = np.ceil(t_edges[1:-1] / dt - 1e-9).astype(np.int64)

    ref = np.empty((n, start.size))
    pos = start.copy()
    for k, phase in enumerate(schedule):
        lo, hi = u_edges[k], u_edges[k + 1]
        sel = (u >= lo) & (u < hi) if k < len(schedule) - 1 else (u >= lo)
        s = (u[sel] - lo) / (hi - lo)
        if isinstance(phase, Move):
            target = np.asarray(phase.target, dtype=float).reshape(-1)
            ramp = 0.5 if style is None else min(0.5, style.ramp * style.tempo / phase.duration)
            pause = None
            if (
                style is not None
                and style.hesitation > 0
                and rng is not None
                and rng.random() < style.hesitation
            ):
                pause = (float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.04, 0.1)))
            ref[sel] = pos + _move_progress(s, ramp, pause)[:, None] * (target - pos)
            pos = target
        else:
            block = np.repeat(pos[None, :], int(sel.sum()), axis=0)
            for offset, at, length in phase.corrections:
                width = min(length / phase.duration, 0.45)
                a = min(max(at, 0.0), 1.0 - 2 * width)
                # out to pos + offset and back, each a minimum-jerk half
                up = minimum_jerk((s - a) / width) - minimum_jerk((s - a - width) / width)
                block = block + up[:, None] * np.asarray(offset, dtype=float)[None, :]
            ref[sel] = block
    return ref, t, boundaries


# --------------------------------------------------------------------------------------------------- plant


def _coloured_noise(
    n: int, d: int, dt: float, sigma: float, corr_time: float, rng: np.random.Generator
) -> np.ndarray:
    """Ornstein–Uhlenbeck noise with stationary standard deviation ``sigma`` and correlation time ``corr_time``."""
    if sigma <= 0:
        return np.zeros((n, d))
    phi = math.exp(-dt / corr_time)
    innov = rng.normal(0.0, sigma * math.sqrt(1.0 - phi**2), size=(n, d))
    out = np.empty((n, d))
    out[0] = rng.normal(0.0, sigma, size=d)
    for i in range(1, n):
        out[i] = phi * out[i - 1] + innov[i]
    return out


def track(
    reference: np.ndarray,
    dt: float,
    style: SubjectStyle,
    rng: np.random.Generator,
    *,
    disturbance: float = 0.0,
    disturbance_time: float = 1.5,
) -> np.ndarray:
    """Simulate the plant driven by the operator tracking ``reference``.

    Per axis the point mass obeys p̈ = u with the operator's command (a PD law with partial feed-forward)

        u = f r̈ + ω_n² (r − p) + 2 ζ ω_n (ṙ − ṗ) + η,

    η = tremor (correlation time 0.15 s) + disturbance (correlation time ``disturbance_time``).  The closed loop is
    linear, so it is discretised exactly (``scipy.linalg.expm``) with the input held at its mid-step value
    ½ (u_i + u_{i+1}) over each sample period (second-order accurate in Δt).

    Parameters
    ----------
    reference : ndarray (T, d)
    dt : float
    style : SubjectStyle
    rng : numpy.random.Generator
    disturbance : float
        Standard deviation of the external acceleration disturbance (wind gusts), m/s².

    Returns
    -------
    positions : ndarray (T, d)
    """
    r = np.asarray(reference, dtype=float)
    n, d = r.shape
    wn, zeta, ff = style.bandwidth, style.damping, style.feedforward
    rd = np.gradient(r, dt, axis=0)
    rdd = np.gradient(rd, dt, axis=0)
    eta = _coloured_noise(n, d, dt, style.tremor, 0.15, rng) + _coloured_noise(
        n, d, dt, disturbance, disturbance_time, rng
    )
    # input the loop sees (everything except the state feedback): f r̈ + ω² r + 2ζω ṙ + η
    drive = ff * rdd + wn**2 * r + 2 * zeta * wn * rd + eta
    a_cont = np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])
    big = np.zeros((3, 3))
    big[:2, :2] = a_cont
    big[1, 2] = 1.0
    phi = expm(big * dt)
    a_d, b_d = phi[:2, :2], phi[:2, 2]
    state = np.stack([r[0], rd[0]])  # (2, d): start on the reference
    out = np.empty((n, d))
    out[0] = state[0]
    for i in range(1, n):
        state = a_d @ state + b_d[:, None] * (0.5 * (drive[i - 1] + drive[i]))[None, :]
        out[i] = state[0]
    return out


# --------------------------------------------------------------------------------------------------- sensor


def _drop_mask(n: int, fraction: float, rng: np.random.Generator, max_run: int = 4) -> np.ndarray:
    """Boolean mask of dropped samples: runs of 1..max_run samples covering ≈ ``fraction`` of the interior."""
    mask = np.zeros(n, dtype=bool)
    if fraction <= 0 or n < 4:
        return mask
    target = int(round(fraction * n))
    guard = 0
    while mask.sum() < target and guard < 10 * n:
        guard += 1
        run = int(rng.integers(1, max_run + 1))
        start = int(rng.integers(1, n - 1 - run)) if n - 1 - run > 1 else 1
        mask[start : start + run] = True
    mask[0] = mask[-1] = False
    return mask


def observe(
    positions: np.ndarray,
    dt: float,
    rng: np.random.Generator,
    *,
    noise: float | Sequence[float] = 0.0,
    drop_fraction: float = 0.0,
    drop_mode: str = "nan",
    channels: Mapping[str, np.ndarray] | None = None,
    channel_noise: Mapping[str, float] | None = None,
    name: str | None = None,
    max_run: int = 4,
) -> Demonstration:
    """Sample the plant with a sensor: white noise, then dropped samples.

    Parameters
    ----------
    positions : ndarray (T, d)
        Noise-free positions on the grid of period ``dt``.
    noise : float or sequence of float (d,)
        Standard deviation of the white position noise.
    drop_fraction : float
        Fraction of samples lost (runs of 1..``max_run`` samples; the first and last sample are always kept, so the
        uniform grid — and the ground-truth boundary indices — are unchanged).
    drop_mode : {"nan", "timestamps"}
        ``"nan"``: lost samples become NaN rows of a fixed-``dt`` demonstration; ``"timestamps"``: they are removed
        and the demonstration carries the timestamps of the samples that arrived.
    channels : mapping, optional
        Extra channels on the same grid (dropped with the positions).
    channel_noise : mapping, optional
        White-noise standard deviation per channel.
    name : str, optional
    max_run : int
        Longest run of consecutive lost samples (1 = isolated drops).
    """
    p = np.asarray(positions, dtype=float)
    n, d = p.shape
    sig = np.broadcast_to(np.asarray(noise, dtype=float), (d,))
    obs = p + rng.normal(size=p.shape) * sig
    chans = {}
    for key, value in (channels or {}).items():
        v = np.asarray(value, dtype=float)
        v = v[:, None] if v.ndim == 1 else v
        s = float((channel_noise or {}).get(key, 0.0))
        chans[key] = v + rng.normal(size=v.shape) * s
    mask = _drop_mask(n, drop_fraction, rng, max_run=max_run)
    if drop_mode == "nan":
        obs[mask] = np.nan
        for key in chans:
            chans[key][mask] = np.nan
        return Demonstration(obs, dt=dt, channels=chans or None, name=name)
    if drop_mode == "timestamps":
        keep = ~mask
        ts = np.arange(n)[keep] * dt
        return Demonstration(
            obs[keep], timestamps=ts, channels={k: v[keep] for k, v in chans.items()} or None, name=name
        )
    raise ConfigurationError(f"unknown drop_mode {drop_mode!r}; use 'nan' or 'timestamps'")


def demo_grid(demo: Demonstration, dt: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A demonstration's positions and channels on its uniform grid, with NaN rows where samples are missing."""
    if demo.timestamps is None:
        return demo.positions.copy(), {k: v.copy() for k, v in demo.channels.items()}
    n = _grid_length(demo, dt)
    idx = np.rint((demo.timestamps - demo.timestamps[0]) / dt).astype(int)
    pos = np.full((n, demo.n_dims), np.nan)
    pos[idx] = demo.positions
    chans = {}
    for k, v in demo.channels.items():
        c = np.full((n, v.shape[1]), np.nan)
        c[idx] = v
        chans[k] = c
    return pos, chans


# --------------------------------------------------------------------------------------------------- perturbations


def _rebuild(
    data: DomainData,
    grids: list[tuple[np.ndarray, dict[str, np.ndarray]]],
    boundaries: list[np.ndarray],
    tag: str,
    clean: Sequence[np.ndarray] | None = None,
) -> DomainData:
    demos = tuple(
        Demonstration(pos, dt=data.dt, channels=chans or None, name=f"{demo.name}{tag}")
        for (pos, chans), demo in zip(grids, data.demos)
    )
    meta = dict(data.metadata)
    meta["perturbations"] = tuple(meta.get("perturbations", ())) + (tag.strip("[]"),)
    return replace(
        data,
        demos=demos,
        boundaries=tuple(boundaries),
        clean=tuple(clean) if clean is not None else data.clean,
        metadata=meta,
    )


def _warp_array(values: np.ndarray, src_t: np.ndarray, dst_u: np.ndarray) -> np.ndarray:
    """values(src_t) sampled at dst_u; NaN where the nearest source sample is missing."""
    bad = np.isnan(values).any(axis=1)
    good = ~bad
    out = np.empty((dst_u.size, values.shape[1]))
    for j in range(values.shape[1]):
        out[:, j] = np.interp(dst_u, src_t[good], values[good, j])
    nearest = np.clip(np.rint(dst_u / (src_t[1] - src_t[0])).astype(int), 0, src_t.size - 1)
    out[bad[nearest]] = np.nan
    return out


def time_warp(data: DomainData, exponent: float) -> DomainData:
    """The monotone warp t ↦ t^γ of Table 7: the new recording at time t shows the old one at T (t / T)^γ.

    γ < 1 plays the early part faster (speed-up), γ > 1 slower.  End points and the number of samples are kept;
    boundary τ moves to the first sample at or after T (τ / T)^{1/γ}.  Missing samples stay missing.
    """
    if exponent <= 0:
        raise ConfigurationError(f"warp exponent must be positive, got {exponent}")
    grids, bounds, cleans = [], [], []
    for demo, b, clean in zip(data.demos, data.boundaries, data.clean):
        pos, chans = demo_grid(demo, data.dt)
        n = pos.shape[0]
        t = np.arange(n) * data.dt
        total = t[-1]
        u = total * (t / total) ** exponent
        new_pos = _warp_array(pos, t, u)
        new_chans = {k: _warp_array(v, t, u) for k, v in chans.items()}
        cleans.append(_warp_array(clean, t, u))
        tb = b * data.dt
        nb = np.ceil(total * (tb / total) ** (1.0 / exponent) / data.dt - 1e-9).astype(np.int64)
        nb = np.maximum.accumulate(np.clip(nb, 1, n - 1))
        for i in range(1, nb.size):  # keep boundaries strictly increasing
            nb[i] = max(nb[i], nb[i - 1] + 1)
        grids.append((new_pos, new_chans))
        bounds.append(nb)
    return _rebuild(data, grids, bounds, f"[warp t^{exponent:g}]", cleans)


def add_noise(data: DomainData, sigma: float, seed: int) -> DomainData:
    """Additive white noise of standard deviation ``sigma`` (position units) on every position sample."""
    rng = np.random.default_rng(seed)
    grids = []
    for demo in data.demos:
        pos, chans = demo_grid(demo, data.dt)
        grids.append((pos + rng.normal(0.0, sigma, size=pos.shape), chans))
    return _rebuild(data, grids, list(data.boundaries), f"[noise {sigma:g}]")


def drop_samples(data: DomainData, fraction: float, seed: int) -> DomainData:
    """Uniform random drops: each interior sample is lost independently with probability ``fraction``."""
    if not 0 <= fraction < 1:
        raise ConfigurationError(f"drop fraction must be in [0, 1), got {fraction}")
    rng = np.random.default_rng(seed)
    grids = []
    for demo in data.demos:
        pos, chans = demo_grid(demo, data.dt)
        lost = rng.random(pos.shape[0]) < fraction
        lost[0] = lost[-1] = False
        pos[lost] = np.nan
        for v in chans.values():
            v[lost] = np.nan
        grids.append((pos, chans))
    return _rebuild(data, grids, list(data.boundaries), f"[drop {fraction:g}]")
