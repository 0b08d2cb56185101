"""Kinematic feature streams and the fused saliency of Sec 2.2.2 (Eqs 2–6).

On a (smoothed) trajectory P ∈ R^{T×d} sampled every Δt seconds we compute four per-sample features

- speed v(t) = ‖v(t)‖ (Eq 2) and acceleration magnitude a(t) = ‖a(t)‖ (Eq 3), where the velocity and acceleration
  vectors are central differences (``numpy.gradient``, one-sided at the two ends) as the implementation note of
  Sec 2.2.1 prescribes — the same derivatives :func:`core.demos.preprocess` stores;
- curvature κ(t) (Eq 4), the three-point (Menger) curvature of P(t−1), P(t), P(t+1);
- direction-change rate DCR(t) (Eq 5), the jump of the unit direction v̂ between consecutive samples, gated by a
  minimum speed v_min;

then min–max normalise each stream to [0, 1] per trajectory and fuse them with simplex weights w (Eq 6):
Score(t; w) = w_v ṽ(t) + w_a ã(t) + w_κ κ̃(t) + w_d DCR̃(t).

Notes on Eq 4 and Eq 5 (decisions, not in the paper):

- Eq 4 as printed divides by ‖ΔP(t) − ΔP(t−1)‖ (the second difference).  On a circle of radius r sampled with angle
  step θ that gives cot(θ/2)/r, which grows without bound as the sampling gets finer; the three-point curvature the
  formula is meant to be (4·area / product of the three sides) divides by the third side of the triangle, the chord
  ‖P(t+1) − P(t−1)‖ = ‖ΔP(t) + ΔP(t−1)‖, and gives exactly 1/r on a circle.  We implement the latter.  The cross
  product norm is computed in any dimension from Lagrange's identity ‖a×b‖² = ‖a‖²‖b‖² − (a·b)², evaluated as the sum
  of squared 2×2 minors Σ_{i<j}(a_i b_j − a_j b_i)² (the same number without the cancellation of the difference form);
  d = 1 gives 0.
- The speed gate of Eq 5 is applied to the curvature too: where ‖v(t)‖ < v_min the three points are closer together
  than the residual jitter of the smoother and their triangle says nothing about the path, yet a single such sample
  would dominate the min–max normalisation.  Both features are 0 there; zero-length steps give 0, never NaN or inf.
- DCR(t) needs v̂(t) and v̂(t−1), so it is 0 unless both ‖v(t)‖ and ‖v(t−1)‖ reach v_min (and are non-zero);
  DCR(0) = 0.  The default v_min is ``V_MIN_FRACTION`` (5 %) of the trajectory's peak speed, so the features do not
  depend on the units of P or on Δt.
- Min–max normalisation maps a constant stream (range ≤ 1e-9 of its magnitude, i.e. round-off) to 0, never NaN.
  A static trajectory (position extent ≤ 1e-12 of the coordinates' magnitude, e.g. a constant demonstration after
  smoothing round-off) has all four features 0 rather than normalised round-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from core.demos import Demonstration, PreparedDemonstration, preprocess
from core.errors import ConfigurationError, DemonstrationError

__all__ = [
    "FEATURE_NAMES",
    "V_MIN_FRACTION",
    "FeatureStreams",
    "curvature",
    "direction_change_rate",
    "kinematic_features",
    "normalise_minmax",
    "validate_weights",
    "fuse",
    "saliency",
    "angular_velocity",
    "angular_change",
]

FEATURE_NAMES: tuple[str, str, str, str] = ("velocity", "acceleration", "curvature", "dcr")

V_MIN_FRACTION = 0.05
"""Default speed gate of Eq 5 as a fraction of the trajectory's peak speed."""

_CONSTANT_RTOL = 1e-9
_STATIC_RTOL = 1e-12
_WEIGHT_ATOL = 1e-6


@dataclass(frozen=True, eq=False)
class FeatureStreams:
    """The four kinematic feature streams of one trajectory.

    Attributes
    ----------
    raw : ndarray, shape (T, 4)
        Speed, acceleration magnitude, curvature and DCR in their own units (columns in ``names`` order).
    normalised : ndarray, shape (T, 4)
        Each column min–max normalised to [0, 1] (a constant column is all 0).
    names : tuple of str
        Column names, ``FEATURE_NAMES``.
    v_min : float
        The speed gate used for curvature and DCR (Eq 5).

    Both arrays are read-only, so cached streams cannot be altered by accident.
    """

    raw: np.ndarray
    normalised: np.ndarray
    names: tuple[str, ...] = FEATURE_NAMES
    v_min: float = 0.0

    @property
    def n_samples(self) -> int:
        return int(self.raw.shape[0])


