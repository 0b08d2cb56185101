"""Figures of the pipeline's stages, in the style of the paper's Fig. 2/10 (saliency and keyframes), Fig. 11
(physical vs semantic time), Fig. 13 (model-order selection) and Fig. 6 (aligned demos, conditioned samples, 2σ band).

matplotlib is imported lazily with the non-interactive Agg backend, so importing this module costs nothing and works
on a machine without a display.  Every function writes one PNG and returns its path.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_saliency", "plot_semantic_alignment", "plot_selection", "plot_skill", "plot_recurrent"]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_saliency(
    path: str | Path,
    t: np.ndarray,
    features: np.ndarray,
    names: Sequence[str],
    score: np.ndarray,
    keyframes: Any,
    positions: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """Fig. 2/10: normalised features, fused saliency, and the keyframes each step kept.

    Parameters
    ----------
    t : ndarray (T,)                Time in seconds.
    features : ndarray (T, 4)       Normalised feature streams.
    score : ndarray (T,)            Fused saliency (Eq 6).
    keyframes : Keyframes           From :func:`core.keyframes.extract_keyframes`.
    positions : ndarray (T, d), optional   Drawn in a first panel with the keyframes on it.
    """
    plt = _pyplot()
    rows = 3 if positions is not None else 2
    fig, axes = plt.subplots(rows, 1, figsize=(10, 2.6 * rows), sharex=False)
    ax_iter = iter(np.atleast_1d(axes))
    if positions is not None:
        ax = next(ax_iter)
        p = np.asarray(positions)
        for j in range(p.shape[1]):
            ax.plot(t, p[:, j], lw=1, label="xyz"[j] if j < 3 else f"p{j}")
        for k in keyframes.indices:
            ax.axvline(t[k], color="tab:green", lw=0.8, ls="--")
        ax.set_ylabel("position")
        ax.set_title(title or "trajectory and keyframes")
        ax.legend(loc="best", fontsize=8)
    ax = next(ax_iter)
    for j, name in enumerate(names):
        ax.plot(t, features[:, j], lw=0.9, label=name)
    ax.set_ylabel("normalised feature")
    ax.legend(loc="upper right", fontsize=8, ncol=len(names))
    ax.set_title("feature streams (Eq 2–5), min–max normalised")
    ax = next(ax_iter)
    ax.plot(t, score, color="black", lw=1.2, label="Score(t) (Eq 6)")
    ax.plot(t[keyframes.candidates], score[keyframes.candidates], ".", color="0.6", ms=5,
            label=f"quantile candidates (q*={keyframes.q_star})" if keyframes.q_star is not None else "extrema")
    ax.plot(t[keyframes.after_persistence], score[keyframes.after_persistence], "s", mfc="none",
            color="tab:blue", ms=6, label=f"persistence > α*={keyframes.alpha:.3g}")
    ax.plot(t[keyframes.indices], score[keyframes.indices], "x", color="tab:green", ms=9, mew=2,
            label=f"keyframes after NMS (w={keyframes.nms_window})")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("saliency")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_semantic_alignment(
    path: str | Path,
    times: Sequence[np.ndarray],
    speeds: Sequence[np.ndarray],
    boundaries: Sequence[np.ndarray],
    semantic: Sequence[np.ndarray],
) -> Path:
    """Fig. 11: speed against physical time (a) and against semantic time (b), boundaries dashed.

    Parameters
    ----------
    times : per demo ndarray (T_m,)          Physical time (s).
    speeds : per demo ndarray (T_m,)         Speed.
    boundaries : per demo ndarray (N-1,)     Sample indices where phases 2..N begin.
    semantic : per demo ndarray (T_m,)       Semantic time: phase index + in-phase fraction, in [0, N].
    """
    plt = _pyplot()
    fig, (a, b) = plt.subplots(2, 1, figsize=(10, 6))
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(times)))
    for m, (t, v, bnd, s) in enumerate(zip(times, speeds, boundaries, semantic)):
        a.plot(t, v, color=colors[m], lw=0.9)
        for k in bnd:
            a.axvline(t[int(k)], color=colors[m], ls="--", lw=0.6)
        b.plot(s, v, color=colors[m], lw=0.9)
    n_phases = len(boundaries[0]) + 1 if boundaries else 1
    for k in range(1, n_phases):
        b.axvline(k, color="black", ls="--", lw=0.8)
    a.set_title("(a) before alignment: speed vs physical time")
    a.set_xlabel("time (s)")
    a.set_ylabel("speed")
    b.set_title("(b) after HSMM alignment: speed vs semantic time (phase + in-phase fraction)")
    b.set_xlabel("semantic time")
    b.set_ylabel("speed")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_recurrent(
    path: str | Path,
    times: Sequence[np.ndarray],
    speeds: Sequence[np.ndarray],
    labels: Sequence[np.ndarray],
    reference: Sequence[np.ndarray] | None = None,
    names: Sequence[str] | None = None,
) -> Path:
    """Phases that recur (:func:`core.segmentation.segment_recurrent`): per demonstration, speed against time on
    bands coloured by the decoded kind of phase; ``reference`` boundaries (e.g. hand labels) as black ticks on top.

    Parameters
    ----------
    times, speeds : per demo ndarray (T_m,)      Time (s) and speed.
    labels : per demo ndarray (T_m,) int         Decoded kind of every sample.
    reference : per demo ndarray of int, optional  Sample indices of reference boundaries.
    names : per demo str, optional
    """
    from core.segmentation.recurrent import runs

    plt = _pyplot()
    n = len(times)
    fig, axes = plt.subplots(n, 1, figsize=(10, 1.9 * n + 0.6), squeeze=False)
    n_kinds = int(max(int(np.max(z)) for z in labels)) + 1
    colors = plt.cm.tab10(np.arange(n_kinds) % 10)
    for m, ax in enumerate(axes[:, 0]):
        t, v, z = np.asarray(times[m]), np.asarray(speeds[m]), np.asarray(labels[m])
        starts, ends = runs(z)
        for a, b in zip(starts, ends):
            ax.axvspan(t[a], t[min(b, t.size - 1)], color=colors[int(z[a])], alpha=0.25, lw=0)
        ax.plot(t, v, color="black", lw=0.8)
        if reference is not None:
            top = float(np.max(v)) if v.size else 1.0
            for k in reference[m]:
                ax.plot([t[int(k)]] * 2, [0.8 * top, top], color="black", lw=1.4)
        ax.set_ylabel("speed")
        ax.set_title(names[m] if names is not None else f"demonstration {m + 1}", fontsize=9, loc="left")
    handles = [plt.Rectangle((0, 0), 1, 1, color=colors[k], alpha=0.4) for k in range(n_kinds)]
    axes[0, 0].legend(handles, [f"kind {k}" for k in range(n_kinds)], ncol=n_kinds, fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)" + ("; black ticks: reference boundaries" if reference is not None else ""))
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_selection(path: str | Path, n_values: np.ndarray, ae_norm: np.ndarray, bic_norm: np.ndarray,
                   j: np.ndarray, best: int) -> Path:
    """Fig. 13: normalised AE, normalised BIC and J(N) = AE~ + BIC~, the chosen N* starred."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(n_values, ae_norm, "o-", label="AE~(N)")
    ax.plot(n_values, bic_norm, "s-", label="BIC~(N)")
    ax.plot(n_values, j, "k^-", label="J(N)")
    k = int(np.flatnonzero(np.asarray(n_values) == best)[0])
    ax.plot([best], [j[k]], "*", color="tab:red", ms=16, label=f"N* = {best}")
    ax.set_xlabel("number of phases N")
    ax.legend(fontsize=8)
    ax.set_title("model-order selection (Sec 3.10)")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_skill(
    path: str | Path,
    aligned: Sequence[np.ndarray],
    envelope: Any,
    samples: Sequence[np.ndarray] = (),
    conditioned_mean: np.ndarray | None = None,
    conditioned_t: np.ndarray | None = None,
    goal: np.ndarray | None = None,
    dims: Sequence[int] | None = None,
    labels: Sequence[str] = ("x", "y", "z"),
) -> Path:
    """Fig. 6: demos warped onto the mean durations (blue), 2σ band, conditioned samples (red) to a new goal.

    Parameters
    ----------
    aligned : per demo ndarray (T, d)     Demonstrations warped onto the envelope's time base.
    envelope : Envelope                   ``.t``, ``.mean``, ``.lower``, ``.upper``, ``.phase``.
    samples : sequence of ndarray (T', d) Trajectories drawn from the conditioned model.
    conditioned_mean : ndarray (T', d)    The conditioned mean, drawn on ``conditioned_t``.
    goal : ndarray (d,)                   Marked at the end of the time axis.
    """
    plt = _pyplot()
    d = envelope.mean.shape[1]
    dims = list(dims) if dims is not None else list(range(min(d, 3)))
    fig, axes = plt.subplots(len(dims), 1, figsize=(10, 2.6 * len(dims)), sharex=True)
    axes = np.atleast_1d(axes)
    t = envelope.t
    changes = np.flatnonzero(np.diff(envelope.phase)) + 1
    for ax, j in zip(axes, dims):
        ax.fill_between(t, envelope.lower[:, j], envelope.upper[:, j], color="tab:blue", alpha=0.2,
                        label="2σ band")
        for m, demo in enumerate(aligned):
            ax.plot(t[: len(demo)], demo[: len(t), j], color="tab:blue", lw=0.7, alpha=0.7,
                    label="aligned demos" if m == 0 else None)
        ax.plot(t, envelope.mean[:, j], color="navy", lw=1.5, label="mean")
        tc = conditioned_t if conditioned_t is not None else t
        for m, s in enumerate(samples):
            ax.plot(tc[: len(s)], s[:, j], color="tab:red", lw=0.6, alpha=0.5,
                    label="conditioned samples" if m == 0 else None)
        if conditioned_mean is not None:
            ax.plot(tc[: len(conditioned_mean)], conditioned_mean[:, j], color="darkred", lw=1.5,
                    label="conditioned mean")
        if goal is not None:
            ax.plot([tc[-1]], [goal[j]], "*", color="darkred", ms=14, label="new goal")
        for c in changes:
            ax.axvline(t[c], color="0.4", ls="--", lw=0.7)
        ax.set_ylabel(labels[j] if j < len(labels) else f"dim {j}")
    axes[0].legend(loc="best", fontsize=8, ncol=3)
    axes[-1].set_xlabel("time on the mean phase durations (s)")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
