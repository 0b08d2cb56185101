"""Explicit-duration hidden semi-Markov model for multi-demonstration alignment (paper Sec 2.3, Eq 11–18).

Notation: N phases (states), T samples, D_max the longest duration, k observation features.

- :mod:`core.hsmm.kernels` — log-domain forward (Eq 13), backward (Eq 14), posteriors (Eq 15–16) and
  semi-Markov Viterbi as numba kernels over plain arrays, with segment likelihoods from cumulative
  log-emission sums.
- :mod:`core.hsmm.durations` — truncated duration families and their M-steps (Eq 17).
- :mod:`core.hsmm.emissions` — Gaussian / GMM emissions with a diagonal floor and their M-step (Eq 17).
- :mod:`core.hsmm.model` — the :class:`HSMM` estimator: joint EM over demonstrations (Eq 12), restarts,
  Viterbi decoding, posteriors, online phase estimation, BIC (Eq 20), sampling.
- :mod:`core.hsmm.reference` — slow brute-force references for the tests.
"""

from core.hsmm.durations import FAMILIES, DurationModel
from core.hsmm.emissions import GaussianMixtureEmission
from core.hsmm.model import HSMM, TOPOLOGIES, HSMMPath, OnlinePhase

__all__ = [
    "HSMM",
    "HSMMPath",
    "OnlinePhase",
    "DurationModel",
    "GaussianMixtureEmission",
    "FAMILIES",
    "TOPOLOGIES",
]
