"""One alignment for one w and one N (what the weight calibration evaluates): saliency, keyframes, the initial
boundaries, joint-EM HSMM (Eq 12–17) and the Viterbi boundaries of every demonstration.

Consensus restart (not in the paper).  Each demonstration's initial boundaries come from its own change points
(:mod:`core.segmentation.initialisation`), and when some of them are off by a whole phase (a slow move merged with
the rest before it, a work phase cut in two) EM pools their samples into the wrong phases and pulls the well
initialised demonstrations along.  So with three or more demonstrations and EM on, :func:`consensus_fit` fits a
second model on the half of the demonstrations whose initial boundaries (as fractions of their lengths) lie closest
to the median ones, decodes every demonstration with it — a Viterbi path is the exact optimum for each
demonstration alone, so a misaligned one can move by whole phases — and runs EM on all of them from those paths;
the likelier of the two fits is kept.  Chosen on the dev seeds 0–7 of every family of
``benchmarks.domains.phased`` (the figures are in the closing notes of issue 12).

Template restarts (not in the paper).  EM can also stop in a basin where every demonstration is consistently
wrong — a state spent on splitting one phase while another phase stays whole — which the consensus of the
change points shares.  Each demonstration's own initial boundaries, as fractions of its length, are a template
that every demonstration then starts from; :func:`template_fit` runs a short EM (``TEMPLATE_SHORT_ITER``
iterations) from each of at most ``MAX_TEMPLATES`` templates (spread over the demonstrations' distance from the
median fractions, the farthest included), continues the ``TEMPLATE_KEEP`` likeliest to convergence, and the
likeliest of all fits is kept.  Ranking the templates by their starting likelihood does not find the good one; a few
EM iterations mostly do.  The three constants were chosen on the dev seeds 0–13 of ``benchmarks.domains.phased``
(issue 12's notes): eight templates with eight iterations, the two likeliest continued, doubled the alignment's
time for the same gain.

Split-and-merge restart (not in the paper; the move of Ueda et al.'s SMEM, 2000, on a left-to-right chain).  Both
restarts above start from change points, and EM from there can keep one state on a sliver of a move's arrival while
two real phases share another (a turn in place, or a still phase absorbed by a slow arrival).  From the best fit's
Viterbi paths, :func:`split_merge_fit` merges two neighbouring phases and cuts another in two — every demonstration
at its own best two-piece least-squares split of that phase — and ranks every such move by the change of a
full-covariance Gaussian segment likelihood pooled over the demonstrations.  The ``SPLIT_MERGE_TRY`` best moves get
``TEMPLATE_SHORT_ITER`` EM iterations and the likeliest is continued to convergence.  It replaces the fit only if it
is likelier *and* leaves no more demonstrations with a phase of at most ``SQUEEZE`` × D_min samples (a likelier fit
that buys its likelihood with slivers is what the move exists to undo).  The design and its two constants come from
a prototype made on the dev seeds 14–41 of ``benchmarks.domains.phased``; this implementation was measured on dev
seeds 14–27, 42–55 and 56–69 and on Manip-Sim / UAV-Sim seeds 14–19 (issue 12's notes).  Left-to-right only.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from core import onsets
from core.demos import PreparedDemonstration
from core.errors import ConfigurationError, DemonstrationError
from core.features import validate_weights
from core.hsmm import HSMM, HSMMPath
from core.keyframes import Keyframes
from core.metrics import boundary_tolerance
from core.segmentation.initialisation import initial_boundaries, keyframes_for
from core.segmentation.inputs import EQUAL_WEIGHTS, SegmentationInputs

__all__ = [
    "Alignment",
    "align",
    "consensus_fit",
    "template_fit",
    "split_merge_fit",
    "hsmm_defaults",
    "refined_onsets",
    "MAX_TEMPLATES",
    "TEMPLATE_SHORT_ITER",
    "TEMPLATE_KEEP",
    "SPLIT_MERGE_TRY",
    "SQUEEZE",
]

MAX_TEMPLATES = 4
TEMPLATE_SHORT_ITER = 5
TEMPLATE_KEEP = 1
SPLIT_MERGE_TRY = 3
SQUEEZE = 1.5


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


def _start_fractions(
    observations: Sequence[np.ndarray], init: Sequence[np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every demonstration's length (M,), its initial boundaries as fractions of it (M, N − 1), and how far those
    fractions lie from their median over the demonstrations (M,; L1) — what both restarts rank demonstrations by."""
    lengths = np.array([X.shape[0] for X in observations], dtype=float)
    fractions = np.array([np.asarray(b, dtype=float) / T for b, T in zip(init, lengths)])
    return lengths, fractions, np.abs(fractions - np.median(fractions, axis=0)).sum(axis=1)


