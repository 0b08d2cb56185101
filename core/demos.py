"""Demonstrations in: validation, loading, and the pre-processing of Sec 2.2.1.

A :class:`Demonstration` is what a user hands over: positions ``(T, d)`` sampled either at a fixed period ``dt`` or
at explicit ``timestamps``, optional orientations (unit quaternions ``(T, 4)``, x y z w, normalised when the
demonstration is built; a quaternion of norm 0 is an error) and optional named extra channels (force, gripper,
...).  It is validated when it is built; problems that depend on pre-processing options (gap lengths, smoothing
window) are raised by :func:`preprocess`, which is the first computation on any demonstration.

Pre-processing (Sec 2.2.1) turns it into a :class:`PreparedDemonstration`:

1. resample to a uniform period Δt by linear interpolation of the timestamps (a fixed-``dt`` demo is already
   uniform; a time step longer than 1.5 Δt counts as missing samples);
2. fill gaps — runs of NaN rows, and samples missing between timestamps — by linear interpolation when the run is at
   most ``max_gap`` samples long (edges are held at the nearest valid sample); a longer gap is an error, never
   silently bridged; the number of filled samples is reported in ``n_filled``;
3. Savitzky–Golay smoothing of the positions (``scipy.signal.savgol_filter``, window W ∈ {5, 7, 9} by default 7,
   polynomial order 2), the P̃ of Sec 2.2.1;
4. velocity and acceleration of P̃ by central differences (``numpy.gradient``; one-sided at the two ends).

Orientations are made sign-continuous first (:func:`core.rotations.sign_continuous`: each quaternion takes the sign
nearest its predecessor, the first one a canonical sign, so q and −q recordings become the same array), then
resampled and gap-filled with the positions by linear interpolation of the sign-aligned components followed by
renormalisation (nlerp: the same great-circle arc as slerp, traversed at a slightly different speed), and not
smoothed.

Several demonstrations are prepared together by :func:`prepare`, which also checks that they agree in dimension and
puts them on one common Δt (the ``dt`` argument, else the median sample period over all demonstrations).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from core.errors import ConfigurationError, DemonstrationError
from core.io import Recording, detect_format, read_recordings
from core.rotations import normalise_quaternions, sign_continuous

__all__ = [
    "Demonstration",
    "PreparedDemonstration",
    "preprocess",
    "prepare",
    "load_demonstrations",
    "demonstrations_from_dict",
]

_TIME_COLUMNS = ("t", "time", "timestamp", "timestamps")


def _as_2d_float(name: str, value: object, where: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)  # copy: never alias the caller's array
    except (TypeError, ValueError) as exc:
        raise DemonstrationError(f"{where}: {name} must be a numeric array of shape (T, d): {exc}") from None
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise DemonstrationError(f"{where}: {name} must have shape (T, d); got an array with {arr.ndim} axes")
    if np.isinf(arr).any():
        t = int(np.argwhere(np.isinf(arr))[0, 0])
        raise DemonstrationError(
            f"{where}: {name} contains an infinite value at sample {t}; use NaN (null in JSON) to mark a gap"
        )
    return arr


@dataclass(frozen=True, eq=False, init=False)
class Demonstration:
    """One demonstration as recorded.

    Parameters
    ----------
    positions : array_like, shape (T, d) or (T,)
        Positions (d = 1, 2, 3 or more).  NaN rows mark short gaps that pre-processing fills.
    dt : float, optional
        Fixed sample period in seconds.  Give ``dt`` or ``timestamps``, not both.
    timestamps : array_like, shape (T,), optional
        Per-sample times in seconds, strictly increasing.
    channels : mapping of str to array_like (T,) or (T, k), optional
        Extra named channels (``{"force": (T, 3), "gripper": (T,)}``), same sampling as ``positions``.
    name : str, optional
        A label used in messages.
    orientations : array_like, shape (T, 4), optional
        Unit quaternions (x, y, z, w) of the tool, same sampling as ``positions``; stored normalised.  A row of NaN
        marks a gap; a quaternion of norm 0 is an error.
    """

    positions: np.ndarray
    dt: float | None
    timestamps: np.ndarray | None
    channels: Mapping[str, np.ndarray] = field(default_factory=dict)
    name: str = "demonstration"
    orientations: np.ndarray | None = None

    def __init__(
        self,
        positions: object,
        *,
        dt: float | None = None,
        timestamps: object | None = None,
        channels: Mapping[str, object] | None = None,
        name: str | None = None,
        orientations: object | None = None,
    ) -> None:
        where = name or "demonstration"
        pos = _as_2d_float("positions", positions, where)
        n = pos.shape[0]
        if n < 2:
            raise DemonstrationError(f"{where}: needs at least 2 samples, got {n}")
        if pos.shape[1] < 1:
            raise DemonstrationError(f"{where}: positions have no columns")
        if dt is None and timestamps is None:
            raise DemonstrationError(f"{where}: give either a fixed sample period dt or per-sample timestamps")
        if dt is not None and timestamps is not None:
            raise DemonstrationError(f"{where}: give dt or timestamps, not both")
        ts: np.ndarray | None = None
        if dt is not None:
            try:
                dt = float(dt)
            except (TypeError, ValueError):
                raise DemonstrationError(f"{where}: dt must be a number of seconds, got {dt!r}") from None
            if not math.isfinite(dt) or dt <= 0:
                raise DemonstrationError(f"{where}: dt must be a positive, finite number of seconds, got {dt}")
        else:
            try:
                ts = np.array(timestamps, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise DemonstrationError(f"{where}: timestamps must be a numeric array of shape (T,)") from None
            if ts.shape[0] != n:
                raise DemonstrationError(
                    f"{where}: {ts.shape[0]} timestamps for {n} position samples; give one timestamp per sample"
                )
            if not np.all(np.isfinite(ts)):
                raise DemonstrationError(f"{where}: timestamps must all be finite")
            steps = np.diff(ts)
            if np.any(steps <= 0):
                k = int(np.argmax(steps <= 0))
                raise DemonstrationError(
                    f"{where}: timestamps must be strictly increasing; t[{k + 1}] = {ts[k + 1]} follows "
                    f"t[{k}] = {ts[k]}"
                )
        chans: dict[str, np.ndarray] = {}
        for key, value in (channels or {}).items():
            arr = _as_2d_float(f"channel {key!r}", value, where)
            if arr.shape[0] != n:
                raise DemonstrationError(
                    f"{where}: channel {key!r} has {arr.shape[0]} samples but positions have {n}"
                )
            chans[str(key)] = arr
        quats: np.ndarray | None = None
        if orientations is not None:
            quats = normalise_quaternions(orientations, f"{where}: orientations")
            if quats.shape[0] != n:
                raise DemonstrationError(
                    f"{where}: orientations have {quats.shape[0]} samples but positions have {n}"
                )
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "timestamps", ts)
        object.__setattr__(self, "channels", chans)
        object.__setattr__(self, "name", where)
        object.__setattr__(self, "orientations", quats)

    @property
    def n_samples(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_dims(self) -> int:
        return int(self.positions.shape[1])

    @property
    def times(self) -> np.ndarray:
        """Sample times in seconds, shape (T,) (``k·dt`` for a fixed-period demonstration)."""
        if self.timestamps is not None:
            return self.timestamps.copy()
        assert self.dt is not None
        return np.arange(self.n_samples) * self.dt

    @property
    def sample_period(self) -> float:
        """``dt``, or the median step of the timestamps."""
        if self.dt is not None:
            return self.dt
        assert self.timestamps is not None
        return float(np.median(np.diff(self.timestamps)))

    def to_dict(self) -> dict[str, object]:
        """The JSON shape :func:`demonstrations_from_dict` reads (NaN written as ``None``)."""

        def lst(a: np.ndarray) -> list:
            return [[None if not math.isfinite(x) else float(x) for x in row] for row in a]

        out: dict[str, object] = {"positions": lst(self.positions), "name": self.name}
        if self.dt is not None:
            out["dt"] = self.dt
        else:
            assert self.timestamps is not None
            out["timestamps"] = self.timestamps.tolist()
        if self.channels:
            out["channels"] = {k: lst(v) for k, v in self.channels.items()}
        if self.orientations is not None:
            out["orientations"] = lst(self.orientations)
        return out


@dataclass(frozen=True, eq=False)
class PreparedDemonstration:
    """A demonstration after Sec 2.2.1 pre-processing, on a uniform grid of period ``dt``.

    Attributes
    ----------
    positions : ndarray (T, d)      Savitzky–Golay-smoothed positions P̃.
    raw : ndarray (T, d)            Resampled, gap-filled, unsmoothed positions.
    velocity, acceleration : ndarray (T, d)   Central differences of P̃.
    t : ndarray (T,)                Sample times in seconds, starting at the demonstration's first time.
    dt : float                      Uniform sample period.
    channels : dict[str, ndarray (T, k)]  Extra channels, resampled and gap-filled (not smoothed).
    n_filled : int                  Samples that were filled by interpolation (NaN runs and missing timestamps).
    name : str
    orientations : ndarray (T, 4) or None   Unit quaternions (x, y, z, w), sign-continuous, resampled by nlerp.
    """

    positions: np.ndarray
    raw: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    t: np.ndarray
    dt: float
    channels: dict[str, np.ndarray]
    n_filled: int
    name: str
    orientations: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_dims(self) -> int:
        return int(self.positions.shape[1])


def _nan_runs(bad: np.ndarray) -> list[tuple[int, int]]:
    """Runs ``[start, stop)`` of True in a boolean vector."""
    runs: list[tuple[int, int]] = []
    if not bad.any():
        return runs
    padded = np.concatenate([[False], bad, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    for start, stop in zip(edges[0::2], edges[1::2]):
        runs.append((int(start), int(stop)))
    return runs


def _fill_gaps(values: np.ndarray, missing: np.ndarray, max_gap: int, where: str, what: str) -> np.ndarray:
    """Linear interpolation over rows flagged ``missing`` (runs ≤ max_gap), edges held at the nearest sample."""
    runs = _nan_runs(missing)
    if not runs:
        return values
    n = values.shape[0]
    for start, stop in runs:
        if stop - start > max_gap:
            raise DemonstrationError(
                f"{where}: {what} has a gap of {stop - start} samples starting at sample {start}, longer than "
                f"max_gap={max_gap}; raise max_gap or split the demonstration at the gap"
            )
    good = ~missing
    if good.sum() < 2:
        raise DemonstrationError(f"{where}: {what} has fewer than 2 valid samples")
    idx = np.arange(n)
    out = values.copy()
    for j in range(values.shape[1]):
        out[missing, j] = np.interp(idx[missing], idx[good], values[good, j])
    return out


def preprocess(
    demo: Demonstration,
    *,
    dt: float | None = None,
    window: int = 7,
    polyorder: int = 2,
    max_gap: int = 10,
) -> PreparedDemonstration:
    """Resample, fill gaps, smooth and differentiate one demonstration (Sec 2.2.1).

    Parameters
    ----------
    demo : Demonstration
    dt : float, optional
        Target uniform period; defaults to the demonstration's own (``dt`` or median timestamp step).
    window : int
        Savitzky–Golay window W (odd, > polyorder; the paper uses 5, 7 or 9).
    polyorder : int
        Savitzky–Golay polynomial order.
    max_gap : int
        Longest run of missing samples (in samples of the target period) that may be filled by interpolation.

    Returns
    -------
    PreparedDemonstration

    Raises
    ------
    DemonstrationError
        A gap longer than ``max_gap``, or a demonstration shorter than the smoothing window.
    ConfigurationError
        An invalid window, polynomial order, gap length or period.
    """
    if not isinstance(demo, Demonstration):
        raise ConfigurationError(f"preprocess expects a Demonstration, got {type(demo).__name__}")
    if int(window) != window or window < 3 or window % 2 == 0:
        raise ConfigurationError(f"window must be an odd integer ≥ 3 (the paper uses 5, 7 or 9), got {window}")
    if int(polyorder) != polyorder or not 0 <= polyorder < window:
        raise ConfigurationError(f"polyorder must be an integer in [0, window), got {polyorder}")
    if int(max_gap) != max_gap or max_gap < 0:
        raise ConfigurationError(f"max_gap must be a non-negative integer, got {max_gap}")
    where = demo.name
    period = float(dt) if dt is not None else demo.sample_period
    if not math.isfinite(period) or period <= 0:
        raise ConfigurationError(f"dt must be positive and finite, got {dt}")

    values = demo.positions
    chan_names = list(demo.channels)
    chan_widths = [demo.channels[k].shape[1] for k in chan_names]
    extra = [] if demo.orientations is None else [sign_continuous(demo.orientations)]
    stacked = np.concatenate([values] + [demo.channels[k] for k in chan_names] + extra, axis=1)
    n_filled = 0

    # 1. Resample to a uniform grid.
    src_t = demo.times
    uniform = demo.timestamps is None and (dt is None or abs(period - float(demo.dt or 0.0)) < 1e-12 * period)
    if uniform:
        grid = src_t
        on_grid = stacked
        missing = np.isnan(on_grid).any(axis=1)
    else:
        n_grid = int(math.floor((src_t[-1] - src_t[0]) / period + 1e-9)) + 1
        grid = src_t[0] + np.arange(n_grid) * period
        # Samples with NaN are dropped before interpolation and the grid points they covered become gaps.
        valid = ~np.isnan(stacked).any(axis=1)
        if valid.sum() < 2:
            raise DemonstrationError(f"{where}: fewer than 2 valid samples")
        vt, vx = src_t[valid], stacked[valid]
        on_grid = np.empty((n_grid, stacked.shape[1]))
        for j in range(stacked.shape[1]):
            on_grid[:, j] = np.interp(grid, vt, vx[:, j])
        # A grid point is missing when it falls inside a source step longer than 1.5 periods (and is not on a sample).
        pos = np.searchsorted(vt, grid)
        left = vt[np.clip(pos - 1, 0, len(vt) - 1)]
        right = vt[np.clip(pos, 0, len(vt) - 1)]
        nearest = np.minimum(np.abs(grid - left), np.abs(right - grid))
        missing = (right - left > 1.5 * period) & (nearest > 1e-6 * period)
        on_grid[missing] = np.nan
    n_filled = int(missing.sum())
    filled = _fill_gaps(on_grid, missing, int(max_gap), where, "the recording")

    n = filled.shape[0]
    if n < window:
        raise DemonstrationError(
            f"{where}: {n} samples after resampling is shorter than the smoothing window W={window}; "
            f"record a longer demonstration or lower the window"
        )
    d = values.shape[1]
    raw = filled[:, :d]
    chans: dict[str, np.ndarray] = {}
    col = d
    for name, width in zip(chan_names, chan_widths):
        chans[name] = filled[:, col : col + width]
        col += width
    quats = None
    if demo.orientations is not None:
        q = filled[:, col : col + 4]
        quats = q / np.linalg.norm(q, axis=1, keepdims=True)  # nlerp between sign-aligned neighbours

    # 3. Savitzky–Golay smoothing of P (Sec 2.2.1).
    smooth = savgol_filter(raw, window_length=int(window), polyorder=int(polyorder), axis=0, mode="interp")
    # 4. Central differences (implementation note of Sec 2.2.1).
    vel = np.gradient(smooth, period, axis=0)
    acc = np.gradient(vel, period, axis=0)
    return PreparedDemonstration(
        positions=smooth,
        raw=raw,
        velocity=vel,
        acceleration=acc,
        t=grid - grid[0],
        dt=period,
        channels=chans,
        n_filled=n_filled,
        name=where,
        orientations=quats,
    )


def prepare(
    demos: Sequence[Demonstration] | Iterable[Demonstration],
    *,
    min_demos: int = 1,
    dt: float | None = None,
    window: int = 7,
    polyorder: int = 2,
    max_gap: int = 10,
) -> list[PreparedDemonstration]:
    """Validate a set of demonstrations against each other and pre-process them on one common period.

    Raises
    ------
    DemonstrationError
        Fewer than ``min_demos`` demonstrations, mismatched position dimensions or channels, or any error of
        :func:`preprocess`.
    """
    demos = list(demos)
    if len(demos) < min_demos:
        raise DemonstrationError(
            f"got {len(demos)} demonstration(s) but at least {min_demos} are needed; record more demonstrations"
        )
    for i, demo in enumerate(demos):
        if not isinstance(demo, Demonstration):
            raise DemonstrationError(f"item {i} is a {type(demo).__name__}, not a Demonstration")
    dims = {demo.n_dims for demo in demos}
    if len(dims) > 1:
        detail = ", ".join(f"{demo.name}: d={demo.n_dims}" for demo in demos)
        raise DemonstrationError(f"demonstrations must all have the same position dimension ({detail})")
    with_q = [demo.orientations is not None for demo in demos]
    if any(with_q) and not all(with_q):
        raise DemonstrationError(
            "either every demonstration carries orientations or none does; missing in "
            + ", ".join(demo.name for demo, w in zip(demos, with_q) if not w)
        )
    keys = [tuple(sorted((k, v.shape[1]) for k, v in demo.channels.items())) for demo in demos]
    if len(set(keys)) > 1:
        raise DemonstrationError(
            "demonstrations must all carry the same extra channels with the same widths; got "
            + "; ".join(f"{demo.name}: {dict(k)}" for demo, k in zip(demos, keys))
        )
    period = float(dt) if dt is not None else float(np.median([demo.sample_period for demo in demos]))
    return [
        preprocess(demo, dt=period, window=window, polyorder=polyorder, max_gap=max_gap) for demo in demos
    ]


# --------------------------------------------------------------------------------------------------- loading


def _reject_constant(token: str) -> float:
    raise DemonstrationError(
        f"the JSON contains {token}, which is not valid JSON; write null for a missing sample"
    )


def _nullable(value: object) -> object:
    if isinstance(value, list):
        return [_nullable(v) for v in value]
    return math.nan if value is None else value


def demonstrations_from_dict(payload: Mapping[str, object]) -> list[Demonstration]:
    """Demonstrations from the JSON shape ``{"dt": ..., "demonstrations": [{"positions": ..., ...}]}``.

    ``dt`` at the top level applies to every demonstration without its own ``dt`` or ``timestamps``; ``null`` inside
    ``positions`` or ``channels`` marks a missing sample.
    """
    if not isinstance(payload, Mapping) or "demonstrations" not in payload:
        raise DemonstrationError('expected an object with a "demonstrations" list')
    items = payload["demonstrations"]
    if not isinstance(items, list):
        raise DemonstrationError('"demonstrations" must be a list')
    top_dt = payload.get("dt")
    demos = []
    for i, item in enumerate(items):
        if not isinstance(item, Mapping) or "positions" not in item:
            raise DemonstrationError(f'demonstrations[{i}] must be an object with "positions"')
        ts = item.get("timestamps")
        own_dt = item.get("dt")
        dt = own_dt if own_dt is not None else (None if ts is not None else top_dt)
        channels = item.get("channels") or {}
        if not isinstance(channels, Mapping):
            raise DemonstrationError(f'demonstrations[{i}].channels must be an object of arrays')
        quats = item.get("orientations")
        demos.append(
            Demonstration(
                _nullable(item["positions"]),
                dt=dt,  # type: ignore[arg-type]
                timestamps=ts,
                channels={k: _nullable(v) for k, v in channels.items()},
                name=str(item.get("name") or f"demonstrations[{i}]"),
                orientations=None if quats is None else _nullable(quats),
            )
        )
    return demos


def _load_npz(path: Path) -> list[Demonstration]:
    with np.load(path, allow_pickle=False) as data:
        files = set(data.files)
        demos = []
        i = 0
        while f"demo{i}" in files:
            name = f"{path.name}:demo{i}"
            if f"t{i}" in files:
                demos.append(Demonstration(data[f"demo{i}"], timestamps=data[f"t{i}"], name=name))
            elif "dt" in files:
                demos.append(Demonstration(data[f"demo{i}"], dt=float(np.asarray(data["dt"]).reshape(-1)[0]),
                                           name=name))
            else:
                raise DemonstrationError(f"{name}: the .npz needs a 'dt' array or a 't{i}' timestamp array")
            i += 1
        if not demos:
            raise DemonstrationError(f"{path}: no arrays named demo0, demo1, ... found (found {sorted(files)})")
    return demos


def _load_csv_folder(path: Path, dt: float | None) -> list[Demonstration]:
    files = sorted(p for p in path.iterdir() if p.suffix.lower() == ".csv")
    if not files:
        raise DemonstrationError(f"{path}: the folder holds no .csv files")
    demos = []
    for f in files:
        with f.open(newline="") as fh:
            rows = list(csv.reader(fh))
        if len(rows) < 2:
            raise DemonstrationError(f"{f.name}: needs a header row and at least one data row")
        header = [h.strip() for h in rows[0]]
        try:
            body = np.array([[math.nan if c.strip() == "" else float(c) for c in row] for row in rows[1:]])
        except ValueError as exc:
            raise DemonstrationError(f"{f.name}: non-numeric value in the data rows ({exc})") from None
        if body.shape[1] != len(header):
            raise DemonstrationError(f"{f.name}: rows have {body.shape[1]} columns but the header has {len(header)}")
        time_cols = [j for j, h in enumerate(header) if h.lower() in _TIME_COLUMNS]
        chan_cols: dict[str, list[int]] = {}
        pos_cols = []
        for j, h in enumerate(header):
            if j in time_cols:
                continue
            if "." in h:
                chan_cols.setdefault(h.split(".", 1)[0], []).append(j)
            else:
                pos_cols.append(j)
        if not pos_cols:
            raise DemonstrationError(f"{f.name}: no position columns (every column is time or a 'channel.x')")
        channels = {k: body[:, cols] for k, cols in chan_cols.items()}
        if time_cols:
            demos.append(Demonstration(body[:, pos_cols], timestamps=body[:, time_cols[0]], channels=channels,
                                       name=f.name))
        elif dt is not None:
            demos.append(Demonstration(body[:, pos_cols], dt=dt, channels=channels, name=f.name))
        else:
            raise DemonstrationError(f"{f.name}: no time column (t, time, timestamp) and no dt given")
    return demos


def load_demonstrations(
    path: str | Path | Sequence[str | Path],
    *,
    dt: float | None = None,
    format: str | None = None,
    **reader_options: Any,
) -> list[Demonstration]:
    """Read demonstrations from one or several files, in any of the formats below (picked from the path).

    - JSON: ``{"dt": ..., "demonstrations": [{"positions": [[...]], "timestamps": [...]?, "orientations": [[x, y,
      z, w], ...]?, "channels": {...}?}]}`` — the shape the HTTP API accepts; ``null`` marks a missing sample.
    - ``.npz``: arrays ``demo0``, ``demo1``, ... of shape (T, d), plus a scalar ``dt`` or per-demo ``t0``, ``t1``, ...
    - folder of CSV files: one per demonstration (sorted by file name) with a header row; a column named ``t``/
      ``time``/``timestamp`` holds the times (else pass ``dt``); columns named ``<channel>.<x>`` form extra
      channels; the rest are positions.
    - ROS 1 ``.bag``, ROS 2 bag folder or its ``.db3`` / ``.mcap`` file (:mod:`core.io.rosbag`; options ``topic``,
      ``frame``, ``channels``, ``cuts``, ``orientation``).
    - robomimic / LIBERO ``.hdf5`` (:mod:`core.io.robomimic`; options ``position``, ``orientation``, ``channels``,
      ``episodes``; ``dt`` overrides the file's control frequency).
    - LeRobot dataset folder with ``meta/info.json`` (:mod:`core.io.lerobot`; options ``position``,
      ``orientation``, ``channels``, ``episodes``).

    Parameters
    ----------
    path : path or sequence of paths
        Several paths give the concatenation of their demonstrations, in order.
    dt : float, optional
        Sample period for formats without timing.
    format : str, optional
        Force a reader: ``"rosbag1"``, ``"rosbag2"``, ``"robomimic"`` or ``"lerobot"``.
    **reader_options
        Options of the recording reader (above); an error for JSON, ``.npz`` and CSV.

    Raises
    ------
    DemonstrationError
        A missing file, an unknown format, or any reader or validation error (naming the file and the topic, key
        or episode).  Nothing is returned unless every file was read.
    """
    if not isinstance(path, str | Path):
        demos: list[Demonstration] = []
        paths = list(path)
        if not paths:
            raise DemonstrationError("no demonstration files given")
        for one in paths:
            demos.extend(load_demonstrations(one, dt=dt, format=format, **reader_options))
        return demos
    p = Path(path)
    if not p.exists():
        raise DemonstrationError(f"{p}: no such file or folder")
    fmt = format if format is not None else detect_format(p)
    if fmt is not None:
        if fmt == "robomimic" and dt is not None:
            reader_options["dt"] = dt
        return [_from_recording(r) for r in read_recordings(p, fmt, **reader_options)]
    if reader_options:
        raise ConfigurationError(
            f"{p}: options {sorted(reader_options)} apply to bags, HDF5 and LeRobot datasets, not to this file"
        )
    if p.is_dir():
        return _load_csv_folder(p, dt)
    suffix = p.suffix.lower()
    if suffix == ".json":
        try:
            payload = json.loads(p.read_text(), parse_constant=_reject_constant)
        except json.JSONDecodeError as exc:
            raise DemonstrationError(f"{p}: not valid JSON ({exc})") from None
        if dt is not None and isinstance(payload, dict):
            payload.setdefault("dt", dt)
        return demonstrations_from_dict(payload)
    if suffix == ".npz":
        return _load_npz(p)
    raise DemonstrationError(
        f"{p}: unknown format {suffix!r}; use .json, .npz, a folder of .csv files, a ROS bag (.bag, a ROS 2 bag "
        "folder, .db3, .mcap), a robomimic .hdf5 or a LeRobot dataset folder"
    )


def _from_recording(rec: Recording) -> Demonstration:
    return Demonstration(
        rec.positions,
        dt=rec.dt,
        timestamps=rec.timestamps,
        channels=dict(rec.channels),
        orientations=rec.orientations,
        name=rec.name,
    )
