"""The explicit-duration HSMM estimator (Sec 2.3): joint EM over demonstrations, Viterbi, online phase.

Model (Eq 11).  N phases; ``topology="left-to-right"`` visits every phase exactly once in order (π = e_1,
a_{i,i+1} = 1, the sequence must end in phase N — no parameters), ``"ergodic"`` allows any i → j ≠ i
(self-transitions are forbidden because a dwell is a duration, not a loop).  Emissions are a Gaussian or a
small GMM per phase (:mod:`core.hsmm.emissions`); durations one of the truncated families of
:mod:`core.hsmm.durations`, stored as an (N, D_max) log-pmf matrix.

Fitting (Eq 12–18).  :meth:`HSMM.fit` maximises L(Θ) = Σ_m log P(O^(m) | Θ) (Eq 12).  Each EM iteration runs
the log-domain forward (Eq 13) and backward (Eq 14) kernels of :mod:`core.hsmm.kernels` on every
demonstration, sums the state posteriors (Eq 15), duration and transition posteriors (Eq 16) into corpus-level
sufficient statistics, and applies the M-step (Eq 17).  The log-likelihood is recorded at every E-step
(``log_likelihood_history_``, non-decreasing) and EM stops when its increase per observation falls below
``tol`` or after ``max_iter`` E-steps; the parameters kept are those whose likelihood was last evaluated.
``max_iter=0`` (with ``n_init=1``) only initialises: the parameters are those estimated from the initial
segmentation, no E-step runs and ``log_likelihood_`` is NaN — what a caller that only decodes needs (the weight
calibration's objective, :mod:`core.segmentation.calibration`).

Initialisation.  From an initial segmentation of each demonstration into N consecutive pieces —
``init_boundaries`` (the caller builds them from keyframes, see
:func:`core.segmentation.keyframe_boundaries`), else equal-length pieces — phase k's emission density is
estimated from the samples of piece k of every demonstration and its duration distribution from the piece
lengths (mean m, std s floored at max(0.25 m, 1)). Restart 0 uses these boundaries as given; when they were
given and ``n_init`` ≥ 2, restart 1 starts from the equal-length pieces instead (``equal_split_restart``, on by
default: a caller's segmentation can sit in a poor basin, and the equal split is the duration-free prior); the
remaining restarts jitter every boundary of the given segmentation by a Gaussian of standard deviation
``init_jitter`` × (mean piece length), drawn from ``random_state``.  The restart with the best final likelihood
is kept.

D_max and decimation (chosen here, and why).  Cost is linear in D_max, and D_max must cover the duration
distribution, so it is set from the initial pieces (of every starting segmentation):
D_max = max_i ⌈max(m_i + 5 s_i, 1.5 · longest piece_i)⌉, which puts less than ~3·10⁻⁷ of a Gaussian-shaped
prior beyond D_max (capped at the longest demonstration).
When ``max_duration`` is not given and that D_max exceeds ``duration_budget`` (default 256) samples, the model
runs on a decimated stream: consecutive blocks of r = ⌈D_max / duration_budget⌉ samples are replaced by their
mean (averaging, rather than dropping samples, keeps the noise reduction), D_max is recomputed in decimated
units, and everything returned — boundaries, state paths, posteriors, online elapsed time, durations — is
mapped back to original samples (a decimated boundary b becomes b · r; the alignment resolution is then r
samples).  Phases long compared with their spread are exactly where this loses nothing: boundary placement
errors of ≤ r/2 samples are small relative to durations of ≥ budget/2.25 · r samples.  Emission parameters
then describe block means and ``score``/``bic`` refer to the decimated stream; pass ``decimation=1`` to
forbid it.

Shortest phase.  ``min_duration`` (D_min, default 1) gives durations below it probability zero in every
family; :mod:`core.segmentation` sets it to the boundary tolerance δ so that short transition ramps cannot
become phases of their own.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator

from core.errors import ConfigurationError, DemonstrationError, NotFittedError
from core.hsmm import kernels
from core.hsmm.durations import FAMILIES, DurationModel, n_free_duration_parameters
from core.hsmm.emissions import EmissionStats, GaussianMixtureEmission, n_free_emission_parameters

__all__ = ["HSMM", "HSMMPath", "OnlinePhase", "TOPOLOGIES"]

logger = logging.getLogger(__name__)

TOPOLOGIES = ("left-to-right", "ergodic")
EMISSIONS = ("gaussian", "gmm")
COVARIANCES = ("full", "diag")


@dataclass(frozen=True)
class HSMMPath:
    """A Viterbi decoding in original samples.

    Attributes
    ----------
    states : ndarray (T,) int            phase of every sample
    boundaries : ndarray (K − 1,) int    first sample of segments 2..K (left-to-right: K = N, phases 2..N)
    durations : ndarray (K,) int         segment lengths, summing to T
    segment_states : ndarray (K,) int    phase of each segment
    log_prob : float                     log P(O, Q*, D*) of the path (decimated stream if decimated)
    """

    states: np.ndarray
    boundaries: np.ndarray
    durations: np.ndarray
    segment_states: np.ndarray
    log_prob: float


@dataclass(frozen=True)
class OnlinePhase:
    """Current phase of a partial demonstration and the time spent in it (samples), with its posterior.

    ``posterior`` (N, E) is P(phase i, elapsed e | o_<T) for e = 1..E in (decimated) steps of ``step``
    samples.
    """

    phase: int
    elapsed: int
    probability: float
    phase_probabilities: np.ndarray
    posterior: np.ndarray
    step: int

    def __iter__(self):  # type: ignore[no-untyped-def]
        """``phase, elapsed = model.online_phase(X)`` (the contract's tuple form)."""
        return iter((self.phase, self.elapsed))


def _block_means(X: np.ndarray, r: int) -> np.ndarray:
    if r == 1:
        return X
    n = X.shape[0]
    n_blocks = -(-n // r)
    out = np.empty((n_blocks, X.shape[1]))
    full = n // r
    if full:
        out[:full] = X[: full * r].reshape(full, r, X.shape[1]).mean(axis=1)
    if full < n_blocks:
        out[full] = X[full * r :].mean(axis=0)
    return out


class HSMM(BaseEstimator):  # type: ignore[misc]
    """Explicit-duration hidden semi-Markov model fitted jointly to several demonstrations.

    Parameters
    ----------
    n_states : int
        N, the number of phases.
    topology : {"left-to-right", "ergodic"}
        Left-to-right (default, for alignment): each phase once, in order, no skips.  Ergodic: any phase may
        follow any other, self-transitions forbidden.
    duration : {"gamma", "nonparametric", "gaussian", "poisson", "geometric"}
        Duration family, truncated to 1..D_max (``geometric`` makes the model an HMM, for the baseline).
    emission : {"gaussian", "gmm"}
        One Gaussian per phase, or a mixture of ``n_mix`` Gaussians.
    covariance : {"full", "diag"}
    n_mix : int
        Components per phase when ``emission="gmm"``.
    max_duration : int, optional
        D_max in samples; chosen from the data when None (module docstring).
    min_duration : int
        D_min in samples, the shortest possible phase (durations below it get probability 0); 1 = none.
    decimation : "auto" or int
        Block-mean decimation factor r ("auto": only when D_max would exceed ``duration_budget``).
    duration_budget : int
        Largest D_max (in model steps) the automatic rule accepts before decimating.
    reg_covar : float
        Diagonal floor δ added to every covariance.
    n_init : int
        EM restarts; the best final likelihood is kept.
    init_jitter : float
        Boundary jitter of the jittered restarts, as a fraction of the mean initial phase length.
    equal_split_restart : bool
        With ``init_boundaries`` and ``n_init`` >= 2, restart 1 starts from equal-length pieces.
    random_state : int or None
        Seed of the restarts' jitter and of :meth:`sample` when it gets no seed.
    tol : float
        Convergence threshold on the log-likelihood increase per observation.
    max_iter : int
        Maximum number of EM iterations per restart; 0 (only with ``n_init=1``) initialises without EM.
    """

    def __init__(
        self,
        n_states: int,
        *,
        topology: str = "left-to-right",
        duration: str = "gamma",
        emission: str = "gaussian",
        covariance: str = "full",
        n_mix: int = 2,
        max_duration: int | None = None,
        min_duration: int = 1,
        decimation: str | int = "auto",
        duration_budget: int = 256,
        reg_covar: float = 1e-3,
        n_init: int = 3,
        init_jitter: float = 0.1,
        equal_split_restart: bool = True,
        random_state: int | None = 0,
        tol: float = 1e-4,
        max_iter: int = 100,
    ) -> None:
        self.n_states = n_states
        self.topology = topology
        self.duration = duration
        self.emission = emission
        self.covariance = covariance
        self.n_mix = n_mix
        self.max_duration = max_duration
        self.min_duration = min_duration
        self.decimation = decimation
        self.duration_budget = duration_budget
        self.reg_covar = reg_covar
        self.n_init = n_init
        self.init_jitter = init_jitter
        self.equal_split_restart = equal_split_restart
        self.random_state = random_state
        self.tol = tol
        self.max_iter = max_iter

    # ------------------------------------------------------------------------------------------- validation

    def _check_hyperparameters(self) -> None:
        if not isinstance(self.n_states, int | np.integer) or self.n_states < 1:
            raise ConfigurationError(f"n_states must be a positive integer, got {self.n_states!r}")
        if self.topology not in TOPOLOGIES:
            raise ConfigurationError(f"topology must be one of {TOPOLOGIES}, got {self.topology!r}")
        if self.topology == "ergodic" and self.n_states < 2:
            raise ConfigurationError("an ergodic HSMM needs n_states >= 2 (self-transitions are forbidden)")
        if self.duration not in FAMILIES:
            raise ConfigurationError(f"duration must be one of {FAMILIES}, got {self.duration!r}")
        if self.emission not in EMISSIONS:
            raise ConfigurationError(f"emission must be one of {EMISSIONS}, got {self.emission!r}")
        if self.covariance not in COVARIANCES:
            raise ConfigurationError(f"covariance must be one of {COVARIANCES}, got {self.covariance!r}")
        if self.emission == "gmm" and (not isinstance(self.n_mix, int | np.integer) or self.n_mix < 1):
            raise ConfigurationError(f"n_mix must be a positive integer, got {self.n_mix!r}")
        if self.max_duration is not None and (
            int(self.max_duration) != self.max_duration or self.max_duration < 1
        ):
            raise ConfigurationError(
                f"max_duration must be a positive integer or None, got {self.max_duration!r}"
            )
        if not isinstance(self.min_duration, int | np.integer) or self.min_duration < 1:
            raise ConfigurationError(f"min_duration must be a positive integer, got {self.min_duration!r}")
        if self.decimation != "auto" and (
            not isinstance(self.decimation, int | np.integer) or int(self.decimation) < 1
        ):
            raise ConfigurationError(
                f"decimation must be 'auto' or a positive integer, got {self.decimation!r}"
            )
        if self.duration_budget < 2:
            raise ConfigurationError(f"duration_budget must be at least 2, got {self.duration_budget}")
        if not self.reg_covar >= 0:
            raise ConfigurationError(f"reg_covar must be non-negative, got {self.reg_covar}")
        if self.n_init < 1:
            raise ConfigurationError(f"n_init must be at least 1, got {self.n_init}")
        if self.max_iter < 0:
            raise ConfigurationError(f"max_iter must be non-negative, got {self.max_iter}")
        if self.max_iter == 0 and self.n_init != 1:
            raise ConfigurationError(
                f"max_iter=0 only initialises, so restarts cannot be compared; use n_init=1 (got {self.n_init})"
            )
        if not self.tol >= 0:
            raise ConfigurationError(f"tol must be non-negative, got {self.tol}")

    def _validate_observations(
        self, observations: Sequence[np.ndarray] | np.ndarray, fitted: bool
    ) -> list[np.ndarray]:
        if isinstance(observations, np.ndarray) and observations.ndim == 2:
            observations = [observations]
        out = []
        for m, X in enumerate(observations):
            arr = np.array(X, dtype=float)  # copy: never alias or mutate the caller's arrays
            if arr.ndim == 1:
                arr = arr[:, None]
            if arr.ndim != 2 or arr.shape[0] == 0:
                raise DemonstrationError(f"observation sequence {m} must have shape (T, k) with T >= 1")
            if not np.isfinite(arr).all():
                raise DemonstrationError(
                    f"observation sequence {m} contains NaN or inf; fill gaps before fitting"
                )
            out.append(arr)
        if not out:
            raise DemonstrationError("fit needs at least one observation sequence")
        widths = {a.shape[1] for a in out}
        if len(widths) != 1:
            raise DemonstrationError(
                f"all observation sequences need the same number of columns, got {sorted(widths)}"
            )
        if fitted and out[0].shape[1] != self.n_features_in_:
            raise DemonstrationError(
                f"the model was fitted on {self.n_features_in_} features but got {out[0].shape[1]}"
            )
        return out

    def _check_fitted(self) -> None:
        if not hasattr(self, "emission_"):
            raise NotFittedError("this HSMM is not fitted yet; call fit(observations) first")

    # ------------------------------------------------------------------------------------------- parameters

    @property
    def log_startprob_(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.log(self.startprob_)

    @property
    def log_transmat_(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.log(self.transmat_)

    @property
    def log_duration_(self) -> np.ndarray:
        """(N, D_max) log-pmf matrix of the fitted durations (in model steps of ``decimation_`` samples)."""
        self._check_fitted()
        return self.duration_.log_pmf()

    @property
    def means_(self) -> np.ndarray:
        """(N, k) phase means (mixture-weighted for a GMM)."""
        self._check_fitted()
        return np.einsum("nm,nmk->nk", self.emission_.weights, self.emission_.means)

    def _log_end(self, partial: bool) -> np.ndarray:
        n = self.n_states
        if partial or self.topology == "ergodic":
            return np.zeros(n)
        out = np.full(n, -np.inf)
        out[-1] = 0.0
        return out

    def _structure(self) -> tuple[np.ndarray, np.ndarray]:
        """Fixed start and transition matrices of the topology (uniform over allowed entries)."""
        n = self.n_states
        if self.topology == "left-to-right":
            start = np.zeros(n)
            start[0] = 1.0
            trans = np.zeros((n, n))
            for i in range(n - 1):
                trans[i, i + 1] = 1.0
            return start, trans
        start = np.full(n, 1.0 / n)
        trans = (np.ones((n, n)) - np.eye(n)) / (n - 1)
        return start, trans

    def n_parameters(self) -> int:
        """κ_N of Eq (20): free parameters the topology allows (forbidden transitions are not parameters).

        Emissions N·(K·(k + cov) + K − 1); durations N × (family's free parameters, D_max − 1 if
        nonparametric); left-to-right start and transitions are fixed (0); ergodic has N − 1 start and N·(N −
        2) transition parameters (each row has N − 1 allowed entries summing to one).
        """
        self._check_fitted()
        n = self.n_states
        k_mix = self.n_mix if self.emission == "gmm" else 1
        kappa = n * n_free_emission_parameters(self.n_features_in_, k_mix, self.covariance)
        kappa += n * n_free_duration_parameters(self.duration, self.max_duration_, self.min_duration_)
        if self.topology == "ergodic":
            kappa += (n - 1) + n * (n - 2)
        return int(kappa)

    # ------------------------------------------------------------------------------------------- inference

    def _inputs(self, X: np.ndarray, partial: bool) -> tuple[np.ndarray, ...]:
        """Kernel inputs of one (decimated) sequence: start, trans, dur, dur_last, end, cumulative sums."""
        log_dur = self._log_dur_cache
        log_dur_last = self._log_surv_cache if partial else log_dur
        log_cum = kernels.cumulative_log_emissions(self.emission_.log_prob(X))
        return (
            self.log_startprob_,
            self.log_transmat_,
            log_dur,
            log_dur_last,
            self._log_end(partial),
            log_cum,
        )

    def _refresh_caches(self) -> None:
        log_dur = np.ascontiguousarray(self.duration_.log_pmf())
        self._log_dur_cache = log_dur
        # log survival log P(d' >= d), for a right-censored last segment of a partial sequence
        rev = np.logaddexp.accumulate(log_dur[:, ::-1], axis=1)[:, ::-1]
        self._log_surv_cache = np.ascontiguousarray(np.minimum(rev, 0.0))

    def _e_step(self, X: np.ndarray, partial: bool = False) -> tuple[float, tuple[np.ndarray, ...]]:
        ls, lt, ld, ldl, le, cum = self._inputs(X, partial)
        alpha, v, log_lik = kernels.forward(ls, lt, ld, ldl, le, cum)
        if not np.isfinite(log_lik):
            return log_lik, ()
        beta, bstar, _ = kernels.backward(ls, lt, ld, ldl, le, cum)
        gamma, eta, xi, start = kernels.posteriors(lt, ld, ldl, cum, alpha, v, beta, bstar, log_lik)
        return log_lik, (gamma, eta, xi, start)

    def _infeasible(self, T: int) -> DemonstrationError:
        return DemonstrationError(
            f"a sequence of {T} model steps has zero likelihood under this HSMM (a left-to-right model needs "
            f"between {self.n_states} x min_duration ({self.min_duration_}) and {self.n_states} x "
            f"max_duration ({self.max_duration_}) steps, and a nonparametric duration pmf may exclude some "
            "lengths); use fewer phases, a larger max_duration or a parametric duration family"
        )

    # ------------------------------------------------------------------------------------------- fitting

    def _initial_boundaries(
        self, lengths: list[int], init_boundaries: Sequence[np.ndarray] | None
    ) -> list[np.ndarray]:
        n = self.n_states
        if init_boundaries is None:
            return [np.round(np.arange(1, n) * T / n).astype(int) for T in lengths]
        if len(init_boundaries) != len(lengths):
            raise ConfigurationError(
                f"init_boundaries has {len(init_boundaries)} entries for {len(lengths)} demonstrations; "
                "give one (n_states - 1,) array per demonstration"
            )
        out = []
        for m, (b, T) in enumerate(zip(init_boundaries, lengths)):
            arr = np.asarray(b, dtype=float).reshape(-1)
            if arr.size != n - 1:
                raise ConfigurationError(
                    f"init_boundaries[{m}] has {arr.size} entries; n_states={n} needs {n - 1} boundaries"
                )
            out.append(self._sanitise(arr, T))
        return out

    def _sanitise(self, b: np.ndarray, T: int) -> np.ndarray:
        """Sorted integer boundaries with every piece at least one sample long (and T >= N)."""
        n = self.n_states
        b = np.sort(np.round(b).astype(int))
        for k in range(n - 1):  # forward pass: b_k >= k + 1 and strictly increasing
            lo = (b[k - 1] + 1) if k > 0 else 1
            b[k] = max(b[k], lo)
        for k in range(n - 2, -1, -1):  # backward pass: leave room for the remaining pieces
            hi = (b[k + 1] - 1) if k < n - 2 else T - 1
            b[k] = min(b[k], hi)
        return b

    def _choose_max_duration(self, lengths: np.ndarray | list[np.ndarray], longest_sequence: int) -> int:
        """D_max from the initial piece lengths: an (M, N) array, or one array of run lengths per phase."""
        if isinstance(lengths, np.ndarray):
            means = lengths.mean(axis=0)
            stds = np.maximum(lengths.std(axis=0), np.maximum(0.25 * means, 1.0))
            longest = float(lengths.max())
        else:
            means = np.array([v.mean() for v in lengths])
            stds = np.maximum(np.array([v.std() for v in lengths]), np.maximum(0.25 * means, 1.0))
            longest = max(float(v.max()) for v in lengths)
        d_max = int(math.ceil(max(np.max(means + 5.0 * stds), 1.5 * longest)))
        return max(2, min(d_max, longest_sequence))

    def _piece_lengths(self, boundaries: list[np.ndarray], lengths: list[int]) -> np.ndarray:
        return np.array(
            [np.diff(np.concatenate([[0], b, [T]])) for b, T in zip(boundaries, lengths)], dtype=float
        )

    def _initial_runs(
        self, lengths: list[int], init_labels: Sequence[np.ndarray]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """(run boundaries, run phases) of every demonstration's initial labels, checked."""
        n = self.n_states
        if len(init_labels) != len(lengths):
            raise ConfigurationError(
                f"init_labels has {len(init_labels)} entries for {len(lengths)} demonstrations; "
                "give one (T_m,) label array per demonstration"
            )
        out = []
        for m, (z, T) in enumerate(zip(init_labels, lengths)):
            arr = np.asarray(z).reshape(-1)
            if arr.size != T:
                raise ConfigurationError(f"init_labels[{m}] has {arr.size} labels for {T} samples")
            if arr.size and (not np.issubdtype(arr.dtype, np.integer) or arr.min() < 0 or arr.max() >= n):
                raise ConfigurationError(f"init_labels[{m}] must hold integers in 0..{n - 1}")
            starts = np.flatnonzero(arr[1:] != arr[:-1]) + 1
            out.append((starts.astype(int), arr[np.r_[0, starts]].astype(int)))
        return out

    def _sanitise_runs(self, b: np.ndarray, z: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
        """Run boundaries rounded into 1..T − 1 with empty runs dropped, and neighbours of one phase merged."""
        cuts = np.clip(np.round(np.asarray(b, dtype=float)).astype(int), 0, T)
        edges = np.concatenate([[0], np.maximum.accumulate(cuts), [T]]) if cuts.size else np.array([0, T])
        keep = np.diff(edges) > 0
        z = np.asarray(z)[keep]
        starts = edges[:-1][keep]
        same = np.r_[False, z[1:] == z[:-1]]
        return starts[~same][1:].astype(int), z[~same].astype(int)

    def _run_lengths(
        self,
        boundaries: list[np.ndarray],
        states: list[np.ndarray],
        lengths: list[int],
        equal: list[np.ndarray] | None = None,
    ) -> list[np.ndarray]:
        """Lengths of every initial run, per phase (with the equal split's pieces when it is a restart)."""
        per_state: list[list[float]] = [[] for _ in range(self.n_states)]
        for b, z, T in zip(boundaries, states, lengths):
            for k, d in zip(z, np.diff(np.concatenate([[0], b, [T]]))):
                per_state[int(k)].append(float(d))
        if equal is not None:
            for row in self._piece_lengths(equal, lengths):
                for k, d in enumerate(row):
                    per_state[k].append(float(d))
        return [np.array(v if v else [1.0]) for v in per_state]

    def _init_params_from_runs(
        self, Xs: list[np.ndarray], boundaries: list[np.ndarray], states: list[np.ndarray]
    ) -> None:
        """Emissions, durations, start and transitions from labelled runs (``init_labels``; phases may recur)."""
        n = self.n_states
        pieces: list[list[np.ndarray]] = [[] for _ in range(n)]
        start = np.full(n, 0.5)
        trans = np.full((n, n), 0.5)
        for X, b, z in zip(Xs, boundaries, states):
            cuts = np.concatenate([[0], b, [X.shape[0]]])
            for j, k in enumerate(z):
                pieces[int(k)].append(X[cuts[j] : cuts[j + 1]])
            start[int(z[0])] += 1.0
            np.add.at(trans, (z[:-1], z[1:]), 1.0)
        empty = [k for k in range(n) if not pieces[k]]
        if empty:
            raise ConfigurationError(f"init_labels never use phase(s) {empty}; every phase needs a run")
        segments = [np.concatenate(p, axis=0) for p in pieces]
        k_mix = self.n_mix if self.emission == "gmm" else 1
        self.emission_ = GaussianMixtureEmission.from_segments(segments, k_mix, self.covariance, self.reg_covar)
        runs = self._run_lengths(boundaries, states, [X.shape[0] for X in Xs])
        means = np.array([r.mean() for r in runs])
        stds = np.maximum(np.array([r.std() for r in runs]), np.maximum(0.25 * means, 1.0))
        self.duration_ = DurationModel.from_moments(
            self.duration, means, stds, self.max_duration_, self.min_duration_
        )
        np.fill_diagonal(trans, 0.0)
        self.startprob_ = start / start.sum()
        self.transmat_ = trans / trans.sum(axis=1, keepdims=True)
        self._refresh_caches()

    def _init_params(self, Xs: list[np.ndarray], boundaries: list[np.ndarray]) -> None:
        n = self.n_states
        pieces: list[list[np.ndarray]] = [[] for _ in range(n)]
        for X, b in zip(Xs, boundaries):
            cuts = np.concatenate([[0], b, [X.shape[0]]])
            for k in range(n):
                pieces[k].append(X[cuts[k] : cuts[k + 1]])
        segments = [np.concatenate(p, axis=0) for p in pieces]
        k_mix = self.n_mix if self.emission == "gmm" else 1
        self.emission_ = GaussianMixtureEmission.from_segments(
            segments, k_mix, self.covariance, self.reg_covar
        )
        piece = self._piece_lengths(boundaries, [X.shape[0] for X in Xs])
        means = piece.mean(axis=0)
        stds = np.maximum(piece.std(axis=0), np.maximum(0.25 * means, 1.0))
        self.duration_ = DurationModel.from_moments(
            self.duration, means, stds, self.max_duration_, self.min_duration_
        )
        self.startprob_, self.transmat_ = self._structure()
        self._refresh_caches()

    def fit(
        self,
        observations: Sequence[np.ndarray],
        init_boundaries: Sequence[np.ndarray] | None = None,
        callback: Callable[..., Any] | None = None,
        *,
        init_labels: Sequence[np.ndarray] | None = None,
    ) -> HSMM:
        """Joint EM over all demonstrations (Eq 12–17).

        Parameters
        ----------
        observations : list of ndarray (T_m, k)
            One observation sequence per demonstration (not modified).
        init_boundaries : list of ndarray (N − 1,) int, optional
            Initial segmentation of each demonstration (sample indices where phases 2..N begin), e.g. from
            keyframes; equal-length pieces when None.
        init_labels : list of ndarray (T_m,) int, optional
            Ergodic topology only, instead of ``init_boundaries``: an initial phase label for every sample
            (phases may recur).  Each run of equal labels is one initial segment; phase k's emission and
            duration are estimated from all its runs, the start and transition probabilities from the runs'
            order (counts plus one half, so that no transition starts impossible).  Restarts ≥ 1 jitter the run
            boundaries.
        callback : callable, optional
            Called as ``callback(stage, **info)``: ``("init", restart=r, max_duration=D, decimation=r)`` once
            per restart and ``("em", restart=r, iteration=k, log_likelihood=L, delta=ΔL)`` after every E-step.

        Returns
        ------- self
        """
        self._check_hyperparameters()
        Xs_full = self._validate_observations(observations, fitted=False)
        lengths_full = [X.shape[0] for X in Xs_full]
        n = self.n_states
        if self.topology == "left-to-right" and min(lengths_full) < n:
            raise DemonstrationError(
                f"a demonstration has {min(lengths_full)} samples, fewer than the {n} phases requested; "
                "use fewer phases or longer demonstrations"
            )
        states: list[np.ndarray] | None = None  # the phase of every initial run (init_labels only)
        if init_labels is not None:
            if init_boundaries is not None:
                raise ConfigurationError("give init_boundaries or init_labels, not both")
            if self.topology != "ergodic":
                raise ConfigurationError(
                    "init_labels needs topology='ergodic' (a left-to-right start is given by init_boundaries)"
                )
            runs = self._initial_runs(lengths_full, init_labels)
            base, states = [b for b, _ in runs], [z for _, z in runs]
            init_boundaries = base  # a caller's segmentation: restart 1 may start from the equal split
        else:
            base = self._initial_boundaries(lengths_full, init_boundaries)
        # restart 1 starts from the equal split when the caller gave its own initial segmentation
        equal_restart = bool(self.equal_split_restart) and init_boundaries is not None and self.n_init >= 2
        equal = self._initial_boundaries(lengths_full, None)
        pieces: np.ndarray | list[np.ndarray]
        if states is None:
            pieces = self._piece_lengths(base, lengths_full)
            if equal_restart:
                pieces = np.concatenate([pieces, self._piece_lengths(equal, lengths_full)], axis=0)
        else:
            pieces = self._run_lengths(base, states, lengths_full, equal if equal_restart else None)
        if self.decimation == "auto":
            r = 1
            if self.max_duration is None:
                need = self._choose_max_duration(pieces, max(lengths_full))
                r = max(1, math.ceil(need / self.duration_budget))
        else:
            r = int(self.decimation)
        if r > 1 and min(lengths_full) // r < n and self.topology == "left-to-right":
            r = max(1, min(lengths_full) // n)
        self.decimation_ = r
        Xs = [_block_means(X, r) for X in Xs_full]
        lengths = [X.shape[0] for X in Xs]
        if r > 1:
            if states is None:
                base = [self._sanitise(b / r, T) for b, T in zip(base, lengths)]
            else:
                pairs = [self._sanitise_runs(b / r, z, T) for b, z, T in zip(base, states, lengths)]
                base, states = [b for b, _ in pairs], [z for _, z in pairs]
            equal = [self._sanitise(b / r, T) for b, T in zip(equal, lengths)]
        if self.max_duration is not None:
            d_max = max(1, int(math.ceil(int(self.max_duration) / r)))
        elif states is None:
            starts = [base, equal] if equal_restart else [base]
            d_max = self._choose_max_duration(
                np.concatenate([self._piece_lengths(b, lengths) for b in starts], axis=0), max(lengths)
            )
        else:
            d_max = self._choose_max_duration(
                self._run_lengths(base, states, lengths, equal if equal_restart else None), max(lengths)
            )
        if self.topology == "left-to-right" and n * d_max < max(lengths):
            raise ConfigurationError(
                f"max_duration={d_max * r} cannot cover a {max(lengths) * r}-sample demonstration with {n} "
                f"left-to-right phases; use max_duration >= {math.ceil(max(lengths) / n) * r} "
                "or leave it None"
            )
        self.max_duration_ = d_max
        self.min_duration_ = max(1, min(int(self.min_duration) // r, d_max))
        if self.topology == "left-to-right" and n * self.min_duration_ > min(lengths):
            raise ConfigurationError(
                f"min_duration={self.min_duration} is too long for a {min(lengths) * r}-sample demonstration "
                f"with {n} left-to-right phases; use min_duration <= {min(lengths) * r // n} or fewer phases"
            )
        self.n_features_in_ = Xs[0].shape[1]
        total = float(sum(lengths))
        logger.info("HSMM fit: N=%d, M=%d, D_max=%d, decimation=%d", n, len(Xs), d_max, r)

        rng = np.random.default_rng(self.random_state)
        best: dict[str, Any] | None = None
        restart_scores = []
        for restart in range(self.n_init):
            run_states = states
            if restart == 0:
                bnd = base
            elif restart == 1 and equal_restart:
                bnd, run_states = equal, None if states is None else [np.arange(n) for _ in lengths]
            elif states is None:
                scale = self.init_jitter * np.mean(lengths) / n
                bnd = [
                    self._sanitise(b + rng.normal(0.0, scale, size=b.shape), T) for b, T in zip(base, lengths)
                ]
            else:  # jitter every run boundary by a fraction of the mean run length
                scale = self.init_jitter * float(np.mean([T / (b.size + 1) for b, T in zip(base, lengths)]))
                pairs = [
                    self._sanitise_runs(b + rng.normal(0.0, scale, size=b.shape), z, T)
                    for b, z, T in zip(base, states, lengths)
                ]
                bnd, run_states = [b for b, _ in pairs], [z for _, z in pairs]
            if callback is not None:
                callback("init", restart=restart, max_duration=d_max, decimation=r)
            if run_states is None:
                self._init_params(Xs, bnd)
            else:
                self._init_params_from_runs(Xs, bnd, run_states)
            history, converged = self._em(Xs, total, restart, callback)
            final = history[-1] if history else (np.nan if self.max_iter == 0 else -np.inf)
            restart_scores.append(final)
            if best is None or final > best["log_likelihood"]:  # max_iter = 0: one restart, kept
                best = {
                    "log_likelihood": final,
                    "history": history,
                    "converged": converged,
                    "emission": self.emission_,
                    "duration": self.duration_,
                    "start": self.startprob_,
                    "trans": self.transmat_,
                }
        if best is None:  # unreachable: n_init >= 1 is checked by _check_hyperparameters
            raise ConfigurationError(f"n_init must be at least 1, got {self.n_init}")
        self.emission_ = best["emission"]
        self.duration_ = best["duration"]
        self.startprob_ = best["start"]
        self.transmat_ = best["trans"]
        self._refresh_caches()
        self.log_likelihood_history_ = list(best["history"])
        self.log_likelihood_ = float(best["log_likelihood"])
        self.converged_ = bool(best["converged"])
        self.n_iter_ = len(self.log_likelihood_history_)
        self.restart_log_likelihoods_ = restart_scores
        self.n_samples_fit_ = int(total)
        if self.max_iter > 0 and not np.isfinite(self.log_likelihood_):
            raise DemonstrationError(
                "no segmentation of the demonstrations has positive likelihood; increase max_duration "
                "or reduce n_states"
            )
        return self

    def _em(
        self, Xs: list[np.ndarray], total: float, restart: int, callback: Callable[..., Any] | None
    ) -> tuple[list[float], bool]:
        history: list[float] = []
        converged = False
        n = self.n_states
        d_max = self.max_duration_
        k_mix = self.n_mix if self.emission == "gmm" else 1
        shift = np.mean(np.concatenate(Xs, axis=0), axis=0)  # reference point of the moment statistics
        for iteration in range(self.max_iter):
            stats = EmissionStats.zeros(n, k_mix, Xs[0].shape[1], self.covariance, shift)
            eta = np.zeros((n, d_max))
            xi = np.zeros((n, n))
            start = np.zeros(n)
            log_lik = 0.0
            for X in Xs:
                ll, post = self._e_step(X)
                if not np.isfinite(ll):
                    raise self._infeasible(X.shape[0])
                gamma, eta_m, xi_m, start_m = post
                log_lik += ll  # Eq (12)
                self.emission_.accumulate(stats, X, gamma)  # corpus-level sufficient statistics (Eq 17)
                eta += eta_m
                xi += xi_m
                start += start_m
            delta = log_lik - history[-1] if history else np.inf
            history.append(float(log_lik))
            if callback is not None:
                callback(
                    "em", restart=restart, iteration=iteration + 1, log_likelihood=float(log_lik), delta=delta
                )
            logger.debug("restart %d iteration %d: log-likelihood %.6f", restart, iteration + 1, log_lik)
            if delta < self.tol * total:
                converged = True
                break
            if iteration == self.max_iter - 1:
                break
            # M-step (Eq 17)
            self.emission_ = self.emission_.m_step(stats)
            self.duration_ = self.duration_.m_step(eta)
            if self.topology == "ergodic":
                self.startprob_ = start / start.sum()
                rows = xi.sum(axis=1, keepdims=True)
                trans = np.where(rows > 0, xi / np.where(rows > 0, rows, 1.0), self.transmat_)
                np.fill_diagonal(trans, 0.0)
                self.transmat_ = trans / trans.sum(axis=1, keepdims=True)
            self._refresh_caches()
        return history, converged

    # ------------------------------------------------------------------------------------------- prediction

    def _prepare(self, X: np.ndarray) -> tuple[np.ndarray, int]:
        self._check_fitted()
        arr = self._validate_observations([X], fitted=True)[0]
        return _block_means(arr, self.decimation_), arr.shape[0]

    def score(self, X: np.ndarray | Sequence[np.ndarray]) -> float:
        """Total log-likelihood Σ_m log P(O^(m) | Θ) (Eq 12) of one (T, k) array or a list of them."""
        self._check_fitted()
        seqs = self._validate_observations(X, fitted=True)
        total = 0.0
        for arr in seqs:
            Xd = _block_means(arr, self.decimation_)
            _, _, ll = kernels.forward(*self._inputs(Xd, partial=False))
            total += ll
        return float(total)

    def bic(self, observations: Sequence[np.ndarray]) -> float:
        """BIC, Eq (20): −2 log L(Θ) + κ_N log(Σ_m T_m), with T_m counted in model steps."""
        seqs = self._validate_observations(observations, fitted=True)
        n_obs = sum(-(-X.shape[0] // self.decimation_) for X in seqs)
        return float(-2.0 * self.score(seqs) + self.n_parameters() * np.log(n_obs))  # Eq (20)

    def predict_proba(self, X: np.ndarray, *, partial: bool = False) -> np.ndarray:
        """State posteriors γ_t(i) (Eq 15) as (T, N) in original samples.

        ``partial=True`` treats X as the beginning of a demonstration: any phase may be the current one and
        the last segment is right-censored (its duration is at least what has been seen).
        """
        Xd, T = self._prepare(X)
        ll, post = self._e_step(Xd, partial=partial)
        if not np.isfinite(ll):
            raise self._infeasible(Xd.shape[0])
        return np.repeat(post[0], self.decimation_, axis=0)[:T]

    def decode(self, X: np.ndarray, *, partial: bool = False) -> HSMMPath:
        """Semi-Markov Viterbi: MAP phases and durations of one demonstration, in original samples.

        For the left-to-right topology of a complete demonstration the path has exactly N segments, phases
        0..N−1 in order, so ``boundaries`` has N − 1 entries.
        """
        Xd, T = self._prepare(X)
        log_prob, seg_states, seg_ends = kernels.viterbi(*self._inputs(Xd, partial=partial))
        if not np.isfinite(log_prob):
            raise self._infeasible(Xd.shape[0])
        r = self.decimation_
        ends = np.minimum(np.asarray(seg_ends, dtype=int) * r, T)
        ends[-1] = T
        starts = np.concatenate([[0], ends[:-1]])
        states = np.repeat(np.asarray(seg_states, dtype=int), ends - starts)
        return HSMMPath(
            states=states,
            boundaries=starts[1:].copy(),
            durations=ends - starts,
            segment_states=np.asarray(seg_states, dtype=int),
            log_prob=float(log_prob),
        )

    def online_phase(self, X_partial: np.ndarray) -> OnlinePhase:
        """Current phase and elapsed duration of a partial demonstration under the fitted parameters.

        P(phase i, elapsed e | o_<T) ∝ u_i(T − e) · Π_{r=T−e}^{T−1} b_i(o_r) · P(d_i ≥ e) — the terms of the
        forward variable at T (Eq 13) with the last segment right-censored.  Returns the MAP (phase, elapsed);
        elapsed is in original samples (a multiple of ``decimation_`` when decimated, the last block possibly
        partial).
        """
        Xd, T = self._prepare(X_partial)
        ls, lt, ld, lsurv, le, cum = self._inputs(Xd, partial=True)
        _, v, log_lik = kernels.forward(ls, lt, ld, lsurv, le, cum)
        if not np.isfinite(log_lik):
            raise self._infeasible(Xd.shape[0])
        n_t = Xd.shape[0]
        e_max = min(self.max_duration_, n_t)
        e = np.arange(1, e_max + 1)
        log_post = v[:, n_t - e] + cum[:, [n_t]] + lsurv[:, :e_max] - log_lik  # (N, E)
        post = np.exp(log_post)
        i, k = np.unravel_index(int(np.argmax(log_post)), log_post.shape)
        r = self.decimation_
        elapsed = int(min(T, T - (n_t - int(e[k])) * r))
        phase_probs = post.sum(axis=1)
        return OnlinePhase(
            phase=int(i),
            elapsed=elapsed,
            probability=float(post[i, k]),
            phase_probabilities=phase_probs / phase_probs.sum(),
            posterior=post,
            step=r,
        )

    def sample(
        self, n_samples: int | None = None, random_state: int | np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw one sequence from the model (Eq 11): observations (T, k) and phases (T,), in model steps.

        Left-to-right: one complete pass through the N phases (then truncated to ``n_samples`` if given).
        Ergodic: segments are drawn until ``n_samples`` observations exist (required).  With decimation r > 1
        one model step stands for r samples and the emissions are those of block means.
        """
        self._check_fitted()
        rng = np.random.default_rng(self.random_state if random_state is None else random_state)
        if self.topology == "ergodic" and n_samples is None:
            raise ConfigurationError("an ergodic HSMM samples forever; pass n_samples")
        states: list[int] = []
        state = int(rng.choice(self.n_states, p=self.startprob_))
        while True:
            states.extend([state] * self.duration_.sample(state, rng))
            if self.topology == "left-to-right":
                if state == self.n_states - 1:
                    break
                state += 1
            else:
                if len(states) >= int(n_samples):  # type: ignore[arg-type]
                    break
                state = int(rng.choice(self.n_states, p=self.transmat_[state]))
        path = np.asarray(states if n_samples is None else states[: int(n_samples)], dtype=int)
        X = np.empty((path.shape[0], self.n_features_in_))
        for i in range(self.n_states):
            sel = path == i
            if sel.any():
                X[sel] = self.emission_.sample(i, int(sel.sum()), rng)
        return X, path

    def describe_durations(self, dt: float | None = None) -> list[dict[str, Any]]:
        """Per phase: family, parameters (in model steps), mean and std in samples (and seconds if ``dt``)."""
        self._check_fitted()
        mean, std = self.duration_.moments()
        r = self.decimation_
        out = []
        for i in range(self.n_states):
            item: dict[str, Any] = {
                "family": self.duration,
                "parameters": self.duration_.describe(i),
                "step_samples": r,
                "mean_samples": float(mean[i] * r),
                "std_samples": float(std[i] * r),
            }
            if dt is not None:
                item["mean_s"] = float(mean[i] * r * dt)
                item["std_s"] = float(std[i] * r * dt)
            out.append(item)
        return out
