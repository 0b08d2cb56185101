"""Learning a skill: segmentation (or a given one), one stitched primitive, the observation model, orientation.

:func:`learn_skill` runs :func:`core.segmentation.segment` (saliency, keyframes, HSMM, optional weight
calibration of Sec 2.2.4) and fits one stitched primitive (:mod:`core.primitives.stitching`) on the prepared
(smoothed) positions and the decoded boundaries; when the demonstrations carry orientations, also the per-phase
tangent-space orientation model (:mod:`core.primitives.orientation`) on the same boundaries and durations.  Both
models' envelopes are calibrated on the training demonstrations (:mod:`core.skill.envelopes`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from core.alignment import duration_statistics
from core.demos import Demonstration, PreparedDemonstration
from core.errors import ConfigurationError, DemonstrationError
from core.primitives.orientation import PhaseOrientationModel
from core.primitives.stitching import PRIMITIVES, PiecewiseLinear, StitchedDMP, StitchedGMR, StitchedProMP
from core.skill.envelopes import DEFAULT_CALIBRATION, Target, calibrate_target
from core.skill.observation import ObservationModel
from core.skill.skill import PREPROCESS_KEYS, Skill

__all__ = ["learn_skill", "fit_primitive", "fit_orientation"]


# A fit is many small dense problems (and the envelope calibration refits it K times): on a 2-core machine BLAS
# threads spinning against each other and against other processes cost several times the work itself.
_ONE_BLAS_THREAD = threadpool_limits.wrap(limits=1, user_api="blas")


@_ONE_BLAS_THREAD
def fit_primitive(
    kind: str,
    positions: Sequence[np.ndarray],
    boundaries: Sequence[np.ndarray],
    durations: np.ndarray,
    *,
    random_state: int = 0,
    **options: Any,
) -> StitchedProMP | StitchedGMR | StitchedDMP | PiecewiseLinear:
    """Fit one stitched generator ("promp", "gmr", "dmp" or the "linear" baseline) on aligned demonstrations.

    Parameters
    ----------
    kind : str
    positions : sequence of ndarray (T_m, d)
    boundaries : sequence of ndarray (N − 1,)
    durations : ndarray (N,)
        Mean phase durations (seconds) of the generation timeline.
    random_state : int
        Seed of the GMR's EM and of the DMP's Monte Carlo.
    **options
        Constructor options of the stitched class.
    """
    if kind == "linear":
        return PiecewiseLinear().fit(positions, boundaries, durations)
    if kind not in PRIMITIVES:
        raise ConfigurationError(f"primitive must be one of {sorted(PRIMITIVES)} (or 'linear'), got {kind!r}")
    cls = PRIMITIVES[kind]
    opts = dict(options)
    if kind in ("gmr", "dmp"):
        opts.setdefault("random_state", int(random_state))
    try:
        model = cls(**opts)
    except TypeError as exc:
        raise ConfigurationError(f"invalid option for the {kind} primitive: {exc}") from None
    return model.fit(positions, boundaries, durations)  # type: ignore[no-any-return]


def learn_skill(
    demos: Sequence[Demonstration] | Sequence[PreparedDemonstration],
    *,
    n_phases: int | str = "auto",
    primitive: str = "promp",
    learn_weights: bool = False,
    random_state: int = 0,
    executor: Any = None,
    progress: Callable[..., Any] | None = None,
    primitive_options: Mapping[str, Any] | None = None,
    segmentation: Any = None,
    orientation_options: Mapping[str, Any] | None = None,
    envelope_calibration: str | None = None,
    **options: Any,
) -> Skill:
    """Learn a skill from several demonstrations.

    Parameters
    ----------
    demos : sequence of Demonstration or PreparedDemonstration
    n_phases : int or "auto"
        N, or "auto" (BIC + AE selection, :mod:`core.selection`).
    primitive : {"promp", "gmr", "dmp"}
    learn_weights : bool
        Calibrate the saliency weights (Sec 2.2.4) before the final alignment.  Off by default: with the default
        observations (:mod:`core.segmentation`) the weights act only through the keyframe candidates of the
        initialisation, and on the dev suites of ``benchmarks.domains.phased`` CMA-ES returned the equal weights
        with an unchanged SOD after 25 evaluations, at 3–15× the time of the whole segmentation.  Turn it on
        with observations that include ``"saliency"``.
    random_state : int
        Seed of everything (HSMM restarts, CMA-ES, GMR EM, DMP Monte Carlo).
    executor : None, str or Executor
        Parallelises the N sweep and the calibration (:mod:`core.parallel`).
    progress : callable, optional
        ``progress(stage, **info)``; this function adds ``progress("primitive", kind=...)``.
    primitive_options : mapping, optional
        Constructor options of the stitched primitive (e.g. ``{"n_basis": 15}``).
    segmentation : core.segmentation.Segmentation, optional
        Reuse an existing segmentation of ``demos`` (the N, boundaries, weights and HSMM are taken from it).
    orientation_options : mapping, optional
        Options of the orientation model (e.g. ``{"n_basis": 10, "blend": 0.15}``), used when the demonstrations
        carry orientations.
    envelope_calibration : {"cross-validated", "student-t"}, optional
        How the envelopes' small-sample inflation is derived (:mod:`core.primitives.calibration`): from a
        leave-one-out over the training demonstrations (default for ProMP and GMR, M extra fits of the primitive
        and of the orientation model), or the exact Gaussian predictive (Student-t per axis, Hotelling jointly;
        the default for DMP, whose Monte-Carlo fit makes M refits costly).
    **options
        Passed to :func:`core.segmentation.segment` (``n_values``, ``observation``, ``keyframe_options``,
        ``preprocess_options``, HSMM options).

    Returns
    -------
    Skill
    """
    from core.segmentation import segment

    if primitive not in PRIMITIVES:
        raise ConfigurationError(f"primitive must be one of {sorted(PRIMITIVES)}, got {primitive!r}")
    seg = segmentation
    if seg is None:
        seg = segment(demos, n_phases, learn_weights=learn_weights, random_state=random_state, executor=executor,
                      progress=progress, **options)
    inputs = seg.inputs
    positions = [d.positions for d in inputs.demos]
    boundaries = [np.asarray(b, dtype=np.int64) for b in seg.boundaries]
    if len(positions) < 2:
        raise DemonstrationError("a skill needs at least two demonstrations to estimate its variability")
    stats_ = duration_statistics([p.shape[0] for p in positions], boundaries, inputs.dt)
    if progress is not None:
        progress("primitive", kind=primitive, n_phases=seg.n_phases)
    model = fit_primitive(primitive, positions, boundaries, stats_.mean, random_state=random_state,
                          **dict(primitive_options or {}))
    method = envelope_calibration or ("student-t" if primitive == "dmp" else DEFAULT_CALIBRATION)
    if progress is not None:
        progress("envelope", kind=primitive, calibration=method)
    model.calibration_ = calibrate_target(  # type: ignore[union-attr]
        Target("position", primitive, positions, boundaries, inputs.dt, random_state, dict(primitive_options or {})),
        method=method)
    orientation = None
    quats = [d.orientations for d in inputs.demos]
    if any(q is not None for q in quats):
        if progress is not None:
            progress("orientation", kind=orientation_kind(primitive), n_phases=seg.n_phases)
        orientation = fit_orientation(primitive, quats, boundaries, stats_.mean,  # type: ignore[arg-type]
                                      random_state=random_state, **dict(orientation_options or {}))
        orientation.calibration_ = calibrate_target(
            Target("orientation", orientation_kind(primitive), quats, boundaries, inputs.dt,  # type: ignore[arg-type]
                   random_state, dict(orientation_options or {})), method=method)
    observation = ObservationModel.from_training(inputs.demos, inputs.observation, np.asarray(seg.weights))
    calibration = seg.calibration.to_dict() if getattr(seg, "calibration", None) is not None else None
    pre = dict(options.get("preprocess_options") or {})
    return Skill(
        primitive=primitive,
        model=model,  # type: ignore[arg-type]
        dt=inputs.dt,
        durations=list(seg.durations),
        phase_durations=stats_.mean,
        weights=np.asarray(seg.weights, dtype=float),
        boundaries=boundaries,
        hsmm=seg.model,
        observation=observation,
        preprocess_options={k: pre[k] for k in PREPROCESS_KEYS if k in pre},
        calibration=calibration,
        training={"names": [d.name for d in inputs.demos], "lengths": [d.n_samples for d in inputs.demos],
                  "random_state": int(random_state)},
        orientation=orientation,
    )


def orientation_kind(primitive: str) -> str:
    """The orientation model of a skill: ProMP for a ProMP skill, GMR for GMR and DMP skills."""
    return "promp" if primitive == "promp" else "gmr"


@_ONE_BLAS_THREAD
def fit_orientation(
    primitive: str,
    orientations: Sequence[np.ndarray],
    boundaries: Sequence[np.ndarray],
    durations: np.ndarray,
    *,
    random_state: int = 0,
    **options: Any,
) -> PhaseOrientationModel:
    """Fit the per-phase tangent-space orientation model (:mod:`core.primitives.orientation`).

    Parameters
    ----------
    primitive : str
        The skill's primitive (chooses the orientation model, :func:`orientation_kind`).
    orientations : sequence of ndarray (T_m, 4)
    boundaries : sequence of ndarray (N − 1,)
    durations : ndarray (N,)
    random_state : int
    **options
        Constructor options of :class:`~core.primitives.orientation.PhaseOrientationModel`.
    """
    try:
        model = PhaseOrientationModel(orientation_kind(primitive), random_state=int(random_state), **options)
    except TypeError as exc:
        raise ConfigurationError(f"invalid orientation option: {exc}") from None
    return model.fit(orientations, boundaries, durations)


