"""Signal-level baselines of Sec 3.4 (i): a saliency stream cut by a quantile threshold.

1. :func:`curvature_quantile` — the single normalised curvature stream κ̃(t) (Eq 4, from
   :func:`core.features.kinematic_features`) thresholded at its ``quantile``-th quantile.
2. :func:`equal_weights` — the four normalised features fused with equal weights w = (¼, ¼, ¼, ¼) (Eq 6), the
   same threshold; *no* persistence simplification and *no* non-maximum suppression.

A detection is the peak of each maximal run above the threshold (:func:`benchmarks.baselines.base.peaks_above`),
its strength the peak height; the raw detections are reduced to N − 1 by
:func:`benchmarks.baselines.base.reduce_to`.  The default quantile 0.9 lies in the paper's grid [0.60, 0.95];
it is fixed, not tuned per suite.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from benchmarks.baselines.base import Detection, check_inputs, peaks_above, reduce_to
from core.demos import PreparedDemonstration
from core.features import FEATURE_NAMES, fuse, kinematic_features

__all__ = ["curvature_quantile", "equal_weights", "threshold_detector"]

EQUAL = np.full(4, 0.25)


def threshold_detector(
    prepared: Sequence[PreparedDemonstration],
    n_phases: int,
    *,
    weights: np.ndarray,
    quantile: float = 0.9,
    name: str = "threshold",
) -> Detection:
    """Fuse the normalised features with ``weights``, threshold at ``quantile``, one detection per excursion.

    Parameters
    ----------
    prepared : sequence of PreparedDemonstration
    n_phases : int
    weights : ndarray (4,)
        Simplex weights in ``core.features.FEATURE_NAMES`` order.
    quantile : float
        Threshold quantile of each demonstration's own score.
    name : str

    Returns
    -------
    Detection
    """
    demos = check_inputs(prepared, n_phases)
    bounds, cands = [], []
    for d in demos:
        feats = kinematic_features(d.positions, d.dt)
        score = fuse(feats.normalised, weights)
        idx, height = peaks_above(score, float(np.quantile(score, quantile)))
        cands.append(idx)
        bounds.append(reduce_to(idx, height, n_phases - 1, d.n_samples))
    return Detection(
        name, bounds, cands, [c.copy() for c in cands], {"quantile": quantile, "weights": np.asarray(weights)}
    )


def curvature_quantile(
    prepared: Sequence[PreparedDemonstration], n_phases: int, *, quantile: float = 0.9
) -> Detection:
    """Baseline 1: single-feature curvature + quantile threshold."""
    w = np.zeros(4)
    w[FEATURE_NAMES.index("curvature")] = 1.0
    return threshold_detector(prepared, n_phases, weights=w, quantile=quantile, name="Curvature + quantile")


def equal_weights(
    prepared: Sequence[PreparedDemonstration], n_phases: int, *, quantile: float = 0.9
) -> Detection:
    """Baseline 2: multi-feature equal weights, no persistence, no NMS."""
    return threshold_detector(
        prepared, n_phases, weights=EQUAL, quantile=quantile, name="Multi-feat (equal), no TDA/NMS"
    )
