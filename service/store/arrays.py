"""The array format of stored demonstrations: NumPy ``.npy`` bytes, channels as one ``.npz``; never pickle.

``positions`` (T, d) float64 with NaN for missing samples, ``timestamps`` (T,) float64 or NULL when the demonstration
has a fixed ``dt``, ``orientations`` (T, 4) float64 quaternions x y z w (NaN rows for gaps) or NULL: ``.npy`` format
version 1.0 written by ``numpy.save(..., allow_pickle=False)`` and read back with ``numpy.load(...,
allow_pickle=False)``.  Extra channels are one ``.npz`` archive (a zip of ``.npy`` members, one per
channel name, each (T, k) float64).
"""

from __future__ import annotations

import io
from collections.abc import Mapping

import numpy as np

__all__ = ["encode_array", "decode_array", "encode_channels", "decode_channels"]


def encode_array(array: np.ndarray) -> bytes:
    """``.npy`` bytes of a float64 array (``numpy.save``, ``allow_pickle=False``)."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array, dtype=np.float64), allow_pickle=False)
    return buf.getvalue()


def decode_array(data: bytes) -> np.ndarray:
    """The array of :func:`encode_array` bytes (refuses pickled object arrays)."""
    return np.load(io.BytesIO(data), allow_pickle=False)


def encode_channels(channels: Mapping[str, np.ndarray]) -> bytes | None:
    """One ``.npz`` archive of the channels (None when there are none)."""
    if not channels:
        return None
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v, dtype=np.float64) for k, v in channels.items()})
    return buf.getvalue()


def decode_channels(data: bytes | None) -> dict[str, np.ndarray]:
    if not data:
        return {}
    with np.load(io.BytesIO(data), allow_pickle=False) as archive:
        return {k: archive[k] for k in archive.files}
