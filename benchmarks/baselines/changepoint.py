"""Per-demonstration change-point peers with N given: ``ruptures`` KernelCPD (rbf kernel) and Dynp (L2 cost).

Each demonstration is segmented alone, with ``n_bkps = N − 1``, on the same columns for both peers
(:func:`peer_signal`): the speed ‖v‖, the velocity v and every extra channel of the prepared demonstration, each
column z-scored over that demonstration.  Neither peer sees the other demonstrations, so neither gives one
labelling across them.

- ``kernelcpd`` — ``ruptures.KernelCPD(kernel="rbf", min_size=2)``: the exact optimal partition for the kernel
  (mean embedding) cost, bandwidth by ruptures' median heuristic.  Its search holds a T × T Gram matrix, so a
  demonstration longer than ``MAX_RBF_SAMPLES`` runs on block means of r = ⌈T / MAX_RBF_SAMPLES⌉ samples and its
  change points are mapped back (× r; only the 13 820-sample ICSC peeling recording is that long).
- ``dynp`` — the exact optimal partition for the L2 cost Σ_segments Σ_t ‖x_t − x̄_segment‖² (``Dynp(model="l2")``).
  It is computed by ``ruptures.KernelCPD(kernel="linear", min_size=2)``, the same objective over the same
  candidates (the linear kernel's feature map is the identity) solved by ruptures' C dynamic programme instead of
  the pure-Python ``Dynp``, which takes minutes on a 3 000-sample demonstration; the two are tested equal.

Both return exactly N − 1 change points, so their raw detections and their N − 1 boundaries are the same set.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from benchmarks.baselines.base import Detection, check_inputs, reduce_to
from core.demos import PreparedDemonstration
from core.errors import ConfigurationError
from core.features import angular_velocity
from core.rotations import karcher_mean, relative_rotvec

__all__ = ["peer_signal", "optimal_partition", "kernelcpd_detector", "dynp_detector", "KERNELS", "MAX_RBF_SAMPLES"]

KERNELS = {"kernelcpd": "rbf", "dynp": "linear"}
MAX_RBF_SAMPLES = 5000  # the rbf search holds a T × T Gram matrix: 200 MB at 5 000 samples


def peer_signal(demo: PreparedDemonstration) -> np.ndarray:
    """(T, k) z-scored columns [‖v‖, v, channels..., ω, orientation] of one prepared demonstration; the last two
    (angular velocity, rotation vectors about the mean orientation) when it carries orientations, so that a peer
    sees what the segmentation sees."""
    v = np.asarray(demo.velocity, dtype=float)
    cols = [np.linalg.norm(v, axis=1)[:, None], v]
    cols += [np.asarray(demo.channels[k], dtype=float).reshape(v.shape[0], -1) for k in sorted(demo.channels)]
    if demo.orientations is not None:
        q = np.asarray(demo.orientations, dtype=float)
        cols += [angular_velocity(q, demo.dt), relative_rotvec(karcher_mean(q), q)]
    X = np.concatenate(cols, axis=1)
    std = X.std(axis=0)
    return (X - X.mean(axis=0)) / np.where(std > 1e-12, std, 1.0)


def optimal_partition(X: np.ndarray, n_bkps: int, *, kernel: str, min_size: int = 2) -> np.ndarray:
    """The N − 1 = ``n_bkps`` change points (first samples of segments 2..N) of the optimal kernel partition."""
    import ruptures as rpt

    X = np.asarray(X, dtype=float)
    if X.ndim != 2:
        raise ConfigurationError(f"signal must be (T, k), got shape {X.shape}")
    T = X.shape[0]
    if n_bkps < 0 or T < (n_bkps + 1) * min_size:
        raise ConfigurationError(f"{T} samples cannot hold {n_bkps} change points {min_size} samples apart")
    if n_bkps == 0:
        return np.zeros(0, dtype=np.int64)
    r = -(-T // MAX_RBF_SAMPLES) if kernel == "rbf" else 1
    if r > 1:  # block means of r samples; change points mapped back to the first sample of their block
        n_blocks = -(-T // r)
        pad = np.concatenate([X, np.repeat(X[-1:], n_blocks * r - T, axis=0)])
        X = pad.reshape(n_blocks, r, X.shape[1]).mean(axis=1)
    bkps = rpt.KernelCPD(kernel=kernel, min_size=min_size).fit(X).predict(n_bkps=n_bkps)
    return np.asarray(bkps[:-1], dtype=np.int64) * r


def _detector(method: str, prepared: Sequence[PreparedDemonstration], n_phases: int, name: str) -> Detection:
    demos = check_inputs(prepared, n_phases)
    bounds = []
    for d in demos:
        b = optimal_partition(peer_signal(d), n_phases - 1, kernel=KERNELS[method])
        bounds.append(reduce_to(b, np.ones(b.size), n_phases - 1, d.n_samples))  # a no-op unless T is tiny
    return Detection(name, bounds, [b.copy() for b in bounds], [b.copy() for b in bounds], {"kernel": KERNELS[method]})


def kernelcpd_detector(prepared: Sequence[PreparedDemonstration], n_phases: int) -> Detection:
    """``ruptures.KernelCPD(kernel="rbf")`` per demonstration with ``n_bkps = N − 1``."""
    return _detector("kernelcpd", prepared, n_phases, "KernelCPD (rbf)")


def dynp_detector(prepared: Sequence[PreparedDemonstration], n_phases: int) -> Detection:
    """The exact L2 (``Dynp(model="l2")``) partition per demonstration with ``n_bkps = N − 1``."""
    return _detector("dynp", prepared, n_phases, "Dynp (l2)")
