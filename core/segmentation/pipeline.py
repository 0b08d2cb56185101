"""segment(): demonstrations → phases — inputs, model order (:mod:`core.selection`), optional weight calibration
(:mod:`core.segmentation.calibration`), the alignment at N*, and the documented boundary instants
(:mod:`core.boundaries`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.boundaries import boundary_instants
from core.demos import Demonstration, PreparedDemonstration
from core.errors import ConfigurationError
from core.features import validate_weights
from core.hsmm import HSMM
from core.keyframes import Keyframes
from core.segmentation.alignment import Alignment, align, hsmm_defaults, refined_onsets
from core.segmentation.calibration import calibrate_weights
from core.segmentation.initialisation import PieceTable, initial_boundaries, keyframes_for
from core.segmentation.inputs import (
    DEFAULT_OBSERVATION,
    EQUAL_WEIGHTS,
    SegmentationInputs,
    build_inputs,
)
from core.selection import (
    DEFAULT_N_VALUES,
    SelectionResult,
    common_decimation,
    select_n_phases,
    with_common_decimation,
)

__all__ = [
    "PhaseDuration",
    "Segmentation",
    "segment",
    "SELECTION_COVARIANCE",
    "SELECTION_CORRELATION_S",
    "SELECTION_MIN_SEPARATION",
    "SELECTION_TRANSITION_RATIO",
    "SELECTION_MAX_COLLAPSED",
    "SELECTION_COLLAPSE_FACTOR",
    "SELECTION_RULE",
]

#: The N sweep of ``n_phases="auto"``: diagonal covariances, the effective-sample BIC's correlation time (s), the
#: smallest separation of a brief phase from its neighbours (:func:`core.selection.state_separation`, in pooled
#: standard deviations; a phase is brief when its median duration is under ``SELECTION_TRANSITION_RATIO`` × the
#: shorter of its neighbours', :func:`core.selection.transition_separation`) and the skipped-state limit (a
#: candidate is refused when one of its states lasts at most ``SELECTION_COLLAPSE_FACTOR`` × D_min in more than
#: ``SELECTION_MAX_COLLAPSED`` of the demonstrations, :func:`core.selection.collapsed_fraction`).  With full
#: covariances the parameter count per phase grows with the square of the observation width (force channels) and
#: BIC_eff under-selects.  The five numbers are the best
#: cell of the grid that ``benchmarks.selection_study`` measures on dev seeds of every family of
#: ``benchmarks.domains.phased`` and of the paper's simulators (``docs/selection_study.json``;
#: ``tests/test_selection_study.py`` fails when they stop being the best).  ``SELECTION_RULE`` is them as keyword
#: arguments of :func:`core.selection.select_n_phases`.
SELECTION_COVARIANCE = "diag"
SELECTION_CORRELATION_S = 0.25
SELECTION_MIN_SEPARATION = 2.5
SELECTION_TRANSITION_RATIO: float | None = 0.5
SELECTION_MAX_COLLAPSED: float | None = 0.3
SELECTION_COLLAPSE_FACTOR = 1.5
SELECTION_RULE: dict[str, Any] = dict(
    correlation_time=SELECTION_CORRELATION_S,
    min_separation=SELECTION_MIN_SEPARATION,
    transition_ratio=SELECTION_TRANSITION_RATIO,
    max_collapsed=SELECTION_MAX_COLLAPSED,
    collapse_factor=SELECTION_COLLAPSE_FACTOR,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PhaseDuration:
    """Fitted duration distribution of one phase, in samples and seconds."""

    family: str
    params: dict[str, Any]
    mean_samples: float
    std_samples: float
    mean_s: float
    std_s: float


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Result of :func:`segment`.

    Attributes
    ----------
    n_phases : int
    boundaries : list of ndarray (N − 1,) int   the documented instants (:mod:`core.boundaries`): first
                                                samples of phases 2..N
    onsets : list of ndarray (N − 1,) int       the other instant of every boundary (where a transport's
                                                motion leaves rest, :func:`core.boundaries.rest_departure`;
                                                equal to ``boundaries`` elsewhere)
    keyframes : list of Keyframes
    weights : ndarray (4,)
    durations : list of PhaseDuration         one per phase
    selection : SelectionResult or None       the N-curves when ``n_phases="auto"``
    model : HSMM
    inputs : SegmentationInputs
    alignment : Alignment
    calibration : object or None              what :func:`core.segmentation.calibration.calibrate_weights` returned
    """

    n_phases: int
    boundaries: list[np.ndarray]
    onsets: list[np.ndarray]
    keyframes: list[Keyframes]
    weights: np.ndarray
    durations: list[PhaseDuration]
    selection: SelectionResult | None
    model: HSMM
    inputs: SegmentationInputs
    alignment: Alignment = field(repr=False)
    calibration: Any = field(default=None, repr=False)


