"""PELT (Killick et al. 2012) through ``ruptures``: an offline, penalised change-point baseline.

Each demonstration's columns [‖v‖, v, channels...] — the same columns as the N-given peers of
:mod:`benchmarks.baselines.changepoint` — are each divided by a robust noise scale σ̂ (the median absolute first
difference / (0.6745 √2)), so that the L2 cost counts squared residuals in units of the noise variance, and segmented
by ``ruptures.Pelt(model="l2")`` with the BIC-type penalty β = ``penalty_factor`` · d · log T (d columns): the
number of change points is PELT's own choice (N unknown).  The strength of a change point is the cost it saves,
C(a, c) − C(a, b) − C(b, c) with a, c its neighbours; candidates are reduced to N − 1 by
:func:`benchmarks.baselines.base.reduce_to`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import ruptures as rpt

from benchmarks.baselines.base import Detection, check_inputs, reduce_to
from core.demos import PreparedDemonstration

__all__ = ["pelt_detector", "robust_scale"]


def robust_scale(x: np.ndarray) -> np.ndarray:
    """Per-column noise standard deviation from the median absolute first difference (Gaussian-consistent)."""
    diff = np.abs(np.diff(np.asarray(x, dtype=float), axis=0))
    s = np.median(diff, axis=0) / (0.6745 * math.sqrt(2.0))
    fallback = np.asarray(x).std(axis=0)
    return np.where(s > 0, s, np.where(fallback > 0, fallback, 1.0))


def pelt_detector(
    prepared: Sequence[PreparedDemonstration],
    n_phases: int,
    *,
    penalty_factor: float = 2.0,
    min_size: int | None = None,
    jump: int = 5,
) -> Detection:
    """PELT on the robustly standardised [speed, velocity, channels] of each demonstration.

    Parameters
    ----------
    prepared : sequence of PreparedDemonstration
    n_phases : int
    penalty_factor : float
        β = penalty_factor · d · log T.
    min_size : int, optional
        Shortest segment (samples); default δ = max(5, ⌈0.2 s / Δt⌉).
    jump : int
        Candidate grid step of ``ruptures`` (speed).
    """
    demos = check_inputs(prepared, n_phases)
    bounds, cands = [], []
    for d in demos:
        v = np.asarray(d.velocity, dtype=float)
        cols = [np.linalg.norm(v, axis=1)[:, None], v]
        cols += [np.asarray(d.channels[k], dtype=float).reshape(v.shape[0], -1) for k in sorted(d.channels)]
        raw = np.concatenate(cols, axis=1)
        x = raw / robust_scale(raw)
        T, dim = x.shape
        size = int(min_size) if min_size is not None else max(5, math.ceil(0.2 / d.dt - 1e-9))
        algo = rpt.Pelt(model="l2", min_size=size, jump=int(jump)).fit(x)
        bkps = [b for b in algo.predict(pen=penalty_factor * dim * math.log(T)) if b < T]
        edges = [0] + bkps + [T]
        gain = np.array(
            [
                algo.cost.error(edges[i - 1], edges[i + 1])
                - algo.cost.error(edges[i - 1], edges[i])
                - algo.cost.error(edges[i], edges[i + 1])
                for i in range(1, len(edges) - 1)
            ]
        )
        c = np.array(bkps, dtype=np.int64)
        cands.append(c)
        bounds.append(reduce_to(c, gain, n_phases - 1, T))
    return Detection("PELT", bounds, cands, [c.copy() for c in cands], {"penalty_factor": penalty_factor})
