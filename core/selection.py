"""Choosing the number of phases N: the effective-sample BIC (default), and the paper's J(N) (Sec 2.3.4, 3.10).

For every candidate N ∈ 𝒩 (default {2, …, 8}) an HSMM is fitted with the same observations, initialisation
rule and stopping criterion, each demonstration is Viterbi-decoded, and

- AE(N) = Σ_m ‖τ^(m) − τ̄‖₂ (Eq 19, :func:`core.metrics.alignment_error`) over the N − 1 decoded interior
  boundaries, in seconds.  (The paper's τ_N is the end of the demonstration, fixed by the data rather than
  decoded, so it is left out: it would add the same spread of demonstration lengths to every N.)
- BIC(N) = −2 log L(Θ*_N) + κ_N log Σ_m T_m (Eq 20, :meth:`core.hsmm.HSMM.bic`), where κ_N counts only the
  free parameters the topology allows — the fixed start and transitions of a left-to-right model are not
  parameters.
- Both curves are min–max normalised over 𝒩, ÃE = (AE − min AE) / (max AE − min AE + ε) and likewise B̃IC,
  with ε = 1e-12, and N* = argmin J(N), J = ÃE + B̃IC (Sec 3.10, Fig. 13); ties go to the smaller N.

The default criterion is the *effective-sample BIC*
BIC_eff(N) = −2 log L(Θ*_N) / c + κ_N log(n / c), with n the model steps (samples after decimation) and c the
number of model steps spanned by ``correlation_time`` (≥ 1).  Eq (20) treats every sample as an independent
observation; the observation columns are not (smoothing, the motion columns' 0.5 s windows and the slow drift of
a demonstrator's motion make neighbouring samples share information — :mod:`core.segmentation` uses c = 0.25 s
with diagonal covariances, chosen on dev seeds together with the rules below), and the likelihood of n correlated
samples counts about n / c independent ones.  Without the correction BIC keeps falling with N; what J(N) does
with it instead — AE grows with N (more boundary terms), BIC falls, and J = ÃE + B̃IC of two monotone curves picks
whichever middle their normalisation happens to favour — is the behaviour the paper's Sec 3.10 does not describe.
How often each criterion picks the true N is measured on dev and test seeds by ``benchmarks.segmentation_report``
(README, "Results").  ``criterion="j"`` keeps the paper's rule.

*Transitional states.*  A likelihood criterion rewards any structure that recurs across demonstrations, and the
ramp into or out of a move recurs in every demonstration: fitted with one state more, the HSMM spends it on a
short state whose mean lies between its two neighbours' (half-way up the speed, half-turned towards the new
direction).  That is a transition between two phases, not a phase.  With ``min_separation`` set, a candidate is
admitted only if every interior state it examines has its mean at least that far from the segment joining its
neighbours' means (Euclidean distance in the standardised observation space, i.e. in pooled standard deviations
— :func:`state_separation`); N* is the best admitted candidate.  A state that repeats a neighbour has distance 0.
Which states are examined is ``transition_ratio``'s: None examines every interior state; a number ρ only the
*brief* ones, whose median duration over the demonstrations is under ρ times the shorter median of its two
neighbours (:func:`transition_separation`).  A transition is brief and intermediate; a phase that really lies
between its neighbours — a car's slow-down between cruising and waiting, a slow insertion between aligning and
releasing — lasts as long as they do and is a phase.  With the rule the effective-sample BIC can use a short
correlation time, because over-splitting no longer pays.  :mod:`core.segmentation`'s constants (c, s, ρ and the
skipped-state limit below) are the best cell of the grid that ``benchmarks.selection_study`` measures on dev
seeds (``docs/selection_study.json``).

*Skipped states.*  A phase of the task happens in every demonstration.  A left-to-right fit with one state too
many can also spend it on something only some demonstrations do (a hesitation, a correction): in the others the
state is squeezed to the shortest duration the model allows.  With ``max_collapsed`` set, a candidate is refused
when some state lasts at most ``collapse_factor`` × D_min in more than that fraction of the demonstrations
(:func:`collapsed_fraction`).  :mod:`core.segmentation` uses θ = 0.3 and 1.5 × D_min, chosen on dev seeds with
the others (``benchmarks.selection_study``; how many dev suites each rule gets right is in its
``docs/selection_study.json``).

*Merged restarts.*  Each candidate is one EM run from the change-point initialisation, and EM from there can end
in a fit that spends a state on a transition while missing a real phase — which the separation rule then refuses,
choosing too few phases.  The (N + 1)-state fit often holds every real phase plus one transitional state, so every
N is fitted once more from that fit with its weakest state (smallest separation) merged into its nearer neighbour
(:func:`merge_weakest_state`), and the likelier of the two N-state fits is kept (a merge-move restart in the spirit
of split-and-merge EM, Ueda et al. 2000), for one more EM run per candidate.  The largest candidate merges from an
(N_max + 1)-state fit made for that alone, never a candidate itself, so that it has two starts like the others.
Split moves from the (N − 1)-state fit (the best single change point of its strongest state) were measured on the
same dev suites and added nothing, so there are none.

*Second starts above the choice.*  One EM run (or two) per candidate is a weak search beside the alignment's own
(:mod:`core.segmentation.alignment`: consensus and template restarts); on a suite whose true N is the largest it
ended in a fit that splits a move's arrival and misses a phase only one channel shows, and N* came out one short.
With ``restart`` given, the candidate just above N* is refitted from that stronger search's boundaries; when the
refit is likelier it replaces the candidate and N* is chosen again, upwards until the choice stays.

All candidates share one decimation factor (that of the smallest N, which has the longest phases) so that
their likelihoods refer to the same observation stream and BIC values are comparable.  The sweep is
embarrassingly parallel: pass an ``executor`` with ``map(fn, items) -> list`` (:mod:`core.parallel`); the
worker :func:`fit_candidate` is module-level and its tasks are plain data, so they pickle.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.errors import ConfigurationError
from core.hsmm import HSMM
from core.metrics import alignment_error

__all__ = [
    "DEFAULT_N_VALUES",
    "CandidateTask",
    "CandidateFit",
    "SelectionResult",
    "normalise_curve",
    "joint_criterion",
    "fit_candidate",
    "common_decimation",
    "with_common_decimation",
    "state_separation",
    "transition_separation",
    "choose_admitted",
    "merge_weakest_state",
    "collapsed_fraction",
    "select_n_phases",
]

logger = logging.getLogger(__name__)

DEFAULT_N_VALUES: tuple[int, ...] = (2, 3, 4, 5, 6, 7, 8)
EPSILON = 1e-12
CRITERIA = ("effective-bic", "j")


def effective_bic(log_likelihood: float, n_parameters: int, n_obs: int, correlation_steps: float) -> float:
    """BIC_eff = −2 log L / c + κ log(n / c) with c = max(1, ``correlation_steps``) (module docstring)."""
    c = max(1.0, float(correlation_steps))
    return float(-2.0 * log_likelihood / c + n_parameters * math.log(max(n_obs / c, 1.0)))


def state_separation(means: np.ndarray) -> np.ndarray:
    """(N − 2,) distance of every interior state's mean from the segment joining its neighbours' means.

    For state i with neighbours a = μ_{i−1}, b = μ_{i+1}: min over λ ∈ [0, 1] of ‖μ_i − (a + λ (b − a))‖₂ — 0 for a
    state half-way between its neighbours or equal to one of them (module docstring, "transitional states").
    """
    mu = np.asarray(means, dtype=float)
    if mu.ndim != 2:
        raise ConfigurationError(f"means must be (N, k), got shape {mu.shape}")
    out = np.empty(max(mu.shape[0] - 2, 0))
    for i in range(1, mu.shape[0] - 1):
        a, b, x = mu[i - 1], mu[i + 1], mu[i]
        d = b - a
        denom = float(d @ d)
        lam = 0.0 if denom <= 0.0 else float(np.clip((x - a) @ d / denom, 0.0, 1.0))
        out[i - 1] = float(np.linalg.norm(x - a - lam * d))
    return out


def transition_separation(separation: np.ndarray, durations: np.ndarray, ratio: float | None) -> float:
    """The smallest of a fit's interior-state separations (:func:`state_separation`, (N − 2,)) among the states the
    transitional rule examines; inf when it examines none.

    ``durations`` is (M, N): every demonstration's decoded duration of every state.  With ``ratio`` None every
    interior state is examined; otherwise only those whose median duration is below ``ratio`` × the smaller
    median duration of its two neighbours (module docstring, "transitional states").
    """
    sep = np.asarray(separation, dtype=float).reshape(-1)
    d = np.asarray(durations, dtype=float)
    if d.ndim != 2 or d.shape[1] != sep.size + 2:
        raise ConfigurationError(f"durations must be (M, {sep.size + 2}), got shape {d.shape}")
    if ratio is not None:
        if not ratio > 0:
            raise ConfigurationError(f"transition_ratio must be None or positive, got {ratio}")
        med = np.median(d, axis=0)
        brief = med[1:-1] < ratio * np.minimum(med[:-2], med[2:])
        sep = sep[brief]
    return float(np.min(sep, initial=np.inf))


def merge_weakest_state(means: np.ndarray, boundaries: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Boundaries of a fit with one state fewer: the weakest interior state merged into its nearer neighbour.

    The weakest state is the one with the smallest :func:`state_separation` (a transition or a repeat of a
    neighbour); it joins the neighbour whose mean is closer, i.e. the boundary between the two is dropped in every
    demonstration.  Used to start the (N − 1)-state fit of the sweep from the N-state one (module docstring).
    """
    mu = np.asarray(means, dtype=float)
    if mu.shape[0] < 3:
        raise ConfigurationError(f"merging needs at least 3 states, got {mu.shape[0]}")
    i = 1 + int(np.argmin(state_separation(mu)))
    left = float(np.linalg.norm(mu[i] - mu[i - 1])) <= float(np.linalg.norm(mu[i] - mu[i + 1]))
    drop = i - 1 if left else i
    return [np.delete(np.asarray(b, dtype=np.int64), drop) for b in boundaries]


