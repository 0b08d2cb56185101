"""segment_recurrent(): phases that recur within a demonstration (wiping strokes, peeling cycles) — an ergodic HSMM.

Not in the paper, whose left-to-right model visits each phase once.  A task such as wiping goes through a few
kinds of phase again and again, and the number of repetitions differs between demonstrations, so there is no
common N of segments; what the demonstrations share is K kinds of phase and how one follows another.  Here the
HSMM (Eq 11–17) has K states, the ergodic topology (any i → j ≠ i, transition probabilities learned jointly by EM
across the demonstrations, start probabilities too) and explicit durations; the Viterbi path of each demonstration
(Sec 2.3.3) gives its segments and their phase labels.

Initialisation.  An ergodic model has no order to start from, so the initial labels come from the data:
k-means (scikit-learn, one k-means++ start per seed) of all samples' observation columns, each column first
smoothed by a moving average over D_min samples (so that a sample inside a move is not clustered with the rests at
its ends), into K clusters; every run shorter than D_min is then absorbed into its longer neighbour (shortest run
first) — a hard-assignment, duration-blind version of the EM that follows (:meth:`core.hsmm.HSMM.fit`,
``init_labels``).  EM runs from ``n_starts`` such labellings (seeds ``random_state`` + 0, 1, …) and the likeliest
fit is kept: an ergodic fit is far more sensitive to where it starts than a left-to-right one (a kind that only a
few segments show — an approach, an occasional reposition — loses its state to a second cluster of a frequent
kind).  The smoothing, the number of starts and the rest were chosen on the dev seeds of
:mod:`benchmarks.domains.recurrent` (what each gave is in the closing notes of issue 12, not here); a run-level
re-clustering of an over-clustered k-means and split-and-merge moves were tried there and dropped — the second
found likelier fits with worse boundaries (a state spent on recurring sub-structure such as the slow ends of
strokes).  The observations,
D_min and the boundary instants are those of :func:`core.segmentation.segment` (:mod:`core.boundaries`: a
boundary into or out of a transport is where it has covered 2 % / 98 % of its way).

K is the caller's (the number of kinds of phase, not of segments); ``benchmarks.recurrent_report`` measures the
segmentation on simulated recurrent tasks (dev and test seeds) and on the ICSC-HMM recordings whose labels recur,
against per-demonstration change-point detectors given the true number of segments (docs/recurrent_report.json).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.boundaries import boundary_instants
from core.demos import Demonstration, PreparedDemonstration
from core.errors import ConfigurationError
from core.hsmm import HSMM, HSMMPath
from core.segmentation.alignment import hsmm_defaults
from core.segmentation.inputs import DEFAULT_OBSERVATION, EQUAL_WEIGHTS, SegmentationInputs, build_inputs

__all__ = ["RecurrentSegmentation", "segment_recurrent", "initial_labels", "absorb_short_runs", "runs"]


@dataclass(frozen=True, eq=False)
class RecurrentSegmentation:
    """Result of :func:`segment_recurrent`.

    Attributes
    ----------
    n_kinds : int                             K, the number of kinds of phase (HSMM states)
    boundaries : list of ndarray int          per demonstration, the first sample of every segment after the
                                              first (documented instants; the count differs per demonstration)
    onsets : list of ndarray int              the other instant of every boundary (:mod:`core.boundaries`)
    segment_labels : list of ndarray int      per demonstration, the kind (0..K − 1) of every segment
    labels : list of ndarray (T_m,) int       the kind of every sample (Viterbi)
    model : HSMM                              the fitted ergodic model (``transmat_``: how kinds follow)
    inputs : SegmentationInputs
    paths : list of HSMMPath
    """

    n_kinds: int
    boundaries: list[np.ndarray]
    onsets: list[np.ndarray]
    segment_labels: list[np.ndarray]
    labels: list[np.ndarray]
    model: HSMM
    inputs: SegmentationInputs
    paths: list[HSMMPath] = field(repr=False)


def runs(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of the runs of equal labels: run j covers samples ``starts[j]:ends[j]``."""
    z = np.asarray(labels)
    starts = np.r_[0, np.flatnonzero(z[1:] != z[:-1]) + 1]
    return starts, np.r_[starts[1:], z.size]


def absorb_short_runs(labels: np.ndarray, min_length: int) -> np.ndarray:
    """Labels with every run shorter than ``min_length`` relabelled as its longer neighbour, shortest run first
    (a run with no neighbour — the whole sequence — is kept)."""
    z = np.asarray(labels).astype(np.int64).copy()
    while True:
        starts, ends = runs(z)
        lengths = ends - starts
        if starts.size < 2 or lengths.min() >= min_length:
            return z
        j = int(np.argmin(lengths))
        left = lengths[j - 1] if j > 0 else -1
        right = lengths[j + 1] if j + 1 < starts.size else -1
        z[starts[j] : ends[j]] = z[starts[j - 1]] if left >= right else z[starts[j + 1]]


