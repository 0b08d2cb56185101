"""Demonstrations → phases: the glue of Sec 2.2–2.3 (pre-processing, saliency, keyframes, HSMM, selection).

The pipeline is split so that the weight calibration of Sec 2.2.4 can re-run only what depends on w:

1. :func:`build_inputs` (once): :func:`core.demos.prepare` on all demonstrations, the kinematic feature
   streams of :func:`core.features.kinematic_features`, and the w-independent observation columns,
   standardised.
2. :func:`align` (once per candidate w, what an SOD objective calls): saliency Score(t; w) (Eq 6), keyframes
   (:func:`core.keyframes.extract_keyframes`), initial boundaries from the keyframes, joint-EM HSMM (Eq 12–17)
   and Viterbi boundaries per demonstration.
3. :func:`segment`: the whole chain, with model selection over N (:mod:`core.selection`) and optional weight
   learning (:func:`core.calibration.calibrate_weights`).

Observations o_t (Sec 2.3.1: "kinematic descriptors … and any available modalities (pose, …)"; our choice,
configurable with ``observation=``).  Available parts: ``"positions"`` (smoothed P̃, d columns), ``"motion"``
(:func:`motion_columns`: log speed, path rate and net rate over ±0.25 s — what tells holding, working in place and
transporting apart, whatever the velocity profile), ``"velocity"`` (the central-difference velocity of P̃, d
columns: the heading that tells one transport from another), ``"features"`` (the four min–max-normalised
descriptors speed, acceleration, curvature, DCR), ``"speed"`` (only the first of them), ``"saliency"`` (the fused
Score(t; w)) and ``"channels"`` (the demonstrations' extra channels, e.g. force).  Every column is standardised
with the mean and standard deviation pooled over all demonstrations (so demonstrations stay comparable; a constant
column gets std 1); :func:`observation_columns` is the one place the raw columns are made.  The default is
``("motion", "velocity", "channels")``: translation-invariant (a demonstration done 15 cm further left is the same
task), and a phase that only a channel shows (a press) is visible.  Positions are not in the default because
demonstrations of one task rarely happen at the same place; add them (``("positions", "velocity")``) when phases
differ by place rather than by motion — continuous moves through waypoints with no dwell, where the motion
columns split every move at its speed ramps.  All four descriptors *and* the saliency would make the saliency an
exact linear combination of other columns (a singular full covariance held up only by the δI floor), so if you
add "features", leave out "saliency" or use ``covariance="diag"``.  Without "saliency" among the observations the
weights w act only through the keyframe candidates of the initialisation.

Initial boundaries (:func:`keyframe_boundaries`).  ``keyframe_init="change-points"`` (the default): for each
demonstration the N − 1 boundaries of the optimal N-piece least-squares segmentation of its w-independent
observation columns (no piece shorter than D_min), over the candidates keyframes ∪ a uniform grid of at most 300
points — an exact dynamic programme, the hard-assignment, isotropic version of the Gaussian emission fit that EM
then refines.  ``"least-squares"``: the same over the keyframes alone.  ``"equal-split"`` (and whenever there are
no w-independent columns): the keyframes closest (in total absolute distance) to the equal-split positions
k·T/N, k = 1..N − 1.  With fewer than N − 1 keyframes the missing boundaries are the equal-split positions farthest
from every keyframe.  :class:`core.hsmm.HSMM` also restarts once from the equal split (``equal_split_restart``)
and keeps the restart with the best likelihood.  EM then refines all boundaries jointly.

Boundary instants.  The Viterbi boundaries are turned into the documented instants of :mod:`core.boundaries`
(``refine_boundaries=True``, the default): a boundary into / out of a transport is the first sample at which it
has covered 2 % / 98 % of its way; ``Segmentation.onsets`` holds the other instant (where the motion first shows
above the noise).  ``benchmarks.segmentation_report`` measures all of it against per-demonstration change-point
peers on dev and test seeds.

Shortest phase.  Unless ``min_duration`` is given, the HSMM gets D_min = δ = max(5 frames, 0.2 s)
(:func:`core.metrics.boundary_tolerance`, the resolution at which boundaries are scored), capped at
T_min / (2 N_max) so that every candidate N stays feasible.  A phase is a macro-action: without D_min the
5–10-sample acceleration ramps between dwells (widened by the Savitzky–Golay smoothing, and salient by
construction) become phases of their own, BIC keeps falling and the selected N over-segments; on data
sampled from a known 4-phase HSMM, N* is 7 without D_min and 4 with it.

Onset refinement (``segment(refine_onsets=True)``, off by default, the older rule): :mod:`core.onsets` moves
dwell ↔ move boundaries onto the movement's onset by a local polynomial fit of the Viterbi boundaries; it replaces
the covered-fraction instants when on.

Learning w with automatic N (``segment(n_phases="auto", learn_weights=True)``): N* is selected with equal
weights w = (¼, ¼, ¼, ¼) first (the weights change the saliency, not the number of macro-actions), then w is
calibrated at N*, then the demonstrations are re-aligned with the learned w at N*.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.ndimage import uniform_filter1d

from core import onsets
from core.boundaries import boundary_instants
from core.demos import Demonstration, PreparedDemonstration, prepare
from core.errors import ConfigurationError, DemonstrationError
from core.features import FeatureStreams, fuse, kinematic_features, validate_weights
from core.hsmm import HSMM, HSMMPath
from core.keyframes import Keyframes, extract_keyframes
from core.metrics import boundary_tolerance
from core.selection import DEFAULT_N_VALUES, SelectionResult, select_n_phases

__all__ = [
    "OBSERVATION_PARTS",
    "DEFAULT_OBSERVATION",
    "EQUAL_WEIGHTS",
    "KEYFRAME_INITS",
    "SegmentationInputs",
    "Alignment",
    "PhaseDuration",
    "Segmentation",
    "build_inputs",
    "observation_columns",
    "keyframe_boundaries",
    "align",
    "refined_onsets",
    "segment",
]

logger = logging.getLogger(__name__)

OBSERVATION_PARTS = ("positions", "motion", "velocity", "features", "speed", "saliency", "channels")
DEFAULT_OBSERVATION: tuple[str, ...] = ("motion", "velocity", "channels")
EQUAL_WEIGHTS = np.full(4, 0.25)
KEYFRAME_INITS = ("equal-split", "least-squares", "change-points")
MOTION_WINDOW_S = 0.25
_GRID_POINTS = 300


def motion_columns(
    positions: np.ndarray, velocity: np.ndarray, dt: float, window_s: float = MOTION_WINDOW_S
) -> np.ndarray:
    """The ``"motion"`` observation part, (T, 3): log speed, path rate and net rate over a ±``window_s`` window.

    log(‖v‖ + 1 mm/s) separates holding from moving on a scale where slow and fast moves look alike; the mean
    speed over the window (path rate) is high for transport *and* in-place work; the net displacement over the
    window divided by its duration (net rate) is high only for transport — the pair tells work from transport
    whatever the motion's shape.  All three are translation- and rotation-invariant.
    """
    p = np.asarray(positions, dtype=float)
    speed = np.linalg.norm(np.asarray(velocity, dtype=float), axis=1)
    n = p.shape[0]
    h = max(1, int(round(window_s / dt)))
    idx = np.arange(n)
    a, b = np.clip(idx - h, 0, n - 1), np.clip(idx + h, 0, n - 1)
    net = np.linalg.norm(p[b] - p[a], axis=1) / (np.maximum(b - a, 1) * dt)
    path = uniform_filter1d(speed, 2 * h + 1, mode="nearest")
    return np.stack([np.log(speed + 1e-3), path, net], axis=1)


def _standardise(columns: list[np.ndarray]) -> list[np.ndarray]:
    """Z-score every column with statistics pooled over all demonstrations."""
    pooled = np.concatenate(columns, axis=0)
    mean = pooled.mean(axis=0)
    std = pooled.std(axis=0)
    std = np.where(std > 1e-12 * np.maximum(1.0, np.abs(mean)), std, 1.0)
    return [(c - mean) / std for c in columns]


@dataclass(frozen=True, eq=False)
class SegmentationInputs:
    """Everything of the pipeline that does not depend on the weights w, computed once by
    :func:`build_inputs`.

    Attributes
    ----------
    demos : list of PreparedDemonstration     on one common period ``dt``
    features : list of FeatureStreams         (T_m, 4) raw and normalised descriptors per demonstration
    base_observations : list of ndarray (T_m, k0)   the standardised w-independent observation columns
    observation : tuple of str                which parts o_t is made of, in column order (saliency last)
    dt : float
    """

    demos: list[PreparedDemonstration]
    features: list[FeatureStreams]
    base_observations: list[np.ndarray]
    observation: tuple[str, ...]
    dt: float

    @property
    def n_demos(self) -> int:
        return len(self.demos)

    @property
    def lengths(self) -> list[int]:
        return [d.n_samples for d in self.demos]

    def saliency(self, weights: np.ndarray | Sequence[float] | None = None) -> list[np.ndarray]:
        """Score(t; w) (Eq 6) of every demonstration, (T_m,) each."""
        w = EQUAL_WEIGHTS if weights is None else validate_weights(weights)
        return [fuse(f.normalised, w) for f in self.features]

    def observations(
        self, weights: np.ndarray | Sequence[float] | None = None, scores: list[np.ndarray] | None = None
    ) -> list[np.ndarray]:
        """HSMM observations o_t (T_m, k) for weights w: the cached columns plus the standardised saliency."""
        if "saliency" not in self.observation:
            return [b.copy() for b in self.base_observations]
        scores = self.saliency(weights) if scores is None else scores
        sal = _standardise([s[:, None] for s in scores])
        return [np.concatenate([b, s], axis=1) for b, s in zip(self.base_observations, sal)]


def observation_columns(
    part: str,
    demo: PreparedDemonstration,
    features: FeatureStreams,
    *,
    weights: np.ndarray | Sequence[float] | None = None,
    channels: Sequence[str] = (),
) -> np.ndarray | None:
    """The raw (not yet standardised) columns of one observation part for one prepared demonstration.

    ``features`` are the demonstration's :func:`core.features.kinematic_features`; ``weights`` is w for the
    ``"saliency"`` part; ``channels`` names the extra channels of the ``"channels"`` part, in column order.
    Returns None for ``"channels"`` when there are none.  The one place observation columns are made: the
    segmentation here and :class:`core.skill.ObservationModel` (new demonstrations) both call it.
    """
    if part == "positions":
        return np.asarray(demo.positions, dtype=float)
    if part == "velocity":
        return np.asarray(demo.velocity, dtype=float)
    if part == "motion":
        return motion_columns(demo.positions, demo.velocity, demo.dt)
    if part == "features":
        return np.asarray(features.normalised, dtype=float)
    if part == "speed":
        return np.asarray(features.normalised[:, :1], dtype=float)
    if part == "saliency":
        w = EQUAL_WEIGHTS if weights is None else validate_weights(weights)
        return np.asarray(fuse(features.normalised, w), dtype=float)[:, None]
    if part == "channels":
        if not channels:
            return None
        return np.concatenate([np.asarray(demo.channels[k], dtype=float) for k in channels], axis=1)
    raise ConfigurationError(f"unknown observation part {part!r}; use one of {OBSERVATION_PARTS}")


def build_inputs(
    demos: Sequence[Demonstration] | Sequence[PreparedDemonstration],
    *,
    observation: Sequence[str] = DEFAULT_OBSERVATION,
    v_min: float | None = None,
    **preprocess_options: Any,
) -> SegmentationInputs:
    """Prepare demonstrations once and cache everything that does not depend on w.

    Parameters
    ----------
    demos : list of Demonstration (pre-processed here by :func:`core.demos.prepare`) or of
    PreparedDemonstration
        (used as they are; they must share one period).
    observation : sequence of str
        Parts of o_t, from ``OBSERVATION_PARTS`` (module docstring); default ``DEFAULT_OBSERVATION``.
    v_min : float, optional
        Speed gate of the curvature/DCR features (:func:`core.features.kinematic_features`).
    **preprocess_options
        ``dt``, ``window``, ``polyorder``, ``max_gap``, ``min_demos`` of :func:`core.demos.prepare`.
    """
    parts = tuple(observation)
    unknown = [p for p in parts if p not in OBSERVATION_PARTS]
    if unknown or not parts:
        raise ConfigurationError(
            f"observation parts must be a non-empty selection of {OBSERVATION_PARTS}, got {list(parts)}"
        )
    items = list(demos)
    if not items:
        raise DemonstrationError("segmentation needs at least one demonstration")
    if all(isinstance(d, PreparedDemonstration) for d in items):
        prepared: list[PreparedDemonstration] = list(items)  # type: ignore[arg-type]
        periods = {round(p.dt, 12) for p in prepared}
        if len(periods) > 1:
            raise DemonstrationError(
                f"prepared demonstrations have different periods {sorted(periods)}; prepare them together"
            )
    else:
        prepared = prepare(items, **preprocess_options)  # type: ignore[arg-type]
    dt = float(prepared[0].dt)
    features = [kinematic_features(p.positions, p.dt, v_min=v_min) for p in prepared]
    channels = tuple(sorted(prepared[0].channels))
    blocks: list[list[np.ndarray]] = [[] for _ in prepared]
    used: list[str] = []
    for part in [p for p in OBSERVATION_PARTS if p in parts and p != "saliency"]:
        cols = [observation_columns(part, p, f, channels=channels) for p, f in zip(prepared, features)]
        if cols[0] is None:
            continue  # no extra channels in these demonstrations
        used.append(part)
        for m, c in enumerate(_standardise([np.asarray(c, dtype=float) for c in cols])):
            blocks[m].append(c)
    base = [np.concatenate(b, axis=1) if b else np.zeros((p.n_samples, 0)) for b, p in zip(blocks, prepared)]
    if base[0].shape[1] == 0 and "saliency" not in parts:
        raise ConfigurationError(
            f"observation={list(parts)} gives no columns for these demonstrations (they have no channels)"
        )
    if "saliency" in parts:
        used.append("saliency")
    return SegmentationInputs(prepared, features, base, tuple(used), dt)


def _segment_cost(X: np.ndarray, points: np.ndarray, min_length: int) -> np.ndarray:
    """Within-segment sum of squared deviations of X over [points_a, points_b) for all pairs a < b, (P, P).

    Σ_t ‖x_t‖² − ‖Σ_t x_t‖² / L from prefix sums; the cross term ‖S_b − S_a‖² = ‖S_b‖² + ‖S_a‖² − 2 S_a·S_b
    comes from one Gram matrix (a BLAS product) instead of a (P, P, k) difference array.
    """
    c1 = np.concatenate([np.zeros((1, X.shape[1])), np.cumsum(X, axis=0)])[points]
    c2 = np.concatenate([[0.0], np.cumsum(np.sum(X * X, axis=1))])[points]
    sq = np.sum(c1 * c1, axis=1)
    cross = sq[:, None] + sq[None, :] - 2.0 * (c1 @ c1.T)
    length = points[None, :] - points[:, None]
    cost = (c2[None, :] - c2[:, None]) - cross / np.maximum(length, 1)
    return np.where(length >= max(1, min_length), np.maximum(cost, 0.0), np.inf)


@dataclass(frozen=True, eq=False)
class _PieceTable:
    """The dynamic programme of the least-squares initialisation for every N ≤ ``n_max`` at once."""

    points: np.ndarray
    acc: np.ndarray  # (n_max + 1, P) best cost of k pieces ending at points[j]
    arg: np.ndarray  # (n_max + 1, P) the previous boundary's index

    @classmethod
    def build(cls, candidates: np.ndarray, observations: np.ndarray, n_max: int, min_length: int) -> _PieceTable:
        n_samples = observations.shape[0]
        points = np.concatenate([[0], candidates, [n_samples]]).astype(int)
        cost = _segment_cost(np.asarray(observations, dtype=float), points, min_length)
        n_p = points.size
        acc = np.full((n_max + 1, n_p), np.inf)
        arg = np.zeros((n_max + 1, n_p), dtype=int)
        acc[0, 0] = 0.0
        cols = np.arange(n_p)
        for k in range(1, n_max + 1):
            total = acc[k - 1][:, None] + cost  # previous boundary a, this one b
            arg[k] = np.argmin(total, axis=0)
            acc[k] = total[arg[k], cols]
        return cls(points, acc, arg)

    def boundaries(self, n_phases: int) -> np.ndarray | None:
        if n_phases >= self.acc.shape[0] or not np.isfinite(self.acc[n_phases, -1]):
            return None
        j, out = self.points.size - 1, []
        for k in range(n_phases, 1, -1):
            j = int(self.arg[k, j])
            out.append(int(self.points[j]))
        return np.array(out[::-1], dtype=int)


def _least_squares_keyframes(
    kf: np.ndarray, observations: np.ndarray, n_phases: int, min_length: int, table: _PieceTable | None = None
) -> np.ndarray | None:
    """N − 1 of the keyframes that minimise the total within-phase squared deviation of the observations
    (from ``table`` when it was built for these candidates with ``n_max`` ≥ N)."""
    if table is None or table.acc.shape[0] <= n_phases:
        table = _PieceTable.build(kf, observations, n_phases, min_length)
    return table.boundaries(n_phases)


def keyframe_boundaries(
    keyframes: np.ndarray,
    n_samples: int,
    n_phases: int,
    observations: np.ndarray | None = None,
    min_length: int = 1,
    table: _PieceTable | None = None,
) -> np.ndarray:
    """N − 1 initial boundaries from one demonstration's keyframes (module docstring).

    Parameters
    ----------
    keyframes : ndarray (K,) int
        Keyframe sample indices.
    n_samples : int
        T of the demonstration.
    n_phases : int
        N.
    observations : ndarray (T, k), optional
        The demonstration's observations o_t; when given (and there are enough keyframes), the N − 1 keyframes
        are those whose segmentation has the least within-phase squared deviation of o_t, otherwise those
        nearest the equal split.
    min_length : int
        Shortest piece the least-squares choice may make (samples).
    table : optional
        The least-squares programme already solved for these keyframes and observations up to some N_max ≥ N
        (reused across the N sweep).

    Returns
    -------
    ndarray (N − 1,) int
        Strictly increasing, in 1..T − 1.
    """
    n_b = n_phases - 1
    if n_b <= 0:
        return np.zeros(0, dtype=int)
    targets = np.arange(1, n_phases) * n_samples / n_phases
    kf = np.unique(np.asarray(keyframes, dtype=int))
    kf = kf[(kf > 0) & (kf < n_samples)]
    chosen_ls = None
    if observations is not None and kf.size >= n_b:
        chosen_ls = _least_squares_keyframes(kf, observations, n_phases, min_length, table)
    if chosen_ls is not None:
        out = chosen_ls
    elif kf.size >= n_b:
        # DP: choose an increasing subsequence of n_b keyframes minimising Σ_k |kf_{j_k} − target_k|
        cost = np.abs(kf[None, :] - targets[:, None])  # (n_b, K)
        acc = np.full((n_b, kf.size), np.inf)
        arg = np.full((n_b, kf.size), -1, dtype=int)
        acc[0] = cost[0]
        for k in range(1, n_b):
            run_min, run_arg = np.inf, -1
            for j in range(1, kf.size):
                if acc[k - 1, j - 1] < run_min:
                    run_min, run_arg = acc[k - 1, j - 1], j - 1
                acc[k, j] = cost[k, j] + run_min
                arg[k, j] = run_arg
        j = int(np.argmin(acc[-1]))
        chosen = [j]
        for k in range(n_b - 1, 0, -1):
            j = int(arg[k, j])
            chosen.append(j)
        out = kf[np.array(chosen[::-1])]
    else:
        out = kf.astype(float)
        remaining = list(targets)
        while out.size < n_b:
            dist = [np.min(np.abs(out - t)) if out.size else np.inf for t in remaining]
            out = np.sort(np.append(out, remaining.pop(int(np.argmax(dist)))))
        out = np.round(out).astype(int)
    # strictly increasing inside 1..T-1
    out = np.sort(out)
    for k in range(n_b):
        out[k] = max(out[k], (out[k - 1] + 1) if k else 1)
    for k in range(n_b - 1, -1, -1):
        out[k] = min(out[k], (out[k + 1] - 1) if k < n_b - 1 else n_samples - 1)
    return out.astype(int)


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


def _with_defaults(inputs: SegmentationInputs, n_max: int, options: dict[str, Any]) -> dict[str, Any]:
    """HSMM options with the default shortest phase D_min (module docstring)."""
    out = dict(options)
    if "min_duration" not in out:
        out["min_duration"] = max(1, min(boundary_tolerance(inputs.dt), min(inputs.lengths) // (2 * n_max)))
    return out


def _initial_boundaries(
    inputs: SegmentationInputs,
    keyframes: list[Keyframes],
    n_phases: int,
    min_length: int,
    rule: str,
    tables: dict[int, _PieceTable] | None = None,
    n_max: int | None = None,
) -> list[np.ndarray]:
    """Initial boundaries of every demonstration (module docstring): ``rule="change-points"`` is the optimal
    N-piece least-squares segmentation of the w-independent observation columns over the keyframes and a uniform
    grid of at most 300 candidates; ``"least-squares"`` the same over the keyframes alone (both fall back to the
    equal-split rule when there are no w-independent columns); ``"equal-split"`` the keyframes closest to the
    equal split.  ``tables`` (filled here, keyed by demonstration) keeps each demonstration's programme, solved
    up to ``n_max``, for the other N of a sweep."""
    if rule not in KEYFRAME_INITS:
        raise ConfigurationError(f"keyframe_init must be one of {KEYFRAME_INITS}, got {rule!r}")
    out = []
    for m, (k, X) in enumerate(zip(keyframes, inputs.base_observations)):
        candidates = np.unique(np.asarray(k.indices, dtype=int))
        if rule == "change-points":
            step = max(1, X.shape[0] // _GRID_POINTS)
            candidates = np.union1d(candidates, np.arange(step, X.shape[0], step))
        candidates = candidates[(candidates > 0) & (candidates < X.shape[0])]
        obs = X if (X.shape[1] and rule != "equal-split") else None
        table = None
        if obs is not None and tables is not None:
            if m not in tables:
                tables[m] = _PieceTable.build(candidates, obs, max(n_phases, n_max or n_phases), min_length)
            table = tables[m]
        out.append(keyframe_boundaries(candidates, X.shape[0], n_phases, obs, min_length, table))
    return out


def _keyframes(
    inputs: SegmentationInputs, scores: list[np.ndarray], options: dict[str, Any]
) -> list[Keyframes]:
    return [extract_keyframes(s, d.positions, **options) for s, d in zip(scores, inputs.demos)]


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
    keyframes = _keyframes(inputs, scores, dict(keyframe_options or {}))
    observations = inputs.observations(w, scores=scores)
    options = _with_defaults(inputs, int(n_phases), hsmm_options)
    init = _initial_boundaries(inputs, keyframes, int(n_phases), int(options["min_duration"]), keyframe_init)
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
                                                motion first shows; equal to ``boundaries`` elsewhere)
    keyframes : list of Keyframes
    weights : ndarray (4,)
    durations : list of PhaseDuration         one per phase
    selection : SelectionResult or None       the N-curves when ``n_phases="auto"``
    model : HSMM
    inputs : SegmentationInputs
    alignment : Alignment
    calibration : object or None              what :func:`core.calibration.calibrate_weights` returned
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
        Calibrate w by :func:`core.calibration.calibrate_weights` (with "auto": select N with equal weights,
        learn w at N*, realign).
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
        How N is chosen with "auto": the effective-sample BIC (correlation time = the motion columns' window,
        2 × ``MOTION_WINDOW_S``) or the paper's J(N) = ÃE + B̃IC (:mod:`core.selection`).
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
    hsmm_options = _with_defaults(inputs, n_max, dict(hsmm_options, random_state=random_state))
    w0 = EQUAL_WEIGHTS.copy() if (weights is None or learn_weights) else validate_weights(weights)
    selection: SelectionResult | None = None
    alignment: Alignment | None = None
    if auto:
        scores = inputs.saliency(w0)
        keyframes = _keyframes(inputs, scores, kf_options)
        observations = inputs.observations(w0, scores=scores)

        tables: dict[int, _PieceTable] = {}

        def init_for(n: int) -> list[np.ndarray]:
            return _initial_boundaries(
                inputs, keyframes, n, int(hsmm_options["min_duration"]), keyframe_init, tables, n_max
            )

        selection = select_n_phases(
            observations,
            n_values,
            dt=inputs.dt,
            init_boundaries=init_for,
            hsmm_options=hsmm_options,
            executor=executor,
            progress=progress,
            criterion=selection_criterion,
            correlation_time=2.0 * MOTION_WINDOW_S,
        )
        n_star = selection.best
        if not learn_weights:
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
            hsmm_options.setdefault("decimation", cand.model.decimation_)
    else:
        n_star = int(n_phases)
    calibration = None
    w = w0
    if learn_weights:
        from core.calibration import calibrate_weights  # lazy: the calibrator imports this module

        calibration = calibrate_weights(
            inputs, n_star, random_state=random_state, executor=executor, progress=progress
        )
        w = validate_weights(calibration.weights)
        if selection is not None:
            hsmm_options.setdefault("decimation", selection.candidate(n_star).model.decimation_)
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