def _durations(boundaries: Sequence[np.ndarray], lengths: Sequence[int]) -> np.ndarray:
    """(M, N) decoded state durations from every demonstration's N − 1 boundaries and its length."""
    return np.array([np.diff(np.concatenate([[0], np.asarray(b, dtype=np.int64), [int(T)]]))
                     for b, T in zip(boundaries, lengths)])


def collapsed_fraction(
    boundaries: Sequence[np.ndarray], lengths: Sequence[int], min_duration: int, factor: float
) -> float:
    """The largest fraction of demonstrations in which one state lasts at most ``factor`` × ``min_duration``
    samples (module docstring, "skipped states"); 0 without demonstrations."""
    durations = _durations(boundaries, lengths)
    if durations.size == 0:
        return 0.0
    return float(np.max(np.mean(durations <= factor * min_duration, axis=0)))


def choose_admitted(
    bic_eff: np.ndarray,
    separation: np.ndarray,
    min_separation: float | None,
    collapsed: np.ndarray | None = None,
    max_collapsed: float | None = None,
) -> tuple[int, np.ndarray]:
    """The index of the smallest BIC_eff among the admitted candidates, and the (C,) admitted mask.

    Admitted: the candidate's separation (:func:`transition_separation`) is ≥ ``min_separation`` (all when None)
    and its :func:`collapsed_fraction` is ≤ ``max_collapsed`` (no limit when None); when none passes, the first
    candidate (smallest N) alone.
    """
    sep = np.asarray(separation, dtype=float)
    admitted = np.ones(sep.shape, dtype=bool) if min_separation is None else sep >= min_separation
    if max_collapsed is not None and collapsed is not None:
        admitted &= np.asarray(collapsed, dtype=float) <= max_collapsed
    if not admitted.any():
        admitted[0] = True
    return int(np.argmin(np.where(admitted, np.asarray(bic_eff, dtype=float), np.inf))), admitted


