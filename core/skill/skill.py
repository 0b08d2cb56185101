"""The learned skill: segmentation + weights + per-phase primitives; generation, envelopes, re-alignment, JSON.

The generation timeline uses the *empirical* mean phase durations D̄_k of the training boundaries
(:func:`core.alignment.duration_statistics`), which is also what the primitives were fitted with;
``Skill.durations`` additionally reports the HSMM's fitted duration distribution per phase (family, parameters,
mean and std in seconds).

Uncertainty.  ``covariance`` is the primitive's predictive covariance of a *new* demonstration on the semantic
time base: ProMP ``Ψ Σ_w Ψᵀ + Σ_y`` and GMR ``Σ̂(s)``, both times a small-sample variance factor κ; DMP a
diagonal Monte-Carlo covariance (64 rollouts of the per-demonstration parameter distribution, same factor).  κ and
the joint region's radius come from the model's :class:`~core.primitives.calibration.RegionCalibration`
(:meth:`Skill.region_calibration`): cross-validated on the training demonstrations by default, or the exact
Gaussian predictive (Student-t per axis, Hotelling jointly; older skill files: the Student-t c(M)).  Two regions
are stated at one confidence: the per-axis band mean ± z·σ and the joint ellipsoid (x − μ)ᵀ Σ⁻¹ (x − μ) ≤ r²
(:class:`Envelope`).  Constraints (start, goal, via-points) narrow
the ProMP band exactly (Eq 25); for GMR and DMP via-points are imposed by a smooth residual correction and the
band is left as the unconstrained one (conservative).

Orientation.  A skill learned from demonstrations with orientations also carries a
:class:`~core.primitives.orientation.PhaseOrientationModel` (tangent space around each phase's mean rotation,
stitched C¹; ProMP for a ProMP skill, GMR for GMR and DMP skills): :meth:`Skill.generate` then returns
orientations (x, y, z, w), world-frame angular velocities and the body-frame angular covariance, conditioned on
``goal_orientation`` when one is given, and :meth:`Skill.envelope` the angular envelope in degrees.

Serialisation: :mod:`core.skill.serialise` (versioned JSON, no pickle, exact round trip).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from core.alignment import time_grid
from core.demos import Demonstration, PreparedDemonstration, preprocess
from core.errors import CadenceError, ConfigurationError, DemonstrationError, InfeasibleRequestError
from core.primitives.calibration import RegionCalibration, normalised_errors, student_t_calibration
from core.primitives.orientation import OrientationRollout, PhaseOrientationModel, angular_envelope
from core.primitives.stitching import (
    Constraint,
    Rollout,
    StitchedDMP,
    StitchedGMR,
    StitchedProMP,
    primitive_from_dict,
)
from core.skill.observation import ObservationModel
from core.skill.serialise import FORMAT_VERSION, hsmm_from_dict, hsmm_to_dict, jsonable, upgrade

__all__ = ["GeneratedTrajectory", "Envelope", "Skill", "PREPROCESS_KEYS"]

#: The pre-processing options a skill keeps (and re-applies to new demonstrations).
PREPROCESS_KEYS = ("window", "polyorder", "max_gap")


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
    orientations : ndarray (T, 4) or None          unit quaternions x, y, z, w (skills with orientation).
    angular_velocity : ndarray (T, 3) or None      world-frame angular velocity, rad/s.
    orientation_covariance : ndarray (T, 3, 3) or None   covariance of the body-frame deviation, rad².
    """

    t: np.ndarray
    mean: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    covariance: np.ndarray
    phase: np.ndarray
    s: np.ndarray
    orientations: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None
    orientation_covariance: np.ndarray | None = None

    @property
    def std(self) -> np.ndarray:
        """Per-dimension standard deviation, (T, d)."""
        return np.sqrt(np.clip(np.diagonal(self.covariance, axis1=1, axis2=2), 0.0, None))

    @property
    def angular_std_deg(self) -> np.ndarray | None:
        """Standard deviation of the orientation about each body axis in degrees, (T, 3) (None without one)."""
        if self.orientation_covariance is None:
            return None
        return np.degrees(np.sqrt(np.clip(np.diagonal(self.orientation_covariance, axis1=1, axis2=2), 0.0, None)))


