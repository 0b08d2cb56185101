"""LeRobot datasets (``meta/info.json`` + parquet episodes) → recordings, through ``pyarrow``.

A dataset folder holds ``meta/info.json`` (``fps``, ``features``) and parquet files under ``data/`` — one per
episode (LeRobot v2: ``data/chunk-000/episode_000000.parquet``) or several episodes per file (v3) — whose rows are
frames with the columns ``episode_index``, ``frame_index``, ``timestamp`` and the features (vector features as
fixed-size lists, e.g. ``observation.state``).  Every parquet file under ``data/`` is read (sorted by path), rows
are grouped by ``episode_index`` and ordered by ``frame_index``.

Positions default to the whole ``observation.state``; give ``position="observation.state[0:3]"`` and
``orientation="observation.state[3:7]"`` (x, y, z, w) for an end-effector pose in the state, and channels the same
way (:func:`core.io.base.parse_spec`).  Times are the ``timestamp`` column (seconds, must increase within an
episode), else ``frame_index / fps``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import DemonstrationError
from core.io.base import ColumnSpec, Recording, check_increasing, parse_spec

__all__ = ["read_lerobot"]


def _column(table: Any, spec: ColumnSpec, rows: np.ndarray, where: str) -> np.ndarray:
    if spec.key not in table.column_names:
        raise DemonstrationError(f"{where}: no column {spec.key!r}; columns: {', '.join(table.column_names)}")
    col = table.column(spec.key).combine_chunks()
    try:
        import pyarrow as pa

        if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
            flat = np.asarray(col.flatten().to_numpy(zero_copy_only=False), dtype=float)
            width = flat.shape[0] // max(len(col), 1)
            if width * len(col) != flat.shape[0]:
                raise DemonstrationError(f"{where}: column {spec.key!r} has lists of different lengths")
            values = flat.reshape(len(col), width)
        else:
            values = np.asarray(col.to_numpy(zero_copy_only=False), dtype=float)
    except (TypeError, ValueError) as exc:
        raise DemonstrationError(f"{where}: column {spec.key!r} is not numeric ({exc})") from None
    return spec.take(values[rows])


def read_lerobot(
    path: Path,
    *,
    position: str = "observation.state",
    orientation: str | None = None,
    channels: Mapping[str, str] | None = None,
    episodes: Sequence[int] | None = None,
) -> list[Recording]:
    """One recording per episode of a LeRobot dataset folder (see the module docstring).

    Parameters
    ----------
    path : Path
        The dataset root (with ``meta/info.json``).
    position, orientation : str
        Feature columns with optional slices; ``orientation=None`` reads no orientation.
    channels : mapping of str to str, optional
        Channel name → column, e.g. ``{"action": "action"}``.
    episodes : sequence of int, optional
        Episode indices to read (default: all, in increasing order).

    Raises
    ------
    DemonstrationError
        No ``meta/info.json`` or ``fps``, no parquet files, a missing column, an episode that is missing, too short
        or whose timestamps do not increase (named by its index).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(path)
    label = root.name
    info_path = root / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, ValueError) as exc:
        raise DemonstrationError(f"{label}: cannot read meta/info.json ({exc})") from None
    fps = info.get("fps") if isinstance(info, Mapping) else None
    if not isinstance(fps, int | float) or not fps > 0:
        raise DemonstrationError(f"{label}: meta/info.json has no positive 'fps'")
    files = sorted((root / "data").rglob("*.parquet")) if (root / "data").is_dir() else []
    if not files:
        raise DemonstrationError(f"{label}: no parquet files under data/")
    try:
        table = pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")
    except (OSError, pa.ArrowException) as exc:
        raise DemonstrationError(f"{label}: cannot read the parquet files ({exc})") from None
    for needed in ("episode_index", "frame_index"):
        if needed not in table.column_names:
            raise DemonstrationError(f"{label}: the parquet files have no {needed!r} column")
    pos_spec = parse_spec(position, "position")
    quat_spec = None if orientation is None else parse_spec(orientation, "orientation")
    chan_specs = {name: parse_spec(key, f"channel {name!r}") for name, key in (channels or {}).items()}
    ep_col = np.asarray(table.column("episode_index").to_numpy(), dtype=np.int64)
    frame_col = np.asarray(table.column("frame_index").to_numpy(), dtype=np.int64)
    has_t = "timestamp" in table.column_names
    t_col = np.asarray(table.column("timestamp").to_numpy(), dtype=float) if has_t else frame_col / float(fps)
    present = np.unique(ep_col)
    wanted = present if episodes is None else np.asarray([int(e) for e in episodes], dtype=np.int64)
    out = []
    for ep in wanted:
        where = f"{label}:episode {int(ep)}"
        rows = np.flatnonzero(ep_col == ep)
        if rows.size == 0:
            raise DemonstrationError(f"{where}: not in the dataset; episodes: {present.tolist()}")
        rows = rows[np.argsort(frame_col[rows], kind="stable")]
        if rows.size < 2:
            raise DemonstrationError(f"{where}: {rows.size} frame(s), needs at least 2")
        times = t_col[rows] - t_col[rows[0]]
        check_increasing(times, f"{where} ({'timestamp' if has_t else 'frame_index'})")
        pos = _column(table, pos_spec, rows, where)
        quat = None if quat_spec is None else _column(table, quat_spec, rows, where)
        if quat is not None and quat.shape[1] != 4:
            raise DemonstrationError(f"{where}: {quat_spec} has {quat.shape[1]} columns, a quaternion needs 4")
        chans = {name: _column(table, spec, rows, where) for name, spec in chan_specs.items()}
        out.append(Recording(pos, times, None, quat, chans, where))
    return out
