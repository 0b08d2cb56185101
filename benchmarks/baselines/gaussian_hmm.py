"""A plain left-to-right Gaussian HMM fitted jointly to all demonstrations with ``hmmlearn`` (the joint-model peer).

``hmmlearn.hmm.GaussianHMM`` with N states and full covariances, on the pipeline's own observation columns
(:class:`core.segmentation.SegmentationInputs` ``base_observations``: the default motion, velocity and channel
columns, z-scored over all demonstrations together so that a state means the same in every demonstration).  What
it leaves out is exactly what the HSMM adds: no duration law beyond the geometric one of a self-loop, no shortest
phase, no decimation.

Topology: π = e_1 and a transition matrix that is zero except a_{k,k} and a_{k,k+1} (the last state absorbing);
hmmlearn's Baum–Welch keeps structural zeros at zero, so the fitted model stays left-to-right.  Start values from
the equal split of every demonstration into N pieces: state k's mean and covariance from the samples of piece k
of every demonstration, a_{k,k} = 1 − 1/L̄_k with L̄_k the mean length of piece k; π is not re-estimated.  EM
(``n_iter``, ``tol``) then updates transitions, means and covariances; ``min_covar`` is the HSMM's ``reg_covar``.

Detections: the Viterbi state path of each demonstration (``decode``); a raw detection is every sample where the
state changes.  The path need not reach state N (nothing forces an HMM to end in its last state), so there can be
fewer than N − 1 changes; the N − 1 boundaries pad them by :func:`benchmarks.baselines.base.reduce_to` (split the
longest segment).  A left-to-right path cannot have more than N − 1 changes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from benchmarks.baselines.base import Detection, check_inputs, reduce_to
from core.demos import PreparedDemonstration
from core.errors import ConfigurationError
from core.segmentation import SegmentationInputs, build_inputs

__all__ = ["left_to_right_hmm", "gaussian_hmm_detector"]


def _equal_pieces(n_samples: int, n_states: int) -> np.ndarray:
    return np.round(np.arange(n_states + 1) * n_samples / n_states).astype(int)


def left_to_right_hmm(
    observations: Sequence[np.ndarray],
    n_states: int,
    *,
    n_iter: int = 50,
    tol: float = 1e-3,
    min_covar: float = 1e-3,
    random_state: int = 0,
) -> Any:
    """A fitted ``hmmlearn.hmm.GaussianHMM`` (left-to-right, full covariances) on the sequences ``observations``.

    Parameters
    ----------
    observations : sequence of ndarray (T_m, k)
    n_states : int
    n_iter, tol : EM budget and convergence threshold (hmmlearn's, on the total log-likelihood)
    min_covar : float
        Floor added to the covariance diagonals.
    random_state : int
    """
    from hmmlearn.hmm import GaussianHMM

    X = [np.asarray(x, dtype=float) for x in observations]
    if not X or any(x.ndim != 2 or x.shape[0] < n_states for x in X):
        raise ConfigurationError(f"every sequence needs at least {n_states} samples of a (T, k) array")
    k = X[0].shape[1]
    pieces: list[list[np.ndarray]] = [[] for _ in range(n_states)]
    lengths = np.zeros((len(X), n_states))
    for m, x in enumerate(X):
        edges = _equal_pieces(x.shape[0], n_states)
        for s in range(n_states):
            pieces[s].append(x[edges[s] : edges[s + 1]])
            lengths[m, s] = edges[s + 1] - edges[s]
    means = np.stack([np.concatenate(p).mean(axis=0) for p in pieces])
    covars = np.stack(
        [np.atleast_2d(np.cov(np.concatenate(p), rowvar=False)) + min_covar * np.eye(k) for p in pieces]
    )
    stay = 1.0 - 1.0 / np.maximum(lengths.mean(axis=0), 2.0)
    trans = np.diag(stay)
    trans[np.arange(n_states - 1), np.arange(1, n_states)] = 1.0 - stay[:-1]
    trans[-1, -1] = 1.0
    start = np.zeros(n_states)
    start[0] = 1.0
    model = GaussianHMM(
        n_components=n_states,
        covariance_type="full",
        min_covar=min_covar,
        n_iter=n_iter,
        tol=tol,
        random_state=random_state,
        init_params="",
        params="tmc",
    )
    model.startprob_, model.transmat_, model.means_, model.covars_ = start, trans, means, covars
    with threadpool_limits(1):  # hmmlearn's k × k triangular solves: BLAS threads only contend (4× slower)
        model.fit(np.concatenate(X), lengths=[x.shape[0] for x in X])
    return model


def gaussian_hmm_detector(
    prepared: Sequence[PreparedDemonstration] | SegmentationInputs,
    n_phases: int,
    *,
    random_state: int = 0,
    n_iter: int = 50,
) -> Detection:
    """The left-to-right GaussianHMM peer (module docstring); raw detections are the Viterbi state changes."""
    inputs = prepared if isinstance(prepared, SegmentationInputs) else build_inputs(check_inputs(prepared, n_phases))
    obs = inputs.base_observations
    if obs[0].shape[1] == 0:
        raise ConfigurationError("the GaussianHMM peer needs w-independent observation columns")
    model = left_to_right_hmm(obs, int(n_phases), n_iter=n_iter, random_state=random_state)
    cands, bounds = [], []
    for x in obs:
        with threadpool_limits(1):
            _, states = model.decode(x, algorithm="viterbi")
        change = np.flatnonzero(np.diff(states) != 0).astype(np.int64) + 1
        cands.append(change)
        bounds.append(reduce_to(change, np.ones(change.size), int(n_phases) - 1, x.shape[0]))
    return Detection(
        "GaussianHMM (hmmlearn)",
        bounds,
        cands,
        [c.copy() for c in cands],
        {"model": model, "converged": bool(model.monitor_.converged), "n_iter": int(model.monitor_.iter)},
    )
