"""Do explicit durations change the answer?  The HSMM against the geometric-duration HMM, everything else equal.

``python -m benchmarks.duration_study [--out docs/duration_study.json] [--test-seeds 2] [--entropy E] [--quick]``

Arms (each is :func:`core.segment` at the true N with the library defaults; only the ``duration`` option of the
HSMM, passed through ``segment(**hsmm_options)``, differs):

- ``hsmm`` — the default duration family of :class:`core.hsmm.HSMM` (``"gamma"``);
- ``hmm`` — ``duration="geometric"``: p_i(d) ∝ ρ_i^(d−1), the dwell law of an HMM with self-loop ρ_i.  It keeps
  the pipeline's shortest phase D_min and the truncation to D_min..D_max, so it is an HMM with a minimum dwell, the
  strictest "everything else equal" comparison;
- ``hmm-dmin1`` — geometric durations *and* ``min_duration=1``: no duration structure at all (a plain
  left-to-right HMM, up to the D_max truncation).  Shown beside, not part of the paired difference.

Situations (``SCENARIOS``):

- ``phased`` — every family of :mod:`benchmarks.domains.phased` (the suites the segmentation is reported on);
- ``twin-timing`` — ambiguous evidence: a task still → move → hold → hold → move → still whose two holds happen at
  the same place with nothing to tell them apart but timing (per-phase durations with a coefficient of variation of
  0.08 across demonstrations); the true boundary between the holds is the operator's switch instant;
- ``twin-cue`` — the same with a weak cue: the force channel's mean moves by half its noise σ at the switch;
- ``twin-cue-loose`` — ``twin-cue`` without dwell-time structure (CV 0.35): what the duration model can learn
  across demonstrations is what makes the difference, so the gain should shrink here;
- ``gaps`` — phased suites (still and work families) in which every demonstration loses one contiguous run of
  0.5–1.0 s of samples covering one of its boundaries (bridged by ``core.demos.prepare``'s linear interpolation,
  ``max_gap`` raised for both arms).

Scores per suite and arm: boundary F1@δ (δ = max(5 samples, 0.2 s), one-to-one matching, true positives,
detections and references pooled over the suite's demonstrations) at the documented instant (2 % / 98 % of a
transport covered; ``f1``) and at the other one (``f1_onset``), and the mean boundary error |τ − τ_true| in seconds
(boundaries paired in order, mean over the suite's boundaries; ``be_s``).  ``changed`` is the fraction of
boundaries the two main arms place more than δ apart; ``f1_viterbi`` and ``changed_viterbi`` are the same for each
arm's Viterbi boundaries before :mod:`core.boundaries` turns them into the documented instants (that rule
re-places every boundary of a transport from the positions alone, whatever the duration model said).  The paired
difference hsmm − hmm has one unit per suite; its 95 % interval is the BCa bootstrap of the mean
(:func:`benchmarks.stats.bca_ci`, 2000 resamples, seed 0).  ``emission_margin_median`` / ``duration_gain_median``
(:func:`boundary_margins`, HSMM arm) say why the answer does or does not change: the emission log-likelihood lost by
moving a Viterbi boundary by δ against what the fitted duration pmfs would gain by the same move.

Seeds: ``DEV_SEEDS`` of :mod:`benchmarks.domains.phased` and test seeds drawn when the study runs
(:func:`benchmarks.domains.phased.draw_test_seeds`, entropy written to the JSON so a run can be repeated); the
twin-hold scenarios are generated here from the same seeds (``TWIN_REPLICATES`` independent tasks per
seed).  Nothing in the pipeline was chosen on either.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import stats
from benchmarks.domains.phased import (
    DEV_SEEDS,
    FAMILIES,
    PhasedSuite,
    draw_test_seeds,
    move_progress,
    phased_suite,
)
from benchmarks.evaluation import cpu_model, pooled_f1
from core.demos import Demonstration
from core.metrics import boundary_tolerance

__all__ = [
    "ARMS",
    "SCENARIOS",
    "twin_hold_suite",
    "with_gap",
    "pooled_f1",
    "boundary_margins",
    "score_suite",
    "run",
    "markdown",
    "main",
]

ARMS: dict[str, dict[str, Any]] = {
    "hsmm": {},
    "hmm": {"duration": "geometric"},
    "hmm-dmin1": {"duration": "geometric", "min_duration": 1},
}
PAIR = ("hsmm", "hmm")
SCENARIOS = ("phased", "twin-timing", "twin-cue", "twin-cue-loose", "gaps")
GAP_FAMILIES = ("minjerk-still", "trapezoid-still", "asymmetric-still", "work-minjerk", "work-mixed")
GAP_SECONDS = (0.5, 1.0)
N_BOOT = 2000
TWIN_REPLICATES = 3  # one twin-hold suite per seed would give 2 test units; three tasks per seed give 6
TWINS = {"twin-timing": (0.0, 0.08), "twin-cue": (0.5, 0.08), "twin-cue-loose": (0.5, 0.35)}  # (cue σ, CV)


# ----------------------------------------------------------------------------------------------- situations


def twin_hold_suite(seed: int, *, cue: float, cv: float, name: str = "twin", replicate: int = 0) -> PhasedSuite:
    """still → move → hold → hold → move → still, the two holds at one place, split by timing (and ``cue``).

    Parameters
    ----------
    seed : int
    cue : float
        Shift of the force channel's mean at the hold → hold switch, in units of its noise σ (0: timing only).
    cv : float
        Coefficient of variation of every phase duration across demonstrations (task-level means drawn per seed).
    replicate : int
        Index of an independent task drawn from the same seed (the study runs ``TWIN_REPLICATES`` per seed).

    Ground truth: dwell → move at 2 % of the move covered, move → dwell at 98 % (as
    :mod:`benchmarks.domains.phased`), hold → hold at the switch instant; ``onsets`` at 0 % / 100 % and the switch.
    """
    rng = np.random.default_rng([seed, 7_919, int(round(1000 * cue)), int(round(1000 * cv)), replicate])
    rate = float(rng.uniform(30.0, 60.0))
    dt = 1.0 / rate
    kinds = ("still", "move", "hold", "hold", "move", "still")
    a = rng.uniform(-0.3, 0.3, size=3)
    b = a + rng.normal(size=3)
    b = a + (b - a) * rng.uniform(0.2, 0.5) / np.linalg.norm(b - a)
    c = b + rng.normal(size=3)
    c = b + (c - b) * rng.uniform(0.2, 0.5) / np.linalg.norm(c - b)
    means = np.array([rng.uniform(0.8, 1.6), rng.uniform(0.8, 1.4), rng.uniform(1.0, 2.0), rng.uniform(1.0, 2.0),
                      rng.uniform(0.8, 1.4), rng.uniform(0.8, 1.6)])
    profile = str(rng.choice(["minjerk", "trapezoid"]))
    shape = 0.0 if profile == "minjerk" else float(rng.uniform(0.15, 0.3))
    grid = np.linspace(0.0, 1.0, 4001)
    prog = move_progress(grid, profile, shape)
    s_start, s_end = float(np.interp(0.02, prog, grid)), float(np.interp(0.98, prog, grid))
    s_0 = float(grid[np.flatnonzero(prog > 1e-9)[0] - 1])
    s_1 = float(grid[np.flatnonzero(prog < 1 - 1e-9)[-1] + 1])
    sigma_f = 0.3
    n_demos = int(rng.integers(10, 15))
    demos, bounds, onsets = [], [], []
    for m in range(n_demos):
        k = 1.0 / cv**2
        durs = np.maximum(0.4, rng.gamma(k, means / k))
        edges = np.concatenate([[0.0], np.cumsum(durs)])
        n = int(np.floor(edges[-1] / dt)) + 1
        t = np.arange(n) * dt
        offset = rng.uniform(-0.1, 0.1, size=3)
        sites = [a + offset, b + offset, c + offset]
        pos = np.zeros((n, 3))
        force = np.zeros((n, 3))
        b_t: list[float] = []
        o_t: list[float] = []
        for i, kind in enumerate(kinds):
            lo, hi = edges[i], edges[i + 1]
            sel = (t >= lo) & (t < hi) if i < len(kinds) - 1 else t >= lo
            if kind == "move":
                p0, p1 = (sites[0], sites[1]) if i == 1 else (sites[1], sites[2])
                u = np.interp((t[sel] - lo) / (hi - lo), grid, prog)
                side = np.cross(p1 - p0, [0.0, 0.0, 1.0])
                side *= 0.2 * np.linalg.norm(p1 - p0) / max(np.linalg.norm(side), 1e-12)
                pos[sel] = p0 + u[:, None] * (p1 - p0) + np.sin(np.pi * u)[:, None] * side
                b_t += [lo + s_start * (hi - lo), lo + s_end * (hi - lo)]
                o_t += [lo + s_0 * (hi - lo), lo + s_1 * (hi - lo)]
            else:
                pos[sel] = sites[0] if i == 0 else sites[1] if kind == "hold" else sites[2]
                if i == 3:  # the second hold: the only difference is the (weak) force cue, if any
                    force[sel, 2] = cue * sigma_f
                    b_t.append(lo)
                    o_t.append(lo)
        order = np.argsort(b_t)
        bounds.append(np.array([np.searchsorted(t, b_t[j] - 1e-9) for j in order], dtype=np.int64))
        onsets.append(np.array([np.searchsorted(t, o_t[j] - 1e-9) for j in order], dtype=np.int64))
        sigma = float(rng.uniform(5e-4, 1.5e-3))
        meas = pos + rng.normal(scale=sigma, size=pos.shape)
        demos.append(Demonstration(meas, dt=dt, channels={"force": force + rng.normal(scale=sigma_f, size=(n, 3))},
                                   name=f"{name}-{seed}-{m}"))
    return PhasedSuite(name=f"{name}#{seed}.{replicate}", demos=tuple(demos), n_phases=len(kinds),
                       boundaries=tuple(bounds), onsets=tuple(onsets), dt=dt, kinds=kinds,
                       info=dict(seed=seed, cue=cue, cv=cv, rate=rate, replicate=replicate))


def with_gap(suite: PhasedSuite, seed: int, seconds: tuple[float, float] = GAP_SECONDS) -> tuple[PhasedSuite, int]:
    """The suite with one contiguous run of ``seconds`` (uniform range) of samples dropped in every demonstration.

    The run covers one boundary of the demonstration (chosen at random, the boundary at a random place inside the
    run); samples are set to NaN for a fixed-rate demonstration and removed for a timestamped one, so the uniform
    grid (and the ground truth on it) is unchanged.  Returns the new suite and the longest run in samples (the
    ``max_gap`` ``core.demos.prepare`` needs).
    """
    rng = np.random.default_rng([seed, 104_729])
    out, longest = [], 0
    for demo, b in zip(suite.demos, suite.boundaries):
        if demo.timestamps is None:
            t = np.arange(demo.positions.shape[0]) * float(demo.dt)  # type: ignore[arg-type]
        else:
            t = np.asarray(demo.timestamps, dtype=float)
        n_grid = int(round(t[-1] / suite.dt)) + 1
        length = int(round(float(rng.uniform(*seconds)) / suite.dt))
        centre = int(b[int(rng.integers(b.size))])
        start = int(np.clip(centre - int(rng.integers(1, length)), 1, n_grid - length - 2))
        t_lo, t_hi = start * suite.dt - 1e-9, (start + length) * suite.dt - 1e-9
        lost = (t >= t_lo) & (t < t_hi)
        lost[0] = lost[-1] = False
        longest = max(longest, length + 2)
        channels = {k: np.asarray(v, dtype=float).copy() for k, v in demo.channels.items()}
        if demo.timestamps is None:
            pos = demo.positions.copy()
            pos[lost] = np.nan
            for v in channels.values():
                v[lost] = np.nan
            out.append(Demonstration(pos, dt=demo.dt, channels=channels, name=demo.name))
        else:
            keep = ~lost
            out.append(Demonstration(demo.positions[keep], timestamps=t[keep],
                                     channels={k: v[keep] for k, v in channels.items()}, name=demo.name))
    gapped = PhasedSuite(name=f"{suite.name}+gap", demos=tuple(out), n_phases=suite.n_phases,
                         boundaries=suite.boundaries, onsets=suite.onsets, dt=suite.dt, kinds=suite.kinds,
                         info=dict(suite.info, gap_s=list(seconds)))
    return gapped, longest


# ----------------------------------------------------------------------------------------------- scoring


def _boundary_error(detected: Sequence[np.ndarray], truth: Sequence[np.ndarray], dt: float) -> float:
    err = np.concatenate([np.abs(np.asarray(d, float) - np.asarray(t, float)) for d, t in zip(detected, truth)])
    return float(err.mean() * dt) if err.size else 0.0


def boundary_margins(seg: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Why a duration model can or cannot move a boundary: for every Viterbi boundary of a
    :class:`core.segmentation.Segmentation`, the emission evidence against moving it by δ and what the fitted
    duration pmfs would gain by that move.

    With r the model's decimation and s = max(1, round(δ / r)) model steps, boundary k between phases k and k + 1
    at step b: the emission margin is min(Σ_{t∈[b−s, b)} log e_k(o_t) − log e_{k+1}(o_t),
    Σ_{t∈[b, b+s)} log e_{k+1}(o_t) − log e_k(o_t)) — the log-likelihood lost by relabelling s samples either way —
    and the duration gain is
    max over both moves of log p_k(d_k ∓ s) + log p_{k+1}(d_{k+1} ± s) − log p_k(d_k) − log p_{k+1}(d_{k+1}).
    ``net`` is max over the two moves of (duration gain − emission loss) of the *same* move: the Viterbi path is
    optimal, so it is ≤ 0 for every boundary (a check of the decoding, tested).  Returns (margins, gains, net) in
    nats, one entry per boundary of every demonstration.
    """
    model = seg.model
    r = int(model.decimation_)
    log_dur = model.duration_.log_pmf()
    d_max = log_dur.shape[1]
    step = max(1, int(round(boundary_tolerance(seg.inputs.dt) / r)))
    margins, gains, net = [], [], []
    for X, path in zip(seg.inputs.observations(seg.weights), seg.alignment.paths):
        n_blocks = -(-X.shape[0] // r)
        pad = np.concatenate([X, np.repeat(X[-1:], n_blocks * r - X.shape[0], axis=0)])
        full = X.shape[0] // r  # block means as the model saw them (the last, partial block its own mean)
        Xd = pad.reshape(n_blocks, r, X.shape[1]).mean(axis=1)
        if full < n_blocks:
            Xd[-1] = X[full * r :].mean(axis=0)
        log_e = model.emission_.log_prob(Xd)
        b = np.asarray(path.boundaries, dtype=np.int64) // r  # decimated boundaries are multiples of r
        d = np.diff(np.concatenate([[0], b, [n_blocks]]))

        def log_p(k: int, dk: int) -> float:
            return float(log_dur[k, dk - 1]) if 1 <= dk <= d_max else -math.inf

        for k, bk in enumerate(b):
            lo, hi = max(bk - step, 0), min(bk + step, log_e.shape[0])
            base = log_p(k, d[k]) + log_p(k + 1, d[k + 1])
            # (emission loss, duration gain) of moving the boundary s steps earlier, then s steps later
            moves = [
                (float(np.sum(log_e[lo:bk, k] - log_e[lo:bk, k + 1])),
                 log_p(k, d[k] - (bk - lo)) + log_p(k + 1, d[k + 1] + (bk - lo)) - base),
                (float(np.sum(log_e[bk:hi, k + 1] - log_e[bk:hi, k])),
                 log_p(k, d[k] + (hi - bk)) + log_p(k + 1, d[k + 1] - (hi - bk)) - base),
            ]
            margins.append(min(loss for loss, _ in moves))
            gains.append(max(gain for _, gain in moves))
            net.append(max(gain - loss for loss, gain in moves))
    return np.array(margins), np.array(gains), np.array(net)


def score_suite(suite: PhasedSuite, *, max_gap: int | None = None, seed: int = 0) -> dict[str, Any]:
    """Every arm of ``ARMS`` on one suite: F1 at both instants, boundary error, time, and how often the main two
    arms disagree."""
    from core import segment

    tol = boundary_tolerance(suite.dt)
    prep = {"max_gap": int(max_gap)} if max_gap is not None else None
    row: dict[str, Any] = {}
    found: dict[str, list[np.ndarray]] = {}
    viterbi: dict[str, list[np.ndarray]] = {}
    for arm, options in ARMS.items():
        t0 = time.perf_counter()
        seg = segment(list(suite.demos), n_phases=suite.n_phases, random_state=seed, preprocess_options=prep,
                      **options)
        row[f"{arm}_seconds"] = time.perf_counter() - t0
        found[arm] = [np.asarray(b, dtype=np.int64) for b in seg.boundaries]
        viterbi[arm] = [np.asarray(b, dtype=np.int64) for b in seg.alignment.boundaries]
        row[f"{arm}_f1"] = pooled_f1(seg.boundaries, suite.boundaries, tol)
        row[f"{arm}_f1_onset"] = pooled_f1(seg.onsets, suite.onsets, tol)
        row[f"{arm}_be_s"] = _boundary_error(seg.boundaries, suite.boundaries, suite.dt)
        row[f"{arm}_f1_viterbi"] = pooled_f1(seg.alignment.boundaries, suite.boundaries, tol)
        row[f"{arm}_duration_means_s"] = [round(d.mean_s, 4) for d in seg.durations]
        if arm == PAIR[0]:
            margin, gain, net = boundary_margins(seg)
            row["emission_margin_median"] = float(np.median(margin))
            row["duration_gain_median"] = float(np.median(gain))
            row["viterbi_improvable"] = float(np.mean(net > 1e-9))
    a, b = PAIR
    diff = np.concatenate([np.abs(x - y) for x, y in zip(found[a], found[b])])
    row["changed"] = float(np.mean(diff > tol)) if diff.size else 0.0
    row["changed_any"] = float(np.mean(diff > 0)) if diff.size else 0.0
    diff = np.concatenate([np.abs(x - y) for x, y in zip(viterbi[a], viterbi[b])])
    row["changed_viterbi"] = float(np.mean(diff > tol)) if diff.size else 0.0
    return row


# ----------------------------------------------------------------------------------------------- the study


def _suites(scenario: str, seed: int) -> list[tuple[str, PhasedSuite, int | None]]:
    if scenario == "phased":
        return [(fam, phased_suite(fam, seed), None) for fam in FAMILIES]
    if scenario in TWINS:
        cue, cv = TWINS[scenario]
        return [
            (f"{scenario}.{k}", twin_hold_suite(seed, cue=cue, cv=cv, name=scenario, replicate=k), None)
            for k in range(TWIN_REPLICATES)
        ]
    if scenario == "gaps":
        out = []
        for fam in GAP_FAMILIES:
            gapped, longest = with_gap(phased_suite(fam, seed), seed)
            out.append((f"{fam}+gap", gapped, longest))
        return out
    raise ValueError(f"unknown scenario {scenario!r}; use one of {SCENARIOS}")


def _paired(rows: Sequence[dict[str, Any]], metric: str) -> dict[str, Any]:
    a, b = PAIR
    x = np.array([r[f"{a}_{metric}"] for r in rows], dtype=float)
    y = np.array([r[f"{b}_{metric}"] for r in rows], dtype=float)
    d = x - y
    lo, hi = stats.bca_ci(d, n_resamples=N_BOOT, seed=0) if d.size >= 2 else (math.nan, math.nan)
    return {
        "n": int(d.size),
        a: float(x.mean()) if x.size else math.nan,
        b: float(y.mean()) if y.size else math.nan,
        "difference": float(d.mean()) if d.size else math.nan,
        "ci95": [lo, hi],
        "n_positive": int(np.sum(d > 0)),  # suites where hsmm − hmm > 0 (better F1, but a larger error)
        "n_negative": int(np.sum(d < 0)),
    }


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per arm mean F1 / BE and the paired hsmm − hmm differences with their bootstrap CIs, over ``rows``."""
    out: dict[str, Any] = {"n_suites": len(rows)}
    for arm in ARMS:
        keys = ("f1", "f1_onset", "f1_viterbi", "be_s", "seconds")
        out[arm] = {k: float(np.mean([r[f"{arm}_{k}"] for r in rows])) for k in keys}
    out["f1_difference"] = _paired(rows, "f1")
    out["be_difference_s"] = _paired(rows, "be_s")
    out["changed"] = float(np.mean([r["changed"] for r in rows]))
    out["changed_any"] = float(np.mean([r["changed_any"] for r in rows]))
    out["changed_viterbi"] = float(np.mean([r["changed_viterbi"] for r in rows]))
    for key in ("emission_margin_median", "duration_gain_median"):
        out[key] = float(np.median([r[key] for r in rows]))
    out["viterbi_improvable"] = float(np.mean([r["viterbi_improvable"] for r in rows]))
    return out


def _code_version() -> dict[str, Any]:
    """The git commit the study ran on and whether core/ or benchmarks/ had uncommitted changes (provenance)."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "core", "benchmarks"], cwd=root,
                               capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "uncommitted": None}
    return {"commit": commit.stdout.strip(), "uncommitted": [ln[3:] for ln in dirty.stdout.splitlines()]}


