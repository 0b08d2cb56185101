"""Turning results (numpy arrays, dataclasses, non-finite floats) into plain JSON values."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["to_jsonable"]


def to_jsonable(value: Any) -> Any:
    """A JSON-serialisable copy of ``value``: arrays become lists, non-finite floats become ``None``.

    ``None`` is the API's documented spelling of "not a number" (an undefined deviation, an unbounded limit):
    bare ``NaN``/``Infinity`` are not JSON.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, np.bool_):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.ndarray):
        if value.dtype == np.bool_:
            return value.tolist()
        if np.issubdtype(value.dtype, np.integer):
            return value.tolist()
        if np.issubdtype(value.dtype, np.floating):
            arr = value.astype(float)
            if np.isfinite(arr).all():
                return arr.tolist()
            return to_jsonable(arr.astype(object))
        return [to_jsonable(v) for v in value.tolist()]
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        if hasattr(value, "to_dict"):
            return to_jsonable(value.to_dict())
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if hasattr(value, "tolist"):
        return to_jsonable(value.tolist())
    return str(value)
