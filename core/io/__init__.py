"""Readers for the recording formats robot users have: ROS 1/2 bags, robomimic/LIBERO HDF5, LeRobot datasets.

Each reader turns a file into a list of :class:`~core.io.base.Recording` (plain arrays: positions, timestamps or a
fixed period, optional orientations and named channels) and raises a :class:`~core.errors.DemonstrationError` that
names the topic, key or episode when something is missing, of the wrong type, unsorted or empty.  A reader reads
everything before it returns, so a failure returns nothing.  :func:`core.demos.load_demonstrations` picks the
reader from the path (:func:`detect_format`) and builds the :class:`~core.demos.Demonstration` objects.

- :mod:`core.io.rosbag` — ROS 1 ``.bag`` and ROS 2 bags (sqlite3 or MCAP storage) through ``rosbags``;
- :mod:`core.io.robomimic` — robomimic / LIBERO HDF5 (``data/demo_k/obs/...``) through ``h5py``;
- :mod:`core.io.lerobot` — LeRobot datasets (``meta/info.json`` + parquet episodes) through ``pyarrow``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from core.errors import ConfigurationError
from core.io.base import Recording

__all__ = ["Recording", "FORMATS", "detect_format", "read_recordings"]

#: Formats the readers here handle (the JSON / .npz / CSV-folder formats are read by core.demos itself).
FORMATS = ("rosbag1", "rosbag2", "robomimic", "lerobot")


def detect_format(path: Path) -> str | None:
    """The reader format of ``path`` (one of :data:`FORMATS`), or None for core.demos' own formats."""
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "rosbag2"
        if (path / "meta" / "info.json").is_file():
            return "lerobot"
        return None
    suffix = path.suffix.lower()
    if suffix == ".bag":
        return "rosbag1"
    if suffix in (".mcap", ".db3"):
        return "rosbag2"
    if suffix in (".hdf5", ".h5"):
        return "robomimic"
    return None


def _reader(fmt: str) -> Callable[..., list[Recording]]:
    if fmt in ("rosbag1", "rosbag2"):
        from core.io.rosbag import read_rosbag

        return read_rosbag
    if fmt == "robomimic":
        from core.io.robomimic import read_robomimic

        return read_robomimic
    if fmt == "lerobot":
        from core.io.lerobot import read_lerobot

        return read_lerobot
    raise ConfigurationError(f"unknown recording format {fmt!r}; use one of {FORMATS}")


def read_recordings(path: Path, fmt: str, **options: Any) -> list[Recording]:
    """Read ``path`` with the reader of ``fmt`` (its keyword options are the reader's, see each module)."""
    reader = _reader(fmt)
    try:
        return reader(path, **options)
    except TypeError as exc:
        raise ConfigurationError(f"invalid option for the {fmt} reader: {exc}") from None
