"""Benchmark-side metrics of Sec 3.3 that the pipeline itself does not use: AAR, TCR, the label-free
"common boundary" reference, and per-demonstration versions of AE, SOD, GRE and jerk for paired statistics.

The pipeline metrics come from :mod:`core.metrics` (AE Eq 19, SOD Eq 9, boundary P/R/F1@δ with Hungarian
matching, δ, GRE, jerk, CR) and :mod:`core.alignment` (semantic-time resampling); this module only splits them per
demonstration so that methods can be compared pairwise on the same demonstrations:

- AE_m = ‖τ^(m) − τ̄‖₂ · Δt (seconds), so Σ_m AE_m is Eq 19 (``core.metrics.alignment_error``); the tables report
  mean_m AE_m.
- SOD_m = mean over m' ≠ m of the point-to-point distance on the shared semantic nodes, so mean_m SOD_m is Eq 9.
- GRE_m: RMSE between demonstration m and the *template* — the mean of the other demonstrations on the semantic
  nodes, read back at demonstration m's own semantic time.  Every method's boundaries go through the same
  generator-free template, so GRE measures how well the method's phases explain an unseen repetition.
- Jerk_m: :func:`core.metrics.normalised_jerk` of that reconstruction (the report divides by the full method's
  mean, as the paper's tables do).
- TCR = 1 − K/T (keyframes kept per sample), AAR = Recall@δ against the reference key actions.

Common boundaries (Sec 3.8) for unlabelled data: pool the candidate boundaries of all demonstrations (and
detectors), sort them, cut the sorted list wherever two neighbours are more than δ apart (single linkage), keep
clusters supported by at least ⌈M/2⌉ distinct demonstrations, and take each cluster's median.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from core.alignment import resample_on_semantic_nodes, semantic_time
from core.errors import ConfigurationError
from core.metrics import alignment_error, boundary_scores, normalised_jerk, reconstruction_error

__all__ = [
    "aar",
    "tcr",
    "common_boundaries",
    "per_demo_ae",
    "per_demo_sod",
    "template_reconstructions",
    "boundary_error",
    "sanitise",
    "pooled_f1",
    "cpu_model",
    "rewrite_block",
    "parse_seeds",
]


def aar(detected: Sequence[float], reference: Sequence[float], tolerance: float) -> float:
    """Action acquisition rate: the fraction of reference key actions hit within δ (Recall@δ, one-to-one)."""
    return boundary_scores(detected, reference, tolerance).recall


def tcr(n_keyframes: int, n_samples: int) -> float:
    """Time compression rate 1 − K/T: the share of samples a keyframe representation does without."""
    if n_samples <= 0:
        raise ConfigurationError("TCR needs a positive number of samples")
    return 1.0 - float(n_keyframes) / float(n_samples)


def common_boundaries(
    candidates: Sequence[Sequence[float]],
    tolerance: float,
    *,
    demo_ids: Sequence[int] | None = None,
    n_demos: int | None = None,
) -> np.ndarray:
    """Detector-agnostic reference boundaries from pooled candidates (Sec 3.8).

    Parameters
    ----------
    candidates : sequence of array_like
        One list of candidate boundaries (samples or seconds) per entry; entries may be several detectors' outputs
        for the same demonstration.
    tolerance : float
        δ, in the units of the candidates: neighbours farther apart than δ start a new cluster.
    demo_ids : sequence of int, optional
        The demonstration each entry belongs to (default: entry i is demonstration i).
    n_demos : int, optional
        M (default: the number of distinct ``demo_ids``); support must reach ⌈M/2⌉.

    Returns
    -------
    ndarray (K,)
        Median of each supported cluster, increasing.
    """
    ids = list(range(len(candidates))) if demo_ids is None else [int(i) for i in demo_ids]
    if len(ids) != len(candidates):
        raise ConfigurationError("demo_ids must give one demonstration per candidate list")
    m = int(n_demos) if n_demos is not None else len(set(ids))
    if m < 1:
        raise ConfigurationError("common boundaries need at least one demonstration")
    values, owners = [], []
    for i, c in zip(ids, candidates):
        arr = np.asarray(c, dtype=float).reshape(-1)
        values.append(arr)
        owners.append(np.full(arr.size, i))
    if not values or sum(v.size for v in values) == 0:
        return np.zeros(0)
    v = np.concatenate(values)
    o = np.concatenate(owners)
    order = np.argsort(v, kind="stable")
    v, o = v[order], o[order]
    cuts = np.flatnonzero(np.diff(v) > tolerance) + 1
    need = math.ceil(m / 2)
    out = [
        float(np.median(cv)) for cv, co in zip(np.split(v, cuts), np.split(o, cuts)) if len(set(co)) >= need
    ]
    return np.array(out)


def per_demo_ae(boundaries: Sequence[np.ndarray], dt: float) -> np.ndarray:
    """AE_m = ‖τ^(m) − τ̄‖₂·Δt per demonstration (their sum is Eq 19)."""
    tau = np.stack([np.asarray(b, dtype=float).reshape(-1) for b in boundaries]) * dt
    out = np.linalg.norm(tau - tau.mean(axis=0), axis=1)
    total = alignment_error(boundaries, dt)
    if not math.isclose(float(out.sum()), total, rel_tol=1e-9, abs_tol=1e-12):  # pragma: no cover - invariant
        raise RuntimeError("per-demonstration AE does not add up to Eq 19")
    return out


def sanitise(boundaries: np.ndarray, n_samples: int) -> np.ndarray:
    """Boundaries made valid for semantic-time resampling: strictly increasing inside [1, T − 2].

    A decoder may end the last phase on the last sample (a boundary at T − 1) or give a phase a single sample;
    :mod:`core.alignment` needs every phase to span at least one sample interval, so such boundaries are moved by
    the minimum amount (one or two samples).  AE, F1 and AAR use the boundaries as reported; only SOD, GRE, jerk
    and CR, which resample phases, use the sanitised ones.
    """
    b = np.asarray(boundaries, dtype=np.int64).reshape(-1).copy()
    k = b.size
    if k == 0:
        return b
    if n_samples < k + 2:
        raise ConfigurationError(f"{n_samples} samples cannot hold {k} valid boundaries")
    b = np.clip(b, 1, n_samples - 2)
    for i in range(1, k):
        b[i] = max(b[i], b[i - 1] + 1)
    for i in range(k - 1, -1, -1):
        b[i] = min(b[i], n_samples - 2 - (k - 1 - i))
    return b


def _nodes(positions: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], n: int) -> np.ndarray:
    return np.stack(
        [resample_on_semantic_nodes(p, sanitise(b, np.shape(p)[0]), n) for p, b in zip(positions, boundaries)]
    )


def per_demo_sod(
    positions: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], *, nodes_per_phase: int = 50
) -> np.ndarray:
    """SOD_m: mean distance of demonstration m to each other one on the shared semantic nodes (mean = Eq 9)."""
    if len(positions) < 2:
        raise ConfigurationError("SOD needs at least two demonstrations")
    stack = _nodes(positions, boundaries, nodes_per_phase)  # (M, N·n, d)
    m = stack.shape[0]
    dist = np.zeros((m, m))
    for i in range(m):
        dist[i] = np.linalg.norm(stack - stack[i], axis=2).mean(axis=1)
    return dist.sum(axis=1) / (m - 1)


def template_reconstructions(
    positions: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], dt: float, *, nodes_per_phase: int = 50
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Leave-one-out template reconstruction of every demonstration; GRE_m and Jerk_m.

    Returns
    -------
    gre : ndarray (M,)
    jerk : ndarray (M,)
    reconstructions : list of ndarray (T_m, d)
    """
    if len(positions) < 2:
        raise ConfigurationError("the template needs at least two demonstrations")
    n = int(nodes_per_phase)
    stack = _nodes(positions, boundaries, n)
    total = stack.sum(axis=0)
    m = stack.shape[0]
    grid = np.linspace(0.0, 1.0, n)
    gre, jerk, recs = np.zeros(m), np.zeros(m), []
    for i, (p, b) in enumerate(zip(positions, boundaries)):
        template = (total - stack[i]) / (m - 1)
        pos = np.asarray(p, dtype=float)
        pos = pos[:, None] if pos.ndim == 1 else pos
        phase, s = semantic_time(pos.shape[0], sanitise(b, pos.shape[0]))
        rec = np.empty_like(pos)
        for k in np.unique(phase):
            sel = phase == k
            block = template[k * n : (k + 1) * n]
            for j in range(pos.shape[1]):
                rec[sel, j] = np.interp(s[sel], grid, block[:, j])
        gre[i] = reconstruction_error(pos, rec)
        jerk[i] = normalised_jerk(rec, dt)
        recs.append(rec)
    return gre, jerk, recs


