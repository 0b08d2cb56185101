"""Latent-level baselines and the full method, all through the pipeline's own front-end and alignment.

Every method here runs :func:`core.segmentation.align` — saliency Score(t; w) (Eq 6), keyframes
(:func:`core.keyframes.extract_keyframes`: quantile candidates, persistence, NMS), keyframe-initialised joint EM
and Viterbi — on the same :class:`core.segmentation.SegmentationInputs` (same pre-processing, same observations,
same EM initialisation and stopping rule, same seed).  They differ only in the switches of Sec 3.4 / Table 6:

========================================  ==============  ===========  ===========  ==========
method                                    weights         persistence  NMS          durations
========================================  ==============  ===========  ===========  ==========
Multi-feat + TDA/NMS + HMM (baseline 4)   equal           yes          yes          geometric
Full method (w* + TDA/NMS + HSMM)         learned w*      yes          yes          gamma
ablation: no TDA (NMS only)               w*              no           yes          gamma
ablation: no NMS (TDA only)               w*              yes          no           gamma
ablation: fixed equal weights             equal           yes          yes          gamma
ablation: HMM in place of HSMM            w*              yes          yes          geometric
========================================  ==============  ===========  ===========  ==========

"HMM" is the explicit-duration model with the geometric duration family, ``core.hsmm.HSMM(duration="geometric")``:
with left-to-right topology and a geometric dwell law it is exactly a left-to-right HMM whose self-transition
probability is the geometric parameter.  w* is learned once per suite by
:func:`core.segmentation.calibration.calibrate_weights` at the given N and reused by the ablations that keep it
(so an ablation changes one switch only).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from benchmarks.baselines.base import Detection, check_inputs
from core.demos import PreparedDemonstration
from core.segmentation import EQUAL_WEIGHTS, SegmentationInputs, align, build_inputs

__all__ = ["pipeline_detector", "hmm_baseline", "learn_weights", "ABLATIONS"]

ABLATIONS: dict[str, dict[str, Any]] = {
    "No TDA (NMS only)": {"keyframe_options": {"use_persistence": False}},
    "No NMS (TDA only)": {"keyframe_options": {"use_nms": False}},
    "Fixed equal weights (no w*)": {"weights": "equal"},
    "HMM in place of HSMM": {"duration": "geometric"},
}


def _inputs(prepared: Sequence[PreparedDemonstration] | SegmentationInputs) -> SegmentationInputs:
    if isinstance(prepared, SegmentationInputs):
        return prepared
    return build_inputs(check_inputs(prepared, 1))


def pipeline_detector(
    prepared: Sequence[PreparedDemonstration] | SegmentationInputs,
    n_phases: int,
    *,
    weights: np.ndarray | Sequence[float] | None = None,
    duration: str = "gamma",
    keyframe_options: dict[str, Any] | None = None,
    random_state: int = 0,
    name: str = "pipeline",
    **hsmm_options: Any,
) -> Detection:
    """Front-end + alignment with the given switches; boundaries are the Viterbi boundaries.

    Parameters
    ----------
    prepared : sequence of PreparedDemonstration, or SegmentationInputs (to reuse cached features)
    n_phases : int
    weights : array_like (4,), optional
        Saliency weights (equal when None).
    duration : str
        HSMM duration family (``"geometric"`` = HMM).
    keyframe_options : dict, optional
        ``use_persistence`` / ``use_nms`` switches of :func:`core.keyframes.extract_keyframes`.
    random_state : int
    name : str
    **hsmm_options
        Further :class:`core.hsmm.HSMM` options (left-to-right topology is the default).

    Returns
    -------
    Detection
        ``keyframes`` are the front-end keyframes; ``extra["alignment"]`` the :class:`core.segmentation.Alignment`.
    """
    inputs = _inputs(prepared)
    w = EQUAL_WEIGHTS if weights is None else np.asarray(weights, dtype=float)
    al = align(
        inputs,
        w,
        int(n_phases),
        keyframe_options=dict(keyframe_options or {}),
        duration=duration,
        random_state=random_state,
        **hsmm_options,
    )
    bounds = [np.asarray(b, dtype=np.int64) for b in al.boundaries]
    return Detection(
        name,
        bounds,
        [b.copy() for b in bounds],
        [np.asarray(k.indices, dtype=np.int64) for k in al.keyframes],
        {"alignment": al, "weights": w, "duration": duration},
    )


def hmm_baseline(
    prepared: Sequence[PreparedDemonstration] | SegmentationInputs, n_phases: int, *, random_state: int = 0
) -> Detection:
    """Baseline 4: multi-feature (equal weights) + persistence/NMS + HMM (geometric durations)."""
    return pipeline_detector(
        prepared,
        n_phases,
        weights=None,
        duration="geometric",
        random_state=random_state,
        name="Multi-feat + TDA/NMS + HMM",
    )


def learn_weights(
    inputs: SegmentationInputs, n_phases: int, *, random_state: int = 0, executor: Any = None, **options: Any
) -> tuple[np.ndarray, Any]:
    """w* by :func:`core.segmentation.calibration.calibrate_weights` (label-free, SOD on the simplex, CMA-ES).

    ``options`` go to the calibrator (e.g. ``max_evaluations``).  Returns (w*, the calibration result).
    """
    from core.segmentation.calibration import calibrate_weights

    cal = calibrate_weights(
        inputs, int(n_phases), random_state=random_state, executor=executor, progress=None, **options
    )
    return np.asarray(cal.weights, dtype=float), cal
