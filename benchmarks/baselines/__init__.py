"""Baselines of Sec 3.4 behind one interface: ``detector(prepared, n_phases, **options) -> Detection``.

- :mod:`~benchmarks.baselines.threshold` — (1) curvature + quantile threshold, (2) equal-weight multi-feature
  threshold without persistence or NMS;
- :mod:`~benchmarks.baselines.bocpd` — (3) Bayesian online change-point detection (NIG-Gaussian, constant hazard,
  truncated run length);
- :mod:`~benchmarks.baselines.hmm` — (4) multi-feature + persistence/NMS + HMM (geometric durations), the full
  method and the Table 6 ablations, all through :func:`core.segmentation.align`;
- :mod:`~benchmarks.baselines.pelt` — PELT (``ruptures``), penalised (unknown N);
- :mod:`~benchmarks.baselines.changepoint` — ``ruptures`` KernelCPD (rbf) and the exact L2 (Dynp) partition per
  demonstration with ``n_bkps = N − 1``;
- :mod:`~benchmarks.baselines.gaussian_hmm` — a plain left-to-right ``hmmlearn`` GaussianHMM fitted jointly;
- :mod:`~benchmarks.baselines.dtw` — DTW alignment for the SOD column.

:mod:`~benchmarks.baselines.base` holds :class:`Detection` and the documented reduction of raw detections to
N − 1 boundaries.
"""

from benchmarks.baselines.base import Detection, reduce_to
from benchmarks.baselines.bocpd import bocpd, bocpd_detector
from benchmarks.baselines.changepoint import dynp_detector, kernelcpd_detector
from benchmarks.baselines.dtw import dtw, dtw_sod
from benchmarks.baselines.gaussian_hmm import gaussian_hmm_detector
from benchmarks.baselines.pelt import pelt_detector
from benchmarks.baselines.threshold import curvature_quantile, equal_weights

__all__ = [
    "Detection",
    "reduce_to",
    "bocpd",
    "bocpd_detector",
    "dtw",
    "dtw_sod",
    "pelt_detector",
    "kernelcpd_detector",
    "dynp_detector",
    "gaussian_hmm_detector",
    "curvature_quantile",
    "equal_weights",
]
