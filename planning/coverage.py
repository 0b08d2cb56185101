"""Leave-one-out coverage of a skill's regions — per axis and jointly, for positions and orientations.

A learned region is only worth what it covers on a demonstration it has not seen.  Each demonstration is held
out in turn (one shared segmentation fixes the boundaries, as in :func:`core.skill.evaluation.leave_one_out`),
the model — the stitched ProMP or GMR of the positions, or the tangent-space orientation model — is fitted on the
other ``n = M − 1`` and the held-out demonstration is read at its own semantic coordinates: the error ``e`` (the
position error, or the body-frame deviation ``δ = log(R̂ᵀ R)`` of the orientation) against the model's plug-in
covariance ``Σ̂``.  Two statements at one nominal confidence ``q`` (by default that of ±2σ, 95.45 %):

- **per axis**: ``|e_i| ≤ z_q·√κ·σ̂_i`` — the share of (sample, axis) pairs inside the band;
- **joint**: ``eᵀ (κΣ̂)⁻¹ e ≤ r²`` — the share of samples whose whole vector is inside the ellipsoid of the full
  covariance.

``κ`` and ``r²`` are the :class:`~core.primitives.calibration.RegionCalibration` of the fold's model, computed as
:func:`core.skill.learn.learn_skill` computes it for a skill, from the fold's ``n`` training demonstrations only
(:func:`core.skill.envelopes.calibrate_target`; the held-out demonstration is never used):

- ``"cross-validated"`` (the skill's default) — inner leave-one-out over the n training demonstrations;
- ``"student-t"`` — the exact Gaussian predictive (Student-t band, Hotelling ellipsoid);
- ``"previous"`` — what skills stated before the calibrations: the Student-t κ = c(n) with the Gaussian
  ``r² = χ²_d(q)`` (the joint statement uncorrected);
- ``"plug-in"`` — ``κ = 1``, ``r² = χ²_d(q)``: no small-sample correction at all.

:func:`region_quantiles` gives the Student-t factors on the plug-in scale (a per-axis half-width ``a`` and the
joint ``r²`` in ``Σ̂``), the closed forms the tests check against Monte Carlo.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from core.errors import ConfigurationError
from core.primitives.calibration import Q2, RegionCalibration, hotelling_r2, normalised_errors, student_t_band

__all__ = ["CALIBRATIONS", "Q2", "CoverageReport", "region_quantiles", "loo_coverage"]

CALIBRATIONS = ("cross-validated", "student-t", "previous", "plug-in")


def region_quantiles(calibration: str, n_train: int, d: int, confidence: float = Q2) -> tuple[float, float]:
    """Per-axis half-width ``a`` (``|e_i| ≤ a·σ̂_i``) and joint ``r²`` (``eᵀ Σ̂⁻¹ e ≤ r²``) on the plug-in scale.

    Parameters
    ----------
    calibration : {"student-t", "previous", "plug-in"}
        (``"cross-validated"`` needs the demonstrations: :func:`loo_coverage`.)
    n_train : int
        Demonstrations the model was fitted on.
    d : int
        Dimension.
    confidence : float
    """
    z = float(stats.norm.ppf(0.5 + 0.5 * confidence))
    chi2 = float(stats.chi2.ppf(confidence, d))
    if calibration == "plug-in":
        return z, chi2
    if calibration == "student-t":
        return student_t_band(n_train, confidence), hotelling_r2(n_train, d, confidence)
    if calibration == "previous":
        a = student_t_band(n_train, confidence)
        return a, chi2 * (a / z) ** 2
    raise ConfigurationError(f"calibration must be 'student-t', 'previous' or 'plug-in' here, got {calibration!r}")


@dataclass(frozen=True)
class CoverageReport:
    """Leave-one-out coverage of the regions of one model on one data set.

    Attributes
    ----------
    target : str                 "position" or "orientation".
    primitive : str
    per_axis, joint : dict[str, float]
        Calibration → share of (sample, axis) pairs inside the band / of samples inside the ellipsoid.
    folds : list of dict
        Per held-out demonstration: index, name, samples, and per calibration ``per_axis``, ``joint`` and the
        factors ``variance_factor`` (κ) and ``joint_r2`` (r² in the calibrated covariance).
    n_demos, n_dims, n_phases : int
    confidence : float
    """

    target: str
    primitive: str
    per_axis: dict[str, float]
    joint: dict[str, float]
    folds: list[dict[str, Any]]
    n_demos: int
    n_dims: int
    n_phases: int
    confidence: float

    def to_dict(self) -> dict[str, Any]:
        return {"target": self.target, "primitive": self.primitive, "per_axis": dict(self.per_axis),
                "joint": dict(self.joint), "n_demos": self.n_demos, "n_dims": self.n_dims,
                "n_phases": self.n_phases, "confidence": self.confidence, "folds": self.folds}

    def table(self) -> str:
        lines = [f"{'calibration':16s} {'per axis':>9s} {'joint':>9s}"]
        for c in self.per_axis:
            lines.append(f"{c:16s} {100 * self.per_axis[c]:8.1f}% {100 * self.joint[c]:8.1f}%")
        return "\n".join(lines)


def _fold_calibration(target: Any, train: list[int], name: str, d: int, confidence: float) -> RegionCalibration:
    from core.skill.envelopes import calibrate_target

    n = len(train)
    if name in ("cross-validated", "student-t"):
        return calibrate_target(target, train, name, confidence)
    a, r2 = region_quantiles(name, n, d, confidence)
    kappa = (a / float(stats.norm.ppf(0.5 + 0.5 * confidence))) ** 2
    return RegionCalibration(name, n, d, confidence, kappa, r2 / kappa)


def loo_coverage(
    demos: Sequence[Any],
    *,
    primitive: str = "promp",
    target: str = "position",
    n_phases: int | str = "auto",
    segmentation: Any = None,
    random_state: int = 0,
    confidence: float = Q2,
    calibrations: Sequence[str] = CALIBRATIONS,
    options: dict[str, Any] | None = None,
) -> CoverageReport:
    """Leave-one-out coverage of the per-axis band and the joint ellipsoid (see the module docstring).

    Parameters
    ----------
    demos : sequence of core.demos.Demonstration (M ≥ 3; with orientations for ``target="orientation"``)
    primitive : {"promp", "gmr"}
        The position primitive, or the orientation model's kind.
    target : {"position", "orientation"}
    n_phases : int or "auto"
    segmentation : core.segmentation.Segmentation, optional
        Shared segmentation of all demonstrations (computed when None, seeded by ``random_state``).
    random_state : int
    confidence : float
        Nominal confidence of both regions (default: that of ±2σ, 95.45 %).
    calibrations : sequence of str
        Any of :data:`CALIBRATIONS`.
    options : dict, optional
        Constructor options of the model.

    Returns
    -------
    CoverageReport
    """
    from core.segmentation import segment
    from core.skill.envelopes import Target

    unknown = [c for c in calibrations if c not in CALIBRATIONS]
    if unknown:
        raise ConfigurationError(f"unknown calibrations {unknown}; use {CALIBRATIONS}")
    seg = segmentation if segmentation is not None else segment(demos, n_phases, random_state=random_state)
    prepared = seg.inputs.demos
    m = len(prepared)
    if m < 3:
        raise ConfigurationError(f"leave-one-out needs at least 3 demonstrations, got {m}")
    if target == "orientation":
        if any(p.orientations is None for p in prepared):
            raise ConfigurationError("orientation coverage needs demonstrations with orientations")
        values = [np.asarray(p.orientations, dtype=float) for p in prepared]
    else:
        values = [np.asarray(p.positions, dtype=float) for p in prepared]
    bounds = [np.asarray(b, dtype=np.int64) for b in seg.boundaries]
    tgt = Target(target, primitive, values, bounds, float(seg.inputs.dt), int(random_state), dict(options or {}))
    d = tgt.n_dims
    z = float(stats.norm.ppf(0.5 + 0.5 * confidence))
    inside_axis: dict[str, list[np.ndarray]] = {c: [] for c in calibrations}
    inside_joint: dict[str, list[np.ndarray]] = {c: [] for c in calibrations}
    folds = []
    for i in range(m):
        train = [j for j in range(m) if j != i]
        za, m2 = normalised_errors(*tgt.held_out(list(range(m)), i))
        fold: dict[str, Any] = {"index": i, "name": prepared[i].name, "samples": int(m2.size)}
        for c in calibrations:
            cal = _fold_calibration(tgt, train, c, d, confidence)
            ax = za <= z * np.sqrt(cal.variance_factor)
            jt = m2 <= cal.variance_factor * cal.joint_r2
            inside_axis[c].append(ax.ravel())
            inside_joint[c].append(jt)
            fold[c] = {"per_axis": float(ax.mean()), "joint": float(jt.mean()),
                       "variance_factor": float(cal.variance_factor), "joint_r2": float(cal.joint_r2)}
        folds.append(fold)
    return CoverageReport(
        target=target,
        primitive=primitive,
        per_axis={c: float(np.mean(np.concatenate(v))) for c, v in inside_axis.items()},
        joint={c: float(np.mean(np.concatenate(v))) for c, v in inside_joint.items()},
        folds=folds,
        n_demos=m,
        n_dims=d,
        n_phases=int(seg.n_phases),
        confidence=float(confidence),
    )
