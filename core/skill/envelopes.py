"""Calibrating a skill's envelopes on its own training demonstrations (:mod:`core.primitives.calibration`).

A :class:`Target` is what a region is about — the positions (per axis and the full d-dimensional covariance) or
the orientation (the body-frame deviation ``δ = log(R̂ᵀ R)`` against the angular covariance) — together with the
aligned training data: each demonstration's values and boundaries.  :meth:`Target.fit` fits the skill's model on a
subset of the demonstrations with the plug-in covariance (no inflation) and :meth:`Target.read` reads another
demonstration, at its own semantic coordinates, against it: error and plug-in covariance per sample.

:func:`calibrate_target` turns that into the :class:`~core.primitives.calibration.RegionCalibration` of a model
fitted on a set of demonstrations — the cross-validated one is the inner leave-one-out over exactly that set, so
a leave-one-out *evaluation* (:func:`planning.coverage.loo_coverage`) calls it with each fold's training
demonstrations and the held-out one is never seen.  Fits are memoised per subset (``cache``): the fit without
{i, j} serves both fold i's inner fold j and fold j's inner fold i.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.alignment import duration_statistics, semantic_time
from core.errors import ConfigurationError
from core.primitives.calibration import MAX_FOLDS, METHODS, Q2, RegionCalibration, calibrate
from core.rotations import relative_rotvec

__all__ = ["Target", "calibrate_target", "DEFAULT_CALIBRATION"]

#: the skill's envelope calibration unless told otherwise (chosen on the simulator dev seeds, see
#: ``benchmarks/coverage_report.py``)
DEFAULT_CALIBRATION = "cross-validated"


@dataclass
class Target:
    """Aligned training data of one region's quantity and how to fit the skill's model on a subset of it.

    Attributes
    ----------
    kind : {"position", "orientation"}
    primitive : str          the model: "promp", "gmr" or "dmp" for positions, "promp" or "gmr" for orientations.
    values : list of ndarray (T_m, d) positions or (T_m, 4) unit quaternions
    boundaries : list of ndarray (N − 1,)
    dt : float
    random_state : int
    options : mapping        constructor options of the model.
    """

    kind: str
    primitive: str
    values: list[np.ndarray]
    boundaries: list[np.ndarray]
    dt: float
    random_state: int = 0
    options: Mapping[str, Any] = field(default_factory=dict)
    cache: dict[tuple[int, ...], tuple[Any, np.ndarray]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.kind not in ("position", "orientation"):
            raise ConfigurationError(f"target kind must be 'position' or 'orientation', got {self.kind!r}")
        if len(self.values) != len(self.boundaries):
            raise ConfigurationError(f"{len(self.values)} demonstrations for {len(self.boundaries)} boundary sets")

    @property
    def n_dims(self) -> int:
        return 3 if self.kind == "orientation" else int(np.asarray(self.values[0]).shape[1])

    def durations(self, subset: Sequence[int]) -> np.ndarray:
        """Mean phase durations (s) of ``subset``: the generation timeline of a model fitted on it."""
        return duration_statistics([self.values[j].shape[0] for j in subset], [self.boundaries[j] for j in subset],
                                   self.dt).mean

    def fit(self, subset: Sequence[int], *, predictive: bool = False) -> tuple[Any, np.ndarray]:
        """The model fitted on ``subset`` (plug-in covariance unless ``predictive``) and its mean durations."""
        from core.skill.learn import fit_orientation, fit_primitive

        key = tuple(sorted(int(j) for j in subset))
        if not predictive and key in self.cache:
            return self.cache[key]
        durations = self.durations(key)
        opts = dict(self.options)
        opts["predictive"] = predictive
        vals, bnd = [self.values[j] for j in key], [self.boundaries[j] for j in key]
        model: Any
        if self.kind == "position":
            model = fit_primitive(self.primitive, vals, bnd, durations, random_state=self.random_state, **opts)
        else:
            model = fit_orientation(self.primitive, vals, bnd, durations, random_state=self.random_state, **opts)
        if not predictive:
            self.cache[key] = (model, durations)
        return model, durations

    def read(self, model: Any, durations: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Error (T_j, d) of demonstration j against ``model`` at its own semantic coordinates, and the model's
        covariance there (T_j, d, d) — the plug-in one for a model fitted with ``predictive=False``."""
        values = self.values[j]
        phase, s = semantic_time(values.shape[0], self.boundaries[j])
        pred = model.generate(phase, s, durations)
        if self.kind == "position":
            err = values - np.asarray(pred.mean, dtype=float)
        else:
            err = relative_rotvec(pred.quaternions, values)  # body-frame deviation of demonstration j
        cov = np.asarray(pred.covariance, dtype=float)
        return err, 0.5 * (cov + np.swapaxes(cov, 1, 2))

    def held_out(self, subset: Sequence[int], j: int) -> tuple[np.ndarray, np.ndarray]:
        """Demonstration j read against the plug-in model fitted on ``subset`` without j."""
        model, durations = self.fit([k for k in subset if k != j])
        return self.read(model, durations, j)


def calibrate_target(
    target: Target, subset: Sequence[int] | None = None, method: str = DEFAULT_CALIBRATION,
    confidence: float = Q2, max_folds: int = MAX_FOLDS,
) -> RegionCalibration:
    """The calibration of ``target``'s model fitted on ``subset`` (all demonstrations by default).

    ``"cross-validated"`` reads each demonstration of ``subset`` against a model fitted on other demonstrations
    of ``subset`` (:func:`core.primitives.calibration.calibrate`'s folds; nothing outside ``subset`` is used);
    ``"student-t"`` needs only the counts.
    """
    if method not in METHODS:
        raise ConfigurationError(f"calibration must be one of {METHODS}, got {method!r}")
    idx = list(range(len(target.values))) if subset is None else [int(j) for j in subset]

    def fit_and_read(train: list[int], held: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
        model, durations = target.fit([idx[k] for k in train])
        return [target.read(model, durations, idx[k]) for k in held]

    return calibrate(method, len(idx), target.n_dims, fit_and_read, confidence, max_folds)