@dataclass(frozen=True)
class Envelope:
    """The mean ± z·σ band of the unconstrained skill on the mean durations.

    Attributes
    ----------
    t : ndarray (T,); mean, std, lower, upper : ndarray (T, d); phase : ndarray (T,) int
    confidence : float    nominal two-sided per-dimension coverage; z = Φ⁻¹((1 + confidence) / 2).
    orientations : ndarray (T, 4) or None      mean orientation (x, y, z, w), skills with orientation only.
    angular_halfwidth_deg : ndarray (T, 3) or None   z·σ about each body axis of the mean orientation, degrees.
    angular_radius_deg : ndarray (T,) or None  joint angular radius: the ball around the calibrated joint
                                               ellipsoid of the body-frame deviation (``orientation.angular_envelope``).
    covariance : ndarray (T, d, d) or None     the predictive covariance Σ the band's σ are taken from.
    joint_radius : float or None               r: the joint region is ``(x − mean)ᵀ Σ⁻¹ (x − mean) ≤ r²`` — the
                                               calibrated ellipsoid of the full covariance
                                               (:meth:`Skill.region_calibration`), holding ``confidence`` of a new
                                               demonstration's samples as a whole, where the band holds it per axis.
    """

    t: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    phase: np.ndarray
    confidence: float
    orientations: np.ndarray | None = None
    angular_halfwidth_deg: np.ndarray | None = None
    angular_radius_deg: np.ndarray | None = None
    covariance: np.ndarray | None = None
    joint_radius: float | None = None

    def contains(self, positions: np.ndarray, *, region: str = "per_axis") -> np.ndarray:
        """Boolean (T,): each sample of ``positions`` (T, d) inside the band on every axis (``"per_axis"``) or
        inside the joint ellipsoid (``"joint"``)."""
        x = np.asarray(positions, dtype=float)
        if x.shape != self.mean.shape:
            raise ConfigurationError(f"positions must have shape {self.mean.shape}, got {x.shape}")
        if region == "per_axis":
            return np.all((x >= self.lower) & (x <= self.upper), axis=1)
        if region != "joint":
            raise ConfigurationError(f"region must be 'per_axis' or 'joint', got {region!r}")
        if self.covariance is None or self.joint_radius is None:
            raise ConfigurationError("this envelope carries no covariance for the joint region")
        _, m2 = normalised_errors(x - self.mean, self.covariance)
        return m2 <= self.joint_radius**2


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
    orientation : PhaseOrientationModel or None   the orientation model (demonstrations with orientations).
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
        orientation: PhaseOrientationModel | None = None,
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
        self.orientation = orientation

    @property
    def n_phases(self) -> int:
        return int(self.model.n_phases_)

    @property
    def n_dims(self) -> int:
        return int(self.model.n_dims_)

    @property
    def n_demos(self) -> int:
        return int(self.model.n_demos_)

    @property
    def has_orientation(self) -> bool:
        return self.orientation is not None

    def __repr__(self) -> str:
        return (f"Skill(primitive={self.primitive!r}, n_phases={self.n_phases}, n_dims={self.n_dims}, "
                f"n_demos={self.n_demos}, orientation={self.has_orientation}, "
                f"duration={self.phase_durations.sum():.3f}s)")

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
        goal_orientation: Any = None,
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
        goal_orientation : array_like (4,), optional
            Orientation at the end, a quaternion [x, y, z, w] (normalised here; q and −q are the same); needs a
            skill learned with orientations.

        Returns
        -------
        GeneratedTrajectory
            With ``orientations``, ``angular_velocity`` and ``orientation_covariance`` for a skill with
            orientation.
        """
        scale = float(duration_scale)
        if not (math.isfinite(scale) and scale > 0):
            raise ConfigurationError(f"duration_scale must be a positive number, got {duration_scale}")
        step = self.dt if dt is None else float(dt)
        if not (math.isfinite(step) and step > 0):
            raise ConfigurationError(f"dt must be a positive number of seconds, got {dt}")
        durations = self.phase_durations * scale
        cons = self._constraints(start, goal, via_points, durations)
        if goal_orientation is not None and self.orientation is None:
            raise ConfigurationError(
                "goal_orientation needs a skill learned from demonstrations with orientations; this one has none"
            )
        t, phase, s = time_grid(durations, step)
        try:
            roll: Rollout = self.model.generate(phase, s, durations, cons)
        except ConfigurationError as exc:
            raise InfeasibleRequestError(str(exc), [str(exc)]) from None
        orient: OrientationRollout | None = None
        if self.orientation is not None:
            goal_q = None if goal_orientation is None else np.asarray(goal_orientation, dtype=float)
            orient = self.orientation.generate(phase, s, durations, goal=goal_q)
        return GeneratedTrajectory(
            t=t, mean=roll.mean, velocity=roll.velocity, acceleration=roll.acceleration, covariance=roll.covariance,
            phase=phase, s=s,
            orientations=None if orient is None else orient.quaternions,
            angular_velocity=None if orient is None else orient.angular_velocity,
            orientation_covariance=None if orient is None else orient.covariance,
        )

    def region_calibration(self, kind: str = "position") -> RegionCalibration:
        """The small-sample calibration of the position (or ``"orientation"``) regions
        (:mod:`core.primitives.calibration`): the variance factor the covariance carries and the joint radius².

        A skill stored before calibrations existed carries the Student-t inflation c(M); its calibration is then
        the Student-t one (whose κ is that c(M)).
        """
        if kind not in ("position", "orientation"):
            raise ConfigurationError(f"kind must be 'position' or 'orientation', got {kind!r}")
        model: Any = self.model if kind == "position" else self.orientation
        if model is None:
            raise ConfigurationError("this skill was learned without orientations")
        cal = getattr(model, "calibration_", None)
        if cal is not None:
            return cal  # type: ignore[no-any-return]
        return student_t_calibration(self.n_demos, self.n_dims if kind == "position" else 3)

    def joint_radius(self, confidence: float = 0.95, kind: str = "position") -> float:
        """r of the joint region ``(x − μ)ᵀ Σ⁻¹ (x − μ) ≤ r²`` at ``confidence`` (exact at the calibrated one)."""
        return math.sqrt(self.region_calibration(kind).joint_r2_at(float(confidence)))

    def envelope(self, confidence: float = 0.95, dt: float | None = None) -> Envelope:
        """The unconstrained mean ± z·σ band on the mean durations, z = Φ⁻¹((1 + confidence) / 2), and the joint
        ellipsoid of the full covariance with the calibrated radius (:meth:`joint_radius`)."""
        if not 0.0 < float(confidence) < 1.0:
            raise ConfigurationError(f"confidence must be in (0, 1), got {confidence}")
        gen = self.generate(dt=dt)
        z = float(stats.norm.ppf(0.5 * (1.0 + float(confidence))))
        std = gen.std
        half = radius = None
        if gen.orientation_covariance is not None:
            r2 = self.region_calibration("orientation").joint_r2_at(float(confidence))
            half, radius = angular_envelope(gen.orientation_covariance, float(confidence), joint_r2=r2)
        return Envelope(t=gen.t, mean=gen.mean, std=std, lower=gen.mean - z * std, upper=gen.mean + z * std,
                        phase=gen.phase, confidence=float(confidence), orientations=gen.orientations,
                        angular_halfwidth_deg=half, angular_radius_deg=radius, covariance=gen.covariance,
                        joint_radius=self.joint_radius(float(confidence)))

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

    def predict_orientation(self, phase: np.ndarray, s: np.ndarray) -> OrientationRollout:
        """The unconstrained orientation at semantic coordinates (non-decreasing phase (n,), s (n,))."""
        if self.orientation is None:
            raise ConfigurationError("this skill was learned without orientations")
        return self.orientation.generate(np.asarray(phase), np.asarray(s, dtype=float), self.phase_durations)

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
        opts = {k: v for k, v in self.preprocess_options.items() if k in PREPROCESS_KEYS}
        return preprocess(demo, dt=self.dt, **opts)

    def align(self, demo: Demonstration | PreparedDemonstration | np.ndarray) -> np.ndarray:
        """Boundaries (N − 1,) of a new demonstration under the fixed HSMM (semi-Markov Viterbi), turned into the
        documented instants of :func:`core.boundaries.boundary_instants` like the training boundaries.

        The indices refer to the demonstration after pre-processing onto the skill's period (:meth:`prepare`).
        """
        from core.boundaries import boundary_instants

        prepared = self.prepare(demo)
        obs = self.observation.observe(prepared)
        path = self.hsmm.decode(obs)
        settled, _ = boundary_instants(prepared.positions, np.asarray(path.boundaries, dtype=np.int64))
        return settled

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
            "durations": [jsonable(vars(d)) for d in self.durations],
            "boundaries": [b.tolist() for b in self.boundaries],
            "model": jsonable(self.model.to_dict()),
            "hsmm": jsonable(hsmm_to_dict(self.hsmm)),
            "observation": self.observation.to_dict(),
            "preprocess_options": jsonable(self.preprocess_options),
            "calibration": jsonable(self.calibration),
            "training": jsonable(self.training),
            "orientation": None if self.orientation is None else jsonable(self.orientation.to_dict()),
        }

    def to_json(self, **json_options: Any) -> str:
        """Versioned JSON text (strict JSON: no NaN), see the module docstring."""
        return json.dumps(self.to_dict(), allow_nan=False, **json_options)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Skill:
        """Inverse of :meth:`to_dict`; reads every version in :data:`core.skill.serialise.READABLE_VERSIONS`."""
        data = upgrade(data)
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
                hsmm=hsmm_from_dict(data["hsmm"]),
                observation=ObservationModel.from_dict(data["observation"]),
                preprocess_options=dict(data.get("preprocess_options") or {}),
                calibration=data.get("calibration"),
                training=dict(data.get("training") or {}),
                orientation=None if data.get("orientation") is None
                else PhaseOrientationModel.from_dict(data["orientation"]),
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


