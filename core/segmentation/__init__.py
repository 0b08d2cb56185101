"""Demonstrations → phases: the glue of Sec 2.2–2.3 (pre-processing, saliency, keyframes, HSMM, selection).

The package is split so that the weight calibration of Sec 2.2.4 can re-run only what depends on w
(:mod:`~core.segmentation.inputs`, :mod:`~core.segmentation.initialisation`, :mod:`~core.segmentation.alignment`,
:mod:`~core.segmentation.pipeline`):

1. :func:`build_inputs` (once): :func:`core.demos.prepare` on all demonstrations, the kinematic feature
   streams of :func:`core.features.kinematic_features`, and the w-independent observation columns,
   standardised.
2. :func:`align` (once per candidate w, what an SOD objective calls): saliency Score(t; w) (Eq 6), keyframes
   (:func:`core.keyframes.extract_keyframes`), initial boundaries from the keyframes, joint-EM HSMM (Eq 12–17)
   and Viterbi boundaries per demonstration.
3. :func:`segment`: the whole chain, with model selection over N (:mod:`core.selection`) and optional weight
   learning (:func:`core.segmentation.calibration.calibrate_weights`).
4. :func:`segment_recurrent` (:mod:`~core.segmentation.recurrent`): tasks whose phases recur (wiping strokes),
   K kinds of phase in an ergodic HSMM instead of N phases in order.

Observations o_t (Sec 2.3.1: "kinematic descriptors … and any available modalities (pose, …)"; our choice,
configurable with ``observation=``). Available parts: ``"positions"`` (smoothed P̃, d columns), ``"motion"``
(:func:`motion_columns`: log speed, path rate and net rate over ±0.15 s — what tells holding, working in place and
transporting apart, whatever the velocity profile), ``"velocity"`` (the central-difference velocity of P̃, d
columns: the heading that tells one transport from another), ``"angular"`` (the world-frame angular velocity of the
demonstrations' orientations, when they have any — never raw quaternion components, so q and −q give the same
columns), ``"orientation"`` (the rotation vectors log(q̄⁻¹ q) of the orientations about each demonstration's
Karcher mean q̄: a turn of the tool in place changes them for good, while the angular velocity only blips),
``"features"`` (the four min–max-normalised descriptors speed, acceleration, curvature, DCR), ``"speed"``
(only the first of them), ``"saliency"`` (the fused Score(t; w)) and ``"channels"`` (the demonstrations' extra
channels, e.g. force). Every column is standardised with the mean and standard deviation pooled over all
demonstrations (so demonstrations stay comparable; a constant column gets std 1); :func:`observation_columns` is the
one place the raw columns are made. The default, ``("motion", "velocity", "angular", "orientation", "channels")``,
is translation-invariant (a demonstration done 15 cm further left is the same task), and a phase that only a
channel or the orientation shows (a press, a gripper, a turn in place) is visible. Positions are not in the
default because demonstrations of one task rarely happen at the same place; add them (``("positions", "velocity")``)
when phases differ by place rather than by motion — continuous moves through waypoints with no dwell, where the motion
columns split every move at its speed ramps. All four
descriptors *and* the saliency would make the saliency an exact linear combination of other columns (a singular full
covariance held up only by the δI floor), so if you add "features", leave out "saliency" or use
``covariance="diag"``. Without "saliency" among the observations the weights w act only through the keyframe
candidates of the initialisation.

Initial boundaries (:func:`keyframe_boundaries`).  ``keyframe_init="change-points"`` (the default): for each
demonstration the N − 1 boundaries of the optimal N-piece least-squares segmentation of its w-independent
observation columns (no piece shorter than D_min), over the candidates keyframes ∪ a uniform grid of at most 100
points — an exact dynamic programme, the hard-assignment, isotropic version of the Gaussian emission fit that EM
then refines.  ``"least-squares"``: the same over the keyframes alone.  ``"equal-split"`` (and whenever there are
no w-independent columns): the keyframes closest (in total absolute distance) to the equal-split positions
k·T/N, k = 1..N − 1.  With fewer than N − 1 keyframes the missing boundaries are the equal-split positions farthest
from every keyframe.  :class:`core.hsmm.HSMM` also restarts once from the equal split (``equal_split_restart``)
and keeps the restart with the best likelihood.  EM then refines all boundaries jointly.  :func:`align` also
fits once from the consensus of the best-agreeing half of the demonstrations (:func:`~core.segmentation.alignment.
consensus_fit`: a model fitted to the half whose starts lie closest to the median, Viterbi-decoded on every
demonstration, then EM on all) and keeps the likelier fit — per-demonstration change points are sometimes a
whole phase off, and EM from them then drags the well started demonstrations along.  It also restarts from
every demonstration's template of fractions (:func:`~core.segmentation.alignment.template_fit`) and, from the
likeliest fit, by merging two neighbouring phases and cutting another in two
(:func:`~core.segmentation.alignment.split_merge_fit`, kept only if likelier and no more squeezed).  Two more restarts
at N given were measured on the dev suites and are not used — one from the merged (N + 1)-state fit, one from a
diagonal-covariance fit's boundaries (the second also hurt the real wiping labels): in both, likelier fits had
worse boundaries.

Boundary instants.  The Viterbi boundaries are turned into the documented instants of :mod:`core.boundaries`
(``refine_boundaries=True``, the default): a boundary into / out of a transport is the first sample at which it
has covered 2 % / 98 % of its way; ``Segmentation.onsets`` holds the other instant (where the motion leaves rest:
the change point of a two-regime fit of the covered fraction, :func:`core.boundaries.rest_departure`).
``benchmarks.segmentation_report`` measures all of it against per-demonstration change-point peers on dev and
test seeds.

Shortest phase.  Unless ``min_duration`` is given, the HSMM gets D_min = δ = max(5 frames, 0.2 s)
(:func:`core.metrics.boundary_tolerance`, the resolution at which boundaries are scored), capped at
T_min / (2 N_max) so that every candidate N stays feasible.  A phase is a macro-action: without D_min the
5–10-sample acceleration ramps between dwells (widened by the Savitzky–Golay smoothing, and salient by
construction) become phases of their own, BIC keeps falling and the selected N over-segments; on data
sampled from a known 4-phase HSMM, N* is 7 without D_min and 4 with it.  Ramps longer than D_min are what the
N sweep's transitional-phase rule refuses when they are brief (:mod:`core.selection`, ``min_separation`` and
``transition_ratio``); states that some demonstrations squeeze to D_min are what its skipped-state rule refuses
(``max_collapsed``).

Onset refinement (``segment(refine_onsets=True)``, off by default, the older rule): :mod:`core.onsets` moves
dwell ↔ move boundaries onto the movement's onset by a local polynomial fit of the Viterbi boundaries; it replaces
the covered-fraction instants when on.

Learning w with automatic N (``segment(n_phases="auto", learn_weights=True)``): N* is selected with equal
weights w = (¼, ¼, ¼, ¼) first (the weights change the saliency, not the number of macro-actions), then w is
calibrated at N*, then the demonstrations are re-aligned with the learned w at N*.
"""

from core.segmentation.alignment import Alignment, align, refined_onsets
from core.segmentation.initialisation import KEYFRAME_INITS, keyframe_boundaries
from core.segmentation.inputs import (
    DEFAULT_OBSERVATION,
    EQUAL_WEIGHTS,
    MOTION_WINDOW_S,
    OBSERVATION_PARTS,
    SegmentationInputs,
    build_inputs,
    motion_columns,
    observation_columns,
)
from core.segmentation.pipeline import PhaseDuration, Segmentation, segment
from core.segmentation.recurrent import RecurrentSegmentation, segment_recurrent

__all__ = [
    "OBSERVATION_PARTS",
    "DEFAULT_OBSERVATION",
    "EQUAL_WEIGHTS",
    "MOTION_WINDOW_S",
    "KEYFRAME_INITS",
    "SegmentationInputs",
    "Alignment",
    "PhaseDuration",
    "Segmentation",
    "build_inputs",
    "motion_columns",
    "observation_columns",
    "keyframe_boundaries",
    "align",
    "refined_onsets",
    "segment",
    "RecurrentSegmentation",
    "segment_recurrent",
]
