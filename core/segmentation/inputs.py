"""Segmentation inputs: prepared demonstrations, kinematic features and the standardised observation columns o_t.

Everything here is computed once per set of demonstrations and does not depend on the saliency weights w
(except the ``"saliency"`` column, rebuilt per w by :meth:`SegmentationInputs.observations`).  The observation parts
and the default are described in :mod:`core.segmentation`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import uniform_filter1d

from core.demos import Demonstration, PreparedDemonstration, prepare
from core.errors import ConfigurationError, DemonstrationError
from core.features import FeatureStreams, angular_velocity, fuse, kinematic_features, validate_weights
from core.rotations import karcher_mean, relative_rotvec

__all__ = [
    "OBSERVATION_PARTS",
    "DEFAULT_OBSERVATION",
    "EQUAL_WEIGHTS",
    "MOTION_WINDOW_S",
    "SegmentationInputs",
    "motion_columns",
    "observation_columns",
    "build_inputs",
]

OBSERVATION_PARTS = (
    "positions", "motion", "velocity", "angular", "orientation", "features", "speed", "saliency", "channels"
)
DEFAULT_OBSERVATION: tuple[str, ...] = ("motion", "velocity", "angular", "orientation", "channels")
EQUAL_WEIGHTS = np.full(4, 0.25)
#: half-width of the motion columns' window (s): chosen on the dev seeds 0–13 of ``benchmarks.domains.phased``
#: among 0.1, 0.15, 0.25 and 0.4 s (:func:`motion_columns`; the figures are in issue 12's notes)
MOTION_WINDOW_S = 0.15

logger = logging.getLogger(__name__)


def _warn_constant_channels(prepared: Sequence[PreparedDemonstration], channels: Sequence[str]) -> None:
    """Log a warning for a channel that is constant in some demonstrations but varies in others (a sensor that did
    not record, or a stream filled with one value): pooled over the demonstrations, such a channel tells the
    recordings apart rather than their phases."""
    for name in channels:
        flat = []
        for p in prepared:
            x = np.asarray(p.channels[name], dtype=float).reshape(p.n_samples, -1)
            flat.append(bool(np.all(np.ptp(x, axis=0) <= 1e-9 * np.maximum(1.0, np.abs(x).max(axis=0)))))
        if any(flat) and not all(flat):
            which = [p.name or str(m) for m, (p, f) in enumerate(zip(prepared, flat)) if f]
            logger.warning(
                "channel %r is constant in %d of %d demonstrations (%s) but varies in the others: a sensor that did "
                "not record? The segmentation may then tell those recordings apart instead of their phases; leave "
                "the channel out (observation without \"channels\") or fix the recording",
                name, len(which), len(flat), ", ".join(which),
            )


def motion_columns(
    positions: np.ndarray, velocity: np.ndarray, dt: float, window_s: float = MOTION_WINDOW_S
) -> np.ndarray:
    """The ``"motion"`` observation part, (T, 3): log speed, path rate and net rate over a ±``window_s`` window.

    log(‖v‖ + 1 mm/s) separates holding from moving on a scale where slow and fast moves look alike; the mean
    speed over the window (path rate) is high for transport *and* in-place work; the net displacement over the
    window divided by its duration (net rate) is high only for transport — the pair tells work from transport
    whatever the motion's shape.  All three are translation- and rotation-invariant.

    The window trades noise for blur: every move's rates are smeared over ±``window_s`` into the phases beside it,
    and the joint HSMM can spend a state on such a smear (the tail of a move's arrival, the start of the work
    after it) instead of on a real phase — a turn in place, or a short move merged with the rest after it.  At
    ±0.25 s (the former default) that happened on several dev suites; at ±0.1 s the rates' noise split others.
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
    if part == "angular":  # world-frame angular velocity of the orientations, independent of quaternion signs
        quats = demo.orientations
        return None if quats is None else angular_velocity(quats, demo.dt)
    if part == "orientation":  # rotation vectors about the demonstration's mean orientation (sign-independent)
        quats = demo.orientations
        return None if quats is None else relative_rotvec(karcher_mean(quats), quats)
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
    if "channels" in parts:
        _warn_constant_channels(prepared, channels)
    blocks: list[list[np.ndarray]] = [[] for _ in prepared]
    used: list[str] = []
    for part in [p for p in OBSERVATION_PARTS if p in parts and p != "saliency"]:
        cols = [observation_columns(part, p, f, channels=channels) for p, f in zip(prepared, features)]
        if cols[0] is None:
            continue  # no extra channels / orientations in these demonstrations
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
