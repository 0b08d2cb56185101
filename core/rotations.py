"""Unit quaternions and SO(3): the few maps orientation handling needs, on plain arrays.

Quaternions are ``(x, y, z, w)`` (scipy's and ROS's order), time-major ``(T, 4)``.  q and −q are the same rotation;
:func:`sign_continuous` picks, sample by sample, the sign nearest the previous sample and fixes the first sample's
sign canonically (w > 0, else the first non-zero of x, y, z positive), so a recording and its copy with every sign
flipped become the same array bit for bit.

Tangent coordinates are rotation vectors φ ∈ R³ (axis × angle, radians): ``exp(φ)`` and ``log(R)`` are scipy's
``Rotation.from_rotvec`` / ``as_rotvec`` (angle in [0, π]).  Around a base rotation R̄ a rotation is
R = R̄ · exp(φ) (body-frame deviation).  The right Jacobian J_r(φ) relates a tangent velocity to the body angular
velocity, ω_b = J_r(φ) φ̇ (Sola, Deray & Atchuthan, "A micro Lie theory", 2018, Eq 143–146):

    J_r(φ)     = I − (1 − cos θ)/θ² [φ]× + (θ − sin θ)/θ³ [φ]×²,
    J_r(φ)^{-1} = I + ½ [φ]× + (1/θ² − (1 + cos θ)/(2 θ sin θ)) [φ]×²,      θ = ‖φ‖,

with their Taylor series below θ = 1e-4.  :func:`karcher_mean` is the intrinsic (geodesic L2) mean, Gauss–Newton
from scipy's chordal mean.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from core.errors import DemonstrationError

__all__ = [
    "normalise_quaternions",
    "sign_continuous",
    "rotation_log",
    "rotation_exp",
    "skew",
    "right_jacobian",
    "right_jacobian_inverse",
    "karcher_mean",
    "relative_rotvec",
]

#: Quaternions whose norm is below this are rejected (not a rotation).
MIN_NORM = 1e-9


def normalise_quaternions(q: object, where: str = "orientations") -> np.ndarray:
    """Unit quaternions (T, 4) from (T, 4) input; NaN rows (gaps) are kept as NaN.

    Rows whose norm is within 1e-12 of 1 are returned unchanged, so the map is idempotent.

    Raises
    ------
    DemonstrationError
        Wrong shape, an infinite value, a row partly NaN, or a quaternion of norm (almost) zero.
    """
    try:
        arr = np.array(q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DemonstrationError(f"{where}: must be a numeric array of shape (T, 4) (x, y, z, w): {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise DemonstrationError(f"{where}: must have shape (T, 4) (x, y, z, w); got {arr.shape}")
    if np.isinf(arr).any():
        t = int(np.argwhere(np.isinf(arr))[0, 0])
        raise DemonstrationError(f"{where}: infinite value at sample {t}; use NaN (null in JSON) to mark a gap")
    nan = np.isnan(arr)
    partial = nan.any(axis=1) & ~nan.all(axis=1)
    if partial.any():
        t = int(np.flatnonzero(partial)[0])
        raise DemonstrationError(f"{where}: sample {t} is partly missing; a gap is a row of four NaN values")
    norm = np.linalg.norm(arr, axis=1)
    bad = ~nan.any(axis=1) & (norm < MIN_NORM)
    if bad.any():
        t = int(np.flatnonzero(bad)[0])
        raise DemonstrationError(f"{where}: the quaternion at sample {t} has norm {norm[t]:.3g}, not a rotation")
    # Already-unit rows are kept bit for bit, so normalising is idempotent (a JSON round trip changes nothing).
    scale = np.where(np.abs(norm - 1.0) > 1e-12, norm, 1.0)
    return arr / scale[:, None]


def _canonical_sign(q: np.ndarray) -> float:
    """+1 or −1 so that ``sign * q`` has w > 0, else the first non-zero of x, y, z positive."""
    for j in (3, 0, 1, 2):
        if q[j] != 0.0:
            return 1.0 if q[j] > 0 else -1.0
    return 1.0  # pragma: no cover - a unit quaternion has a non-zero component


def sign_continuous(q: np.ndarray) -> np.ndarray:
    """A copy of unit quaternions (T, 4) with signs chosen for continuity; NaN rows are skipped over.

    The first valid sample gets the canonical sign; every later valid sample the sign with a non-negative dot
    product with the previous valid sample.  Flipping any subset of the input's signs gives the same output.
    """
    out = np.array(q, dtype=float)
    valid = np.flatnonzero(~np.isnan(out).any(axis=1))
    if valid.size == 0:
        return out
    v = out[valid]
    v[0] *= _canonical_sign(v[0])
    # Sign relative to the previous sample, accumulated: s_i = s_{i-1} · sign(q_i · q_{i-1}).
    dots = np.einsum("ij,ij->i", v[1:], v[:-1])
    flips = np.where(dots < 0, -1.0, 1.0)
    v[1:] *= np.cumprod(flips)[:, None]
    out[valid] = v
    return out


def rotation_log(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (…, 3) of quaternions (…, 4) (angle in [0, π])."""
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(q.reshape(-1, 4)).as_rotvec().reshape(q.shape[:-1] + (3,))