def initial_labels(
    observations: Sequence[np.ndarray], n_kinds: int, min_length: int, random_state: int | None = 0
) -> list[np.ndarray]:
    """k-means labels of every sample (all demonstrations pooled, columns smoothed over ``min_length`` samples),
    runs shorter than ``min_length`` absorbed; every kind keeps at least one run."""
    from scipy.ndimage import uniform_filter1d  # imported here: segment() should not pay for them
    from sklearn.cluster import KMeans

    smoothed = [uniform_filter1d(np.asarray(X, dtype=float), size=max(1, int(min_length)), axis=0, mode="nearest")
                for X in observations]
    stacked = np.concatenate(smoothed, axis=0)
    km = KMeans(n_clusters=int(n_kinds), n_init=1, random_state=random_state).fit(stacked)
    cuts = np.cumsum([X.shape[0] for X in observations])[:-1]
    out = [absorb_short_runs(z, min_length) for z in np.split(km.labels_.astype(np.int64), cuts)]
    for k in sorted(set(range(int(n_kinds))) - set(np.unique(np.concatenate(out)).tolist())):
        # a cluster lost every run to the absorption: it takes the second half of the longest run there is
        longest = [_longest_run(z) for z in out]
        m = int(np.argmax([b - a for a, b in longest]))
        a, b = longest[m]
        out[m][(a + b) // 2 : b] = k
    return out


def _longest_run(z: np.ndarray) -> tuple[int, int]:
    starts, ends = runs(z)
    j = int(np.argmax(ends - starts))
    return int(starts[j]), int(ends[j])


def segment_recurrent(
    demos: Sequence[Demonstration] | Sequence[PreparedDemonstration] | SegmentationInputs,
    n_kinds: int,
    *,
    random_state: int | None = 0,
    observation: Sequence[str] = DEFAULT_OBSERVATION,
    preprocess_options: dict[str, Any] | None = None,
    refine_boundaries: bool = True,
    n_starts: int = 4,
    **hsmm_options: Any,
) -> RecurrentSegmentation:
    """Demonstrations of a task whose phases recur → segments and their kinds (module docstring).

    Parameters
    ----------
    demos : list of Demonstration / PreparedDemonstration, or a SegmentationInputs (one demonstration is enough)
    n_kinds : int
        K ≥ 2, the number of kinds of phase.
    random_state : int or None
        Seed of the k-means initialisation and of the HSMM restarts.
    observation, preprocess_options
        As in :func:`core.segmentation.segment`.
    refine_boundaries : bool
        Turn the Viterbi boundaries into the documented instants of :mod:`core.boundaries` (default).
    n_starts : int
        Initial labellings EM runs from (module docstring); the likeliest fit is kept.
    **hsmm_options
        Keyword arguments of :class:`core.hsmm.HSMM` (``topology`` is always ergodic).
    """
    if not isinstance(n_kinds, int | np.integer) or n_kinds < 2:
        raise ConfigurationError(f"n_kinds must be an integer >= 2 (kinds of phase), got {n_kinds!r}")
    if not isinstance(n_starts, int | np.integer) or n_starts < 1:
        raise ConfigurationError(f"n_starts must be a positive integer, got {n_starts!r}")
    if "topology" in hsmm_options and hsmm_options["topology"] != "ergodic":
        raise ConfigurationError("segment_recurrent fits an ergodic HSMM; use segment() for left-to-right phases")
    hsmm_options.pop("topology", None)
    if isinstance(demos, SegmentationInputs):
        inputs = demos
    else:
        inputs = build_inputs(demos, observation=observation, **dict(preprocess_options or {}))
    observations = inputs.observations(EQUAL_WEIGHTS.copy())
    options = hsmm_defaults(inputs, 1, dict(hsmm_options, random_state=random_state))
    options.setdefault("n_init", 1)  # the restarts are the n_starts labellings
    base_seed = 0 if random_state is None else int(random_state)
    model: HSMM | None = None
    for start in range(int(n_starts)):
        init = initial_labels(observations, int(n_kinds), int(options["min_duration"]), base_seed + start)
        fit = HSMM(int(n_kinds), topology="ergodic", **options).fit(observations, init_labels=init)
        if model is None or fit.log_likelihood_ > model.log_likelihood_:
            model = fit
    assert model is not None
    paths = [model.decode(X) for X in observations]
    viterbi = [p.boundaries for p in paths]
    boundaries, onsets = viterbi, viterbi
    if refine_boundaries:
        pairs = [boundary_instants(d.positions, b) for d, b in zip(inputs.demos, viterbi)]
        boundaries, onsets = [p[0] for p in pairs], [p[1] for p in pairs]
    return RecurrentSegmentation(
        n_kinds=int(n_kinds),
        boundaries=boundaries,
        onsets=onsets,
        segment_labels=[p.segment_states for p in paths],
        labels=[p.states for p in paths],
        model=model,
        inputs=inputs,
        paths=paths,
    )
