"""Cadence core: learning a phase-structured skill from several demonstrations.

Pure numerical code (numpy, scipy, cma, scikit-learn); nothing here knows about robots, planners or the web.

Notation (the paper's, ``../shared/seed``): M demonstrations, T_m samples each, d position dimensions,
N phases, D_max the longest dwell, w ∈ Δ³ the saliency weights, τ_k^(m) the sample where phase k+1 begins in demo m,
s ∈ [0, 1] the in-phase fraction (semantic time).

The public names are imported lazily so that ``import core`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CadenceError": "core.errors",
    "DemonstrationError": "core.errors",
    "ConfigurationError": "core.errors",
    "NotFittedError": "core.errors",
    "InfeasibleRequestError": "core.errors",
    "Demonstration": "core.demos",
    "PreparedDemonstration": "core.demos",
    "load_demonstrations": "core.demos",
    "prepare": "core.demos",
    "preprocess": "core.demos",
    "saliency": "core.features",
    "kinematic_features": "core.features",
    "extract_keyframes": "core.keyframes",
    "Keyframes": "core.keyframes",
    "HSMM": "core.hsmm",
    "segment": "core.segmentation",
    "Segmentation": "core.segmentation",
    "segment_recurrent": "core.segmentation",
    "RecurrentSegmentation": "core.segmentation",
    "learn_skill": "core.skill",
    "Skill": "core.skill",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'core' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return __all__
