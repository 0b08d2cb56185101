"""One alignment for one w and one N (what the weight calibration evaluates): saliency, keyframes, the initial
boundaries, joint-EM HSMM (Eq 12–17) and the Viterbi boundaries of every demonstration.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from core import onsets
from core.demos import PreparedDemonstration
from core.errors import ConfigurationError
from core.features import validate_weights
from core.hsmm import HSMM, HSMMPath
from core.keyframes import Keyframes
from core.metrics import boundary_tolerance
from core.segmentation.initialisation import initial_boundaries, keyframes_for
from core.segmentation.inputs import EQUAL_WEIGHTS, SegmentationInputs

__all__ = ["Alignment", "align", "hsmm_defaults", "refined_onsets"]


@dataclass(frozen=True, eq=False)
class Alignment:
    """Result of :func:`align` for one w and one N.

    Attributes
    ----------
    boundaries : list of ndarray (N − 1,) int   Viterbi boundaries per demonstration (first samples of phases
    2..N)
    model : HSMM                                the fitted model
    keyframes : list of Keyframes               per demonstration, from Score(t; w)
    init_boundaries : list of ndarray (N − 1,)  the keyframe-based initial segmentation
    paths : list of HSMMPath                    full Viterbi decodings
    weights : ndarray (4,)
    n_phases : int
    log_likelihood : float                      L(Θ) of Eq (12) at convergence
    """

    boundaries: list[np.ndarray]
    model: HSMM
    keyframes: list[Keyframes]
    init_boundaries: list[np.ndarray]
    paths: list[HSMMPath]
    weights: np.ndarray
    n_phases: int
    log_likelihood: float


def hsmm_defaults(inputs: SegmentationInputs, n_max: int, options: dict[str, Any]) -> dict[str, Any]:
    """HSMM options with the default shortest phase D_min (module docstring)."""
    out = dict(options)
    if "min_duration" not in out:
        out["min_duration"] = max(1, min(boundary_tolerance(inputs.dt), min(inputs.lengths) // (2 * n_max)))
    return out


def align(
    inputs: SegmentationInputs,
    weights: np.ndarray | Sequence[float] | None = None,
    n_phases: int = 6,
    *,
    keyframe_options: dict[str, Any] | None = None,
    callback: Callable[..., Any] | None = None,
    keyframe_init: str = "change-points",
    **hsmm_options: Any,
) -> Alignment:
    """Align all demonstrations for one weight vector w and one N (what an SOD objective evaluates).

    Parameters
    ----------
    inputs : SegmentationInputs
        From :func:`build_inputs`.
    weights : array_like (4,), optional
        Simplex weights w (equal weights when None).
    n_phases : int
        N.
    keyframe_options : dict, optional
        Keyword arguments of :func:`core.keyframes.extract_keyframes`.
    callback : callable, optional
        Passed to :meth:`core.hsmm.HSMM.fit` (``callback(stage, **info)``).
    keyframe_init : {"change-points", "least-squares", "equal-split"}
        How N − 1 of the keyframes become the initial boundaries (module docstring).
    **hsmm_options
        Keyword arguments of :class:`core.hsmm.HSMM` (topology, duration, n_init, random_state, ...).
    """
    if not isinstance(n_phases, int | np.integer) or n_phases < 1:
        raise ConfigurationError(f"n_phases must be a positive integer, got {n_phases!r}")
    w = EQUAL_WEIGHTS.copy() if weights is None else validate_weights(weights)
    scores = inputs.saliency(w)
    keyframes = keyframes_for(inputs, scores, dict(keyframe_options or {}))
    observations = inputs.observations(w, scores=scores)
    options = hsmm_defaults(inputs, int(n_phases), hsmm_options)
    init = initial_boundaries(inputs, keyframes, int(n_phases), int(options["min_duration"]), keyframe_init)
    model = HSMM(int(n_phases), **options).fit(observations, init_boundaries=init, callback=callback)
    paths = [model.decode(X) for X in observations]
    return Alignment(
        boundaries=[p.boundaries for p in paths],
        model=model,
        keyframes=keyframes,
        init_boundaries=init,
        paths=paths,
        weights=w,
        n_phases=int(n_phases),
        log_likelihood=float(model.log_likelihood_),
    )


def refined_onsets(
    demos: Sequence[PreparedDemonstration], boundaries: Sequence[np.ndarray]
) -> list[np.ndarray]:
    """:func:`core.onsets.refine_onsets` of every demonstration's boundaries, on its smoothed positions and speed."""
    return [
        onsets.refine_onsets(d.positions, b, speed=np.linalg.norm(d.velocity, axis=1))
        for d, b in zip(demos, boundaries)
    ]