def _phase_durations(model: HSMM, dt: float) -> list[PhaseDuration]:
    return [
        PhaseDuration(
            family=d["family"],
            params=dict(d["parameters"], step_samples=d["step_samples"]),
            mean_samples=d["mean_samples"],
            std_samples=d["std_samples"],
            mean_s=d["mean_s"],
            std_s=d["std_s"],
        )
        for d in model.describe_durations(dt)
    ]


def segment(
    demos: Sequence[Demonstration] | Sequence[PreparedDemonstration] | SegmentationInputs,
    n_phases: int | str = "auto",
    *,
    weights: np.ndarray | Sequence[float] | None = None,
    learn_weights: bool = False,
    random_state: int | None = 0,
    executor: Any = None,
    progress: Callable[..., Any] | None = None,
    n_values: Sequence[int] = DEFAULT_N_VALUES,
    observation: Sequence[str] = DEFAULT_OBSERVATION,
    keyframe_options: dict[str, Any] | None = None,
    preprocess_options: dict[str, Any] | None = None,
    keyframe_init: str = "change-points",
    refine_onsets: bool = False,
    refine_boundaries: bool = True,
    selection_criterion: str = "effective-bic",
    **hsmm_options: Any,
) -> Segmentation:
    """Demonstrations → phases: prepare, saliency, keyframes, HSMM alignment, selection of N, optional w
    learning.

    Parameters
    ----------
    demos : list of Demonstration / PreparedDemonstration, or a SegmentationInputs from :func:`build_inputs`
    n_phases : int or "auto"
        N, or "auto" to choose N ∈ ``n_values`` by ``selection_criterion`` (:mod:`core.selection`).
    weights : array_like (4,), optional
        Saliency weights w; equal weights when None (ignored when ``learn_weights``).
    learn_weights : bool
        Calibrate w by :func:`core.segmentation.calibration.calibrate_weights` (with "auto": select N with equal
        weights, learn w at N*, realign).
    random_state : int or None
        Seed of the HSMM restarts and of the calibration.
    executor : object with ``map(fn, items) -> list``, optional
        Parallelises the N sweep and the calibration; serial when None.
    progress : callable, optional
        ``progress(stage, **info)`` for "selection", "calibration" (from the calibrator), "init"/"em" (HSMM).
    observation, keyframe_options, preprocess_options
        See :func:`build_inputs`, :func:`core.keyframes.extract_keyframes` and :func:`core.demos.prepare`.
    keyframe_init : {"change-points", "least-squares", "equal-split"}
        How the keyframes become initial boundaries (module docstring).
    refine_onsets : bool
        Move every dwell ↔ move boundary to the movement's onset or end (:func:`core.onsets.refine_onsets`;
        ``boundaries`` are then the refined ones, ``alignment.boundaries`` stay the Viterbi ones).  Off by default:
        it helps on dwell-and-move demonstrations and can hurt on continuous ones (evidence in core/onsets.py).
    selection_criterion : {"effective-bic", "j"}
        How N is chosen with "auto": the effective-sample BIC (diagonal covariances in the sweep, correlation
        time ``SELECTION_CORRELATION_S``, candidates with a transitional or a skipped phase refused:
        ``SELECTION_RULE``) or the paper's
        J(N) = ÃE + B̃IC (:mod:`core.selection`); the alignment at N* then uses the caller's HSMM options (full
        covariances by default).
    refine_boundaries : bool
        Turn the Viterbi boundaries into the documented instants of :mod:`core.boundaries` (the covered-fraction
        rule at transports; on by default).  Off: ``boundaries`` and ``onsets`` are the
        Viterbi boundaries.
    **hsmm_options
        Keyword arguments of :class:`core.hsmm.HSMM`.
    """
    if isinstance(demos, SegmentationInputs):
        inputs = demos
    else:
        inputs = build_inputs(demos, observation=observation, **dict(preprocess_options or {}))
    kf_options = dict(keyframe_options or {})
    auto = isinstance(n_phases, str)
    if auto and n_phases != "auto":
        raise ConfigurationError(f"n_phases must be a positive integer or 'auto', got {n_phases!r}")
    n_max = max(int(n) for n in n_values) if auto else int(n_phases)
    hsmm_options = hsmm_defaults(inputs, n_max, dict(hsmm_options, random_state=random_state))
    if auto:
        # one EM run per candidate N: from the change-point initialisation the restarts (equal split, jitter)
        # changed the mean dev F1 by 0.001 and cost 3× the sweep's time; pass n_init to restart anyway
        hsmm_options.setdefault("n_init", 1)
    w0 = EQUAL_WEIGHTS.copy() if (weights is None or learn_weights) else validate_weights(weights)
    selection: SelectionResult | None = None
    alignment: Alignment | None = None
    if auto:
        scores = inputs.saliency(w0)
        keyframes = keyframes_for(inputs, scores, kf_options)
        observations = inputs.observations(w0, scores=scores)

        tables: dict[int, PieceTable] = {}

        def init_for(n: int) -> list[np.ndarray]:  # up to n_max + 1: the merge source of the largest N
            return initial_boundaries(
                inputs, keyframes, n, int(hsmm_options["min_duration"]), keyframe_init, tables, n_max + 1
            )

        # one decimation for the sweep, its second starts and the alignment at N* (core.selection)
        hsmm_options = with_common_decimation(hsmm_options, inputs.lengths, min(int(n) for n in n_values))
        # the sweep fits diagonal covariances unless the caller chose one (module docstring of core.selection)
        sweep_options = dict(hsmm_options)
        sweep_options.setdefault("covariance", SELECTION_COVARIANCE)
        rule = dict(SELECTION_RULE)
        if selection_criterion != "effective-bic":
            rule["correlation_time"] = 0.0
        aligned: dict[int, Alignment] = {}

        def second_start(n: int) -> list[np.ndarray]:  # the full alignment's search, kept in case N* = n
            aligned[n] = align(
                inputs, w0, n, keyframe_options=kf_options, callback=progress, keyframe_init=keyframe_init,
                **hsmm_options,
            )
            return list(aligned[n].boundaries)

        selection = select_n_phases(
            observations,
            n_values,
            dt=inputs.dt,
            init_boundaries=init_for,
            hsmm_options=sweep_options,
            executor=executor,
            progress=progress,
            criterion=selection_criterion,
            restart=second_start,
            **rule,
        )
        n_star = selection.best
        hsmm_options.setdefault("decimation", selection.candidate(n_star).model.decimation_)
        if not learn_weights and n_star in aligned:
            alignment = aligned[n_star]
        elif not learn_weights and sweep_options["covariance"] == hsmm_options.get("covariance", "full"):
            cand = selection.candidate(n_star)
            alignment = Alignment(
                boundaries=cand.boundaries,
                model=cand.model,
                keyframes=keyframes,
                init_boundaries=init_for(n_star),
                paths=[cand.model.decode(X) for X in observations],
                weights=w0,
                n_phases=n_star,
                log_likelihood=cand.log_likelihood,
            )
    else:
        n_star = int(n_phases)
    calibration = None
    w = w0
    if learn_weights:
        # the objective scores the pipeline w* is used in: the caller's HSMM and keyframe options, the same
        # initialisation rule, and one decimation for every candidate w (and for the final alignment)
        hsmm_options.setdefault(
            "decimation", common_decimation(inputs.lengths, n_star, int(hsmm_options.get("duration_budget", 256)))
        )
        objective_options = dict(hsmm_options, keyframe_init=keyframe_init)
        objective_options.pop("n_init", None)  # the objective's own restarts (DEFAULT_OBJECTIVE_HSMM_OPTIONS)
        calibration = calibrate_weights(
            inputs,
            n_star,
            random_state=random_state,
            executor=executor,
            progress=progress,
            keyframe_options=kf_options,
            hsmm_options=objective_options,
        )
        w = validate_weights(calibration.weights)
    if alignment is None:
        alignment = align(
            inputs,
            w,
            n_star,
            keyframe_options=kf_options,
            callback=progress,
            keyframe_init=keyframe_init,
            **hsmm_options,
        )
    model = alignment.model
    boundaries, onset_instants = alignment.boundaries, alignment.boundaries
    if refine_boundaries:
        pairs = [boundary_instants(d.positions, b) for d, b in zip(inputs.demos, alignment.boundaries)]
        boundaries, onset_instants = [p[0] for p in pairs], [p[1] for p in pairs]
    if refine_onsets:  # the older, opt-in rule: replaces the covered-fraction instants
        boundaries = refined_onsets(inputs.demos, alignment.boundaries)
        onset_instants = boundaries
    return Segmentation(
        n_phases=n_star,
        boundaries=boundaries,
        onsets=onset_instants,
        keyframes=alignment.keyframes,
        weights=w,
        durations=_phase_durations(model, inputs.dt),
        selection=selection,
        model=model,
        inputs=inputs,
        alignment=alignment,
        calibration=calibration,
    )
