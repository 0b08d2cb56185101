"""The learned skill: segmentation + weights + per-phase primitives, generation, envelopes, re-alignment, JSON.

:func:`learn_skill` runs :func:`core.segmentation.segment` (saliency, keyframes, HSMM, optional weight
calibration of Sec 2.2.4) and fits one stitched primitive (:mod:`core.primitives.stitching`) on the prepared
(smoothed) positions and the decoded boundaries.  The generation timeline uses the *empirical* mean phase
durations D̄_k of the training boundaries (:func:`core.alignment.duration_statistics`), which is also what the
primitives were fitted with; ``Skill.durations`` additionally reports the HSMM's fitted duration distribution
per phase (family, parameters, mean and std in seconds).

Uncertainty.  ``covariance`` is the primitive's predictive covariance of a *new* demonstration on the semantic
time base: ProMP ``Ψ Σ_w Ψᵀ + Σ_y`` and GMR ``Σ̂(s)``, both times the finite-sample Student-t inflation
c(M) (:func:`core.primitives.promp.predictive_inflation`); DMP a diagonal Monte-Carlo covariance (64 rollouts
of the per-demonstration parameter distribution, same inflation).  Constraints (start, goal, via-points) narrow
the ProMP band exactly (Eq 25); for GMR and DMP via-points are imposed by a smooth residual correction and the
band is left as the unconstrained one (conservative).

Re-alignment.  A :class:`Skill` keeps what :meth:`Skill.align` needs to decode a new demonstration under the
fixed HSMM (semi-Markov Viterbi): the HSMM parameters, the observation parts and their standardisation (pooled
mean and std of every column over the training demonstrations, including the saliency column for w*), and the
pre-processing options.

Serialisation.  :meth:`Skill.to_json` writes a JSON object with ``"format_version": 1`` (:data:`FORMAT_VERSION`)
and only plain numbers, strings and lists — no pickle; Python floats round-trip exactly through JSON, so
``Skill.from_json(skill.to_json())`` generates bit-identical trajectories.  Unknown versions are rejected.

Fidelity.  :func:`leave_one_out` is the Sec 3.11 protocol: one segmentation of all demonstrations fixes the
boundaries for every generator (linear interpolation, DMP, GMR, ProMP); each demonstration in turn is held out,
the generator is fitted on the others, and the held-out demonstration, read at its own semantic coordinates,
is compared with the prediction: GRE (RMSE), normalised jerk of the generated mean, and CR (per-dimension,
segment-wise, length-weighted 2σ coverage, Sec 3.3).  ``mode="refit"`` instead re-learns the whole skill
without the held-out demonstration and re-aligns it with :meth:`Skill.align` (no information from it is used).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from core.alignment import duration_statistics, semantic_time, time_grid
from core.demos import Demonstration, PreparedDemonstration, preprocess
from core.errors import CadenceError, ConfigurationError, DemonstrationError, InfeasibleRequestError
from core.metrics import coverage_rate, normalised_jerk, reconstruction_error
from core.primitives.stitching import (
    PRIMITIVES,
    Constraint,
    PiecewiseLinear,
    Rollout,
    StitchedDMP,
    StitchedGMR,
    StitchedProMP,
    primitive_from_dict,
)

__all__ = [
    "FORMAT_VERSION",
    "GeneratedTrajectory",
    "Envelope",
    "ObservationModel",
    "Skill",
    "learn_skill",
    "fit_primitive",
    "FoldResult",
    "MethodReport",
    "LeaveOneOutReport",
    "leave_one_out",
]

log = logging.getLogger(__name__)

#: Version of the JSON layout written by :meth:`Skill.to_json`.
FORMAT_VERSION = 1

_PREPROCESS_KEYS = ("window", "polyorder", "max_gap")


# ====================================================================================================== results
@dataclass(frozen=True)
class GeneratedTrajectory:
    """A generated trajectory on a uniform time grid.

    Attributes
    ----------
    t : ndarray (T,)                 seconds from the start.
    mean : ndarray (T, d)
    velocity, acceleration : ndarray (T, d)
    covariance : ndarray (T, d, d)   predictive covariance (diagonal Monte-Carlo estimate for DMP).
    phase : ndarray (T,) int         0-based phase of every sample.
    s : ndarray (T,)                 in-phase fraction of every sample.
    """

    t: np.ndarray
    mean: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    covariance: np.ndarray
    phase: np.ndarray
    s: np.ndarray

    @property
    def std(self) -> np.ndarray:
        """Per-dimension standard deviation, (T, d)."""
        return np.sqrt(np.clip(np.diagonal(self.covariance, axis1=1, axis2=2), 0.0, None))


@dataclass(frozen=True)
class Envelope:
    """The mean ± z·σ band of the unconstrained skill on the mean durations.

    Attributes
    ----------
    t : ndarray (T,); mean, std, lower, upper : ndarray (T, d); phase : ndarray (T,) int
    confidence : float    nominal two-sided per-dimension coverage; z = Φ⁻¹((1 + confidence) / 2).
    """

    t: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    phase: np.ndarray
    confidence: float


# ====================================================================================================== observations
def _pooled_stats(columns: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of columns pooled over demonstrations, with the rule of core.segmentation (constant → 1)."""
    pooled = np.concatenate(columns, axis=0)
    mean = pooled.mean(axis=0)
    std = pooled.std(axis=0)
    std = np.where(std > 1e-12 * np.maximum(1.0, np.abs(mean)), std, 1.0)
    return mean, std


