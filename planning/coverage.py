"""Leave-one-out coverage of a skill's 2σ regions, per axis and jointly, under three small-sample calibrations.

A learned band is only worth what it covers on a demonstration it has not seen.  Each demonstration is held
out in turn (one shared segmentation fixes the boundaries, as in :func:`core.skill.evaluation.leave_one_out`), a
stitched ProMP is fitted on the other ``n = M − 1``, and the held-out demonstration is read at its own semantic
coordinates against the predicted mean ``μ_t`` and covariance ``Σ_t``.  Two statements are counted:

- **per axis**: ``|x_{t,i} − μ_{t,i}| ≤ h_i`` — the share of (sample, axis) pairs inside the band;
- **joint**: ``(x_t − μ_t)ᵀ Σ_t⁻¹ (x_t − μ_t) ≤ r²`` — the share of samples whose *whole position* is inside
  the ellipsoid of the same nominal confidence ``q = P(|Z| ≤ 2) = 95.45 %``.

Three calibrations of ``h`` and ``r²``, from the skill's covariance ``Σ`` (which core inflates by the
per-coordinate Student-t factor ``c(n)``, :func:`core.primitives.predictive_inflation`) and from the plug-in
``Σ̂ = Σ / c(n)``:

- ``"skill"``: ``h = 2σ``, ``r² = χ²_d(q)`` with the skill's ``Σ`` (what :mod:`planning.risk` uses today);
- ``"plug-in"``: the same quantiles with ``Σ̂`` (no small-sample correction);
- ``"predictive"``: the exact Gaussian predictive of a new draw given ``n`` draws — per axis
  ``h = t_{n−1}((1+q)/2)·√(1 + 1/n)·σ̂``, jointly Hotelling's prediction ellipsoid
  ``r² = d(n−1)(n+1)/(n(n−d))·F_{d,n−d}(q)`` with ``Σ̂`` (needs ``n > d``);
- ``"cross-validated"``: the factors are learned from the training demonstrations alone — an inner
  leave-one-out over the ``n`` training demonstrations gives the normalised errors ``|e_i|/σ̂_i`` and
  ``eᵀΣ̂⁻¹e`` of models fitted on ``n − 1``; their ``q``-quantiles are the factors, carried from ``n − 1`` to
  ``n`` training demonstrations by the predictive variance ratio ``ρ = (a(n)/a(n−1))²`` of the per-axis
  Student-t factor above (``a·√ρ`` per axis, ``r²·ρ`` jointly: one variance factor for both regions — Hotelling's
  ``r²`` ratio, dominated by ``F_{d,n−d}`` with ``n − d ≤ 2`` degrees of freedom, shrank the ellipsoid to 70 %
  coverage on the hammer data).  The held-out demonstration is never used.

The ProMP's ``Σ̂`` is a regularised basis projection of the demonstrations' spread, not their sample covariance,
so none of the three is exact by construction: the report measures which one holds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import special, stats

from core.errors import ConfigurationError

__all__ = ["CALIBRATIONS", "CoverageReport", "region_quantiles", "loo_coverage"]

CALIBRATIONS = ("skill", "plug-in", "predictive", "cross-validated")
#: nominal confidence of the "2σ" region
Q2 = float(special.ndtr(2.0) - special.ndtr(-2.0))


def region_quantiles(calibration: str, n_train: int, d: int, confidence: float = Q2) -> tuple[float, float, bool]:
    """Per-axis half-width factor ``a`` (``h = a·σ``), joint radius² ``r²``, and whether ``Σ`` is the plug-in.

    Parameters
    ----------
    calibration : {"skill", "plug-in", "predictive"}
    n_train : int
        Demonstrations the model was fitted on.
    d : int
        Dimension.
    confidence : float

    Returns
    -------
    a, r2 : float
    plug_in : bool
        The factors apply to ``Σ̂ = Σ / c(n)`` rather than to the skill's ``Σ``.
    """
    if calibration not in CALIBRATIONS[:3]:
        raise ConfigurationError(f"calibration must be one of {CALIBRATIONS[:3]} here, got {calibration!r}")
    z = float(special.ndtri(0.5 + 0.5 * confidence))
    chi2 = float(stats.chi2.ppf(confidence, d))
    if calibration == "skill":
        return z, chi2, False
    if calibration == "plug-in":
        return z, chi2, True
    n = int(n_train)
    if n <= d:
        raise ConfigurationError(f"the predictive ellipsoid needs more training demonstrations than dimensions "
                                 f"(n = {n}, d = {d})")
    a = float(stats.t.ppf(0.5 + 0.5 * confidence, n - 1)) * np.sqrt(1.0 + 1.0 / n)
    r2 = d * (n - 1) * (n + 1) / (n * (n - d)) * float(stats.f.ppf(confidence, d, n - d))
    return a, float(r2), True


@dataclass(frozen=True)
class CoverageReport:
    """Leave-one-out coverage of the 2σ regions.

    Attributes
    ----------
    per_axis, joint : dict[str, float]
        Calibration → share of (sample, axis) pairs inside the band / of samples inside the ellipsoid.
    folds : list of dict
        Per held-out demonstration and calibration: ``per_axis``, ``joint``.
    n_demos, n_dims, n_phases : int
    confidence : float
    """

    per_axis: dict[str, float]
    joint: dict[str, float]
    folds: list[dict[str, Any]]
    n_demos: int
    n_dims: int
    n_phases: int
    confidence: float

    def table(self) -> str:
        lines = [f"{'calibration':12s} {'per axis':>9s} {'joint':>9s}"]
        for c in self.per_axis:
            lines.append(f"{c:12s} {100 * self.per_axis[c]:8.1f}% {100 * self.joint[c]:8.1f}%")
        return "\n".join(lines)


def loo_coverage(
    demos: Sequence[Any],
    *,
    n_phases: int | str = "auto",
    segmentation: Any = None,
    random_state: int = 0,
    confidence: float = Q2,
    calibrations: Sequence[str] = CALIBRATIONS,
) -> CoverageReport:
    """Leave-one-out coverage of the per-axis band and the joint ellipsoid (see the module docstring).

    Parameters
    ----------
    demos : sequence of core.demos.Demonstration (M ≥ 3)
    n_phases : int or "auto"
    segmentation : core.segmentation.Segmentation, optional
        Shared segmentation of all demonstrations (computed when None, seeded by ``random_state``).
    random_state : int
    confidence : float
        Nominal confidence of both regions (default: that of ±2σ, 95.45 %).
    calibrations : sequence of str

    Returns
    -------
    CoverageReport
    """
    from core.alignment import duration_statistics, semantic_time
    from core.primitives import predictive_inflation
    from core.segmentation import segment
    from core.skill.learn import fit_primitive

    seg = segmentation if segmentation is not None else segment(demos, n_phases, random_state=random_state)
    prepared = seg.inputs.demos
    m = len(prepared)
    if m < 3:
        raise ConfigurationError(f"leave-one-out needs at least 3 demonstrations, got {m}")
    positions = [np.asarray(p.positions, dtype=float) for p in prepared]
    bounds = [np.asarray(b, dtype=np.int64) for b in seg.boundaries]
    d = positions[0].shape[1]

    def predict(train: list[int], held: int) -> tuple[np.ndarray, np.ndarray]:
        """Error (T, d) of the held-out demonstration and the plug-in covariance Σ̂ (T, d, d) of the fit."""
        tr_pos, tr_bnd = [positions[j] for j in train], [bounds[j] for j in train]
        durations = duration_statistics([p.shape[0] for p in tr_pos], tr_bnd, seg.inputs.dt).mean
        model = fit_primitive("promp", tr_pos, tr_bnd, durations, random_state=random_state)
        phase, s = semantic_time(positions[held].shape[0], bounds[held])
        pred = model.generate(phase, s, durations)
        cov = np.asarray(pred.covariance, float)
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2)) + 1e-12 * np.eye(d)
        return positions[held] - np.asarray(pred.mean, float), cov / predictive_inflation(len(train))

    def normalised(err: np.ndarray, plug: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        std = np.sqrt(np.diagonal(plug, axis1=1, axis2=2))
        return np.abs(err) / std, np.einsum("ti,ti->t", err, np.linalg.solve(plug, err[..., None])[..., 0])

    def carried(n_from: int, n_to: int) -> tuple[float, float]:
        if n_from < 2:
            return 1.0, 1.0
        a0, _, _ = region_quantiles("predictive", n_from, d, confidence)
        a1, _, _ = region_quantiles("predictive", n_to, d, confidence)
        # one variance factor for both regions: the per-coordinate predictive variance ratio (a(n)/a(n−1))²
        return a1 / a0, (a1 / a0) ** 2
    inside_axis: dict[str, list[float]] = {c: [] for c in calibrations}
    inside_joint: dict[str, list[float]] = {c: [] for c in calibrations}
    folds = []
    for i in range(m):
        train = [j for j in range(m) if j != i]
        n = len(train)
        err, plug = predict(train, i)
        z_axis, m2 = normalised(err, plug)
        fold: dict[str, Any] = {"index": i, "name": prepared[i].name}
        for c in calibrations:
            if c == "cross-validated":
                if n < 3:
                    raise ConfigurationError("the cross-validated calibration needs at least 4 demonstrations")
                inner_axis, inner_joint = [], []
                for j in train:
                    e_j, p_j = predict([k for k in train if k != j], j)
                    za, mj = normalised(e_j, p_j)
                    inner_axis.append(za.ravel())
                    inner_joint.append(mj)
                ra, rr = carried(n - 1, n)
                a = ra * float(np.quantile(np.concatenate(inner_axis), confidence))
                r2 = rr * float(np.quantile(np.concatenate(inner_joint), confidence))
                fold[c + "_factors"] = {"a": a, "r2": r2}
                ax, jt = z_axis <= a, m2 <= r2
            else:
                a, r2, plug_in = region_quantiles(c, n, d, confidence)
                scale = 1.0 if plug_in else 1.0 / predictive_inflation(n)  # the skill's Σ = c(n)·Σ̂
                ax, jt = z_axis <= a / np.sqrt(scale), m2 <= r2 / scale
            inside_axis[c].extend(ax.ravel().tolist())
            inside_joint[c].extend(jt.tolist())
            fold[c] = {"per_axis": float(ax.mean()), "joint": float(jt.mean())}
        folds.append(fold)
    return CoverageReport(
        per_axis={c: float(np.mean(v)) for c, v in inside_axis.items()},
        joint={c: float(np.mean(v)) for c, v in inside_joint.items()},
        folds=folds,
        n_demos=m,
        n_dims=d,
        n_phases=int(seg.n_phases),
        confidence=float(confidence),
    )
