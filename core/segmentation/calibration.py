"""Label-free self-calibration of the saliency weights w (Sec 2.2.4, Eq 8–10).

Objective.  For a candidate w the demonstrations are aligned (Eq 8: saliency → keyframes → HSMM →
boundaries, :func:`core.segmentation.align`) and resampled on shared semantic nodes
(:func:`core.alignment.resample_on_semantic_nodes`); SOD(w) is their mean pairwise point-to-point distance
(Eq 9, :func:`core.metrics.structural_dispersion`).  We minimise

    J(w) = SOD(w) / ℓ + λ ‖w‖²₂                                                          (Eq 10)

where ℓ = sqrt(mean per-dimension variance of all positions) makes SOD dimensionless, so that the default
λ = 0.01 ("a light ℓ2 penalty") means the same on data in metres and in millimetres.  Both SOD (in data units)
and J are reported.

Solver.  CMA-ES (the ``cma`` package) over z ∈ R⁴ with w = softmax(z), which keeps w on the simplex Δ³ at
every iterate.  Generation g evaluates its λ_pop candidates through one :class:`core.parallel.Executor`
(``map`` over chunks of candidates, one chunk per worker, so the cached inputs are pickled once per worker and
generation).  A run stops when

- the covariance-trace ratio σ_g² tr(C_g) / (σ_0² · 4) falls below ``trace_ratio`` (the search has contracted
  to a neighbourhood), or
- the best J of successive generations changes by less than ``tol`` for ``patience`` generations, or
- its share of ``max_evaluations`` is used up (or ``cma`` reports its own termination).

It is then restarted ``n_restarts`` times from z₀ ~ N(0, I) (seeded) with a doubled population (IPOP); the best
w over all runs is returned.  Everything is seeded from ``random_state`` and the executor preserves order, so the
result does not depend on the executor.

Cost.  Feature streams are computed once (:class:`core.segmentation.SegmentationInputs` caches them); each call
re-runs only saliency fusion, keyframes, the HSMM with the objective's options and Viterbi.  The default
(``DEFAULT_OBJECTIVE_HSMM_OPTIONS``: one restart, ``max_iter=0``) is the paper's "one forward–backward/decoding
pass per demonstration" without the forward–backward: the HSMM is initialised from the keyframe segmentation of
that w and decoded — the likelihood a forward–backward pass would add is not part of J(w), and one E-step
without its M-step leaves the parameters, hence the decoding, unchanged (tested).  The final alignment after
calibration runs the full EM.  ``n_calls`` and ``time_per_call`` (mean wall time of one J evaluation, measured
where it runs) are reported, together with the wall time of the whole calibration.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.alignment import resample_on_semantic_nodes
from core.errors import CadenceError, ConfigurationError
from core.metrics import structural_dispersion
from core.parallel import Executor, SerialExecutor, get_executor
from core.segmentation.alignment import align

__all__ = [
    "DEFAULT_OBJECTIVE_HSMM_OPTIONS",
    "GenerationRecord",
    "WeightCalibration",
    "softmax",
    "sod_objective",
    "calibrate_weights",
]

log = logging.getLogger(__name__)

#: HSMM options of one objective evaluation (merged under the caller's ``hsmm_options``).
DEFAULT_OBJECTIVE_HSMM_OPTIONS: dict[str, Any] = {"n_init": 1, "max_iter": 0}

#: J of a candidate whose alignment fails (e.g. a demonstration too short for its keyframes).
FAILED_OBJECTIVE = 1e3


def softmax(z: np.ndarray) -> np.ndarray:
    """w_i(z) = exp(z_i) / Σ_j exp(z_j), computed stably; shape (..., 4)."""
    za = np.asarray(z, dtype=float)
    e = np.exp(za - za.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


@dataclass(frozen=True)
class GenerationRecord:
    """One CMA-ES generation.

    Attributes
    ----------
    restart, generation : int
    best_j, median_j : float          best and median J of the generation's candidates.
    best_sod : float                  SOD (data units) of the generation's best candidate.
    best_weights : ndarray (4,)
    sigma : float                     CMA-ES step size after the update.
    trace_ratio : float               σ² tr(C) / (σ₀² · 4) after the update.
    n_calls : int                     objective calls so far (all restarts).
    """

    restart: int
    generation: int
    best_j: float
    median_j: float
    best_sod: float
    best_weights: np.ndarray
    sigma: float
    trace_ratio: float
    n_calls: int


@dataclass(frozen=True)
class WeightCalibration:
    """Result of :func:`calibrate_weights`.

    Attributes
    ----------
    weights : ndarray (4,)          w* on the simplex (order of ``core.features.FEATURE_NAMES``).
    objective : float               J(w*).
    sod : float                     SOD(w*) in data units.
    initial_objective, initial_sod : float   J and SOD at equal weights (the first candidate evaluated).
    trace : list of GenerationRecord
    n_calls : int                   objective evaluations.
    time_per_call : float           mean wall time of one evaluation (s).
    wall_time : float               total wall time (s).
    stop_reasons : list of str      why each run stopped.
    n_restarts : int
    options : dict                  the solver settings used.
    """

    weights: np.ndarray
    objective: float
    sod: float
    initial_objective: float
    initial_sod: float
    trace: list[GenerationRecord]
    n_calls: int
    time_per_call: float
    wall_time: float
    stop_reasons: list[str]
    n_restarts: int
    options: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON summary (the trace as lists)."""
        return {
            "weights": self.weights.tolist(), "objective": self.objective, "sod": self.sod,
            "initial_objective": self.initial_objective, "initial_sod": self.initial_sod,
            "n_calls": self.n_calls, "time_per_call": self.time_per_call, "wall_time": self.wall_time,
            "stop_reasons": list(self.stop_reasons), "n_restarts": self.n_restarts,
            "trace": [
                {"restart": r.restart, "generation": r.generation, "best_j": r.best_j, "median_j": r.median_j,
                 "best_sod": r.best_sod, "best_weights": r.best_weights.tolist(), "sigma": r.sigma,
                 "trace_ratio": r.trace_ratio, "n_calls": r.n_calls}
                for r in self.trace
            ],
            "options": {k: v for k, v in self.options.items() if isinstance(v, int | float | str | bool | None)},
        }


