"""The common interface of the baselines (Sec 3.4) and the fair reduction of signal-level detections to N − 1.

Every baseline is a function ``detector(prepared, n_phases, **options) -> Detection`` taking demonstrations
already pre-processed by :func:`core.demos.prepare` (the same uniform sampling, Savitzky–Golay smoothing and central
differences for every method — the paper's fairness control) and the number of phases N.

Signal-level detectors (threshold, BOCPD, PELT) return any number of change points.  AE (Eq 19) and SOD (Eq 9)
need exactly N − 1 boundaries per demonstration, so each detector's raw candidates are reduced by one documented
rule, :func:`reduce_to`:

- more than N − 1 candidates: keep the N − 1 with the largest *strength* — the detector's own confidence
  (saliency peak height for thresholds, run-length collapse for BOCPD, cost reduction for PELT) — ties broken by
  position;
- fewer: pad by splitting the longest current segment at its midpoint, repeatedly (the least informative guess,
  which is what a detector that found nothing there implies).

F1@δ and AAR are computed on both: ``candidates`` (the detector's raw output; precision penalises
over-detection) and ``boundaries`` (the reduced set).  The report states which one each column uses.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from core.demos import PreparedDemonstration
from core.errors import ConfigurationError

__all__ = ["Detection", "Detector", "reduce_to", "peaks_above", "check_inputs"]


@dataclass(frozen=True, eq=False)
class Detection:
    """Per-demonstration output of a baseline.

    Attributes
    ----------
    name : str
    boundaries : list of ndarray (N−1,) int
        Exactly N − 1 strictly increasing boundaries per demonstration (reduced / padded when needed).
    candidates : list of ndarray int
        The detector's raw change points (any number).
    keyframes : list of ndarray int
        Samples kept to represent the trajectory (for TCR): the raw candidates for signal-level detectors, the
        front-end keyframes for pipeline methods.
    extra : dict
        Anything method-specific (fitted model, weights, ...).
    """

    name: str
    boundaries: list[np.ndarray]
    candidates: list[np.ndarray]
    keyframes: list[np.ndarray]
    extra: dict[str, Any] = field(default_factory=dict)


class Detector(Protocol):
    """``detector(prepared, n_phases, **options) -> Detection``."""

    def __call__(
        self, prepared: Sequence[PreparedDemonstration], n_phases: int, **options: Any
    ) -> Detection: ...


def check_inputs(prepared: Sequence[PreparedDemonstration], n_phases: int) -> list[PreparedDemonstration]:
    """Validate the common arguments."""
    demos = list(prepared)
    if not demos:
        raise ConfigurationError("a baseline needs at least one prepared demonstration")
    for d in demos:
        if not isinstance(d, PreparedDemonstration):
            raise ConfigurationError(
                f"baselines take PreparedDemonstration (core.demos.prepare), got {type(d)}"
            )
    if int(n_phases) != n_phases or n_phases < 1:
        raise ConfigurationError(f"n_phases must be a positive integer, got {n_phases}")
    return demos


def reduce_to(candidates: np.ndarray, strengths: np.ndarray, n_boundaries: int, n_samples: int) -> np.ndarray:
    """Exactly ``n_boundaries`` strictly increasing boundaries in [1, n_samples − 1] from raw candidates.

    Parameters
    ----------
    candidates : ndarray (K,) int
        Raw change points (first sample of a new segment).
    strengths : ndarray (K,)
        The detector's confidence in each candidate (larger = keep first).
    n_boundaries : int
        N − 1.
    n_samples : int
        T.

    Returns
    -------
    ndarray (n_boundaries,) int
    """
    if n_samples < n_boundaries + 1:
        raise ConfigurationError(f"{n_samples} samples cannot hold {n_boundaries} boundaries")
    c = np.asarray(candidates, dtype=np.int64).reshape(-1)
    s = np.asarray(strengths, dtype=float).reshape(-1)
    if c.shape != s.shape:
        raise ConfigurationError("candidates and strengths must have the same length")
    ok = (c >= 1) & (c <= n_samples - 1)
    c, s = c[ok], s[ok]
    # one entry per location, the strongest
    order = np.lexsort((c, -s))
    seen: set[int] = set()
    keep: list[int] = []
    for i in order:
        if int(c[i]) not in seen:
            seen.add(int(c[i]))
            keep.append(int(c[i]))
        if len(keep) == n_boundaries:
            break
    chosen = sorted(keep)
    while len(chosen) < n_boundaries:  # pad: split the longest segment at its midpoint
        edges = [0] + chosen + [n_samples]
        lengths = np.diff(edges)
        j = int(np.argmax(lengths))
        chosen = sorted(chosen + [edges[j] + int(lengths[j]) // 2])
    return np.array(chosen, dtype=np.int64)


def peaks_above(score: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """The peak (argmax) of every maximal run of ``score > threshold``, and its height.

    This is the minimal rule that turns a thresholded signal into point detections — one per excursion — with no
    persistence test and no suppression window.
    """
    x = np.asarray(score, dtype=float).reshape(-1)
    above = x > threshold
    if not above.any():
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    padded = np.concatenate([[False], above, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    idx = np.array([a + int(np.argmax(x[a:b])) for a, b in zip(edges[0::2], edges[1::2])], dtype=np.int64)
    return idx, x[idx]


DetectorFn = Callable[..., Detection]