def rotation_exp(phi: np.ndarray) -> np.ndarray:
    """Unit quaternions (…, 4) of rotation vectors (…, 3)."""
    phi = np.asarray(phi, dtype=float)
    return Rotation.from_rotvec(phi.reshape(-1, 3)).as_quat().reshape(phi.shape[:-1] + (4,))


def relative_rotvec(base: np.ndarray, q: np.ndarray) -> np.ndarray:
    """log(base⁻¹ · q): body-frame rotation vectors (T, 3) of q (T, 4) around ``base`` ((4,) or (T, 4))."""
    b = Rotation.from_quat(np.asarray(base, dtype=float).reshape(-1, 4))
    r = Rotation.from_quat(np.asarray(q, dtype=float).reshape(-1, 4))
    return np.asarray((b.inv() * r).as_rotvec())


def skew(v: np.ndarray) -> np.ndarray:
    """[v]× for v (…, 3): (…, 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """J_r(φ) (…, 3, 3) of rotation vectors (…, 3) (module docstring)."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < 1e-4
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (th - np.sin(th)) / th**3)
    k = skew(phi)
    return np.eye(3) - a[..., None, None] * k + b[..., None, None] * (k @ k)


def right_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """J_r(φ)⁻¹ (…, 3, 3) (module docstring); valid for θ < π."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < 1e-4
    th = np.where(small, 1.0, theta)
    c = np.where(small, 1.0 / 12.0 + theta**2 / 720.0, 1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th)))
    k = skew(phi)
    return np.eye(3) + 0.5 * k + c[..., None, None] * (k @ k)


def karcher_mean(q: np.ndarray, *, tol: float = 1e-12, max_iter: int = 50) -> np.ndarray:
    """The intrinsic mean of unit quaternions (n, 4): argmin Σ ‖log(R̄⁻¹ R_i)‖², as a canonical-sign (4,) quaternion.

    Gauss–Newton iterations R̄ ← R̄ · exp(mean_i log(R̄⁻¹ R_i)) from the chordal mean, until the step is below
    ``tol`` radians.  Independent of the signs of the inputs.
    """
    rot = Rotation.from_quat(np.asarray(q, dtype=float).reshape(-1, 4))
    mean = rot.mean()
    for _ in range(max_iter):
        step = (mean.inv() * rot).as_rotvec().mean(axis=0)
        mean = mean * Rotation.from_rotvec(step)
        if float(np.linalg.norm(step)) < tol:
            break
    out = np.asarray(mean.as_quat())
    return out * _canonical_sign(out)
