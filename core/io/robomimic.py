"""robomimic / LIBERO HDF5 files → recordings, through ``h5py``.

The layout (robomimic's dataset structure, which LIBERO shares): a group ``data`` with one group per episode
``demo_0, demo_1, …`` (taken in numeric order), each holding ``obs/<key>`` arrays (T, k) and ``actions`` (T, a).
Positions default to ``obs/robot0_eef_pos`` and orientations to ``obs/robot0_eef_quat`` (x, y, z, w, robosuite's
order); LIBERO's ``obs/ee_pos`` works the same way via ``position=``.  Any key may take a column slice
(``"obs/ee_states[0:3]"``, :func:`core.io.base.parse_spec`).

The files carry no timestamps: the period is ``dt`` when given, else 1 / ``control_freq`` from the JSON attribute
``data.attrs["env_args"]`` (``env_kwargs.control_freq``) that robomimic writes.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import DemonstrationError
from core.io.base import ColumnSpec, Recording, parse_spec

__all__ = ["read_robomimic"]


def _episode_order(name: str) -> tuple[int, str]:
    m = re.search(r"(\d+)$", name)
    return (int(m.group(1)) if m else -1, name)


def _period(data: Any, dt: float | None, label: str) -> float:
    if dt is not None:
        step = float(dt)
    else:
        raw = data.attrs.get("env_args")
        freq = None
        if raw is not None:
            try:
                args = json.loads(raw if isinstance(raw, str) else bytes(raw).decode())
                freq = args.get("env_kwargs", {}).get("control_freq")
            except (ValueError, AttributeError):
                freq = None
        if freq is None:
            raise DemonstrationError(
                f"{label}: no control_freq in data.attrs['env_args']; pass the sample period dt=… (--dt)"
            )
        step = 1.0 / float(freq)
    if not (math.isfinite(step) and step > 0):
        raise DemonstrationError(f"{label}: the sample period must be positive, got {step}")
    return step


def _read(group: Any, spec: ColumnSpec, where: str) -> np.ndarray:
    if spec.key not in group:
        keys = sorted(group.keys())
        if "obs" in group:
            keys += [f"obs/{k}" for k in sorted(group["obs"].keys())]
        raise DemonstrationError(f"{where}: no key {spec.key!r}; keys: {', '.join(keys) or 'none'}")
    ds = group[spec.key]
    if not hasattr(ds, "shape") or ds.dtype.kind not in "fiub":
        raise DemonstrationError(f"{where}: {spec.key!r} is not a numeric array")
    return spec.take(ds[()])


def read_robomimic(
    path: Path,
    *,
    position: str = "obs/robot0_eef_pos",
    orientation: str | None = "obs/robot0_eef_quat",
    channels: Mapping[str, str] | None = None,
    episodes: Sequence[str] | None = None,
    dt: float | None = None,
) -> list[Recording]:
    """One recording per episode of a robomimic / LIBERO HDF5 file (see the module docstring).

    Parameters
    ----------
    path : Path
    position, orientation : str
        Keys (with optional column slice) inside each episode group; ``orientation=None`` reads no orientation.
    channels : mapping of str to str, optional
        Channel name → key, e.g. ``{"gripper": "obs/robot0_gripper_qpos", "action": "actions"}``.
    episodes : sequence of str, optional
        Episode group names to read (default: every ``data/*`` group).
    dt : float, optional
        Sample period (s); default 1 / control_freq of the file's ``env_args``.

    Raises
    ------
    DemonstrationError
        No ``data`` group, no episodes, a missing or non-numeric key (named with its episode), arrays of different
        lengths within an episode.
    """
    import h5py

    path = Path(path)
    label = path.name
    pos_spec = parse_spec(position, "position")
    quat_spec = None if orientation is None else parse_spec(orientation, "orientation")
    chan_specs = {name: parse_spec(key, f"channel {name!r}") for name, key in (channels or {}).items()}
    try:
        fh = h5py.File(path, "r")
    except OSError as exc:
        raise DemonstrationError(f"{label}: cannot open as HDF5 ({exc})") from None
    with fh:
        if "data" not in fh:
            raise DemonstrationError(f"{label}: no 'data' group (robomimic layout data/demo_k/obs/...)")
        data = fh["data"]
        names = sorted(data.keys(), key=_episode_order) if episodes is None else [str(e) for e in episodes]
        if not names:
            raise DemonstrationError(f"{label}: the 'data' group holds no episodes")
        step = _period(data, dt, label)
        out = []
        for ep in names:
            where = f"{label}:data/{ep}"
            if ep not in data:
                raise DemonstrationError(f"{where}: no such episode; episodes: {', '.join(sorted(data.keys()))}")
            group = data[ep]
            pos = _read(group, pos_spec, where)
            quat = None if quat_spec is None else _read(group, quat_spec, where)
            if quat is not None and quat.shape[1] != 4:
                raise DemonstrationError(f"{where}: {quat_spec} has {quat.shape[1]} columns, a quaternion needs 4")
            chans = {name: _read(group, spec, where) for name, spec in chan_specs.items()}
            for what, arr in [(str(quat_spec), quat)] + [(str(chan_specs[k]), v) for k, v in chans.items()]:
                if arr is not None and arr.shape[0] != pos.shape[0]:
                    raise DemonstrationError(
                        f"{where}: {what} has {arr.shape[0]} samples but {pos_spec} has {pos.shape[0]}"
                    )
            if pos.shape[0] < 2:
                raise DemonstrationError(f"{where}: {pos_spec} has {pos.shape[0]} samples, needs at least 2")
            out.append(Recording(pos, None, step, quat, chans, where))
    return out
