"""Fidelity of a skill's generators by leave-one-out (Sec 3.3, 3.11), for positions and for orientations.

:func:`leave_one_out` is the Sec 3.11 protocol: one segmentation of all demonstrations fixes the boundaries for
every generator (linear interpolation, DMP, GMR, ProMP); each demonstration in turn is held out, the generator is
fitted on the others, and the held-out demonstration, read at its own semantic coordinates, is compared with the
prediction: GRE (RMSE), normalised jerk of the generated mean, and CR (per-dimension, segment-wise,
length-weighted 2σ coverage, Sec 3.3).  ``mode="refit"`` instead re-learns the whole skill without the held-out
demonstration and re-aligns it with :meth:`~core.skill.Skill.align` (no information from it is used).  The folds
are independent: ``fold_executor`` (:mod:`core.parallel`) runs them in a process pool or on a cluster.

:func:`orientation_leave_one_out` does the same for the orientation model: the held-out orientation's body-frame
deviation δ = log(R̂ᵀ R) from the predicted mean, against the predicted angular σ per axis — angular RMSE
(degrees), the same CR of |δ_i| ≤ k σ_i and the share inside the joint ellipsoid, with each fold's model
calibrated from its training demonstrations as a skill's is (:mod:`core.skill.envelopes`).  The position
protocol keeps the primitives' own Student-t inflation; :func:`planning.coverage.loo_coverage` reports the
positions per axis and jointly under the skill's calibration.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.alignment import duration_statistics, semantic_time, time_grid
from core.demos import Demonstration, PreparedDemonstration
from core.errors import ConfigurationError, DemonstrationError
from core.metrics import coverage_rate, normalised_jerk, reconstruction_error
from core.primitives.calibration import normalised_errors
from core.primitives.stitching import PRIMITIVES, StitchedDMP, StitchedGMR
from core.skill.envelopes import DEFAULT_CALIBRATION, Target, calibrate_target
from core.skill.learn import fit_primitive, learn_skill
from core.skill.serialise import jsonable

__all__ = ["FoldResult", "MethodReport", "LeaveOneOutReport", "leave_one_out", "OrientationLeaveOneOut",
           "orientation_leave_one_out"]


@dataclass(frozen=True)
class FoldResult:
    """One held-out demonstration: GRE (data units), normalised jerk of the generated mean, CR (fraction)."""

    index: int
    name: str
    gre: float
    jerk: float
    coverage: float


@dataclass(frozen=True)
class MethodReport:
    """Leave-one-out summary of one generator: means and standard deviations over folds."""

    method: str
    folds: list[FoldResult]

    def _values(self, key: str) -> np.ndarray:
        return np.array([getattr(f, key) for f in self.folds], dtype=float)

    @property
    def gre(self) -> float:
        return float(np.mean(self._values("gre")))

    @property
    def jerk(self) -> float:
        return float(np.mean(self._values("jerk")))

    @property
    def coverage(self) -> float:
        """Mean CR over folds (NaN for a generator without uncertainty)."""
        v = self._values("coverage")
        return float(np.mean(v)) if np.all(np.isfinite(v)) else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "gre": self.gre, "jerk": self.jerk, "coverage": jsonable(self.coverage),
                "gre_std": float(np.std(self._values("gre"))),
                "coverage_std": jsonable(np.std(self._values("coverage"))),
                "folds": [jsonable(vars(f)) for f in self.folds]}


@dataclass(frozen=True)
class LeaveOneOutReport:
    """Leave-one-out comparison of generators on one dataset (Sec 3.11).

    Attributes
    ----------
    methods : dict[str, MethodReport]
    n_phases : int
    mode : str                 "shared" (one segmentation fixes all boundaries) or "refit".
    k : float                  band half-width in σ for CR (2 by default).
    boundaries : list of ndarray    the boundaries the held-out demonstrations were read with.
    """

    methods: dict[str, MethodReport]
    n_phases: int
    mode: str
    k: float
    boundaries: list[np.ndarray] = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {"n_phases": self.n_phases, "mode": self.mode, "k": self.k,
                "methods": {k: v.to_dict() for k, v in self.methods.items()}}

    def table(self) -> str:
        """A plain-text table: method, GRE, jerk, CR."""
        lines = [f"{'method':8s} {'GRE':>12s} {'jerk':>12s} {'CR':>8s}"]
        for name, rep in self.methods.items():
            cr = "—" if not math.isfinite(rep.coverage) else f"{100 * rep.coverage:7.2f}%"
            lines.append(f"{name:8s} {rep.gre:12.5g} {rep.jerk:12.5g} {cr:>8s}")
        return "\n".join(lines)


def _evaluate_fold(
    model: Any, durations: np.ndarray, held: np.ndarray, bnd: np.ndarray, dt: float, k: float
) -> tuple[float, float, float]:
    phase, s = semantic_time(held.shape[0], bnd)
    pred = model.generate(phase, s, durations)
    gre = reconstruction_error(held, pred.mean)
    t, gp, gs = time_grid(durations, dt)
    jerk = normalised_jerk(model.generate(gp, gs, durations).mean, dt)
    std = np.sqrt(np.clip(np.diagonal(pred.covariance, axis1=1, axis2=2), 0.0, None))
    cr = coverage_rate(held, pred.mean, std, k=k, segments=phase) if np.any(std > 0) else math.nan
    return gre, jerk, cr


@dataclass(frozen=True)
class _FoldTask:
    """Everything one leave-one-out fold needs (picklable: it may run in another process or on a cluster)."""

    index: int
    prepared: Sequence[PreparedDemonstration]
    shared: Sequence[np.ndarray]
    n_phases: int
    dt: float
    mode: str
    methods: Sequence[str]
    primitive_options: Mapping[str, Mapping[str, Any]]
    learn_weights: bool
    random_state: int
    k: float
    segment_options: Mapping[str, Any]
    executor: Any = None  # the refit segmentation's executor; None (serial) when the folds themselves are spread


def _run_fold(task: _FoldTask) -> tuple[np.ndarray, list[FoldResult]]:
    """Hold out ``task.index``, fit every method on the others, score the held-out demonstration.

    Returns the boundaries the held-out demonstration was read with and one :class:`FoldResult` per method, in the
    order the methods were fitted (GMR before DMP: the DMP starts from the GMR's mean).
    """
    from core.segmentation import segment

    i, m, prepared = task.index, len(task.prepared), task.prepared
    positions = [d.positions for d in prepared]
    train = [j for j in range(m) if j != i]
    if task.mode == "shared":
        tr_pos = [positions[j] for j in train]
        tr_bnd = [np.asarray(task.shared[j], dtype=np.int64) for j in train]
        held_bnd = np.asarray(task.shared[i], dtype=np.int64)
    else:
        sub = segment([prepared[j] for j in train], task.n_phases, learn_weights=task.learn_weights,
                      random_state=task.random_state, executor=task.executor, **task.segment_options)
        skill = learn_skill([prepared[j] for j in train], primitive="promp", segmentation=sub,
                            random_state=task.random_state)
        held_bnd = skill.align(prepared[i])
        tr_pos = [d.positions for d in sub.inputs.demos]
        tr_bnd = [np.asarray(b, dtype=np.int64) for b in sub.boundaries]
    durations = duration_statistics([p.shape[0] for p in tr_pos], tr_bnd, task.dt).mean
    gmr_cache: StitchedGMR | None = None
    results: list[FoldResult] = []
    for name in sorted(task.methods, key=lambda n: n == "dmp"):  # GMR before DMP: the DMP starts from its mean
        opts = dict(task.primitive_options.get(name, {}))
        if name == "dmp" and gmr_cache is not None and "gmr_options" not in opts:
            opts.setdefault("random_state", task.random_state)
            model: Any = StitchedDMP(**opts).fit(tr_pos, tr_bnd, durations, gmr=gmr_cache)
        else:
            model = fit_primitive(name, tr_pos, tr_bnd, durations, random_state=task.random_state, **opts)
        if name == "gmr" and not opts:
            gmr_cache = model
        gre, jerk, cr = _evaluate_fold(model, durations, positions[i], held_bnd, task.dt, task.k)
        results.append(FoldResult(i, prepared[i].name, gre, jerk, cr))
    return held_bnd, results


def leave_one_out(
    demos: Sequence[Demonstration] | Sequence[PreparedDemonstration],
    methods: Sequence[str] = ("linear", "dmp", "gmr", "promp"),
    *,
    n_phases: int | str = "auto",
    segmentation: Any = None,
    mode: str = "shared",
    learn_weights: bool = False,
    random_state: int = 0,
    k: float = 2.0,
    primitive_options: Mapping[str, Mapping[str, Any]] | None = None,
    executor: Any = None,
    fold_executor: Any = None,
    progress: Callable[..., Any] | None = None,
    **options: Any,
) -> LeaveOneOutReport:
    """Leave-one-demonstration-out GRE, jerk and CR of several generators (Sec 3.3, 3.11).

    Parameters
    ----------
    demos : sequence of Demonstration or PreparedDemonstration (M ≥ 3)
    methods : sequence of str
        Any of "linear", "dmp", "gmr", "promp".
    n_phases : int or "auto"
    segmentation : core.segmentation.Segmentation, optional
        The shared segmentation (computed here when None).
    mode : {"shared", "refit"}
        "shared": the boundaries of one segmentation of all M demonstrations are used for every fold and method
        (the Sec 3.4 fairness control).  "refit": per fold the whole skill is re-learned on M − 1 demonstrations
        (same N) and the held-out one is re-aligned with :meth:`Skill.align`.
    learn_weights : bool
        Calibrate w in the segmentation(s).
    k : float
        Band half-width in σ for CR.
    primitive_options : mapping of method → options, optional
    executor : object with ``map(fn, items) -> list``, optional
        Parallelises the segmentations' N sweeps and calibrations (the shared one, and with serial folds each
        refit fold's); serial when None.
    fold_executor : None, str or Executor (:mod:`core.parallel`)
        Runs the M folds through ``fold_executor.map`` — a process pool (``"local"``, ``"local:4"``), a registered
        cluster backend (``"ray://…"``) or an executor object — each fold's own segmentation then serial; a pool
        built here from a spec is shut down on return.  None: the folds run one after the other in this process.
        Every fold is seeded from ``random_state`` alone and results are collected in fold order, so the report
        is the same whichever executor runs the folds.
    progress : callable, optional
        ``progress("loo", fold=i, method=name, gre=..., coverage=...)`` per fold and method, in fold order (with a
        ``fold_executor``: once all folds are back), plus the shared segmentation's own stages.
    **options
        Passed to :func:`core.segmentation.segment`.

    Returns
    -------
    LeaveOneOutReport
    """
    from core.parallel import executor_scope
    from core.segmentation import segment

    if mode not in ("shared", "refit"):
        raise ConfigurationError(f"mode must be 'shared' or 'refit', got {mode!r}")
    unknown = [m for m in methods if m != "linear" and m not in PRIMITIVES]
    if unknown:
        raise ConfigurationError(f"unknown methods {unknown}; use 'linear', 'dmp', 'gmr', 'promp'")
    seg = segmentation
    if seg is None:
        seg = segment(demos, n_phases, learn_weights=learn_weights, random_state=random_state, executor=executor,
                      progress=progress, **options)
    prepared = list(seg.inputs.demos)
    m = len(prepared)
    if m < 3:
        raise DemonstrationError(f"leave-one-out needs at least 3 demonstrations, got {m}")
    shared = [np.asarray(b, dtype=np.int64) for b in seg.boundaries]
    p_opts = {name: dict((primitive_options or {}).get(name, {})) for name in methods}
    tasks = [
        _FoldTask(index=i, prepared=prepared, shared=shared, n_phases=int(seg.n_phases), dt=float(seg.inputs.dt),
                  mode=mode, methods=tuple(methods), primitive_options=p_opts, learn_weights=learn_weights,
                  random_state=random_state, k=float(k), segment_options=dict(options),
                  executor=executor if fold_executor is None else None)
        for i in range(m)
    ]
    folds: dict[str, list[FoldResult]] = {name: [] for name in methods}
    used: list[np.ndarray] = []

    def collect(held_bnd: np.ndarray, results: list[FoldResult]) -> None:
        used.append(held_bnd)
        for name, result in zip(sorted(methods, key=lambda n: n == "dmp"), results):
            folds[name].append(result)
            if progress is not None:
                progress("loo", fold=result.index, method=name, gre=result.gre, coverage=result.coverage)

    if fold_executor is None:
        for task in tasks:
            collect(*_run_fold(task))
    else:
        with executor_scope(fold_executor) as ex:
            for held_bnd, results in ex.map(_run_fold, tasks):
                collect(held_bnd, results)
    return LeaveOneOutReport(
        methods={name: MethodReport(name, folds[name]) for name in methods},
        n_phases=int(seg.n_phases), mode=mode, k=float(k), boundaries=used,
    )


# ====================================================================================================== orientation
@dataclass(frozen=True)
class OrientationLeaveOneOut:
    """Leave-one-out fidelity of the orientation model.

    Attributes
    ----------
    kind : str                  "promp" or "gmr".
    k : float                   band half-width in σ for CR.
    n_phases : int
    folds : list of dict        per held-out demonstration: index, name, rmse_deg (angular RMSE of the body-frame
                                deviation, degrees), coverage (CR of |δ_i| ≤ k σ_i, per axis, segment-weighted),
                                joint (share of samples inside the calibrated joint ellipsoid), variance_factor
                                and joint_r2 (the fold's calibration).
    """

    kind: str
    k: float
    n_phases: int
    folds: list[dict[str, Any]]

    @property
    def coverage(self) -> float:
        return float(np.mean([f["coverage"] for f in self.folds]))

    @property
    def joint(self) -> float:
        """Mean over folds of the share of samples inside the joint ellipsoid."""
        return float(np.mean([f["joint"] for f in self.folds]))

    @property
    def rmse_deg(self) -> float:
        return float(np.mean([f["rmse_deg"] for f in self.folds]))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "k": self.k, "n_phases": self.n_phases, "coverage": self.coverage,
                "joint": self.joint, "rmse_deg": self.rmse_deg, "folds": jsonable(self.folds)}


def orientation_leave_one_out(
    demos: Sequence[Demonstration] | Sequence[PreparedDemonstration],
    *,
    kind: str = "promp",
    n_phases: int | str = "auto",
    segmentation: Any = None,
    learn_weights: bool = False,
    random_state: int = 0,
    k: float = 2.0,
    orientation_options: Mapping[str, Any] | None = None,
    calibration: str = DEFAULT_CALIBRATION,
    **options: Any,
) -> OrientationLeaveOneOut:
    """Leave-one-demonstration-out angular RMSE and 2σ coverage of the orientation model (shared boundaries).

    Parameters
    ----------
    demos : sequence of Demonstration or PreparedDemonstration with orientations (M ≥ 3)
    kind : {"promp", "gmr"}
    n_phases, segmentation, learn_weights, random_state, **options
        As for :func:`leave_one_out` (one segmentation of all M fixes every fold's boundaries).
    k : float
        Band half-width in σ.
    orientation_options : mapping, optional
        Options of :class:`~core.primitives.orientation.PhaseOrientationModel`.
    calibration : {"cross-validated", "student-t"}
        The small-sample calibration of each fold's model, computed from the fold's training demonstrations only
        as :func:`~core.skill.learn.learn_skill` computes a skill's (:mod:`core.skill.envelopes`).  Each fold
        also reports ``joint``: the share of samples whose deviation lies in the calibrated joint ellipsoid at
        the band's confidence (``k`` = 2: 95.45 %).
    """
    from core.segmentation import segment

    seg = segmentation
    if seg is None:
        seg = segment(demos, n_phases, learn_weights=learn_weights, random_state=random_state, **options)
    prepared = seg.inputs.demos
    m = len(prepared)
    if m < 3:
        raise DemonstrationError(f"leave-one-out needs at least 3 demonstrations, got {m}")
    if any(d.orientations is None for d in prepared):
        raise DemonstrationError("orientation leave-one-out needs demonstrations with orientations")
    quats = [np.asarray(d.orientations) for d in prepared]
    bnd = [np.asarray(b, dtype=np.int64) for b in seg.boundaries]
    target = Target("orientation", kind, quats, bnd, float(seg.inputs.dt), int(random_state),
                    dict(orientation_options or {}))
    confidence = float(math.erf(float(k) / math.sqrt(2.0)))
    folds = []
    for i in range(m):
        train = [j for j in range(m) if j != i]
        delta, plug = target.held_out(list(range(m)), i)  # body-frame deviation of the held-out orientation
        cal = calibrate_target(target, train, calibration, confidence)
        std = np.sqrt(cal.variance_factor * np.clip(np.diagonal(plug, axis1=1, axis2=2), 0.0, None))
        phase, _ = semantic_time(quats[i].shape[0], bnd[i])
        _, m2 = normalised_errors(delta, plug)
        folds.append({"index": i, "name": prepared[i].name,
                      "rmse_deg": float(np.degrees(np.sqrt(np.mean(np.sum(delta**2, axis=1))))),
                      "coverage": coverage_rate(delta, np.zeros_like(delta), std, k=k, segments=phase),
                      "joint": float(np.mean(m2 <= cal.variance_factor * cal.joint_r2)),
                      "variance_factor": float(cal.variance_factor), "joint_r2": float(cal.joint_r2)})
    return OrientationLeaveOneOut(kind=kind, k=float(k), n_phases=int(seg.n_phases), folds=folds)