@dataclass(frozen=True)
class ObservationModel:
    """How HSMM observations o_t are built from a prepared demonstration (the training standardisation).

    Attributes
    ----------
    parts : tuple of str            observation parts in column order (``core.segmentation.OBSERVATION_PARTS``).
    means, stds : dict[str, ndarray]  per part, the pooled column statistics of the training demonstrations.
    channels : tuple of str         extra channel names, sorted (the "channels" part).
    weights : ndarray (4,)          w used for the saliency column.
    """

    parts: tuple[str, ...]
    means: dict[str, np.ndarray]
    stds: dict[str, np.ndarray]
    channels: tuple[str, ...]
    weights: np.ndarray

    @staticmethod
    def _raw_columns(part: str, demo: PreparedDemonstration, feats: Any, weights: np.ndarray,
                     channels: Sequence[str]) -> np.ndarray | None:
        from core.segmentation import observation_columns

        return observation_columns(part, demo, feats, weights=weights, channels=channels)

    @classmethod
    def from_training(
        cls, demos: Sequence[PreparedDemonstration], parts: Sequence[str], weights: np.ndarray
    ) -> ObservationModel:
        """Recompute the pooled standardisation of :func:`core.segmentation.build_inputs` for weights w."""
        from core.features import kinematic_features

        feats = [kinematic_features(d.positions, d.dt) for d in demos]
        channels = tuple(sorted(demos[0].channels))
        means, stds = {}, {}
        for part in parts:
            cols = [cls._raw_columns(part, d, f, weights, channels) for d, f in zip(demos, feats)]
            if cols[0] is None:
                continue
            means[part], stds[part] = _pooled_stats(cols)  # type: ignore[arg-type]
        return cls(tuple(parts), means, stds, channels, np.asarray(weights, dtype=float).copy())

    def observe(self, demo: PreparedDemonstration) -> np.ndarray:
        """o_t (T, k) of one prepared demonstration under the training standardisation."""
        from core.features import kinematic_features

        if tuple(sorted(demo.channels)) != self.channels and "channels" in self.means:
            raise DemonstrationError(
                f"{demo.name}: the skill was learned with extra channels {list(self.channels)}, the demonstration "
                f"has {sorted(demo.channels)}; record the same channels"
            )
        feats = kinematic_features(demo.positions, demo.dt)
        blocks = []
        for part in self.parts:
            if part not in self.means:
                continue
            col = self._raw_columns(part, demo, feats, self.weights, self.channels)
            if col is None:  # pragma: no cover - parts without columns are not in ``means``
                continue
            blocks.append((col - self.means[part]) / self.stds[part])
        return np.concatenate(blocks, axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {"parts": list(self.parts), "means": {k: v.tolist() for k, v in self.means.items()},
                "stds": {k: v.tolist() for k, v in self.stds.items()}, "channels": list(self.channels),
                "weights": self.weights.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ObservationModel:
        return cls(tuple(data["parts"]), {k: np.asarray(v, dtype=float) for k, v in data["means"].items()},
                   {k: np.asarray(v, dtype=float) for k, v in data["stds"].items()}, tuple(data["channels"]),
                   np.asarray(data["weights"], dtype=float))


# ====================================================================================================== HSMM I/O
def _encode_attr(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": str(value.dtype)}
    return _jsonable(value)


def _decode_attr(value: Any) -> Any:
    if isinstance(value, Mapping) and "__ndarray__" in value:
        return np.asarray(value["__ndarray__"], dtype=np.dtype(value["dtype"]))
    return value


def _hsmm_to_dict(model: Any) -> dict[str, Any]:
    """Serialise a fitted :class:`core.hsmm.HSMM` from its hyperparameters and public fitted attributes.

    Every public attribute ending in ``_`` is stored (arrays with their dtype), the emission and duration models
    by their dataclass fields (so fields added later are carried too); the kernels' caches are rebuilt on load.
    Uses the model's own ``to_dict`` when it has one.
    """
    if hasattr(model, "to_dict"):
        return {"native": model.to_dict()}
    fitted: dict[str, Any] = {}
    for key, value in vars(model).items():
        if key.startswith("_") or not key.endswith("_") or key in ("emission_", "duration_"):
            continue
        fitted[key] = _encode_attr(value)
    return {
        "params": {k: _jsonable(v) for k, v in model.get_params().items()},
        "emission": _dataclass_to_dict(model.emission_),
        "duration": _dataclass_to_dict(model.duration_),
        "fitted": fitted,
    }


def _dataclass_to_dict(obj: Any) -> dict[str, Any]:
    import dataclasses

    return {f.name: _encode_attr(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}


def _hsmm_from_dict(data: Mapping[str, Any]) -> Any:
    from core.hsmm import HSMM, DurationModel, GaussianMixtureEmission

    if "native" in data:
        return HSMM.from_dict(data["native"])  # type: ignore[attr-defined]
    model = HSMM(**data["params"])
    model.emission_ = GaussianMixtureEmission(**{k: _decode_attr(v) for k, v in data["emission"].items()})
    model.duration_ = DurationModel(**{k: _decode_attr(v) for k, v in data["duration"].items()})
    for key, value in data["fitted"].items():
        setattr(model, key, _decode_attr(value))
    model._refresh_caches()  # the kernels' duration caches, derived from duration_
    return model


def _jsonable(value: Any) -> Any:
    """Plain-JSON version of nested numpy values (NaN/inf → None)."""
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()]
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    return value


# ====================================================================================================== primitives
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


# ====================================================================================================== skill
class Skill:
    """A learned, phase-structured skill (see the module docstring).

    Attributes
    ----------
    primitive : str                         "promp", "gmr" or "dmp".
    n_phases, n_dims : int
    dt : float                              sample period of the training data (s).
    durations : list of PhaseDuration       HSMM duration distribution per phase (family, params, mean_s, std_s).
    phase_durations : ndarray (N,)          empirical mean phase durations D̄_k (s), the generation timeline.
    weights : ndarray (4,)                  saliency weights w used for the segmentation.
    boundaries : list of ndarray (N − 1,)   training boundaries (prepared-sample indices).
    model : stitched primitive
    hsmm : core.hsmm.HSMM
    observation : ObservationModel
    preprocess_options : dict               window / polyorder / max_gap of the training pre-processing.
    calibration : dict or None              the weight calibration summary (w*, trace, calls, time per call).
    """

    def __init__(
        self,
        *,
        primitive: str,
        model: StitchedProMP | StitchedGMR | StitchedDMP,
        dt: float,
        durations: list[Any],
        phase_durations: np.ndarray,
        weights: np.ndarray,
        boundaries: list[np.ndarray],
        hsmm: Any,
        observation: ObservationModel,
        preprocess_options: dict[str, Any] | None = None,
        calibration: dict[str, Any] | None = None,
        training: dict[str, Any] | None = None,
    ) -> None:
        self.primitive = primitive
        self.model = model
        self.dt = float(dt)
        self.durations = list(durations)
        self.phase_durations = np.asarray(phase_durations, dtype=float)
        self.weights = np.asarray(weights, dtype=float)
        self.boundaries = [np.asarray(b, dtype=np.int64) for b in boundaries]
        self.hsmm = hsmm
        self.observation = observation
        self.preprocess_options = dict(preprocess_options or {})
        self.calibration = calibration
        self.training = dict(training or {})

    @property
    def n_phases(self) -> int:
        return int(self.model.n_phases_)

    @property
    def n_dims(self) -> int:
        return int(self.model.n_dims_)

    @property
    def n_demos(self) -> int:
        return int(self.model.n_demos_)

    def __repr__(self) -> str:
        return (f"Skill(primitive={self.primitive!r}, n_phases={self.n_phases}, n_dims={self.n_dims}, "
                f"n_demos={self.n_demos}, duration={self.phase_durations.sum():.3f}s)")

    # ------------------------------------------------------------------ generation
    def _vector(self, value: Any, what: str) -> np.ndarray:
        arr = np.asarray(value, dtype=float).reshape(-1)
        if arr.size != self.n_dims or not np.all(np.isfinite(arr)):
            raise ConfigurationError(f"{what} must be {self.n_dims} finite numbers, got {np.asarray(value).tolist()}")
        return arr

    def _constraints(
        self, start: Any, goal: Any, via_points: Sequence[Mapping[str, Any]], durations: np.ndarray
    ) -> list[Constraint]:
        cons: list[Constraint] = []
        if start is not None:
            cons.append(Constraint(0, 0.0, self._vector(start, "start")))
        if goal is not None:
            cons.append(Constraint(self.n_phases - 1, 1.0, self._vector(goal, "goal")))
        total = float(durations.sum())
        offsets = np.concatenate([[0.0], np.cumsum(durations)])
        for i, via in enumerate(via_points):
            if not isinstance(via, Mapping):
                raise ConfigurationError(
                    f"via_points[{i}] must be a mapping like {{'phase': k, 's': f, 'position': [...]}}"
                )
            if "t" in via:
                t = float(via["t"])
                if not (math.isfinite(t) and -1e-9 <= t <= total + 1e-9):
                    raise InfeasibleRequestError(
                        f"via_points[{i}] at t={t} s lies outside the trajectory [0, {total:.6g}] s",
                        [f"via-point time {t} s outside [0, {total:.6g}] s; use a time inside or scale the duration"],
                    )
                k = int(np.clip(np.searchsorted(offsets, t, side="right") - 1, 0, self.n_phases - 1))
                s = float(np.clip((t - offsets[k]) / durations[k], 0.0, 1.0))
            elif "phase" in via:
                k = via["phase"]
                if int(k) != k or not 0 <= int(k) < self.n_phases:
                    raise ConfigurationError(f"via_points[{i}].phase must be an integer in [0, {self.n_phases - 1}]")
                k = int(k)
                s = float(via.get("s", 0.0))
                if not (math.isfinite(s) and 0.0 <= s <= 1.0):
                    raise ConfigurationError(f"via_points[{i}].s must be a fraction in [0, 1], got {via.get('s')}")
            else:
                raise ConfigurationError(f"via_points[{i}] needs either 't' (seconds) or 'phase' (and 's')")
            noise = float(via.get("noise", 0.0))
            if "position" in via:
                pos = np.asarray(via["position"], dtype=float).reshape(-1)
                if pos.size != self.n_dims:
                    raise ConfigurationError(f"via_points[{i}].position needs {self.n_dims} values")
                cons.append(Constraint(k, s, pos, 0, noise))
            if "velocity" in via:
                vel = np.asarray(via["velocity"], dtype=float).reshape(-1)
                if vel.size != self.n_dims:
                    raise ConfigurationError(f"via_points[{i}].velocity needs {self.n_dims} values")
                cons.append(Constraint(k, s, vel, 1, noise))
            if "position" not in via and "velocity" not in via:
                raise ConfigurationError(f"via_points[{i}] needs a 'position' (or, for ProMP, a 'velocity')")
        return cons

    def generate(
        self,
        start: Any = None,
        goal: Any = None,
        via_points: Sequence[Mapping[str, Any]] = (),
        duration_scale: float = 1.0,
        dt: float | None = None,
    ) -> GeneratedTrajectory:
        """A trajectory from the skill, optionally through a new start, goal and via-points.

        Parameters
        ----------
        start, goal : array_like (d,), optional
            Position at t = 0 / at the end.
        via_points : sequence of mapping
            ``{"phase": k, "s": f, "position": [...]}`` (0-based phase, fraction in [0, 1]) or
            ``{"t": seconds, "position": [...]}``; optional ``"noise"`` (variance) and, for ProMP, ``"velocity"``.
        duration_scale : float
            Every phase lasts ``duration_scale`` × its mean duration (velocities scale by its inverse).
        dt : float, optional
            Output period (default: the training period).

        Returns
        -------
        GeneratedTrajectory
        """
        scale = float(duration_scale)
        if not (math.isfinite(scale) and scale > 0):
            raise ConfigurationError(f"duration_scale must be a positive number, got {duration_scale}")
        step = self.dt if dt is None else float(dt)
        if not (math.isfinite(step) and step > 0):
            raise ConfigurationError(f"dt must be a positive number of seconds, got {dt}")
        durations = self.phase_durations * scale
        cons = self._constraints(start, goal, via_points, durations)
        t, phase, s = time_grid(durations, step)
        try:
            roll: Rollout = self.model.generate(phase, s, durations, cons)
        except ConfigurationError as exc:
            raise InfeasibleRequestError(str(exc), [str(exc)]) from None
        return GeneratedTrajectory(t=t, mean=roll.mean, velocity=roll.velocity, acceleration=roll.acceleration,
                                   covariance=roll.covariance, phase=phase, s=s)

    def envelope(self, confidence: float = 0.95, dt: float | None = None) -> Envelope:
        """The unconstrained mean ± z·σ band on the mean durations, z = Φ⁻¹((1 + confidence) / 2)."""
        if not 0.0 < float(confidence) < 1.0:
            raise ConfigurationError(f"confidence must be in (0, 1), got {confidence}")
        gen = self.generate(dt=dt)
        z = float(stats.norm.ppf(0.5 * (1.0 + float(confidence))))
        std = gen.std
        return Envelope(t=gen.t, mean=gen.mean, std=std, lower=gen.mean - z * std, upper=gen.mean + z * std,
                        phase=gen.phase, confidence=float(confidence))

    def sample(
        self,
        n_samples: int,
        start: Any = None,
        goal: Any = None,
        via_points: Sequence[Mapping[str, Any]] = (),
        duration_scale: float = 1.0,
        dt: float | None = None,
        random_state: int | np.random.Generator | None = 0,
    ) -> np.ndarray:
        """Whole trajectories drawn from the ProMP weight distribution conditioned like :meth:`generate` (Fig. 6).

        Returns
        -------
        ndarray (n_samples, T, d), on the same time grid as :meth:`generate` with the same arguments.

        Raises
        ------
        ConfigurationError
            For a primitive without a weight distribution (GMR and DMP have no trajectory-level sampler).
        """
        promp = self.model
        if not isinstance(promp, StitchedProMP):
            raise ConfigurationError(f"sampling whole trajectories needs the ProMP primitive, not {self.primitive!r}")
        scale = float(duration_scale)
        if not (math.isfinite(scale) and scale > 0):
            raise ConfigurationError(f"duration_scale must be a positive number, got {duration_scale}")
        step = self.dt if dt is None else float(dt)
        durations = self.phase_durations * scale
        cons = self._constraints(start, goal, via_points, durations)
        _, phase, s = time_grid(durations, step)
        model = promp.condition(cons, durations) if cons else promp
        return model.sample(phase, s, int(n_samples), random_state=random_state)

    def predict(self, phase: np.ndarray, s: np.ndarray) -> Rollout:
        """The unconstrained prediction at semantic coordinates (phase (n,), s (n,)) on the mean durations."""
        return self.model.generate(np.asarray(phase), np.asarray(s, dtype=float), self.phase_durations)

    # ------------------------------------------------------------------ alignment
    def prepare(self, demo: Demonstration | PreparedDemonstration | np.ndarray) -> PreparedDemonstration:
        """Pre-process a new demonstration like the training ones (same period and smoothing)."""
        if isinstance(demo, PreparedDemonstration):
            if abs(demo.dt - self.dt) > 1e-9 * self.dt:
                raise DemonstrationError(
                    f"{demo.name}: prepared at dt={demo.dt}, the skill uses dt={self.dt}; prepare it with dt={self.dt}"
                )
            return demo
        if not isinstance(demo, Demonstration):
            demo = Demonstration(demo, dt=self.dt, name="new demonstration")
        if demo.n_dims != self.n_dims:
            raise DemonstrationError(f"{demo.name}: {demo.n_dims} dimensions, the skill has {self.n_dims}")
        opts = {k: v for k, v in self.preprocess_options.items() if k in _PREPROCESS_KEYS}
        return preprocess(demo, dt=self.dt, **opts)

    def align(self, demo: Demonstration | PreparedDemonstration | np.ndarray) -> np.ndarray:
        """Boundaries (N − 1,) of a new demonstration under the fixed HSMM (semi-Markov Viterbi).

        The indices refer to the demonstration after pre-processing onto the skill's period (:meth:`prepare`).
        """
        prepared = self.prepare(demo)
        obs = self.observation.observe(prepared)
        path = self.hsmm.decode(obs)
        return np.asarray(path.boundaries, dtype=np.int64)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """The JSON payload of :meth:`to_json` as a dict."""
        return {
            "format_version": FORMAT_VERSION,
            "primitive": self.primitive,
            "dt": self.dt,
            "n_phases": self.n_phases,
            "n_dims": self.n_dims,
            "weights": self.weights.tolist(),
            "phase_durations": self.phase_durations.tolist(),
            "durations": [_jsonable(vars(d)) for d in self.durations],
            "boundaries": [b.tolist() for b in self.boundaries],
            "model": _jsonable(self.model.to_dict()),
            "hsmm": _jsonable(_hsmm_to_dict(self.hsmm)),
            "observation": self.observation.to_dict(),
            "preprocess_options": _jsonable(self.preprocess_options),
            "calibration": _jsonable(self.calibration),
            "training": _jsonable(self.training),
        }

    def to_json(self, **json_options: Any) -> str:
        """Versioned JSON text (strict JSON: no NaN), see the module docstring."""
        return json.dumps(self.to_dict(), allow_nan=False, **json_options)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Skill:
        if not isinstance(data, Mapping) or "format_version" not in data:
            raise ConfigurationError('not a Cadence skill: the JSON object has no "format_version"')
        version = data["format_version"]
        if version != FORMAT_VERSION:
            raise ConfigurationError(
                f"unsupported skill format_version {version!r}; this version of Cadence reads format_version "
                f"{FORMAT_VERSION}; re-export the skill with a matching Cadence version"
            )
        from core.segmentation import PhaseDuration

        try:
            model = primitive_from_dict(data["model"])
            return cls(
                primitive=str(data["primitive"]),
                model=model,
                dt=float(data["dt"]),
                durations=[PhaseDuration(**d) for d in data["durations"]],
                phase_durations=np.asarray(data["phase_durations"], dtype=float),
                weights=np.asarray(data["weights"], dtype=float),
                boundaries=[np.asarray(b, dtype=np.int64) for b in data["boundaries"]],
                hsmm=_hsmm_from_dict(data["hsmm"]),
                observation=ObservationModel.from_dict(data["observation"]),
                preprocess_options=dict(data.get("preprocess_options") or {}),
                calibration=data.get("calibration"),
                training=dict(data.get("training") or {}),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, CadenceError):
                raise
            raise ConfigurationError(f"malformed skill JSON ({type(exc).__name__}: {exc})") from None

    @classmethod
    def from_json(cls, text: str | bytes) -> Skill:
        """Inverse of :meth:`to_json`; rejects unknown ``format_version`` values."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigurationError(f"not valid JSON: {exc}") from None
        return cls.from_dict(data)


def learn_skill(
    demos: Sequence[Demonstration] | Sequence[PreparedDemonstration],
    *,
    n_phases: int | str = "auto",
    primitive: str = "promp",
    learn_weights: bool = True,
    random_state: int = 0,
    executor: Any = None,
    progress: Callable[..., Any] | None = None,
    primitive_options: Mapping[str, Any] | None = None,
    segmentation: Any = None,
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
        Calibrate the saliency weights (Sec 2.2.4) before the final alignment.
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
        preprocess_options={k: pre[k] for k in _PREPROCESS_KEYS if k in pre},
        calibration=calibration,
        training={"names": [d.name for d in inputs.demos], "lengths": [d.n_samples for d in inputs.demos],
                  "random_state": int(random_state)},
    )


# ====================================================================================================== LOO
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
        return {"method": self.method, "gre": self.gre, "jerk": self.jerk, "coverage": _jsonable(self.coverage),
                "gre_std": float(np.std(self._values("gre"))),
                "coverage_std": _jsonable(np.std(self._values("coverage"))),
                "folds": [_jsonable(vars(f)) for f in self.folds]}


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
    **options
        Passed to :func:`core.segmentation.segment`.

    Returns
    -------
    LeaveOneOutReport
    """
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
    prepared = seg.inputs.demos
    m = len(prepared)
    if m < 3:
        raise DemonstrationError(f"leave-one-out needs at least 3 demonstrations, got {m}")
    dt = seg.inputs.dt
    positions = [d.positions for d in prepared]
    shared = [np.asarray(b, dtype=np.int64) for b in seg.boundaries]
    p_opts = {name: dict((primitive_options or {}).get(name, {})) for name in methods}
    folds: dict[str, list[FoldResult]] = {name: [] for name in methods}
    used: list[np.ndarray] = []
    for i in range(m):
        train = [j for j in range(m) if j != i]
        if mode == "shared":
            tr_pos = [positions[j] for j in train]
            tr_bnd = [shared[j] for j in train]
            held_bnd = shared[i]
        else:
            sub = segment([prepared[j] for j in train], seg.n_phases, learn_weights=learn_weights,
                          random_state=random_state, executor=executor, **options)
            skill = learn_skill([prepared[j] for j in train], primitive="promp", segmentation=sub,
                                random_state=random_state)
            held_bnd = skill.align(prepared[i])
            tr_pos = [d.positions for d in sub.inputs.demos]
            tr_bnd = [np.asarray(b, dtype=np.int64) for b in sub.boundaries]
        used.append(held_bnd)
        durations = duration_statistics([p.shape[0] for p in tr_pos], tr_bnd, dt).mean
        gmr_cache: StitchedGMR | None = None
        for name in sorted(methods, key=lambda n: n == "dmp"):  # GMR before DMP: the DMP starts from its mean
            if name == "dmp" and gmr_cache is not None and "gmr_options" not in p_opts[name]:
                dmp_opts = dict(p_opts[name])
                dmp_opts.setdefault("random_state", random_state)
                model: Any = StitchedDMP(**dmp_opts).fit(tr_pos, tr_bnd, durations, gmr=gmr_cache)
            else:
                model = fit_primitive(name, tr_pos, tr_bnd, durations, random_state=random_state, **p_opts[name])
            if name == "gmr" and not p_opts[name]:
                gmr_cache = model
            gre, jerk, cr = _evaluate_fold(model, durations, positions[i], held_bnd, dt, k)
            folds[name].append(FoldResult(i, prepared[i].name, gre, jerk, cr))
            if progress is not None:
                progress("loo", fold=i, method=name, gre=gre, coverage=cr)
    return LeaveOneOutReport(
        methods={name: MethodReport(name, folds[name]) for name in methods},
        n_phases=int(seg.n_phases), mode=mode, k=float(k), boundaries=used,
    )