def boundary_error(detected: Sequence[np.ndarray], truth: Sequence[np.ndarray], dt: float) -> np.ndarray:
    """Mean absolute boundary error |τ − τ_true|·Δt per demonstration (seconds), boundaries paired in order."""
    return np.array(
        [
            float(np.mean(np.abs(np.asarray(a, float) - np.asarray(b, float)))) * dt if np.size(b) else 0.0
            for a, b in zip(detected, truth)
        ]
    )


def pooled_f1(detected: Sequence[np.ndarray], truth: Sequence[np.ndarray], tolerance: float) -> float:
    """F1 with true positives, detections and references summed over demonstrations (one-to-one matching of
    :func:`core.metrics.boundary_scores` per demonstration)."""
    tp = nd = nr = 0
    for d, t in zip(detected, truth):
        s = boundary_scores(d, t, tolerance)
        tp, nd, nr = tp + s.true_positives, nd + s.n_detected, nr + s.n_reference
    p = tp / nd if nd else 1.0
    r = tp / nr if nr else 1.0
    return 2 * p * r / (p + r) if p + r > 0 else 0.0


def cpu_model() -> str:
    """The CPU model name (``lscpu``'s "Model name", read from /proc/cpuinfo) that every report prints beside its
    timings."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def parse_seeds(text: str) -> list[int]:
    """Seeds from a command line: comma-separated seeds or inclusive ranges, e.g. ``"0-7"`` or ``"0-2,5"``."""
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def rewrite_block(path: Path | str, begin: str, end: str, block: str) -> None:
    """Replace the text from the marker ``begin`` to the marker ``end`` (both included) in the file at ``path`` by
    ``block`` (which carries the markers itself): how every report rewrites its README block."""
    path = Path(path)
    text = path.read_text()
    if begin not in text or end not in text:
        raise ValueError(f"{path} has no {begin} … {end} block")
    a, b = text.index(begin), text.index(end) + len(end)
    path.write_text(text[:a] + block + text[b:])