def _quaternions_2d(quaternions: object) -> np.ndarray:
    q = np.asarray(quaternions, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] < 2:
        raise DemonstrationError(f"quaternions must have shape (T, 4) (x, y, z, w) with T ≥ 2, got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise DemonstrationError("quaternions must be finite (fill gaps first: core.demos.preprocess)")
    return q


def angular_velocity(quaternions: object, dt: float) -> np.ndarray:
    """World-frame angular velocity ω(t) (T, 3) in rad/s of unit quaternions (x, y, z, w) sampled every Δt.

    The rotational counterpart of the central-difference velocity: ω(t) = log(R(t+1) R(t−1)ᵀ) / (2Δt), one-sided
    (log(R(t+1) R(t)ᵀ) / Δt) at the two ends.  Independent of the quaternions' signs (q and −q are one rotation).
    """
    from scipy.spatial.transform import Rotation

    q = _quaternions_2d(quaternions)
    step = _check_dt(dt)
    rot = Rotation.from_quat(q)
    out = np.empty((q.shape[0], 3))
    if q.shape[0] > 2:
        out[1:-1] = (rot[2:] * rot[:-2].inv()).as_rotvec() / (2.0 * step)
    out[0] = (rot[1] * rot[0].inv()).as_rotvec() / step
    out[-1] = (rot[-1] * rot[-2].inv()).as_rotvec() / step
    return out


def angular_change(quaternions: object) -> np.ndarray:
    """Rotation angle (T,) in radians between consecutive orientations, angle(R(t−1)ᵀ R(t)); 0 at t = 0.

    The rotational analogue of DCR (Eq 5): how far the attitude turned in one step, in [0, π].
    """
    from scipy.spatial.transform import Rotation

    q = _quaternions_2d(quaternions)
    rot = Rotation.from_quat(q)
    out = np.zeros(q.shape[0])
    out[1:] = (rot[:-1].inv() * rot[1:]).magnitude()
    return out


def _positions_2d(positions: object) -> np.ndarray:
    try:
        pos = np.array(positions, dtype=float)  # copy: never alias the caller's array
    except (TypeError, ValueError) as exc:
        raise DemonstrationError(f"positions must be a numeric array of shape (T, d): {exc}") from None
    if pos.ndim == 1:
        pos = pos[:, None]
    if pos.ndim != 2 or pos.shape[1] < 1:
        raise DemonstrationError(f"positions must have shape (T, d); got shape {pos.shape}")
    if pos.shape[0] < 3:
        raise DemonstrationError(
            f"kinematic features need at least 3 samples (curvature uses three points), got {pos.shape[0]}"
        )
    if not np.all(np.isfinite(pos)):
        t = int(np.argwhere(~np.isfinite(pos))[0, 0])
        raise DemonstrationError(
            f"positions contain a non-finite value at sample {t}; fill gaps first (core.demos.preprocess does)"
        )
    return pos


def _check_dt(dt: object) -> float:
    try:
        value = float(dt)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigurationError(f"dt must be a positive number of seconds, got {dt!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ConfigurationError(f"dt must be a positive, finite number of seconds, got {dt}")
    return value


def _sq_norm(x: np.ndarray) -> np.ndarray:
    """Squared Euclidean norm of each column of a feature-major array, (d, n) → (n,)."""
    out: np.ndarray = np.einsum("ij,ij->j", x, x)
    return out


def _cross_sq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """‖a × b‖² column-wise for vectors of any dimension, (d, n) → (n,), by Lagrange's identity.

    ‖a × b‖² = ‖a‖²‖b‖² − (a·b)² is evaluated as the sum of squared 2×2 minors Σ_{i<j}(a_i b_j − a_j b_i)², which
    is the same number without the cancellation of the difference form.
    """
    d = a.shape[0]
    sq = np.zeros(a.shape[1])
    for i in range(d - 1):
        for j in range(i + 1, d):
            minor = a[i] * b[j] - a[j] * b[i]
            sq += minor * minor
    return sq


def _curvature_rows(p: np.ndarray, speed: np.ndarray | None, v_min: float) -> np.ndarray:
    """Eq 4 on feature-major positions (d, T) → (T,)."""
    n = p.shape[1]
    step = np.diff(p, axis=1)  # ΔP(t) = P(t+1) − P(t), (d, T-1)
    a, b = step[:, :-1], step[:, 1:]  # ΔP(t−1), ΔP(t) for t = 1..T−2
    step_sq = _sq_norm(step)
    la2, lb2 = step_sq[:-1], step_sq[1:]
    lc2 = _sq_norm(a + b)  # ‖P(t+1) − P(t−1)‖², the chord
    floor = (1e-12 * float(np.sqrt(step_sq.max(initial=0.0)))) ** 2
    ok = (la2 > floor) & (lb2 > floor) & (lc2 > floor)
    ratio = np.zeros(n - 2)
    np.divide(_cross_sq(a, b), la2 * lb2 * lc2, out=ratio, where=ok)
    kappa = np.empty(n)
    kappa[1:-1] = 2.0 * np.sqrt(ratio)  # Eq (4): 2‖ΔP(t−1) × ΔP(t)‖ / (‖ΔP(t−1)‖ ‖ΔP(t)‖ ‖P(t+1) − P(t−1)‖)
    kappa[0] = kappa[1]
    kappa[-1] = kappa[-2]
    if speed is not None:
        kappa[speed < v_min] = 0.0
    return kappa


def _dcr_rows(vel: np.ndarray, speed: np.ndarray, v_min: float) -> np.ndarray:
    """Eq 5 on feature-major velocities (d, T) → (T,)."""
    moving = (speed >= v_min) & (speed > 0)
    inv = np.zeros(speed.shape[0])
    np.divide(1.0, speed, out=inv, where=moving)
    unit = vel * inv  # v̂(t) = v(t)/‖v(t)‖ (0 where not moving)
    jump = unit[:, 1:] - unit[:, :-1]
    dcr = np.zeros(speed.shape[0])
    dcr[1:] = np.sqrt(_sq_norm(jump)) * (moving[1:] & moving[:-1])  # Eq (5)
    return dcr


def _normalise_rows(x: np.ndarray) -> np.ndarray:
    """Min–max normalisation of each row of a feature-major array (k, T)."""
    lo = x.min(axis=1)
    hi = x.max(axis=1)
    rng = hi - lo
    constant = rng <= _CONSTANT_RTOL * np.maximum(np.abs(lo), np.abs(hi))
    scale = np.zeros_like(rng)
    np.divide(1.0, rng, out=scale, where=~constant)
    out = (x - lo[:, None]) * scale[:, None]
    return np.minimum(out, 1.0, out=out)


def curvature(positions: np.ndarray, speed: np.ndarray | None = None, v_min: float = 0.0) -> np.ndarray:
    """Three-point curvature, Eq 4 (Menger form; see the module notes).

    Parameters
    ----------
    positions : ndarray, shape (T, d)
        Finite positions, T ≥ 3.
    speed : ndarray, shape (T,), optional
        Speed ‖v(t)‖; samples with ``speed < v_min`` get curvature 0.  Without it no gate is applied.
    v_min : float
        Speed gate (same units as ``speed``).

    Returns
    -------
    ndarray, shape (T,)
        κ(t) in 1/length units, ≥ 0 and finite; the two end samples copy their neighbour.
    """
    p = _positions_2d(positions)
    sp = None if speed is None else np.asarray(speed, dtype=float).reshape(-1)
    if sp is not None and sp.shape[0] != p.shape[0]:
        raise ConfigurationError(f"speed has {sp.shape[0]} samples but positions have {p.shape[0]}")
    return _curvature_rows(np.ascontiguousarray(p.T), sp, float(v_min))


def direction_change_rate(velocity: np.ndarray, v_min: float) -> np.ndarray:
    """Direction-change rate, Eq 5.

    Parameters
    ----------
    velocity : ndarray, shape (T, d)
        Velocity vectors.
    v_min : float
        Speed gate: DCR(t) = ‖v̂(t) − v̂(t−1)‖ only when both ‖v(t)‖ and ‖v(t−1)‖ are ≥ v_min and non-zero.

    Returns
    -------
    ndarray, shape (T,)
        DCR in [0, 2]; DCR(0) = 0.
    """
    vel = np.asarray(velocity, dtype=float)
    if vel.ndim == 1:
        vel = vel[:, None]
    rows = np.ascontiguousarray(vel.T)
    return _dcr_rows(rows, np.sqrt(_sq_norm(rows)), float(v_min))


def normalise_minmax(x: object) -> np.ndarray:
    """Min–max normalisation to [0, 1] along the time axis (Sec 2.2.2, item 5).

    Parameters
    ----------
    x : array_like, shape (T,) or (T, k)
        Finite feature stream(s); each column is normalised separately.

    Returns
    -------
    ndarray, same shape as ``x``
        (x − min) / (max − min), at most 1; a column whose range is 0 (or below 1e-9 of its magnitude, i.e.
        round-off) becomes all 0.
    """
    arr = np.asarray(x, dtype=float)
    if arr.ndim not in (1, 2) or arr.shape[0] == 0:
        raise ConfigurationError(f"normalise_minmax expects a non-empty array of shape (T,) or (T, k), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigurationError("normalise_minmax got non-finite values; remove NaN/inf from the feature first")
    if arr.ndim == 1:
        return _normalise_rows(arr[None, :])[0]
    return np.ascontiguousarray(_normalise_rows(np.ascontiguousarray(arr.T)).T)


def kinematic_features(positions: object, dt: float, *, v_min: float | None = None) -> FeatureStreams:
    """The four feature streams of Eqs 2–5 and their min–max normalisation.

    Parameters
    ----------
    positions : array_like, shape (T, d) or (T,)
        Smoothed positions P̃ (T ≥ 3, finite).  Not modified.
    dt : float
        Sample period Δt in seconds.
    v_min : float, optional
        Speed gate of Eq 5 in position units per second; default ``V_MIN_FRACTION`` × the peak speed.

    Returns
    -------
    FeatureStreams
        ``raw`` and ``normalised`` of shape (T, 4), columns ``FEATURE_NAMES``.

    Raises
    ------
    DemonstrationError
        Fewer than 3 samples or non-finite positions.
    ConfigurationError
        A non-positive ``dt`` or a negative / non-finite ``v_min``.
    """
    rows = np.ascontiguousarray(_positions_2d(positions).T)  # feature-major (d, T): fast reductions
    period = _check_dt(dt)
    if v_min is not None:
        try:
            gate_value = float(v_min)
        except (TypeError, ValueError):
            raise ConfigurationError(f"v_min must be a non-negative speed, got {v_min!r}") from None
        if not math.isfinite(gate_value) or gate_value < 0:
            raise ConfigurationError(f"v_min must be a non-negative, finite speed (position units/s), got {v_min}")
    extent = float((rows.max(axis=1) - rows.min(axis=1)).max())
    if extent <= _STATIC_RTOL * float(np.abs(rows).max()):
        # A static trajectory: its "motion" is smoother round-off; every feature is 0 (not amplified noise).
        zeros = np.zeros((rows.shape[1], 4))
        zeros.flags.writeable = False
        gate = 0.0 if v_min is None else gate_value
        return FeatureStreams(raw=zeros, normalised=zeros, names=FEATURE_NAMES, v_min=gate)
    vel = np.gradient(rows, period, axis=1)  # central differences of Eq (2)
    acc = np.gradient(vel, period, axis=1)  # central differences of Eq (3)
    raw = np.empty((4, rows.shape[1]))
    raw[0] = np.sqrt(_sq_norm(vel))  # v(t), Eq (2)
    raw[1] = np.sqrt(_sq_norm(acc))  # a(t), Eq (3)
    gate = V_MIN_FRACTION * float(raw[0].max()) if v_min is None else gate_value
    raw[2] = _curvature_rows(rows, raw[0], gate)  # κ(t), Eq (4)
    raw[3] = _dcr_rows(vel, raw[0], gate)  # DCR(t), Eq (5)
    norm = _normalise_rows(raw)
    raw_t, norm_t = raw.T, norm.T  # (T, 4) views of the feature-major arrays
    raw_t.flags.writeable = False
    norm_t.flags.writeable = False
    return FeatureStreams(raw=raw_t, normalised=norm_t, names=FEATURE_NAMES, v_min=gate)


def validate_weights(weights: object) -> np.ndarray:
    """Check that ``weights`` lie on the probability simplex Δ³ (Eq 6).

    Parameters
    ----------
    weights : array_like, shape (4,)
        w = [w_v, w_a, w_κ, w_d], each ≥ 0, summing to 1 within 1e-6.

    Returns
    -------
    ndarray, shape (4,)
        A new float array, rescaled to sum to exactly 1.

    Raises
    ------
    ConfigurationError
        Wrong length, non-finite or negative entries, or a sum away from 1.
    """
    try:
        w = np.array(weights, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigurationError(f"weights must be 4 numbers (velocity, acceleration, curvature, dcr), got {weights!r}"
                                 ) from None
    if w.shape != (4,):
        raise ConfigurationError(
            f"weights must have 4 entries, one per feature {FEATURE_NAMES}, got {w.size}"
        )
    if not np.all(np.isfinite(w)):
        raise ConfigurationError(f"weights must be finite, got {w.tolist()}")
    if np.any(w < 0):
        bad = [FEATURE_NAMES[i] for i in np.flatnonzero(w < 0)]
        raise ConfigurationError(f"weights must be non-negative; {', '.join(bad)} weight is negative: {w.tolist()}")
    total = float(w.sum())
    if abs(total - 1.0) > _WEIGHT_ATOL:
        raise ConfigurationError(
            f"weights must sum to 1 (they lie on the simplex), got sum {total:.6g} for {w.tolist()}; "
            "divide them by their sum"
        )
    return w / total


def fuse(normalised: object, weights: object) -> np.ndarray:
    """Fused saliency, Eq 6: Score(t; w) = Σ_i w_i · featurẽ_i(t).

    Parameters
    ----------
    normalised : array_like, shape (T, 4)
        Normalised feature streams (``FeatureStreams.normalised``).
    weights : array_like, shape (4,)
        Simplex weights (see :func:`validate_weights`).

    Returns
    -------
    ndarray, shape (T,)
        Score in [0, 1].
    """
    x = np.asarray(normalised, dtype=float)
    if x.ndim != 2 or x.shape[1] != 4:
        raise ConfigurationError(f"normalised features must have shape (T, 4), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ConfigurationError("normalised features contain non-finite values")
    w = validate_weights(weights)
    return x @ w  # Eq (6)


def saliency(
    demo: Demonstration | PreparedDemonstration | np.ndarray,
    weights: object | None = None,
    *,
    dt: float | None = None,
    v_min: float | None = None,
    **preprocess_options: Any,
) -> np.ndarray:
    """Fused saliency Score(t; w) of one demonstration (Eqs 2–6).

    Parameters
    ----------
    demo : Demonstration, PreparedDemonstration or array_like (T, d)
        A :class:`~core.demos.Demonstration` is pre-processed first (:func:`core.demos.preprocess`, with ``dt`` and
        ``preprocess_options`` such as ``window``); a :class:`~core.demos.PreparedDemonstration` contributes its
        smoothed positions and period; a plain array is used as given (no smoothing) and needs ``dt``.
    weights : array_like, shape (4,), optional
        Simplex weights in ``FEATURE_NAMES`` order; equal weights (1/4 each) when omitted.
    dt : float, optional
        Target period for a Demonstration; the sample period for a plain array.
    v_min : float, optional
        Speed gate of Eq 5 (see :func:`kinematic_features`).
    **preprocess_options
        Passed to :func:`core.demos.preprocess` (Demonstration input only).

    Returns
    -------
    ndarray, shape (T,)
        Score in [0, 1].
    """
    w = np.full(4, 0.25) if weights is None else validate_weights(weights)
    if isinstance(demo, Demonstration):
        prepared = preprocess(demo, dt=dt, **preprocess_options)
        positions, period = prepared.positions, prepared.dt
    elif isinstance(demo, PreparedDemonstration):
        if preprocess_options or dt is not None:
            raise ConfigurationError(
                "this demonstration is already pre-processed; drop dt and the pre-processing options "
                f"({sorted(preprocess_options) + (['dt'] if dt is not None else [])}) or pass the raw Demonstration"
            )
        positions, period = demo.positions, demo.dt
    else:
        if preprocess_options:
            raise ConfigurationError(
                f"pre-processing options {sorted(preprocess_options)} need a core.demos.Demonstration; a plain array "
                "is used as given"
            )
        if dt is None:
            raise ConfigurationError("a plain position array needs its sample period: pass dt=<seconds>")
        positions, period = demo, dt
    streams = kinematic_features(positions, period, v_min=v_min)
    return streams.normalised @ w  # Eq (6)