def normalise_curve(values: Sequence[float] | np.ndarray, eps: float = EPSILON) -> np.ndarray:
    """(v − min v) / (max v − min v + ε) over the candidate set (Sec 3.10)."""
    v = np.asarray(values, dtype=float)
    return (v - v.min()) / (v.max() - v.min() + eps)


def joint_criterion(
    ae: np.ndarray, bic: np.ndarray, eps: float = EPSILON
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ÃE(N), B̃IC(N) and J(N) = ÃE(N) + B̃IC(N) (Sec 3.10)."""
    ae_norm = normalise_curve(ae, eps)
    bic_norm = normalise_curve(bic, eps)
    return ae_norm, bic_norm, ae_norm + bic_norm


@dataclass(frozen=True)
class CandidateTask:
    """One N of the sweep, as plain data (picklable).

    ``init_boundaries`` is one (N − 1,) array per demonstration or None (equal pieces).
    """

    n_states: int
    observations: list[np.ndarray]
    init_boundaries: list[np.ndarray] | None
    hsmm_options: dict[str, Any]
    dt: float


@dataclass(frozen=True)
class CandidateFit:
    """Result of one N: boundaries per demonstration, AE (s), BIC, log-likelihood, κ_N and the model."""

    n_states: int
    boundaries: list[np.ndarray]
    ae: float
    bic: float
    log_likelihood: float
    n_parameters: int
    model: HSMM
    n_obs: int = 0


def fit_candidate(task: CandidateTask) -> CandidateFit:
    """Fit the HSMM for one N, decode every demonstration, and evaluate AE (Eq 19) and BIC (Eq 20)."""
    model = HSMM(task.n_states, **task.hsmm_options).fit(
        task.observations, init_boundaries=task.init_boundaries
    )
    boundaries = [model.decode(X).boundaries for X in task.observations]
    n_obs = sum(-(-X.shape[0] // model.decimation_) for X in task.observations)
    return CandidateFit(
        n_states=task.n_states,
        boundaries=boundaries,
        ae=alignment_error(boundaries, task.dt),  # Eq (19)
        bic=model.bic(task.observations),  # Eq (20)
        log_likelihood=model.log_likelihood_,
        n_parameters=model.n_parameters(),
        model=model,
        n_obs=n_obs,
    )


@dataclass(frozen=True)
class SelectionResult:
    """The N-curves of Fig. 13 and the choice N* = argmin J.

    Attributes
    ----------
    n_values : ndarray (C,) int
    ae, bic : ndarray (C,)              AE(N) in seconds (Eq 19), BIC(N) (Eq 20)
    ae_norm, bic_norm, j : ndarray (C,) normalised curves and J(N) = ÃE + B̃IC
    bic_eff : ndarray (C,)              the effective-sample BIC (module docstring)
    separation : ndarray (C,)           :func:`transition_separation` of each candidate (inf: no state examined)
    collapsed : ndarray (C,)            :func:`collapsed_fraction` of each candidate
    admitted : ndarray (C,) bool        candidates that pass ``min_separation`` and ``max_collapsed``
    best : int                          N* by ``criterion``
    best_ae, best_bic, best_j, best_bic_eff : int   the choice of each curve alone
    criterion : str
    log_likelihood, n_parameters : ndarray (C,)
    candidates : list of CandidateFit   per N, with boundaries and model
    """

    n_values: np.ndarray
    ae: np.ndarray
    bic: np.ndarray
    ae_norm: np.ndarray
    bic_norm: np.ndarray
    j: np.ndarray
    best: int
    best_ae: int
    best_bic: int
    log_likelihood: np.ndarray
    n_parameters: np.ndarray
    candidates: list[CandidateFit] = field(repr=False)
    bic_eff: np.ndarray = field(default_factory=lambda: np.zeros(0))
    best_j: int = 0
    best_bic_eff: int = 0
    criterion: str = "effective-bic"
    separation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    admitted: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    collapsed: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def candidate(self, n_states: int) -> CandidateFit:
        """The fit for one N."""
        for c in self.candidates:
            if c.n_states == n_states:
                return c
        raise ConfigurationError(f"N={n_states} was not among the candidates {self.n_values.tolist()}")

    def to_dict(self) -> dict[str, Any]:
        """The curves as JSON-ready lists."""
        return {
            "n_values": self.n_values.tolist(),
            "ae": self.ae.tolist(),
            "bic": self.bic.tolist(),
            "ae_norm": self.ae_norm.tolist(),
            "bic_norm": self.bic_norm.tolist(),
            "j": self.j.tolist(),
            "bic_eff": self.bic_eff.tolist(),
            "best": self.best,
            "best_ae": self.best_ae,
            "best_bic": self.best_bic,
            "best_j": self.best_j,
            "best_bic_eff": self.best_bic_eff,
            "criterion": self.criterion,
            "separation": [float(v) if np.isfinite(v) else None for v in self.separation],
            "admitted": [bool(v) for v in self.admitted],
            "collapsed": [float(v) for v in self.collapsed],
        }


def common_decimation(lengths: Sequence[int], n_min: int, duration_budget: int = 256) -> int:
    """The decimation factor :class:`~core.hsmm.HSMM` would choose for equal pieces at the smallest N.

    Equal pieces of T_m / N: D_max ≈ max(mean + 5·max(std, 0.25·mean), 1.5·longest) (the HSMM's own rule), and
    r = ⌈D_max / duration_budget⌉.
    """
    pieces = np.asarray(lengths, dtype=float) / n_min
    mean = float(pieces.mean())
    std = max(float(pieces.std()), 0.25 * mean, 1.0)
    d_max = min(max(mean + 5.0 * std, 1.5 * float(pieces.max())), float(max(lengths)))
    return max(1, math.ceil(d_max / duration_budget))


def with_common_decimation(options: dict[str, Any], lengths: Sequence[int], n_min: int) -> dict[str, Any]:
    """``options`` with ``decimation`` set to :func:`common_decimation` at the smallest N — unless the caller fixed
    a decimation or a ``max_duration`` — so that every fit of a sweep sees the same observation stream."""
    out = dict(options)
    if out.get("max_duration") is None and out.get("decimation", "auto") == "auto":
        out["decimation"] = common_decimation(lengths, n_min, int(out.get("duration_budget", 256)))
    return out


def _refit_merged(
    results: list[CandidateFit], obs: list[np.ndarray], options: dict[str, Any], dt: float,
    run: Callable[[list[CandidateTask]], list[CandidateFit]],
) -> list[CandidateFit]:
    """Each N refitted from the (N + 1)-state fit with its weakest state merged; the likelier fit is kept."""
    by_n = {r.n_states: r for r in results}
    tasks = [
        CandidateTask(r.n_states, obs, merge_weakest_state(by_n[r.n_states + 1].model.means_,
                                                           by_n[r.n_states + 1].boundaries), options, dt)
        for r in results if r.n_states + 1 in by_n and r.n_states >= 2
    ]
    refits = {f.n_states: f for f in run(tasks)}
    return [
        refits[r.n_states] if r.n_states in refits and refits[r.n_states].log_likelihood > r.log_likelihood else r
        for r in results
    ]


def select_n_phases(
    observations: Sequence[np.ndarray],
    n_values: Sequence[int] = DEFAULT_N_VALUES,
    *,
    dt: float = 1.0,
    init_boundaries: Callable[[int], list[np.ndarray] | None] | None = None,
    hsmm_options: dict[str, Any] | None = None,
    executor: Any = None,
    progress: Callable[..., Any] | None = None,
    criterion: str = "effective-bic",
    correlation_time: float = 0.5,
    min_separation: float | None = None,
    transition_ratio: float | None = None,
    max_collapsed: float | None = None,
    collapse_factor: float = 1.0,
    refit_merged: bool = True,
    restart: Callable[[int], list[np.ndarray]] | None = None,
) -> SelectionResult:
    """Fit one HSMM per N and choose N* by the effective-sample BIC (default) or the paper's J(N) = ÃE + B̃IC.

    Parameters
    ----------
    observations : list of ndarray (T_m, k)
        The HSMM observations of every demonstration (not modified).
    n_values : sequence of int
        Candidate set 𝒩 (default 2..8); at least two values, each ≥ 1.
    dt : float
        Sample period, so that AE is in seconds.
    init_boundaries : callable N -> list of (N − 1,) int arrays, optional
        Initial segmentation for each N (e.g. :func:`core.segmentation.keyframe_boundaries`); equal pieces if
        None.
    hsmm_options : dict, optional
        Keyword arguments of :class:`~core.hsmm.HSMM` (topology, duration, n_init, random_state, ...).
    executor : object with ``map(fn, items) -> list``, optional
        Runs the candidates (e.g. ``core.parallel.ProcessExecutor``); plain serial ``map`` when None.
    progress : callable, optional
        ``progress("selection", n_states=N, ae=..., bic=..., done=i, total=C)`` after the sweep, per
        candidate.
    criterion : {"effective-bic", "j"}
        Which curve chooses N* (module docstring).
    correlation_time : float
        Seconds over which observations share data (c of BIC_eff is this in model steps).
    min_separation : float, optional
        Admit only candidates whose interior states all lie at least this far from their neighbours' segment
        (module docstring, "transitional states"; left-to-right topology only).  The effective-sample BIC then
        chooses among the admitted ones; when none is admitted, the smallest N.  None admits every candidate.
    transition_ratio : float, optional
        Examine only the brief interior states, whose median duration is under this times the shorter one of
        their neighbours (:func:`transition_separation`); None examines every interior state.
    max_collapsed, collapse_factor : float
        Refuse candidates with a state that lasts at most ``collapse_factor`` × D_min in more than
        ``max_collapsed`` of the demonstrations (module docstring, "skipped states"; None: no limit).
    refit_merged : bool
        Fit every N once more from the (N + 1)-state fit with its weakest state merged away
        (:func:`merge_weakest_state`) and keep whichever of the two fits has the higher likelihood (module
        docstring, "merged restarts"; left-to-right topology only); the largest N merges from one more fit, so
        ``init_boundaries`` is also called with max(𝒩) + 1.
    restart : callable N -> list of (N − 1,) int arrays, optional
        A stronger search's boundaries for N (e.g. the full alignment of :mod:`core.segmentation`), asked for the
        N just above the choice: the candidate is refitted from them, kept when likelier, and N* chosen again,
        upwards until the choice stays (module docstring, "second starts above the choice";
        ``criterion="effective-bic"`` only).

    Returns
    -------
    SelectionResult
    """
    if criterion not in CRITERIA:
        raise ConfigurationError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    if min_separation is not None and not min_separation >= 0:
        raise ConfigurationError(f"min_separation must be None or non-negative, got {min_separation}")
    if transition_ratio is not None and not transition_ratio > 0:
        raise ConfigurationError(f"transition_ratio must be None or positive, got {transition_ratio}")
    if max_collapsed is not None and not 0 <= max_collapsed <= 1:
        raise ConfigurationError(f"max_collapsed must be None or in [0, 1], got {max_collapsed}")
    if not collapse_factor > 0:
        raise ConfigurationError(f"collapse_factor must be positive, got {collapse_factor}")
    values = sorted({int(n) for n in n_values})
    if len(values) < 2 or values[0] < 1:
        raise ConfigurationError(
            f"n_values needs at least two distinct positive integers, got {list(n_values)}"
        )
    obs = [np.asarray(X, dtype=float) for X in observations]
    options = with_common_decimation(dict(hsmm_options or {}), [X.shape[0] for X in obs], values[0])
    ordered = options.get("topology", "left-to-right") == "left-to-right"  # neighbours exist in a fixed order
    merging = refit_merged and ordered
    # with merged restarts the largest N needs an (N + 1)-state fit to merge from: fitted, never a candidate
    fitted = [*values, values[-1] + 1] if merging else values
    tasks = [
        CandidateTask(n, obs, init_boundaries(n) if init_boundaries is not None else None, options, float(dt))
        for n in fitted
    ]
    def run(batch: list[CandidateTask]) -> list[CandidateFit]:
        return list(map(fit_candidate, batch)) if executor is None else list(executor.map(fit_candidate, batch))

    results: list[CandidateFit] = run(tasks)
    if merging:
        results = _refit_merged(results, obs, options, float(dt), run)[: len(values)]
    lengths = [X.shape[0] for X in obs]
    rule: dict[str, Any] = dict(
        correlation_time=correlation_time, transition_ratio=transition_ratio, collapse_factor=collapse_factor,
        min_separation=min_separation if ordered else None, max_collapsed=max_collapsed if ordered else None,
    )
    curves = _choice(results, values, lengths, float(dt), **rule)
    while restart is not None and criterion == "effective-bic":  # N* only moves up, so no N is asked twice
        up = curves["best_bic_eff"] + 1
        if up not in values:
            break
        i = values.index(up)
        refit = fit_candidate(CandidateTask(up, obs, restart(up), options, float(dt)))
        if refit.log_likelihood <= results[i].log_likelihood:
            break
        results[i] = refit
        before = curves["best_bic_eff"]
        curves = _choice(results, values, lengths, float(dt), **rule)
        if curves["best_bic_eff"] <= before:
            break
    best = curves["best_bic_eff"] if criterion == "effective-bic" else curves["best_j"]
    logger.info("model selection: BIC_eff(N) = %s, separation(N) = %s, J(N) = %s -> N* = %d",
                np.round(curves["bic_eff"], 1).tolist(), np.round(curves["separation"], 2).tolist(),
                np.round(curves["j"], 3).tolist(), best)
    if progress is not None:
        for i, r in enumerate(results):
            progress("selection", n_states=r.n_states, ae=r.ae, bic=r.bic, done=i + 1, total=len(results))
    return SelectionResult(best=best, candidates=results, criterion=criterion, **curves)


def _choice(
    results: list[CandidateFit], values: list[int], lengths: list[int], dt: float, *, correlation_time: float,
    transition_ratio: float | None, collapse_factor: float, min_separation: float | None,
    max_collapsed: float | None,
) -> dict[str, Any]:
    """Every curve of :class:`SelectionResult` for these fits, and each curve's choice (the module docstring's
    rules; ``min_separation`` and ``max_collapsed`` None when the topology has no fixed order)."""
    ae = np.array([r.ae for r in results])
    bic = np.array([r.bic for r in results])
    ae_norm, bic_norm, j = joint_criterion(ae, bic)
    n_arr = np.array(values, dtype=int)
    bic_eff = np.array([
        effective_bic(r.log_likelihood, r.n_parameters, r.n_obs, correlation_time / (dt * r.model.decimation_))
        for r in results
    ])
    separation = np.array([
        transition_separation(state_separation(r.model.means_), _durations(r.boundaries, lengths), transition_ratio)
        for r in results
    ])
    collapsed = np.array([
        collapsed_fraction(r.boundaries, lengths, r.model.min_duration_ * r.model.decimation_, collapse_factor)
        for r in results
    ])
    chosen, admitted = choose_admitted(bic_eff, separation, min_separation, collapsed, max_collapsed)
    return dict(
        n_values=n_arr, ae=ae, bic=bic, ae_norm=ae_norm, bic_norm=bic_norm, j=j,
        best_ae=int(n_arr[int(np.argmin(ae))]), best_bic=int(n_arr[int(np.argmin(bic))]),
        log_likelihood=np.array([r.log_likelihood for r in results]),
        n_parameters=np.array([r.n_parameters for r in results]),
        bic_eff=bic_eff,
        best_j=int(n_arr[int(np.argmin(j))]),  # argmin returns the first (smallest N) on ties
        best_bic_eff=int(n_arr[chosen]), separation=separation, admitted=admitted, collapsed=collapsed,
    )
