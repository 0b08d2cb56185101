"""Semantic time (Sec 2.3.3): phase index k and in-phase fraction s ∈ [0, 1] from decoded boundaries.

For a demonstration of T samples with boundaries τ_1 < … < τ_{N−1} (the first sample of phases 2..N), phase k
(0-based) spans the continuous sample interval [a_k, e_k] with

    a_0 = 0,  a_k = τ_k,  e_k = a_{k+1} (k < N−1),  e_{N−1} = T − 1,

so the end of one phase is the start of the next and Σ_k (e_k − a_k)·Δt = (T − 1)·Δt.  Only the last phase can
have zero length (τ_{N−1} = T − 1: a final phase of one sample); its sample then has s = 0 and every s reads
it.  The semantic coordinate of the (possibly fractional) sample index i in phase k is s = (i − a_k) / (e_k − a_k);
sample τ_k is (k, 0), the last sample is (N−1, 1).  Values are read off a demonstration at any (k, s) by linear
interpolation between samples;
s outside [0, 1] reaches into the neighbouring phases (clipped at the two ends of the recording), which the
primitives use to fit slightly past their boundaries.

Functions
---------
- :func:`phase_spans` — (a_k, e_k) per phase, validated;
- :func:`semantic_time` — (phase (T,), s (T,)) for every sample;
- :func:`sample_phase` — positions of one phase at given s values;
- :func:`resample_on_semantic_nodes` — every phase on ``nodes_per_phase`` shared nodes (the P̂ of Eq 8);
- :func:`semantic_dispersion` — SOD (Eq 9) of several demonstrations on those nodes;
- :func:`phase_durations` / :func:`duration_statistics` — per-phase durations in seconds;
- :func:`warp_to_durations` — a demonstration re-timed so that its phases last the given (e.g. mean) durations
  (Fig. 11b).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.errors import ConfigurationError, DemonstrationError
from core.metrics import structural_dispersion

__all__ = [
    "phase_spans",
    "semantic_time",
    "sample_phase",
    "resample_on_semantic_nodes",
    "semantic_dispersion",
    "phase_durations",
    "DurationStatistics",
    "duration_statistics",
    "WarpedDemonstration",
    "warp_to_durations",
    "semantic_to_time",
    "time_grid",
]


def phase_spans(n_samples: int, boundaries: np.ndarray | Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Start and end sample (a_k, e_k) of every phase.

    Parameters
    ----------
    n_samples : int
        T, the number of samples of the demonstration.
    boundaries : array_like of int, shape (N-1,)
        First sample of phases 2..N, strictly increasing, inside [1, T − 1].

    Returns
    -------
    starts, ends : ndarray of int, shape (N,)

    Raises
    ------
    DemonstrationError
        Boundaries that are not strictly increasing integers strictly inside the recording.
    """
    n = int(n_samples)
    b = np.asarray(boundaries).reshape(-1)
    if b.size and not np.all(np.equal(np.mod(b, 1), 0)):
        raise DemonstrationError(f"boundaries must be integer sample indices, got {b.tolist()}")
    b = b.astype(np.int64)
    if n < 2:
        raise DemonstrationError(f"a demonstration needs at least 2 samples to be split into phases, got {n}")
    if b.size and (b[0] <= 0 or b[-1] > n - 1 or np.any(np.diff(b) <= 0)):
        raise DemonstrationError(
            f"boundaries {b.tolist()} must be strictly increasing and inside [1, {n - 1}] for a demonstration of "
            f"{n} samples; every phase needs at least one sample"
        )
    starts = np.concatenate([[0], b])
    ends = np.concatenate([b, [n - 1]])
    return starts, ends