def position_scale(inputs: Any) -> float:
    """ℓ = sqrt(mean per-dimension variance) of all (smoothed) positions; 1 for constant data."""
    pooled = np.concatenate([d.positions for d in inputs.demos], axis=0)
    scale = float(np.sqrt(np.mean(pooled.var(axis=0))))
    return scale if scale > 0 else 1.0


def sod_objective(
    inputs: Any,
    weights: np.ndarray,
    n_phases: int,
    *,
    nodes_per_phase: int = 50,
    keyframe_options: dict[str, Any] | None = None,
    hsmm_options: dict[str, Any] | None = None,
) -> tuple[float, list[np.ndarray]]:
    """SOD(w) of Eq 9 (data units) and the boundaries it was computed from.

    Parameters
    ----------
    inputs : core.segmentation.SegmentationInputs
    weights : ndarray (4,)
    n_phases : int
    nodes_per_phase : int
        Semantic nodes per phase for the resampling.
    keyframe_options, hsmm_options : dict, optional
        Passed to :func:`core.segmentation.align`.
    """

    result = align(inputs, weights, int(n_phases), keyframe_options=keyframe_options, **dict(hsmm_options or {}))
    resampled = [
        resample_on_semantic_nodes(d.positions, b, nodes_per_phase) for d, b in zip(inputs.demos, result.boundaries)
    ]
    return structural_dispersion(resampled), list(result.boundaries)  # Eq (9)


@dataclass(frozen=True)
class _Task:
    """What one worker evaluates: a chunk of candidates z against the (cached) inputs."""

    inputs: Any
    n_phases: int
    zs: np.ndarray
    lam: float
    scale: float
    nodes_per_phase: int
    keyframe_options: dict[str, Any]
    hsmm_options: dict[str, Any]


def _evaluate_chunk(task: _Task) -> list[tuple[float, float, float]]:
    """(J, SOD, seconds) for every z of the chunk; module level so a spawn-based pool can import it."""
    out = []
    for z in task.zs:
        start = time.perf_counter()
        w = softmax(z)
        try:
            sod, _ = sod_objective(
                task.inputs, w, task.n_phases, nodes_per_phase=task.nodes_per_phase,
                keyframe_options=task.keyframe_options, hsmm_options=task.hsmm_options,
            )
            j = sod / task.scale + task.lam * float(w @ w)  # Eq (10)
        except CadenceError as exc:
            log.debug("objective failed at w=%s: %s", w, exc)
            sod, j = math.nan, FAILED_OBJECTIVE
        out.append((float(j), float(sod), time.perf_counter() - start))
    return out


