"""The skill's JSON format: versions, plain-JSON conversion, HSMM (de)serialisation, reading older versions.

:meth:`core.skill.Skill.to_json` writes a JSON object with ``"format_version"`` (:data:`FORMAT_VERSION`) and only
plain numbers, strings and lists — no pickle; Python floats round-trip exactly through JSON, so
``Skill.from_json(skill.to_json())`` generates bit-identical trajectories.  Versions:

- 1 — positions only (Cadence before orientation was part of a skill);
- 2 — adds ``"orientation"``: the per-phase tangent-space model of :mod:`core.primitives.orientation`, or null
  for a skill learned without orientations.

:func:`upgrade` turns any readable version into the current layout (a version-1 file becomes a version-2 skill
without orientation); unknown versions are rejected with a message that says what to do.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from core.errors import ConfigurationError

__all__ = ["FORMAT_VERSION", "READABLE_VERSIONS", "upgrade", "jsonable", "hsmm_to_dict", "hsmm_from_dict"]

#: Version of the JSON layout written by :meth:`core.skill.Skill.to_json`.
FORMAT_VERSION = 2
#: Versions :meth:`core.skill.Skill.from_json` reads.
READABLE_VERSIONS = (1, 2)


def upgrade(data: Mapping[str, Any]) -> dict[str, Any]:
    """The payload of any readable version in the current layout (a shallow copy; the input is not changed)."""
    if not isinstance(data, Mapping) or "format_version" not in data:
        raise ConfigurationError('not a Cadence skill: the JSON object has no "format_version"')
    version = data["format_version"]
    if version not in READABLE_VERSIONS:
        raise ConfigurationError(
            f"unsupported skill format_version {version!r}; this version of Cadence reads format_version "
            f"{', '.join(map(str, READABLE_VERSIONS))}; re-export the skill with a matching Cadence version"
        )
    out = dict(data)
    if version == 1:
        out["orientation"] = None
    out["format_version"] = FORMAT_VERSION
    return out


def _encode_attr(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": str(value.dtype)}
    return jsonable(value)


def _decode_attr(value: Any) -> Any:
    if isinstance(value, Mapping) and "__ndarray__" in value:
        return np.asarray(value["__ndarray__"], dtype=np.dtype(value["dtype"]))
    return value


def hsmm_to_dict(model: Any) -> dict[str, Any]:
    """Serialise a fitted :class:`core.hsmm.HSMM` from its hyperparameters and public fitted attributes.

    Every public attribute ending in ``_`` is stored (arrays with their dtype), the emission and duration models
    by their dataclass fields (so fields added later are carried too); the kernels' caches are rebuilt on load.
    Uses the model's own ``to_dict`` when it has one.
    """
    if hasattr(model, "to_dict"):
        return {"native": model.to_dict()}
    fitted: dict[str, Any] = {}
    for key, value in vars(model).items():
        if key.startswith("_") or not key.endswith("_") or key in ("emission_", "duration_"):
            continue
        fitted[key] = _encode_attr(value)
    return {
        "params": {k: jsonable(v) for k, v in model.get_params().items()},
        "emission": _dataclass_to_dict(model.emission_),
        "duration": _dataclass_to_dict(model.duration_),
        "fitted": fitted,
    }


def _dataclass_to_dict(obj: Any) -> dict[str, Any]:
    import dataclasses

    return {f.name: _encode_attr(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}


def hsmm_from_dict(data: Mapping[str, Any]) -> Any:
    from core.hsmm import HSMM, DurationModel, GaussianMixtureEmission

    if "native" in data:
        return HSMM.from_dict(data["native"])  # type: ignore[attr-defined]
    model = HSMM(**data["params"])
    model.emission_ = GaussianMixtureEmission(**{k: _decode_attr(v) for k, v in data["emission"].items()})
    model.duration_ = DurationModel(**{k: _decode_attr(v) for k, v in data["duration"].items()})
    for key, value in data["fitted"].items():
        setattr(model, key, _decode_attr(value))
    model._refresh_caches()  # the kernels' duration caches, derived from duration_
    return model


def jsonable(value: Any) -> Any:
    """Plain-JSON version of nested numpy values (NaN/inf → None)."""
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    return value