def semantic_time(n_samples: int, boundaries: np.ndarray | Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Phase index and in-phase fraction of every sample.

    Returns
    -------
    phase : ndarray of int, shape (T,)
        0-based phase of each sample (sample τ_k belongs to phase k).
    s : ndarray of float, shape (T,)
        Fraction through the phase, in [0, 1) except the last sample, which is 1 (0 if the last phase is a single
        sample).
    """
    starts, ends = phase_spans(n_samples, boundaries)
    idx = np.arange(int(n_samples))
    phase = np.searchsorted(starts, idx, side="right") - 1
    span = (ends - starts)[phase]
    s = np.where(span > 0, (idx - starts[phase]) / np.maximum(span, 1), 0.0)
    return phase.astype(np.int64), s


def sample_phase(
    positions: np.ndarray, boundaries: np.ndarray | Sequence[int], phase: int, s: np.ndarray
) -> np.ndarray:
    """Positions of one phase at semantic fractions ``s``, by linear interpolation between samples.

    Parameters
    ----------
    positions : ndarray (T, d)
    boundaries : array_like of int, shape (N-1,)
    phase : int
        0-based phase index.
    s : ndarray (n,)
        Fractions; values outside [0, 1] continue into the neighbouring phases, clipped to the recording.

    Returns
    -------
    ndarray (n, d)
    """
    pos = np.asarray(positions, dtype=float)
    pos = pos[:, None] if pos.ndim == 1 else pos
    starts, ends = phase_spans(pos.shape[0], boundaries)
    if not 0 <= int(phase) < starts.size:
        raise ConfigurationError(f"phase must be in [0, {starts.size - 1}], got {phase}")
    sv = np.asarray(s, dtype=float).reshape(-1)
    index = starts[phase] + sv * (ends[phase] - starts[phase])
    index = np.clip(index, 0.0, pos.shape[0] - 1.0)
    grid = np.arange(pos.shape[0], dtype=float)
    return np.stack([np.interp(index, grid, pos[:, j]) for j in range(pos.shape[1])], axis=1)


def resample_on_semantic_nodes(
    positions: np.ndarray, boundaries: np.ndarray | Sequence[int], nodes_per_phase: int = 50
) -> np.ndarray:
    """Resample every phase on ``nodes_per_phase`` equally spaced fractions s ∈ [0, 1] (P̂ of Eq 8).

    Parameters
    ----------
    positions : ndarray (T, d)
    boundaries : array_like of int, shape (N-1,)
    nodes_per_phase : int
        Nodes per phase, both ends included (≥ 2).

    Returns
    -------
    ndarray (N * nodes_per_phase, d)
        Phase-major: rows ``k*n:(k+1)*n`` are phase k at ``np.linspace(0, 1, n)``.
    """
    n = int(nodes_per_phase)
    if n != nodes_per_phase or n < 2:
        raise ConfigurationError(f"nodes_per_phase must be an integer ≥ 2, got {nodes_per_phase}")
    pos = np.asarray(positions, dtype=float)
    pos = pos[:, None] if pos.ndim == 1 else pos
    starts, ends = phase_spans(pos.shape[0], boundaries)
    s = np.linspace(0.0, 1.0, n)
    index = (starts[:, None] + s[None, :] * (ends - starts)[:, None]).reshape(-1)
    grid = np.arange(pos.shape[0], dtype=float)
    return np.stack([np.interp(index, grid, pos[:, j]) for j in range(pos.shape[1])], axis=1)


def semantic_dispersion(
    positions: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], nodes_per_phase: int = 50
) -> float:
    """SOD (Eq 9) of several demonstrations after resampling on shared semantic nodes.

    Parameters
    ----------
    positions : sequence of ndarray (T_m, d)
    boundaries : sequence of ndarray (N-1,)
        The same number of boundaries for every demonstration.
    nodes_per_phase : int

    Returns
    -------
    float
        Mean pairwise point-to-point distance, in the units of ``positions``.
    """
    if len(positions) != len(boundaries):
        raise ConfigurationError(f"{len(positions)} demonstrations but {len(boundaries)} boundary arrays")
    sizes = {int(np.asarray(b).size) for b in boundaries}
    if len(sizes) != 1:
        raise ConfigurationError(f"every demonstration needs the same number of boundaries, got {sorted(sizes)}")
    resampled = [resample_on_semantic_nodes(p, b, nodes_per_phase) for p, b in zip(positions, boundaries)]
    return structural_dispersion(resampled)  # Eq (9)


def phase_durations(n_samples: int, boundaries: np.ndarray | Sequence[int], dt: float) -> np.ndarray:
    """Duration (e_k − a_k)·Δt of every phase in seconds, shape (N,); they sum to (T − 1)·Δt."""
    if not dt > 0:
        raise ConfigurationError(f"dt must be positive, got {dt}")
    starts, ends = phase_spans(n_samples, boundaries)
    return (ends - starts).astype(float) * float(dt)


@dataclass(frozen=True)
class DurationStatistics:
    """Per-phase duration statistics over demonstrations (seconds).

    Attributes
    ----------
    durations : ndarray (M, N)   every demonstration's phase durations.
    mean, std, min, max : ndarray (N,)   ``std`` uses ddof=1 (0 for a single demonstration).
    """

    durations: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray

    @property
    def n_phases(self) -> int:
        return int(self.mean.size)


def duration_statistics(
    n_samples: Sequence[int], boundaries: Sequence[np.ndarray], dt: float
) -> DurationStatistics:
    """Per-phase duration statistics of M demonstrations.

    Parameters
    ----------
    n_samples : sequence of int (M,)
    boundaries : sequence of ndarray (N-1,)
    dt : float
        Sample period in seconds.
    """
    if len(n_samples) != len(boundaries) or not n_samples:
        raise ConfigurationError("duration_statistics needs one sample count per boundary array, at least one")
    table = np.stack([phase_durations(n, b, dt) for n, b in zip(n_samples, boundaries)])
    std = table.std(axis=0, ddof=1) if table.shape[0] > 1 else np.zeros(table.shape[1])
    return DurationStatistics(table, table.mean(axis=0), std, table.min(axis=0), table.max(axis=0))


def semantic_to_time(durations: np.ndarray, phase: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Time in seconds of semantic coordinates (k, s) on a timeline with the given phase durations."""
    d = np.asarray(durations, dtype=float).reshape(-1)
    offsets = np.concatenate([[0.0], np.cumsum(d)])
    k = np.asarray(phase, dtype=np.int64)
    return offsets[k] + np.asarray(s, dtype=float) * d[k]


@dataclass(frozen=True)
class WarpedDemonstration:
    """A demonstration re-timed onto target phase durations.

    Attributes
    ----------
    t : ndarray (T',)          sample times, 0, Δt, 2Δt, … up to the total target duration.
    positions : ndarray (T', d)
    phase : ndarray (T',) int  phase of each sample.
    s : ndarray (T',)          in-phase fraction of each sample.
    """

    t: np.ndarray
    positions: np.ndarray
    phase: np.ndarray
    s: np.ndarray


def time_grid(durations: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A uniform grid over a timeline of phase durations, with each sample's phase and fraction.

    The grid is ``0, dt, 2dt, …`` plus the exact end time when it does not fall on the grid, so the last sample
    is always (N−1, 1).

    Returns
    -------
    t : ndarray (T,), phase : ndarray (T,) int, s : ndarray (T,)
    """
    d = np.asarray(durations, dtype=float).reshape(-1)
    if d.size == 0 or np.any(~np.isfinite(d)) or np.any(d <= 0):
        raise ConfigurationError(f"phase durations must be positive and finite, got {d.tolist()}")
    if not dt > 0:
        raise ConfigurationError(f"dt must be positive, got {dt}")
    total = float(d.sum())
    n = int(np.floor(total / dt + 1e-9)) + 1
    t = np.arange(n) * float(dt)
    if total - t[-1] > 1e-9 * max(total, 1.0):
        t = np.append(t, total)
    else:
        t[-1] = total
    offsets = np.concatenate([[0.0], np.cumsum(d)])
    # A grid time within rounding of a phase start belongs to the phase that starts there.
    phase = np.clip(np.searchsorted(offsets, t + 1e-9 * float(dt), side="right") - 1, 0, d.size - 1)
    s = np.clip((t - offsets[phase]) / d[phase], 0.0, 1.0)
    return t, phase.astype(np.int64), s


def warp_to_durations(
    positions: np.ndarray, boundaries: np.ndarray | Sequence[int], target_durations: np.ndarray, dt: float
) -> WarpedDemonstration:
    """Re-time a demonstration so that phase k lasts ``target_durations[k]`` seconds (Fig. 11b).

    Each output sample at time t is mapped to its semantic coordinate (k, s) on the target timeline and read off
    the demonstration at the same (k, s).

    Parameters
    ----------
    positions : ndarray (T, d)
    boundaries : array_like of int, shape (N-1,)
    target_durations : ndarray (N,)
        Seconds per phase, e.g. :attr:`DurationStatistics.mean`.
    dt : float
        Output sample period.
    """
    pos = np.asarray(positions, dtype=float)
    pos = pos[:, None] if pos.ndim == 1 else pos
    starts, ends = phase_spans(pos.shape[0], boundaries)
    target = np.asarray(target_durations, dtype=float).reshape(-1)
    if target.size != starts.size:
        raise ConfigurationError(f"{target.size} target durations for {starts.size} phases")
    t, phase, s = time_grid(target, dt)
    index = starts[phase] + s * (ends - starts)[phase]
    grid = np.arange(pos.shape[0], dtype=float)
    warped = np.stack([np.interp(index, grid, pos[:, j]) for j in range(pos.shape[1])], axis=1)
    return WarpedDemonstration(t=t, positions=warped, phase=phase, s=s)