def run(
    n_test_seeds: int = 2,
    entropy: int | None = None,
    *,
    scenarios: Sequence[str] = SCENARIOS,
    dev_seeds: Sequence[int] = DEV_SEEDS,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Every figure of the study as a JSON-able dict (rows per suite, summaries per scenario and split)."""
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    t_start = time.perf_counter()
    version = _code_version()
    test_seeds, used_entropy = draw_test_seeds(n_test_seeds, entropy=entropy)
    rows: list[dict[str, Any]] = []
    for scenario in scenarios:
        for split, seeds in (("dev", list(dev_seeds)), ("test", test_seeds)):
            for seed in seeds:
                for label, suite, max_gap in _suites(scenario, int(seed)):
                    row: dict[str, Any] = dict(scenario=scenario, suite=label, split=split, seed=int(seed),
                                               n_phases=suite.n_phases, n_demos=len(suite.demos),
                                               rate_hz=round(1.0 / suite.dt, 3))
                    row.update(score_suite(suite, max_gap=max_gap, seed=0))
                    rows.append(row)
                    log(f"{scenario:15s} {split:4s} {label:22s} seed {seed:>10d} N={suite.n_phases}  "
                        + "  ".join(f"{arm} F1 {row[f'{arm}_f1']:.3f} BE {row[f'{arm}_be_s']:.3f}s" for arm in ARMS)
                        + f"  changed {row['changed']:.2f}")
    summary: dict[str, Any] = {}
    for scenario in scenarios:
        summary[scenario] = {}
        for split in ("dev", "test"):
            sub = [r for r in rows if r["scenario"] == scenario and r["split"] == split]
            if sub:
                summary[scenario][split] = summarise(sub)
    return dict(cpu=cpu_model(), python=platform.python_version(), code=version, test_entropy=used_entropy,
                test_seeds=test_seeds, dev_seeds=[int(s) for s in dev_seeds], arms=ARMS, pair=list(PAIR),
                n_bootstrap=N_BOOT, wall_s=time.perf_counter() - t_start, rows=rows, summary=summary)


def _ci(p: dict[str, Any], digits: int = 3, scale: float = 1.0) -> str:
    lo, hi = p["ci95"]
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{p['difference'] * scale:+.{digits}f}"
    return f"{p['difference'] * scale:+.{digits}f} [{lo * scale:+.{digits}f}, {hi * scale:+.{digits}f}]"


def markdown(report: dict[str, Any]) -> str:
    """The study's table, generated from a report (test seeds, dev seeds beside)."""
    lines = [
        f"HSMM (gamma durations) vs HMM (geometric durations, same D_min), true N; CPU {report['cpu']}; test seeds "
        f"{report['test_seeds']} (entropy {report['test_entropy']}), dev seeds {report['dev_seeds']}; code "
        f"{(report.get('code') or {}).get('commit')}.",
        "",
        "| situation | split | suites | F1 HSMM | F1 HMM | F1 HMM D_min=1 | ΔF1 [95 % CI] | BE HSMM (s) | BE HMM (s) "
        "| ΔBE (s) [95 % CI] | boundaries moved > δ (Viterbi) | emission margin / duration gain at ±δ (nats) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scenario, splits in report["summary"].items():
        for split in ("test", "dev"):
            s = splits.get(split)
            if s is None:
                continue
            lines.append(
                f"| {scenario} | {split} | {s['n_suites']} | {s['hsmm']['f1']:.3f} | {s['hmm']['f1']:.3f} | "
                f"{s['hmm-dmin1']['f1']:.3f} | {_ci(s['f1_difference'])} | {s['hsmm']['be_s']:.3f} | "
                f"{s['hmm']['be_s']:.3f} | {_ci(s['be_difference_s'])} | {100 * s['changed']:.1f} % "
                f"({100 * s['changed_viterbi']:.1f} %) | {s['emission_margin_median']:.1f} / "
                f"{s['duration_gain_median']:+.2f} |"
            )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.duration_study", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/duration_study.json"))
    parser.add_argument("--test-seeds", type=int, default=2)
    parser.add_argument("--entropy", type=int, default=None, help="repeat an earlier run's test seeds")
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    parser.add_argument("--quick", action="store_true", help="one dev seed, one test seed")
    parser.add_argument("--markdown", action="store_true", help="print the table of --out and exit")
    args = parser.parse_args(list(argv) if argv is not None else None)
    if args.markdown:
        print(markdown(json.loads(args.out.read_text())))
        return 0
    report = run(1 if args.quick else args.test_seeds, args.entropy, scenarios=args.scenarios,
                 dev_seeds=DEV_SEEDS[:1] if args.quick else DEV_SEEDS)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(markdown(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
