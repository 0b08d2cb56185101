"""What every reader returns (:class:`Recording`) and the helpers they share: column specs, stamps, alignment."""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from core.errors import ConfigurationError, DemonstrationError

__all__ = ["Recording", "ColumnSpec", "parse_spec", "check_increasing", "align_channel"]


@dataclass(frozen=True)
class Recording:
    """One demonstration as read from a file, before validation by :class:`core.demos.Demonstration`.

    Attributes
    ----------
    positions : ndarray (T, d)
    timestamps : ndarray (T,) or None     seconds, strictly increasing (relative to the recording's first sample).
    dt : float or None                    fixed sample period when the format has no timestamps.
    orientations : ndarray (T, 4) or None quaternions x, y, z, w.
    channels : dict[str, ndarray (T, k)]
    name : str                            file and topic / episode, used in messages.
    """

    positions: np.ndarray
    timestamps: np.ndarray | None
    dt: float | None
    orientations: np.ndarray | None
    channels: Mapping[str, np.ndarray] = field(default_factory=dict)
    name: str = "recording"


_SPEC = re.compile(r"^(?P<key>[^\[\]]+?)(?:\[(?P<a>-?\d*)(?::(?P<b>-?\d*))?\])?$")


@dataclass(frozen=True)
class ColumnSpec:
    """A key and an optional column slice: ``"obs/robot0_eef_pos"``, ``"observation.state[0:3]"``, ``"x[7]"``."""

    key: str
    columns: slice | int | None

    def take(self, values: np.ndarray) -> np.ndarray:
        """The selected columns of a (T, k) or (T,) array, as float (T, k')."""
        arr = np.asarray(values, dtype=float)
        if arr.ndim == 1:
            arr = arr[:, None]
        if arr.ndim != 2:
            raise DemonstrationError(f"{self.key}: expected a (T, k) array, got shape {arr.shape}")
        if self.columns is None:
            return arr
        k = arr.shape[1]
        if isinstance(self.columns, int):
            if not -k <= self.columns < k:
                raise DemonstrationError(f"{self.key}: column {self.columns} out of range for {k} columns")
            return arr[:, [self.columns]]
        out = arr[:, self.columns]
        if out.shape[1] == 0:
            raise DemonstrationError(f"{self.key}: the slice selects no columns of {k}")
        return out

    def __str__(self) -> str:
        if self.columns is None:
            return self.key
        if isinstance(self.columns, int):
            return f"{self.key}[{self.columns}]"
        a = "" if self.columns.start is None else self.columns.start
        b = "" if self.columns.stop is None else self.columns.stop
        return f"{self.key}[{a}:{b}]"


def parse_spec(text: str, what: str) -> ColumnSpec:
    """Parse ``key``, ``key[i]`` or ``key[i:j]``."""
    if not isinstance(text, str) or not text.strip():
        raise ConfigurationError(f"{what} must be a key like 'obs/robot0_eef_pos' or 'observation.state[0:3]'")
    m = _SPEC.match(text.strip())
    if m is None:
        raise ConfigurationError(f"{what}: cannot parse {text!r}; write key, key[i] or key[i:j]")
    key, a, b = m.group("key"), m.group("a"), m.group("b")
    if a is None:
        return ColumnSpec(key, None)
    if b is None and ":" not in text:
        if a == "":
            raise ConfigurationError(f"{what}: empty index in {text!r}")
        return ColumnSpec(key, int(a))
    return ColumnSpec(key, slice(int(a) if a else None, int(b) if b else None))


def check_increasing(times: np.ndarray, where: str) -> None:
    """Raise when ``times`` (T,) are not strictly increasing (names the first offending sample)."""
    if times.size == 0:
        raise DemonstrationError(f"{where}: no samples")
    steps = np.diff(times)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise DemonstrationError(
            f"{where}: timestamps must be strictly increasing; sample {k + 1} (t = {times[k + 1]:.9f} s) does not "
            f"come after sample {k} (t = {times[k]:.9f} s)"
        )


def align_channel(t_target: np.ndarray, t_source: np.ndarray, values: np.ndarray) -> np.ndarray:
    """A channel sampled at ``t_source`` (n,), values (n, k), linearly interpolated at ``t_target`` (T,).

    Target times more than 1.5 median source steps outside the source's time span are NaN (a gap that
    :func:`core.demos.preprocess` fills when short, or reports).
    """
    out = np.empty((t_target.shape[0], values.shape[1]))
    for j in range(values.shape[1]):
        out[:, j] = np.interp(t_target, t_source, values[:, j])
    if t_source.shape[0] > 1:
        tol = 1.5 * float(np.median(np.diff(t_source)))
        outside = (t_target < t_source[0] - tol) | (t_target > t_source[-1] + tol)
        out[outside] = np.nan
    return out