def _chunks(zs: np.ndarray, n: int) -> list[np.ndarray]:
    n = max(1, min(int(n), zs.shape[0]))
    return [c for c in np.array_split(zs, n) if c.shape[0]]


def calibrate_weights(
    inputs: Any,
    n_phases: int,
    *,
    random_state: int | None = 0,
    executor: str | Executor | None = None,
    progress: Callable[..., Any] | None = None,
    lam: float = 0.01,
    sigma0: float = 1.0,
    popsize: int | None = None,
    max_generations: int = 30,
    max_evaluations: int = 25,
    trace_ratio: float = 1e-3,
    tol: float = 1e-4,
    patience: int = 3,
    n_restarts: int = 1,
    nodes_per_phase: int = 50,
    keyframe_options: dict[str, Any] | None = None,
    hsmm_options: dict[str, Any] | None = None,
) -> WeightCalibration:
    """Learn w* = argmin_{w ∈ Δ³} SOD(w)/ℓ + λ‖w‖² by CMA-ES in softmax coordinates (Eq 10).

    Parameters
    ----------
    inputs : core.segmentation.SegmentationInputs
        From :func:`core.segmentation.build_inputs` (feature streams cached there).
    n_phases : int
        N of the alignment.
    random_state : int or None
        Seed of CMA-ES and of the restarts (and of the HSMM unless ``hsmm_options`` sets one); None means 0.
    executor : None, str or Executor
        Where a generation's candidates are evaluated: None → in this process (:class:`SerialExecutor`);
        a spec for :func:`core.parallel.get_executor` (a pool built here is shut down on return); or an executor.
    progress : callable, optional
        ``progress("calibration", restart=r, generation=g, best_j=..., best_sod=..., sigma=..., n_calls=...)``
        after every generation.
    lam : float
        λ of Eq 10 (on the dimensionless SOD/ℓ).
    sigma0 : float
        Initial CMA-ES step size in z.
    popsize : int, optional
        Candidates per generation (CMA-ES default 4 + ⌊3 ln 4⌋ = 8); doubled at every restart.
    max_generations, max_evaluations : int
        Budget per run and in total (default 25 calls: the equal-weight reference plus three generations of 8,
        the paper's budget of ~24 calls for UAV-Sim, Table 2).
    trace_ratio, tol, patience : float, float, int
        Stopping rules (module docstring).
    n_restarts : int
        Additional CMA-ES runs after the first.
    nodes_per_phase : int
        Semantic nodes per phase in SOD.
    keyframe_options : dict, optional
        For :func:`core.keyframes.extract_keyframes`.
    hsmm_options : dict, optional
        For :class:`core.hsmm.HSMM` in each evaluation, over ``DEFAULT_OBJECTIVE_HSMM_OPTIONS``.

    Returns
    -------
    WeightCalibration
    """
    import cma

    for name, value in (("lam", lam), ("sigma0", sigma0), ("trace_ratio", trace_ratio), ("tol", tol)):
        if not (math.isfinite(value) and value >= 0) or (name == "sigma0" and value == 0):
            raise ConfigurationError(f"{name} must be a finite number ≥ 0 (sigma0 > 0), got {value}")
    for name, ivalue in (("max_generations", max_generations), ("max_evaluations", max_evaluations),
                         ("patience", patience)):
        if int(ivalue) != ivalue or ivalue < 1:
            raise ConfigurationError(f"{name} must be a positive integer, got {ivalue}")
    if int(n_restarts) != n_restarts or n_restarts < 0:
        raise ConfigurationError(f"n_restarts must be a non-negative integer, got {n_restarts}")
    if popsize is not None and (int(popsize) != popsize or popsize < 2):
        raise ConfigurationError(f"popsize must be an integer ≥ 2, got {popsize}")
    if int(n_phases) != n_phases or n_phases < 1:
        raise ConfigurationError(f"n_phases must be a positive integer, got {n_phases}")
    seed = 0 if random_state is None else int(random_state)
    h_opts = dict(DEFAULT_OBJECTIVE_HSMM_OPTIONS)
    h_opts["random_state"] = seed
    h_opts.update(hsmm_options or {})
    scale = position_scale(inputs)
    owned = isinstance(executor, str)
    ex: Executor = SerialExecutor() if executor is None else get_executor(executor)
    n_workers = int(getattr(ex, "max_workers", 1) or 1)
    base_pop = int(popsize) if popsize is not None else 4 + int(3 * math.log(4))

    def evaluate(zs: np.ndarray) -> list[tuple[float, float, float]]:
        tasks = [
            _Task(inputs, int(n_phases), c, float(lam), scale, int(nodes_per_phase), dict(keyframe_options or {}),
                  h_opts)
            for c in _chunks(zs, n_workers)
        ]
        return [r for chunk in ex.map(_evaluate_chunk, tasks) for r in chunk]

    started = time.perf_counter()
    trace: list[GenerationRecord] = []
    reasons: list[str] = []
    seconds: list[float] = []
    rng = np.random.default_rng(seed)
    try:
        # Equal weights first: the reference J and SOD, and the CMA-ES mean of the first run.
        j0, sod0, sec0 = evaluate(np.zeros((1, 4)))[0]
        seconds.append(sec0)
        best_j, best_sod, best_z = j0, sod0, np.zeros(4)
        n_calls = 1
        for restart in range(int(n_restarts) + 1):
            if n_calls >= max_evaluations:
                break
            x0 = np.zeros(4) if restart == 0 else rng.normal(0.0, 1.0, size=4)
            pop = base_pop * 2**restart
            es = cma.CMAEvolutionStrategy(
                x0, float(sigma0), {"seed": seed + 1 + restart, "popsize": pop, "verbose": -9, "CMA_diagonal": False}
            )
            previous = math.inf
            flat = 0
            reason = "max_generations"
            for generation in range(int(max_generations)):
                if n_calls + pop > max_evaluations:
                    reason = "max_evaluations"
                    break
                zs = np.asarray(es.ask(), dtype=float)
                results = evaluate(zs)
                n_calls += len(results)
                values = [r[0] for r in results]
                seconds.extend(r[2] for r in results)
                es.tell(list(zs), values)
                i_best = int(np.argmin(values))
                if values[i_best] < best_j:
                    best_j, best_sod, best_z = values[i_best], results[i_best][1], zs[i_best].copy()
                ratio = float(es.sigma**2 * np.trace(es.C) / (float(sigma0) ** 2 * 4))
                record = GenerationRecord(
                    restart=restart, generation=generation, best_j=float(values[i_best]),
                    median_j=float(np.median(values)), best_sod=float(results[i_best][1]),
                    best_weights=softmax(zs[i_best]), sigma=float(es.sigma), trace_ratio=ratio, n_calls=n_calls,
                )
                trace.append(record)
                if progress is not None:
                    progress("calibration", restart=restart, generation=generation, best_j=record.best_j,
                             best_sod=record.best_sod, sigma=record.sigma, trace_ratio=ratio, n_calls=n_calls)
                gen_best = float(values[i_best])
                flat = flat + 1 if abs(gen_best - previous) < tol else 0
                previous = gen_best
                if ratio < trace_ratio:
                    reason = "trace_ratio"
                    break
                if flat >= patience:
                    reason = "tol"
                    break
                stop = es.stop()
                if stop:
                    reason = "cma:" + ",".join(sorted(stop))
                    break
            reasons.append(reason)
            log.info("calibration run %d stopped (%s) after %d calls; best J %.6g", restart, reason, n_calls, best_j)
    finally:
        if owned:
            shutdown = getattr(ex, "shutdown", None)
            if callable(shutdown):
                shutdown()
    return WeightCalibration(
        weights=softmax(best_z),
        objective=float(best_j),
        sod=float(best_sod),
        initial_objective=float(j0),
        initial_sod=float(sod0),
        trace=trace,
        n_calls=int(n_calls),
        time_per_call=float(np.mean(seconds)),
        wall_time=time.perf_counter() - started,
        stop_reasons=reasons,
        n_restarts=len(reasons) - 1 if reasons else 0,
        options={"lam": lam, "sigma0": sigma0, "popsize": base_pop, "max_generations": max_generations,
                 "max_evaluations": max_evaluations, "trace_ratio": trace_ratio, "tol": tol, "patience": patience,
                 "n_restarts": n_restarts, "nodes_per_phase": nodes_per_phase, "scale": scale,
                 "random_state": seed, **{f"hsmm_{k}": v for k, v in h_opts.items()}},
    )