def consensus_fit(
    observations: Sequence[np.ndarray], init: Sequence[np.ndarray], n_phases: int, options: dict[str, Any]
) -> HSMM | None:
    """The consensus restart (module docstring): EM on all demonstrations from the Viterbi paths of a model fitted
    to the half whose initial boundaries are closest to the median ones; None with fewer than three."""
    if len(observations) < 3:
        return None
    _, _, distance = _start_fractions(observations, init)
    keep = np.sort(np.argsort(distance, kind="stable")[: max(2, len(observations) // 2)])
    single = dict(options, n_init=1)
    try:
        subset = HSMM(int(n_phases), **single).fit([observations[i] for i in keep],
                                                   init_boundaries=[init[i] for i in keep])
        decoded = [subset.decode(X).boundaries for X in observations]
        return HSMM(int(n_phases), **single).fit(observations, init_boundaries=decoded)
    except (DemonstrationError, ConfigurationError):
        # the half's model cannot explain a demonstration (e.g. one much longer than the half's longest phases
        # allow): there is no consensus restart, and the caller keeps its own fit
        return None


def template_fit(
    observations: Sequence[np.ndarray], init: Sequence[np.ndarray], n_phases: int, options: dict[str, Any]
) -> HSMM | None:
    """The template restarts (module docstring): the likeliest of the fits started with every demonstration on one
    demonstration's initial boundary fractions; None with fewer than three demonstrations or no valid template."""
    if len(observations) < 3:
        return None
    lengths, fractions, distance = _start_fractions(observations, init)
    ranked = np.argsort(distance, kind="stable")
    chosen = ranked[np.unique(np.round(np.linspace(0, ranked.size - 1, min(MAX_TEMPLATES, ranked.size))).astype(int))]
    single = dict(options, n_init=1)
    short: list[tuple[float, int]] = []
    templates = {}
    for m in chosen:
        templates[int(m)] = [np.round(fractions[m] * T).astype(np.int64) for T in lengths]
        try:
            fit = HSMM(int(n_phases), **dict(single, max_iter=TEMPLATE_SHORT_ITER)).fit(
                observations, init_boundaries=templates[int(m)])
        except (DemonstrationError, ConfigurationError):
            continue  # this demonstration's fractions do not fit every other demonstration (a phase too short)
        short.append((float(fit.log_likelihood_), int(m)))
    best: HSMM | None = None
    for _, m in sorted(short, key=lambda item: (-item[0], item[1]))[:TEMPLATE_KEEP]:
        fit = HSMM(int(n_phases), **single).fit(observations, init_boundaries=templates[m])
        if best is None or fit.log_likelihood_ > best.log_likelihood_:
            best = fit
    return best


def _best_split(X: np.ndarray, start: int, stop: int, shortest: int) -> int | None:
    """The sample at which X[start:stop] splits into two pieces of at least ``shortest`` samples with the least
    summed squared deviation from their means (columns scaled to unit variance over the segment); None when the
    segment is too short to split."""
    seg = X[start:stop]
    n = seg.shape[0]
    if n < 2 * shortest:
        return None
    seg = seg / np.maximum(seg.std(axis=0), 1e-12)
    c1 = np.vstack([np.zeros(seg.shape[1]), np.cumsum(seg, axis=0)])
    c2 = np.concatenate([[0.0], np.cumsum(np.einsum("ij,ij->i", seg, seg))])
    s = np.arange(shortest, n - shortest + 1)
    left = c2[s] - np.einsum("ij,ij->i", c1[s], c1[s]) / s
    rest = c1[n] - c1[s]
    right = (c2[n] - c2[s]) - np.einsum("ij,ij->i", rest, rest) / (n - s)
    return start + int(s[int(np.argmin(left + right))])


def _gaussian_cost(count: float, total: np.ndarray, outer: np.ndarray, reg: float) -> float:
    """−log-likelihood (up to constants) of ``count`` samples under their own full-covariance Gaussian:
    count / 2 · log det Σ, with Σ from the sums ``total`` and ``outer`` and ``reg`` added to its diagonal."""
    mean = total / count
    cov = outer / count - np.outer(mean, mean) + reg * np.eye(mean.size)
    sign, logdet = np.linalg.slogdet(cov)
    return 0.5 * count * logdet if sign > 0 else np.inf


def _squeezed(paths: Sequence[HSMMPath], shortest: int) -> int:
    """How many of the Viterbi paths hold a phase of at most ``SQUEEZE`` × ``shortest`` samples."""
    return int(sum(bool(np.any(p.durations <= SQUEEZE * shortest)) for p in paths))


def split_merge_fit(
    observations: Sequence[np.ndarray], model: HSMM, n_phases: int, options: dict[str, Any],
    paths: Sequence[HSMMPath] | None = None,
) -> HSMM | None:
    """The split-and-merge restart (module docstring): a fit that is likelier than ``model`` and squeezes no more
    demonstrations, started from ``model``'s Viterbi paths (``paths``, decoded here when None) with two
    neighbouring phases merged and another one cut in two; None when there is none (fewer than three phases, no
    valid move, or no better fit)."""
    n = int(n_phases)
    if n < 3 or options.get("topology", "left-to-right") != "left-to-right":
        return None
    shortest = max(1, int(options.get("min_duration", 1)))
    reg = float(HSMM(n, **options).reg_covar)
    if paths is None:
        paths = [model.decode(X) for X in observations]
    current = [p.boundaries for p in paths]
    squeezed = _squeezed(paths, shortest)
    # pooled sufficient statistics of every current phase, and of each phase's two halves at every demonstration's
    # best split (the split a phase would get if it were the one cut)
    edges = [np.concatenate([[0], b, [X.shape[0]]]).astype(int) for b, X in zip(current, observations)]
    k = observations[0].shape[1]
    count = np.zeros(n)
    total = np.zeros((n, k))
    outer = np.zeros((n, k, k))
    half_count, half_total, half_outer = np.zeros((n, 2)), np.zeros((n, 2, k)), np.zeros((n, 2, k, k))
    cuts: list[list[int]] = [[] for _ in range(n)]
    splittable = np.ones(n, dtype=bool)
    for X, e in zip(observations, edges):
        for j in range(n):
            seg = X[e[j]:e[j + 1]]
            count[j] += seg.shape[0]
            total[j] += seg.sum(axis=0)
            outer[j] += seg.T @ seg
            cut = _best_split(X, int(e[j]), int(e[j + 1]), shortest) if splittable[j] else None
            if cut is None:
                splittable[j] = False
                continue
            cuts[j].append(cut)
            for h, piece in enumerate((X[e[j]:cut], X[cut:e[j + 1]])):
                half_count[j, h] += piece.shape[0]
                half_total[j, h] += piece.sum(axis=0)
                half_outer[j, h] += piece.T @ piece
    cost = np.array([_gaussian_cost(count[j], total[j], outer[j], reg) for j in range(n)])
    gain = np.full(n, -np.inf)
    for j in map(int, np.flatnonzero(splittable)):
        gain[j] = cost[j] - sum(
            _gaussian_cost(half_count[j, h], half_total[j, h], half_outer[j, h], reg) for h in range(2))
    moves: list[tuple[float, int, int]] = []
    for i in range(n - 1):  # merge phases i and i + 1
        merged = _gaussian_cost(count[i] + count[i + 1], total[i] + total[i + 1], outer[i] + outer[i + 1], reg)
        loss = merged - cost[i] - cost[i + 1]
        for j in range(n):
            if j in (i, i + 1) or not np.isfinite(gain[j]):
                continue
            moves.append((float(gain[j] - loss), i, j))
    if not moves:
        return None
    single = dict(options, n_init=1)
    short: list[tuple[float, int, list[np.ndarray]]] = []
    for rank, (_, i, j) in enumerate(sorted(moves, key=lambda m: (-m[0], m[1], m[2]))[:SPLIT_MERGE_TRY]):
        starts = []
        for b, c in zip(current, cuts[j]):
            kept = np.delete(b, i)  # b[i] is the first sample of phase i + 1: dropping it merges i and i + 1
            starts.append(np.sort(np.append(kept, c)).astype(np.int64))
        try:
            fit = HSMM(n, **dict(single, max_iter=TEMPLATE_SHORT_ITER)).fit(observations, init_boundaries=starts)
        except (DemonstrationError, ConfigurationError):
            continue
        short.append((float(fit.log_likelihood_), rank, starts))
    if not short:
        return None
    _, _, starts = max(short, key=lambda item: (item[0], -item[1]))
    try:
        fit = HSMM(n, **single).fit(observations, init_boundaries=starts)
    except (DemonstrationError, ConfigurationError):
        return None
    if not fit.log_likelihood_ > model.log_likelihood_:
        return None
    return fit if _squeezed([fit.decode(X) for X in observations], shortest) <= squeezed else None


def align(
    inputs: SegmentationInputs,
    weights: np.ndarray | Sequence[float] | None = None,
    n_phases: int = 6,
    *,
    keyframe_options: dict[str, Any] | None = None,
    callback: Callable[..., Any] | None = None,
    keyframe_init: str = "change-points",
    consensus_restart: bool = True,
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
    consensus_restart : bool
        Also fit from the consensus of the best-agreeing half and from the demonstrations' templates (only with
        three or more demonstrations), then try the split-and-merge restart from the likeliest fit (module
        docstring; only with EM, ``max_iter`` > 0); the likeliest fit is kept.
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
    restarts = consensus_restart and int(options.get("max_iter", 100)) > 0
    # the same decimation, so that every likelihood describes one observation stream
    same_stream = dict(options, decimation=model.decimation_)
    if restarts:
        for restart in (consensus_fit, template_fit):
            alternative = restart(observations, init, int(n_phases), same_stream)
            if alternative is not None and alternative.log_likelihood_ > model.log_likelihood_:
                model = alternative
    paths = [model.decode(X) for X in observations]
    if restarts:  # from the paths just decoded, so that the usual case (no better fit) decodes once
        alternative = split_merge_fit(observations, model, int(n_phases), same_stream, paths=paths)
        if alternative is not None:
            model = alternative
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
