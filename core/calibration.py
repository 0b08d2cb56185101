"""The CMA-ES weight calibration (Eq 8–10) lives in :mod:`core.segmentation.calibration`; this name is kept for
imports written before the move."""

from core.segmentation.calibration import (
    DEFAULT_OBJECTIVE_HSMM_OPTIONS,
    GenerationRecord,
    WeightCalibration,
    calibrate_weights,
    sod_objective,
    softmax,
)

__all__ = [
    "DEFAULT_OBJECTIVE_HSMM_OPTIONS",
    "GenerationRecord",
    "WeightCalibration",
    "softmax",
    "sod_objective",
    "calibrate_weights",
]
