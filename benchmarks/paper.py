"""The paper's Section 3 re-run on simulated suites and real labelled data: ``REPORT.md`` plus figures.

``python -m benchmarks.paper [--quick | --smoke] [--out DIR] [--seed S]`` writes ``DIR/REPORT.md``,
``DIR/results.json`` and the PNG figures (Fig. 2, 10, 11, 12, 13, 14 equivalents).

What is computed (every number of ours comes from this run; the paper's numbers are typed in only as the
clearly labelled reference columns ``PAPER_*`` below):

- Table 2 — runtime of our pipeline on each suite (front-end per demonstration, HSMM EM, Viterbi, CMA-ES
  calibration, end-to-end, peak RSS), plus the other engineers' profilers (``benchmarks.profile_*``) if present.
- Tables 3–5 — every method of Sec 3.4, and the peers that are not in the paper (``PEERS``: ruptures KernelCPD
  and Dynp per demonstration with N − 1 change points, PELT with a BIC-type penalty, a plain left-to-right
  hmmlearn GaussianHMM), on UAV-Sim, AV-Sim and Manip-Sim: SOD, AE, GRE, TCR, AAR, jerk, CR, F1@δ on the raw
  detections and on exactly N − 1 boundaries, and the boundary error against the simulator's ground truth; paired
  tests of the full method against each of them (Shapiro–Wilk + Levene → paired t or Wilcoxon), Holm–Bonferroni,
  Cohen's d, BCa 95 % CIs.
- Table 6 — the ablations on UAV-Sim (relative change vs the full method).
- Table 7 — AV-Sim under t^0.8, t^1.2 warps, σ = 0.05 m noise and 20 % drops, every method re-run end to end.
- Table A1 — leave-one-subject-out selection of N by AE-only, BIC-only and the joint criterion.
- Table A2 — the synthetic stress test (2 and 3 segments), 80/20 split.
- Real data — boundary F1@δ (raw and N − 1) against the ICSC-HMM hand labels for every method.

``results.json`` holds every figure the tables are made of (per-demonstration metrics, tests, Table 2 timings and
peak RSS, the CPU model, the verdicts); ``tests/test_paper_quick.py`` checks that the tables' F1 cells are its means.

Conventions (also printed in the report): see :func:`_conventions`.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import platform
import resource
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import evaluation as ev
from benchmarks import realdata, stats
from benchmarks.baselines.base import Detection
from benchmarks.baselines.bocpd import bocpd_detector
from benchmarks.baselines.changepoint import dynp_detector, kernelcpd_detector
from benchmarks.baselines.dtw import dtw_sod
from benchmarks.baselines.gaussian_hmm import gaussian_hmm_detector
from benchmarks.baselines.hmm import ABLATIONS, learn_weights, pipeline_detector
from benchmarks.baselines.pelt import pelt_detector
from benchmarks.baselines.threshold import curvature_quantile, equal_weights
from benchmarks.domains import (
    DomainData,
    add_noise,
    av,
    drop_samples,
    manip,
    split_indices,
    stress,
    time_warp,
    uav,
)
from core.alignment import resample_on_semantic_nodes, semantic_time
from core.demos import PreparedDemonstration, prepare
from core.metrics import boundary_scores, boundary_tolerance, coverage_rate
from core.primitives.promp import ProMP
from core.segmentation import (
    DEFAULT_OBSERVATION,
    EQUAL_WEIGHTS,
    SegmentationInputs,
    build_inputs,
    keyframe_boundaries,
    refined_onsets,
)
from core.segmentation.pipeline import SELECTION_COVARIANCE, SELECTION_RULE
from core.selection import select_n_phases

__all__ = ["main", "Profile", "PROFILES", "run"]

log = logging.getLogger("benchmarks.paper")

# ----------------------------------------------------------------------------------------------- the paper's values
# Reference values typed in from the paper (Tables 2–7, A1, A2).  They are printed beside ours, never used in a
# computation.
PAPER_METRICS = ("SOD", "AE", "GRE", "TCR", "AAR", "Jerk", "CR")
PAPER_TABLES: dict[str, dict[str, tuple[str, ...]]] = {
    "UAV-Sim": {
        "Curvature + quantile": (
            "0.081 ± 0.019",
            "0.55 ± 0.11",
            "0.124 ± 0.027",
            "34.9 ± 4.8",
            "68.1 ± 6.0",
            "1.22 ± 0.10",
            "–",
        ),
        "Multi-feat (equal), no TDA/NMS": (
            "0.071 ± 0.017",
            "0.47 ± 0.10",
            "0.110 ± 0.023",
            "41.8 ± 5.1",
            "73.8 ± 5.7",
            "1.16 ± 0.08",
            "–",
        ),
        "Multi-feat + TDA/NMS + HMM": (
            "0.060 ± 0.014",
            "0.41 ± 0.09",
            "0.098 ± 0.019",
            "54.6 ± 4.3",
            "81.0 ± 4.8",
            "1.08 ± 0.07",
            "–",
        ),
        "BOCPD": (
            "0.064 ± 0.016",
            "0.46 ± 0.12",
            "0.105 ± 0.022",
            "51.0 ± 4.6",
            "78.3 ± 5.4",
            "1.14 ± 0.08",
            "–",
        ),
        "Ours: w* + TDA/NMS + HSMM + ProMP": (
            "0.045 ± 0.012",
            "0.28 ± 0.07",
            "0.082 ± 0.018",
            "55.0 ± 4.0",
            "88.7 ± 4.2",
            "1.00 ± 0.06",
            "94.9 ± 2.6",
        ),
    },
    "AV-Sim": {
        "Curvature + quantile": (
            "0.172 ± 0.030",
            "0.70 ± 0.14",
            "0.247 ± 0.041",
            "32.7 ± 5.2",
            "66.0 ± 6.7",
            "1.18 ± 0.09",
            "–",
        ),
        "Multi-feat (equal), no TDA/NMS": (
            "0.160 ± 0.029",
            "0.63 ± 0.12",
            "0.231 ± 0.038",
            "39.5 ± 5.0",
            "71.6 ± 6.1",
            "1.14 ± 0.08",
            "–",
        ),
        "Multi-feat + TDA/NMS + HMM": (
            "0.148 ± 0.027",
            "0.55 ± 0.11",
            "0.214 ± 0.035",
            "47.4 ± 4.7",
            "78.8 ± 5.4",
            "1.08 ± 0.07",
            "–",
        ),
        "Ours: w* + TDA/NMS + HSMM + ProMP": (
            "0.112 ± 0.022",
            "0.37 ± 0.08",
            "0.191 ± 0.033",
            "47.5 ± 4.6",
            "86.3 ± 5.0",
            "1.00 ± 0.06",
            "95.1 ± 2.5",
        ),
    },
    "Manip-Sim": {  # SOD / GRE in mm, no jerk / CR columns in the paper
        "Curvature + quantile": (
            "1.12 ± 0.27",
            "0.33 ± 0.09",
            "1.02 ± 0.19",
            "30.0 ± 4.8",
            "65.3 ± 6.3",
            "",
            "",
        ),
        "Multi-feat (equal), no TDA/NMS": (
            "0.94 ± 0.24",
            "0.28 ± 0.08",
            "0.86 ± 0.16",
            "33.0 ± 5.0",
            "69.1 ± 5.8",
            "",
            "",
        ),
        "Multi-feat + TDA/NMS + HMM": (
            "0.87 ± 0.22",
            "0.29 ± 0.08",
            "0.91 ± 0.17",
            "35.1 ± 5.1",
            "70.0 ± 5.7",
            "",
            "",
        ),
        "BOCPD": ("0.98 ± 0.25", "0.31 ± 0.09", "1.05 ± 0.20", "45.0 ± 5.6", "71.9 ± 5.4", "", ""),
        "Ours: w* + TDA/NMS + HSMM + ProMP": (
            "0.72 ± 0.18",
            "0.24 ± 0.07",
            "0.79 ± 0.15",
            "49.2 ± 4.8",
            "83.4 ± 5.1",
            "",
            "",
        ),
    },
}
PAPER_TABLE2 = {
    "UAV-Sim": "M 24, T 2900, N 6, D_max 200; t_sal 34 ms; t_fb/t_M 3.2 s/0.9 s; I 14; t_vit 120 ms; "
    "CMA-ES 0.68 s × 24; end-to-end 75 s; RSS 610 MB",
    "AV-Sim": "M 32, T 1800, N 6, D_max 120; t_sal 19 ms; t_fb/t_M 1.8 s/0.5 s; I 12; t_vit 80 ms; "
    "CMA-ES 0.42 s × 22; end-to-end 38 s; RSS 520 MB",
    "Manip-Sim": "M 20, T 2500, N 5, D_max 150; t_sal 27 ms; t_fb/t_M 2.4 s/0.6 s; I 15; t_vit 95 ms; "
    "CMA-ES 0.55 s × 24; end-to-end 59 s; RSS 580 MB",
}
PAPER_TABLE6 = {
    "No TDA (NMS only)": ("+12.3", "+9.6", "+6.7", "−9.4", "−5.8"),
    "No NMS (TDA only)": ("+9.2", "+21.1", "+7.3", "−3.7", "−6.1"),
    "Fixed equal weights (no w*)": ("+18.6", "+14.4", "+9.1", "−1.1", "−7.7"),
    "HMM in place of HSMM": ("+23.5", "+31.2", "+17.5", "≈ 0", "−8.5"),
}
PAPER_TABLE7 = {
    "t ↦ t^0.8": ("0.61", "0.39", "−36%"),
    "t ↦ t^1.2": ("0.58", "0.38", "−34%"),
    "noise σ = 0.05 m": ("0.57", "0.40", "−30%"),
    "20% random drop": ("0.63", "0.41", "−35%"),
}
#: Table A1/A2 selectors: the paper's three (AE-only, BIC-only, Joint = argmin J(N)) and core.segment's default,
#: the effective-sample BIC of a diagonal-covariance sweep (not in the paper).
SELECTORS = ("AE-only", "BIC-only", "Joint", "BIC_eff")

PAPER_TABLEA1 = {
    "UAV-Sim": {
        "AE-only": ("7", "0.33 ± 0.08", "0.091 ± 0.020 m", "93.8 ± 2.7"),
        "BIC-only": ("4", "0.36 ± 0.09", "0.088 ± 0.019 m", "94.6 ± 2.4"),
        "Joint": ("6", "0.30 ± 0.07", "0.086 ± 0.019 m", "95.1 ± 2.2"),
    },
    "AV-Sim": {
        "AE-only": ("7", "0.43 ± 0.09", "0.202 ± 0.036 m", "93.9 ± 2.8"),
        "BIC-only": ("4", "0.46 ± 0.09", "0.199 ± 0.035 m", "94.7 ± 2.6"),
        "Joint": ("6", "0.39 ± 0.08", "0.196 ± 0.034 m", "95.0 ± 2.5"),
    },
    "Manip-Sim": {
        "AE-only": ("6", "0.27 ± 0.08", "0.86 ± 0.17 mm", "94.1 ± 2.6"),
        "BIC-only": ("4", "0.29 ± 0.08", "0.84 ± 0.16 mm", "94.8 ± 2.4"),
        "Joint": ("6", "0.25 ± 0.07", "0.83 ± 0.16 mm", "95.2 ± 2.6"),
    },
}
PAPER_TABLEA2 = {
    "2seg": {
        "AE-only": ("3", "0.070 ± 0.014"),
        "BIC-only": ("2", "0.062 ± 0.012"),
        "Joint": ("2", "0.051 ± 0.011"),
    },
    "3seg": {
        "AE-only": ("4", "0.084 ± 0.017"),
        "BIC-only": ("2", "0.091 ± 0.018"),
        "Joint": ("3", "0.063 ± 0.013"),
    },
}

OURS = "Ours: w* + TDA/NMS + HSMM + ProMP"
OURS_ONSETS = "Ours + onset refinement (not in the paper)"
HMM = "Multi-feat + TDA/NMS + HMM"
PAPER_BASELINES = ("Curvature + quantile", "Multi-feat (equal), no TDA/NMS", "BOCPD", HMM)
PEERS = ("KernelCPD (rbf)", "Dynp (l2)", "PELT", "GaussianHMM (hmmlearn)")  # not in the paper (issue 12)
BASELINES = (*PAPER_BASELINES, *PEERS)


# ----------------------------------------------------------------------------------------------- profiles


@dataclass(frozen=True)
class Profile:
    """Sizes of one run.  ``full`` is the paper's scale; ``quick`` and ``smoke`` shrink the suites."""

    name: str
    uav: dict[str, Any]
    av: dict[str, Any]
    manip: dict[str, Any]
    stress_n: int
    stress_rate: float
    n_values: tuple[int, ...]
    calibration: dict[str, Any]
    loso_folds: int | None
    bootstrap: int
    dtw_stride: int
    realdata_max_samples: int | None
    hsmm: dict[str, Any] = field(default_factory=dict)


PROFILES = {
    "full": Profile(
        "full",
        dict(),
        dict(),
        dict(),
        50,
        50.0,
        (2, 3, 4, 5, 6, 7, 8),
        {"max_evaluations": 40, "max_generations": 5},
        None,
        1000,
        2,
        None,
    ),
    "quick": Profile(
        "quick",
        dict(n_subjects=3, demos_per_subject=2, rate=50.0),
        dict(n_subjects=4, demos_per_subject=2),
        dict(n_subjects=3, demos_per_subject=2, rate=50.0),
        16,
        25.0,
        (2, 3, 4, 5, 6, 7, 8),
        {"max_evaluations": 8, "max_generations": 1},
        2,
        1000,
        2,
        2000,
    ),
    "smoke": Profile(
        "smoke",
        dict(n_subjects=2, demos_per_subject=2, rate=25.0),
        dict(n_subjects=2, demos_per_subject=2),
        dict(n_subjects=2, demos_per_subject=2, rate=25.0),
        10,
        20.0,
        (2, 3, 4, 6),
        {"max_evaluations": 4, "max_generations": 1},
        2,
        200,
        2,
        800,
        {"n_init": 1, "max_iter": 15},
    ),
}


# ----------------------------------------------------------------------------------------------- running methods


@dataclass
class SuiteRun:
    """All methods on one suite."""

    data: DomainData
    prepared: list[PreparedDemonstration]
    inputs: SegmentationInputs
    detections: dict[str, Detection]
    metrics: dict[str, dict[str, np.ndarray]]
    timings: dict[str, Any]
    weights: np.ndarray
    calibration: Any = None


def _timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def with_refined_onsets(det: Detection, prepared: Sequence[PreparedDemonstration]) -> Detection:
    """The full method's boundaries moved to the movement onsets/ends by :func:`core.onsets.refine_onsets`."""
    bounds = refined_onsets(prepared, det.boundaries)
    return Detection(OURS_ONSETS, bounds, [b.copy() for b in bounds], det.keyframes, dict(det.extra))


def run_methods(
    data: DomainData,
    profile: Profile,
    *,
    seed: int,
    ablations: bool = False,
    signal_baselines: bool = True,
    full_metrics: bool = True,
) -> SuiteRun:
    """Every method of Sec 3.4 (and optionally the Table 6 ablations) on one suite, with timings.

    With ``full_metrics=False`` only F1@δ is evaluated (real data; works for a single demonstration, where w* cannot
    be learned — SOD needs two — and equal weights are used).
    """
    n = data.n_phases
    prepared = prepare(data.demos, dt=data.dt)
    inputs, t_inputs = _timed(lambda: build_inputs(prepared))
    dets: dict[str, Detection] = {}
    timings: dict[str, Any] = {"build_inputs_s": t_inputs}
    if signal_baselines:
        for fn in (curvature_quantile, equal_weights, bocpd_detector, pelt_detector, kernelcpd_detector, dynp_detector):
            det, t = _timed(lambda fn=fn: fn(prepared, n))
            dets[det.name] = det
            timings[f"{det.name}_s"] = t
        det, t = _timed(lambda: gaussian_hmm_detector(inputs, n, random_state=seed))
        dets[det.name] = det
        timings[f"{det.name}_s"] = t
    hsmm = dict(profile.hsmm, random_state=seed)
    det, t = _timed(
        lambda: pipeline_detector(inputs, n, weights=None, duration="geometric", name=HMM, **hsmm)
    )
    dets[HMM] = det
    timings["hmm_s"] = t
    calibration = None
    w, t_cal = EQUAL_WEIGHTS.copy(), 0.0
    if len(prepared) >= 2:
        (w, calibration), t_cal = _timed(
            lambda: learn_weights(
                inputs, n, random_state=seed, hsmm_options=dict(profile.hsmm) or None, **profile.calibration
            )
        )
    timings["calibration_s"] = t_cal
    det, t = _timed(lambda: pipeline_detector(inputs, n, weights=w, duration="gamma", name=OURS, **hsmm))
    dets[OURS] = det
    timings["full_align_s"] = t
    dets[OURS_ONSETS], timings["onset_refinement_s"] = _timed(lambda: with_refined_onsets(det, prepared))
    if ablations:
        for label, switch in ABLATIONS.items():
            ww = EQUAL_WEIGHTS if switch.get("weights") == "equal" else w
            d, t = _timed(
                lambda switch=switch, ww=ww, label=label: pipeline_detector(
                    inputs,
                    n,
                    weights=ww,
                    duration=switch.get("duration", "gamma"),
                    keyframe_options=switch.get("keyframe_options"),
                    name=label,
                    **hsmm,
                )
            )
            dets[label] = d
            timings[f"{label}_s"] = t
    if full_metrics:
        metrics = {name: evaluate(d, prepared, data, profile) for name, d in dets.items()}
    else:
        tol = boundary_tolerance(data.dt)
        metrics = {
            name: {
                "F1": np.array([boundary_scores(c, g, tol).f1 for c, g in zip(d.candidates, data.boundaries)]),
                "F1 (N−1)": np.array([boundary_scores(b, g, tol).f1 for b, g in zip(d.boundaries, data.boundaries)]),
            }
            for name, d in dets.items()
        }
    return SuiteRun(data, prepared, inputs, dets, metrics, timings, w, calibration)


# ----------------------------------------------------------------------------------------------- metrics


def loo_coverage(
    positions: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], *, n_basis: int = 12, stride: int = 1
) -> np.ndarray:
    """CR_m: 2σ coverage of demonstration m by per-phase ProMPs fitted on the other demonstrations.

    The band is the ProMP predictive band of a new demonstration (``std(predictive=True)``), evaluated at
    demonstration m's own semantic time; coverage is averaged per segment and length-weighted
    (:func:`core.metrics.coverage_rate` with ``segments``).
    """
    m = len(positions)
    sem = [semantic_time(p.shape[0], ev.sanitise(b, p.shape[0])) for p, b in zip(positions, boundaries)]
    n_phases = int(np.asarray(boundaries[0]).size) + 1
    out = np.full(m, np.nan)
    if m < 3:
        return out
    for i in range(m):
        y_i = positions[i][::stride]
        ph_i, s_i = sem[i][0][::stride], sem[i][1][::stride]
        mean = np.empty_like(y_i)
        std = np.empty_like(y_i)
        for k in range(n_phases):
            s_list, y_list = [], []
            for j in range(m):
                if j == i:
                    continue
                sel = sem[j][0] == k
                if sel.sum() >= 2:
                    s_list.append(sem[j][1][sel][::stride] if (sel.sum() // stride) >= 2 else sem[j][1][sel])
                    y_list.append(
                        positions[j][sel][::stride] if (sel.sum() // stride) >= 2 else positions[j][sel]
                    )
            sel_i = ph_i == k
            if not sel_i.any():
                continue
            if len(s_list) < 2:
                mean[sel_i], std[sel_i] = np.nan, np.nan
                continue
            pm = ProMP(n_basis=n_basis).fit(s_list, y_list)
            mean[sel_i] = pm.mean(s_i[sel_i])
            std[sel_i] = pm.std(s_i[sel_i], predictive=True)
        ok = np.all(np.isfinite(mean), axis=1)
        if ok.sum() > 0:
            out[i] = coverage_rate(y_i[ok], mean[ok], std[ok], k=2.0, segments=ph_i[ok])
    return out


def evaluate(
    det: Detection, prepared: Sequence[PreparedDemonstration], data: DomainData, profile: Profile
) -> dict[str, np.ndarray]:
    """Per-demonstration metrics of one method (module docstring of :mod:`benchmarks.evaluation`)."""
    dt = data.dt
    tol = boundary_tolerance(dt)
    pos = [p.positions for p in prepared]
    b = det.boundaries
    gre, jerk, _ = ev.template_reconstructions(pos, b, dt)
    return {
        "SOD": ev.per_demo_sod(pos, b),
        "AE": ev.per_demo_ae(b, dt),
        "GRE": gre,
        "TCR": np.array([100 * ev.tcr(k.size, p.n_samples) for k, p in zip(det.keyframes, prepared)]),
        "AAR": np.array([100 * ev.aar(bb, g, tol) for bb, g in zip(b, data.boundaries)]),
        "Jerk": jerk,
        "CR": 100 * loo_coverage(pos, b, stride=max(1, int(round(0.02 / dt)))),
        "F1": np.array([boundary_scores(c, g, tol).f1 for c, g in zip(det.candidates, data.boundaries)]),
        "F1 (N−1)": np.array([boundary_scores(bb, g, tol).f1 for bb, g in zip(b, data.boundaries)]),
        "BE": ev.boundary_error(b, data.boundaries, dt),
        "K": np.array([k.size for k in det.keyframes], dtype=float),
    }


def _fmt(x: np.ndarray, digits: int, scale: float = 1.0, n_boot: int = 1000, ci: bool = False) -> str:
    return stats.summarise(np.asarray(x, float) * scale, n_resamples=n_boot).format(digits, ci=ci)


def _pm(x: np.ndarray, digits: int, scale: float = 1.0) -> str:
    v = np.asarray(x, float) * scale
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "–"
    sd = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return f"{v.mean():.{digits}f} ± {sd:.{digits}f}"


# ----------------------------------------------------------------------------------------------- tables 3–5


def _results_table(run: SuiteRun, profile: Profile, scale: float, unit: str) -> tuple[str, dict]:
    names = [n for n in (*BASELINES, OURS, OURS_ONSETS) if n in run.metrics]
    ours_jerk = float(np.nanmean(run.metrics[OURS]["Jerk"]))
    head = (
        f"| Method | SOD ({unit}) | AE (s) | GRE ({unit}) | TCR (%) | AAR (%) | Jerk (rel.) | CR (%) | "
        "F1@δ raw | F1@δ (N−1) | BE (s) |"
    )
    lines = [head, "|" + "---|" * 11]
    out: dict[str, Any] = {}
    for name in names:
        m = run.metrics[name]
        row = {
            "SOD": _pm(m["SOD"], 3, scale),
            "AE": _pm(m["AE"], 3),
            "GRE": _pm(m["GRE"], 3, scale),
            "TCR": _pm(m["TCR"], 1),
            "AAR": _pm(m["AAR"], 1),
            "Jerk": _pm(m["Jerk"] / ours_jerk, 2),
            "CR": _pm(m["CR"], 1),
            "F1": _pm(m["F1"], 3),
            "F1 (N−1)": _pm(m["F1 (N−1)"], 3),
            "BE": _pm(m["BE"], 3),
        }
        out[name] = {k: [float(v) for v in np.asarray(m[k], float)] for k in m}
        lines.append(f"| {name} | " + " | ".join(row.values()) + " |")
    # extra reference rows: DTW SOD and the ground truth's own AE / SOD
    pos = [p.positions for p in run.prepared]
    sod_dtw = dtw_sod(pos, stride=profile.dtw_stride)
    gt_ae = ev.per_demo_ae(run.data.boundaries, run.data.dt)
    gt_sod = ev.per_demo_sod(pos, run.data.boundaries)
    lines.append(
        f"| DTW to the medoid (alignment only) | {sod_dtw * scale:.3f} | – | – | – | – | – | – | – | – | – |"
    )
    lines.append(
        f"| *Ground-truth boundaries (reference)* | {_pm(gt_sod, 3, scale)} | {_pm(gt_ae, 3)} | – | – | "
        "100.0 | – | – | 1.000 | 1.000 | 0 |"
    )
    out["DTW SOD"] = sod_dtw
    out["GT AE"] = [float(v) for v in gt_ae]
    return "\n".join(lines), out


def _ci_table(run: SuiteRun, scale: float, n_boot: int) -> str:
    names = [n for n in (*BASELINES, OURS, OURS_ONSETS) if n in run.metrics]
    lines = [
        "| Method | AE (s) [BCa 95% CI] | SOD [BCa 95% CI] | F1@δ raw [BCa 95% CI] | F1@δ (N−1) [BCa 95% CI] |",
        "|---|---|---|---|---|",
    ]
    for name in names:
        m = run.metrics[name]
        lines.append(
            f"| {name} | {_fmt(m['AE'], 3, 1, n_boot, True)} | {_fmt(m['SOD'], 3, scale, n_boot, True)} | "
            f"{_fmt(m['F1'], 3, 1, n_boot, True)} | {_fmt(m['F1 (N−1)'], 3, 1, n_boot, True)} |"
        )
    return "\n".join(lines)


def _tests(run: SuiteRun) -> tuple[str, dict[str, bool], list[dict]]:
    """Ours vs every baseline on AE, SOD (lower is better), F1 raw and F1 (N−1) (higher), Holm over the family."""
    rows = []
    for base in BASELINES:
        if base not in run.metrics:
            continue
        for metric, better in (("AE", "lower"), ("SOD", "lower"), ("F1", "higher"), ("F1 (N−1)", "higher")):
            a = run.metrics[OURS][metric]
            b = run.metrics[base][metric]
            res = stats.paired_test(a, b)
            rows.append(
                {
                    "baseline": base,
                    "metric": metric,
                    "better": better,
                    "test": res.test,
                    "p": res.p_value,
                    "d": res.cohen_d,
                    "ours": float(np.mean(a)),
                    "theirs": float(np.mean(b)),
                }
            )
    adj = stats.holm([r["p"] for r in rows])
    lines = [
        "| Baseline | Metric | ours | baseline | test | p | Holm p | Cohen's d | ours better & Holm p < 0.05 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    beats: dict[str, bool] = {}
    for r, p_adj in zip(rows, adj):
        r["p_holm"] = float(p_adj)
        direction = r["ours"] < r["theirs"] if r["better"] == "lower" else r["ours"] > r["theirs"]
        ok = bool(direction and p_adj < 0.05)
        r["beats"] = ok
        beats[f"{r['baseline']}|{r['metric']}"] = ok
        lines.append(
            f"| {r['baseline']} | {r['metric']} | {r['ours']:.3f} | {r['theirs']:.3f} | {r['test']} | "
            f"{r['p']:.3g} | {p_adj:.3g} | {r['d']:.2f} | {'yes' if ok else '**no**'} |"
        )
    return "\n".join(lines), beats, rows


def _common_boundary_table(run: SuiteRun) -> tuple[str, dict]:
    """The label-free reference of Sec 3.8 built from every detector's candidates, and AAR against it."""
    dt = run.data.dt
    tol_s = boundary_tolerance(dt) * dt
    cands, ids = [], []
    for det in run.detections.values():
        for m, c in enumerate(det.candidates):
            cands.append(np.asarray(c, float) * dt)
            ids.append(m)
    ref = ev.common_boundaries(cands, tol_s, demo_ids=ids, n_demos=len(run.prepared))
    gt_mean = np.mean(np.stack(run.data.boundaries), axis=0) * dt
    agree = boundary_scores(ref, gt_mean, tol_s)
    lines = [
        f"Common boundaries (s): {np.round(ref, 2).tolist()} — {ref.size} clusters with support ≥ ⌈M/2⌉; "
        f"against the mean ground-truth times {np.round(gt_mean, 2).tolist()}: P = {agree.precision:.2f}, "
        f"R = {agree.recall:.2f}, F1 = {agree.f1:.2f} at δ = {tol_s:.2f} s.",
        "",
        "| Method | AAR vs common boundaries (%) | AAR vs ground truth (%) |",
        "|---|---|---|",
    ]
    out: dict[str, Any] = {"reference_s": ref.tolist(), "f1_vs_truth": agree.f1}
    for name, det in run.detections.items():
        vals = [100 * ev.aar(np.asarray(b, float) * dt, ref, tol_s) for b in det.boundaries]
        out[name] = float(np.mean(vals))
        lines.append(f"| {name} | {_pm(np.array(vals), 1)} | {_pm(run.metrics[name]['AAR'], 1)} |")
    return "\n".join(lines), out


def _paper_table(suite: str) -> str:
    ref = PAPER_TABLES.get(suite)
    if not ref:
        return ""
    lines = [
        "| Method (paper) | " + " | ".join(PAPER_METRICS) + " |",
        "|" + "---|" * (len(PAPER_METRICS) + 1),
    ]
    for name, vals in ref.items():
        lines.append(f"| {name} | " + " | ".join(v or "n/r" for v in vals) + " |")
    return "\n".join(lines)


def _targets(run: SuiteRun, beats: dict[str, bool]) -> list[str]:
    out = []
    lost = [k for k, v in beats.items() if not v]
    out.append(
        f"- Full method beats every baseline on AE, SOD and F1@δ (raw and N − 1) with Holm p < 0.05: "
        f"{'**met**' if not lost else '**missed** — not for ' + ', '.join(lost)}."
    )
    f1 = float(np.mean(run.metrics[OURS]["F1"]))
    f1_onsets = float(np.mean(run.metrics[OURS_ONSETS]["F1"])) if OURS_ONSETS in run.metrics else math.nan
    out.append(
        f"- F1@δ ≥ 0.9: {'met' if f1 >= 0.9 else '**missed**'} (ours {f1:.3f}; with the onset refinement, "
        f"which is not the paper's method, {f1_onsets:.3f})."
    )
    cr = run.metrics[OURS]["CR"]
    if np.isfinite(cr).any():
        c = float(np.nanmean(cr))
        out.append(f"- CR within 94–96 %: {'met' if 94 <= c <= 96 else '**missed**'} (ours {c:.1f} %).")
    ae_h, ae_o = float(np.mean(run.metrics[HMM]["AE"])), float(np.mean(run.metrics[OURS]["AE"]))
    red = 100 * (ae_h - ae_o) / ae_h if ae_h > 0 else math.nan
    out.append(
        f"- AE reduction vs HMM: {red:.1f} % (HMM {ae_h:.3f} s → ours {ae_o:.3f} s)"
        + (
            f"; the paper's UAV-Sim target ≥ 31 % is {'met' if red >= 31 else '**missed**'}."
            if run.data.name == "UAV-Sim"
            else "."
        )
    )
    return out


# ----------------------------------------------------------------------------------------------- table 6


def _ablation_table(run: SuiteRun) -> tuple[str, dict]:
    base = run.metrics[OURS]
    cols = ("SOD", "AE", "GRE", "TCR", "AAR")
    lines = [
        "| Variant | Δ SOD | Δ AE | Δ GRE | Δ TCR (pp) | Δ AAR (pp) | AE p (Holm) | "
        "paper Δ SOD / AE / GRE / TCR / AAR |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rows, ps = [], []
    for label in ABLATIONS:
        if label not in run.metrics:
            continue
        m = run.metrics[label]
        rel = {}
        for c in cols:
            a, b = float(np.mean(m[c])), float(np.mean(base[c]))
            rel[c] = (a - b) if c in ("TCR", "AAR") else (100 * (a - b) / b if b else math.nan)
        ps.append(stats.paired_test(m["AE"], base["AE"]).p_value)
        rows.append((label, rel))
    adj = stats.holm(ps) if ps else []
    out = {}
    for (label, rel), p in zip(rows, adj):
        paper = " / ".join(PAPER_TABLE6[label])
        lines.append(
            f"| {label} | {rel['SOD']:+.1f}% | {rel['AE']:+.1f}% | {rel['GRE']:+.1f}% | {rel['TCR']:+.1f} | "
            f"{rel['AAR']:+.1f} | {p:.3g} | {paper} |"
        )
        out[label] = {**rel, "p_holm_AE": float(p)}
    return "\n".join(lines), out


# ----------------------------------------------------------------------------------------------- table 7


def _perturbations(base: DomainData, profile: Profile, seed: int) -> tuple[str, dict]:
    cases = [
        ("clean", "–", lambda d: d),
        ("Time-warp", "t ↦ t^0.8", lambda d: time_warp(d, 0.8)),
        ("Time-warp", "t ↦ t^1.2", lambda d: time_warp(d, 1.2)),
        ("Gaussian noise", "noise σ = 0.05 m", lambda d: add_noise(d, 0.05, seed=seed + 11)),
        ("Missing data", "20% random drop", lambda d: drop_samples(d, 0.20, seed=seed + 12)),
    ]
    lines = [
        "| Perturbation | Setting | HMM AE (s) | HSMM (ours) AE (s) | Δ | p (Holm) | ours CR (%) | "
        "other methods' AE (s) | paper HMM / HSMM / Δ |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    out, rows, ps = {}, [], []
    for kind, setting, fn in cases:
        data = fn(base)
        run = run_methods(data, profile, seed=seed)
        h, o = run.metrics[HMM]["AE"], run.metrics[OURS]["AE"]
        ps.append(stats.paired_test(o, h).p_value)
        others = "; ".join(
            f"{k}: {np.mean(v['AE']):.2f}" for k, v in run.metrics.items() if k not in (HMM, OURS)
        )
        rows.append((kind, setting, h, o, run.metrics[OURS]["CR"], others))
        out[setting] = {
            k: {
                "AE": float(np.mean(v["AE"])),
                "F1": float(np.mean(v["F1"])),
                "F1 (N−1)": float(np.mean(v["F1 (N−1)"])),
                "CR": float(np.nanmean(v["CR"])),
            }
            for k, v in run.metrics.items()
        }
    adj = stats.holm(ps)
    for (kind, setting, h, o, cr, others), p in zip(rows, adj):
        delta = 100 * (np.mean(o) - np.mean(h)) / np.mean(h)
        paper = " / ".join(PAPER_TABLE7.get(setting, ("–", "–", "–")))
        lines.append(
            f"| {kind} | {setting} | {_pm(h, 3)} | {_pm(o, 3)} | {delta:+.0f}% | {p:.3g} | {_pm(cr, 1)} | "
            f"{others} | {paper} |"
        )
        out[setting]["delta_pct"] = float(delta)
    return "\n".join(lines), out


# ----------------------------------------------------------------------------------------------- table A1 / A2


def _observations(inputs: SegmentationInputs) -> tuple[list[np.ndarray], list[np.ndarray]]:
    scores = inputs.saliency(EQUAL_WEIGHTS)
    from core.keyframes import extract_keyframes

    keys = [extract_keyframes(s, d.positions).indices for s, d in zip(scores, inputs.demos)]
    return inputs.observations(EQUAL_WEIGHTS, scores=scores), keys


def _template(positions: Sequence[np.ndarray], boundaries: Sequence[np.ndarray], n: int = 50) -> np.ndarray:
    nodes = [
        resample_on_semantic_nodes(p, ev.sanitise(b, p.shape[0]), n) for p, b in zip(positions, boundaries)
    ]
    return np.mean(nodes, axis=0)


def _reconstruct(template: np.ndarray, n_samples: int, boundaries: np.ndarray, n: int = 50) -> np.ndarray:
    phase, s = semantic_time(n_samples, ev.sanitise(boundaries, n_samples))
    grid = np.linspace(0.0, 1.0, n)
    rec = np.empty((n_samples, template.shape[1]))
    for k in np.unique(phase):
        sel = phase == k
        for j in range(template.shape[1]):
            rec[sel, j] = np.interp(s[sel], grid, template[k * n : (k + 1) * n, j])
    return rec


def _heldout_cr(
    train_pos: list[np.ndarray],
    train_b: list[np.ndarray],
    test_pos: np.ndarray,
    test_b: np.ndarray,
    dt: float,
) -> float:
    if len(train_pos) < 2:
        return math.nan
    cr = loo_coverage([*train_pos, test_pos], [*train_b, test_b], stride=max(1, int(round(0.02 / dt))))
    return float(cr[-1])


def selection_study(
    data: DomainData, profile: Profile, seed: int, *, folds: list[tuple[str, np.ndarray, np.ndarray]]
) -> dict[str, Any]:
    """For every fold: select N on the training demonstrations by AE-only, BIC-only and J; evaluate held-out."""
    prepared = prepare(data.demos, dt=data.dt)
    inputs = build_inputs(prepared)
    obs, keys = _observations(inputs)
    pos = [p.positions for p in prepared]
    # the shortest phase and the least-squares keyframe initialisation of core.segmentation.segment
    d_min = max(1, min(boundary_tolerance(data.dt), min(inputs.lengths) // (2 * max(profile.n_values))))
    hsmm = dict(profile.hsmm, random_state=seed, min_duration=d_min)
    res: dict[str, Any] = {label: [] for label in SELECTORS}
    res.update(curves=[], truth=[])
    for _, train, test in folds:
        true_bar = np.mean(np.stack([data.boundaries[i] for i in train]), axis=0)
        res["truth"] += [float(np.linalg.norm(data.boundaries[i] - true_bar)) * data.dt for i in test]
        tr_obs = [obs[i] for i in train]
        def init(n: int, train: np.ndarray = train) -> list[np.ndarray]:
            return [
                keyframe_boundaries(keys[i], prepared[i].n_samples, n, inputs.base_observations[i], d_min)
                for i in train
            ]

        sel = select_n_phases(tr_obs, profile.n_values, dt=data.dt, hsmm_options=hsmm, init_boundaries=init,
                              criterion="j")
        # the default of core.segment: the same sweep with diagonal covariances, N* by BIC_eff among the
        # candidates without a transitional or a skipped phase (SELECTION_RULE); the
        # held-out figures then come from the full-covariance fit at that N, as segment() aligns at N*
        sel_eff = select_n_phases(
            tr_obs, profile.n_values, dt=data.dt, init_boundaries=init, criterion="effective-bic",
            hsmm_options={**hsmm, "covariance": SELECTION_COVARIANCE}, **SELECTION_RULE,
        )
        res["curves"].append(
            {
                "n": sel.n_values.tolist(),
                "ae_norm": sel.ae_norm.tolist(),
                "bic_norm": sel.bic_norm.tolist(),
                "j": sel.j.tolist(),
            }
        )
        chosen = {"AE-only": sel.best_ae, "BIC-only": sel.best_bic, "Joint": sel.best_j, "BIC_eff": sel_eff.best}
        for label, n_sel in chosen.items():
            cand = sel.candidate(n_sel)
            tau_bar = np.mean(np.stack(cand.boundaries), axis=0)
            tr_pos = [pos[i] for i in train]
            template = _template(tr_pos, cand.boundaries)
            for i in test:
                b = cand.model.decode(obs[i]).boundaries
                ae = float(np.linalg.norm(b - tau_bar)) * data.dt
                gre = float(
                    np.sqrt(
                        np.mean(np.sum((pos[i] - _reconstruct(template, pos[i].shape[0], b)) ** 2, axis=1))
                    )
                )
                cr = _heldout_cr(tr_pos, list(cand.boundaries), pos[i], b, data.dt)
                res[label].append({"N": int(n_sel), "ae": ae, "gre": gre, "cr": 100 * cr})
    return res


def _selection_table(
    name: str, res: dict[str, Any], scale: float, unit: str, n_boot: int
) -> tuple[str, dict]:
    lines = [
        "| Selector | N chosen (per held-out demo) | Test-AE (s) [BCa 95% CI] | Test-GRE ("
        + unit
        + ") [BCa 95% CI] | "
        "CR (%) | paper N / AE / GRE / CR |",
        "|---|---|---|---|---|---|",
    ]
    out: dict[str, Any] = {}
    for label in SELECTORS:
        rows = res[label]
        ae = np.array([r["ae"] for r in rows])
        gre = np.array([r["gre"] for r in rows])
        cr = np.array([r["cr"] for r in rows])
        ns = [r["N"] for r in rows]
        paper = " / ".join(PAPER_TABLEA1.get(name, {}).get(label, ("–",)))
        lines.append(
            f"| {label} | {', '.join(map(str, ns))} | {_fmt(ae, 3, 1, n_boot, True)} | "
            f"{_fmt(gre, 3, scale, n_boot, True)} | {_pm(cr, 1)} | {paper} |"
        )
        out[label] = {"N": ns, "ae": ae.tolist(), "gre": gre.tolist(), "cr": cr.tolist()}
    truth = np.array(res["truth"])
    lines.append(f"| *Ground-truth boundaries (reference)* | true N | {_fmt(truth, 3, 1, n_boot, True)} | – | – | – |")
    out["truth"] = truth.tolist()
    tests = []
    for other in ("AE-only", "BIC-only", "BIC_eff"):
        a = np.array(out["Joint"]["ae"])
        b = np.array(out[other]["ae"])
        tests.append((other, stats.paired_test(a, b)))
    adj = stats.holm([t.p_value for _, t in tests])
    lines.append("")
    lines.append(
        "Joint vs the other selectors on test-AE: "
        + "; ".join(
            f"vs {o}: {t.test}, p = {t.p_value:.3g}, Holm p = {p:.3g}, d = {t.cohen_d:.2f}"
            for (o, t), p in zip(tests, adj)
        )
    )
    return "\n".join(lines), out


def stress_study(family: str, profile: Profile, seed: int) -> tuple[str, dict]:
    """Table A2: select N on the 80 % training sequences, test-AE on the 20 % held out."""
    data = stress(
        family,
        n_sequences=profile.stress_n,
        rate=profile.stress_rate,
        seed=seed + (0 if family == "2seg" else 1),
    )
    train, test = split_indices(data)
    res = selection_study(data, profile, seed, folds=[("split", train, test)])
    lines = ["| Selector | N | Test-AE (s) [BCa 95% CI] | truth N | paper N / AE |", "|---|---|---|---|---|"]
    out = {}
    for label in SELECTORS:
        rows = res[label]
        ae = np.array([r["ae"] for r in rows])
        paper = " / ".join(PAPER_TABLEA2[family].get(label, ("–",)))
        lines.append(
            f"| {label} | {rows[0]['N']} | {_fmt(ae, 3, 1, profile.bootstrap, True)} | {data.n_phases} | "
            f"{paper} |"
        )
        out[label] = {"N": rows[0]["N"], "ae": ae.tolist()}
    truth = np.array(res["truth"])
    lines.append(f"| *Ground-truth boundaries (reference)* | {data.n_phases} | "
                 f"{_fmt(truth, 3, 1, profile.bootstrap, True)} | {data.n_phases} | – |")
    out["truth"] = truth.tolist()
    return "\n".join(lines), out


# ----------------------------------------------------------------------------------------------- real data


def realdata_study(profile: Profile, seed: int, data_dir: Path) -> tuple[str, dict]:
    """F1@δ of every method against the ICSC-HMM hand labels (benchmarks.realdata), raw and at N − 1."""
    lines = [
        "| Data set | demos | N | δ (samples) | " + " | ".join((*BASELINES, OURS, OURS_ONSETS)) + " |",
        "|---|---|---|---|" + "---|" * (len(BASELINES) + 2),
    ]
    out: dict[str, Any] = {}
    for name in realdata.DATASETS:
        groups = realdata.load(name, data_dir=data_dir, max_samples=profile.realdata_max_samples)
        scores: dict[str, list[float]] = {k: [] for k in (*BASELINES, OURS, OURS_ONSETS)}
        scores_n1: dict[str, list[float]] = {k: [] for k in scores}
        n_list, m_total, tol = [], 0, 0
        for g in groups:
            dd = g.as_domain()
            n_list.append(dd.n_phases)
            m_total += len(dd)
            tol = boundary_tolerance(dd.dt)
            run = run_methods(dd, profile, seed=seed, full_metrics=False)
            for k in scores:
                if k in run.metrics:
                    scores[k].extend(run.metrics[k]["F1"].tolist())
                    scores_n1[k].extend(run.metrics[k]["F1 (N−1)"].tolist())
        out[name] = {k: {"F1": v, "F1 (N−1)": scores_n1[k]} for k, v in scores.items()}
        cells = [
            f"{np.mean(v):.3f} / {np.mean(scores_n1[k]):.3f}" if v else "–" for k, v in scores.items()
        ]
        lines.append(
            f"| {name} | {m_total} | {', '.join(map(str, sorted(set(n_list))))} | {tol} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines), out


# ----------------------------------------------------------------------------------------------- figures


def _figures(out: Path, uav_run: SuiteRun, curves: dict[str, list[dict]]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from core.features import kinematic_features
    from core.keyframes import (
        extract_keyframes,
        extrema_persistence,
        persistence_threshold,
        spline_reconstruction,
    )
    from core.plotting import plot_semantic_alignment
    from core.primitives.dmp import DMP
    from core.primitives.gmr import GMR

    files = []
    prepared, data = uav_run.prepared, uav_run.data
    w = uav_run.weights
    p0 = prepared[0]
    feats = kinematic_features(p0.positions, p0.dt)
    score = feats.normalised @ w
    t = p0.t

    # Fig. 2: NMS alone vs persistence + NMS
    fig, ax = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    k_nms = extract_keyframes(score, p0.positions, use_persistence=False).indices
    k_all = extract_keyframes(score, p0.positions).indices
    for a, k, title in (
        (ax[0], k_nms, "(a) NMS only"),
        (ax[1], k_all, "(b) persistence + NMS (keyframes K)"),
    ):
        a.plot(t, score, "k-", lw=0.8)
        a.plot(t[k], score[k], "g*", ms=8)
        a.set_title(f"{title}: {k.size} keyframes")
        a.set_ylabel("Score(t; w*)")
    ax[1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out / "fig2_keyframes.png", dpi=90)
    plt.close(fig)
    files.append("fig2_keyframes.png")

    # Fig. 10: overlay and feature streams
    fig = plt.figure(figsize=(12, 5))
    a3 = fig.add_subplot(1, 2, 1, projection="3d")
    for p in prepared:
        a3.plot(*p.positions[:, :3].T, lw=0.8)
    a3.set_title("(a) UAV-Sim demonstrations")
    a2 = fig.add_subplot(1, 2, 2)
    for j, name in enumerate(feats.names):
        a2.plot(t, feats.normalised[:, j] + 1.1 * j, lw=0.7, label=name)
    a2.plot(t, score + 1.1 * 4, "k", lw=0.9, label="fused saliency")
    for b in data.boundaries[0]:
        a2.axvline(b * data.dt, color="r", ls=":", lw=0.8)
    a2.legend(fontsize=7, loc="upper right")
    a2.set_title("(b) normalised features (offset) and Score(t; w*); dotted: ground truth")
    a2.set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out / "fig10_overlay_features.png", dpi=90)
    plt.close(fig)
    files.append("fig10_overlay_features.png")

    # Fig. 11: speed on physical vs semantic time (the pipeline's own figure, core.plotting)
    bounds = [ev.sanitise(b, p.n_samples) for p, b in zip(prepared, uav_run.detections[OURS].boundaries)]
    semantic = [np.add(*semantic_time(p.n_samples, b)) for p, b in zip(prepared, bounds)]
    plot_semantic_alignment(
        out / "fig11_semantic_time.png",
        [p.t for p in prepared],
        [np.linalg.norm(p.velocity, axis=1) for p in prepared],
        bounds,
        semantic,
    )
    files.append("fig11_semantic_time.png")

    # Fig. 12: keyframe count and reconstruction error vs α
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    alphas = np.linspace(0.0, 0.6, 16)
    counts, gres, knees = [], [], []
    for p in prepared:
        sc = kinematic_features(p.positions, p.dt).normalised @ w
        ext = extrema_persistence(sc)
        knees.append(persistence_threshold(ext.persistence).alpha)
        interior = (ext.indices > 0) & (ext.indices < p.n_samples - 1)
        c_row, g_row = [], []
        for a in alphas:
            keep = ext.indices[interior & (ext.persistence > a)]
            knots = np.unique(np.concatenate([[0], keep, [p.n_samples - 1]]))
            rec = spline_reconstruction(knots, p.positions)
            c_row.append(keep.size)
            g_row.append(float(np.sqrt(np.mean(np.sum((rec - p.positions) ** 2, axis=1)))))
        counts.append(c_row)
        gres.append(g_row)
    counts_a, gres_a = np.array(counts, float), np.array(gres)
    for a, y, lab in ((ax[0], counts_a, "keyframes"), (ax[1], gres_a, "GRE (m)")):
        mean = y.mean(axis=0)
        lo = [stats.bca_ci(y[:, j], n_resamples=200)[0] for j in range(y.shape[1])]
        hi = [stats.bca_ci(y[:, j], n_resamples=200)[1] for j in range(y.shape[1])]
        a.plot(alphas, mean, "b-")
        a.fill_between(alphas, lo, hi, alpha=0.25)
        a.axvline(float(np.median(knees)), color="k", ls="--", lw=0.8, label="median Kneedle α*")
        a.set_xlabel("α")
        a.set_ylabel(lab)
        a.legend(fontsize=8)
    ax[0].set_yscale("log")
    fig.suptitle("Persistence threshold α: (a) keyframe count, (b) spline GRE (means, BCa 95% bands)")
    fig.tight_layout()
    fig.savefig(out / "fig12_persistence.png", dpi=90)
    plt.close(fig)
    files.append("fig12_persistence.png")

    # Fig. 13: selection curves (fold means)
    fig, ax = plt.subplots(1, max(1, len(curves)), figsize=(4 * max(1, len(curves)), 3.5), squeeze=False)
    for a, (name, cs) in zip(ax[0], curves.items()):
        n = np.array(cs[0]["n"])
        for key, style in (("ae_norm", "b-o"), ("bic_norm", "g-s"), ("j", "k-^")):
            a.plot(n, np.mean([c[key] for c in cs], axis=0), style, ms=4, label=key)
        j = np.mean([c["j"] for c in cs], axis=0)
        a.plot(n[int(np.argmin(j))], j.min(), "r*", ms=14)
        a.set_title(name)
        a.set_xlabel("N")
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig13_selection.png", dpi=90)
    plt.close(fig)
    files.append("fig13_selection.png")

    # Fig. 14: in-segment generation on one phase of UAV-Sim
    k = 2  # the cruise phase
    s_list, y_list = [], []
    for p, b in zip(prepared, bounds):
        phase, s = semantic_time(p.n_samples, ev.sanitise(b, p.n_samples))
        sel = phase == k
        s_list.append(s[sel])
        y_list.append(p.positions[sel])
    grid = np.linspace(0, 1, 200)
    pm = ProMP(n_basis=12).fit(s_list, y_list)
    mu, sd = pm.mean(grid), pm.std(grid)
    gmr = GMR(n_components=5, random_state=0).fit(np.concatenate(s_list), np.concatenate(y_list))
    g_mean = gmr.predict(grid).mean
    dmp = DMP().fit(mu, grid)
    d_mean = dmp.rollout(grid).position[0]
    lin = mu[0] + grid[:, None] * (mu[-1] - mu[0])
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.5))
    for j in range(min(3, mu.shape[1])):
        for s_, y_ in zip(s_list, y_list):
            ax[j].plot(s_, y_[:, j], color="0.75", lw=0.5)
        ax[j].fill_between(grid, mu[:, j] - 2 * sd[:, j], mu[:, j] + 2 * sd[:, j], color="r", alpha=0.2)
        ax[j].plot(grid, mu[:, j], "r-", label="ProMP ±2σ")
        ax[j].plot(grid, g_mean[:, j], "b--", label="GMR")
        ax[j].plot(grid, d_mean[:, j], "g-.", label="DMP")
        ax[j].plot(grid, lin[:, j], "k:", label="linear")
        ax[j].set_xlabel("s")
        ax[j].set_title(f"phase {k + 1}, axis {'xyz'[j]}")
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig14_generation.png", dpi=90)
    plt.close(fig)
    files.append("fig14_generation.png")
    return files


# ----------------------------------------------------------------------------------------------- table 2


def _runtime_table(runs: dict[str, SuiteRun], profile: Profile) -> tuple[str, dict[str, Any]]:
    """Table 2 as markdown and as the figures behind it (written to results.json)."""
    figures: dict[str, Any] = {}
    lines = [
        "| Domain | M | T (median) | N | decimation | t_sal per demo (ms) median [P25, P75] | HSMM fit (s) | "
        "EM iters | t_vit per demo (ms) | CMA-ES calls × t_call (s) | end-to-end full method (s) | paper |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    from core.keyframes import extract_keyframes

    for name, run in runs.items():
        al = run.detections[OURS].extra["alignment"]
        sal = []
        for p, f in zip(run.prepared, run.inputs.features):
            t0 = time.perf_counter()
            extract_keyframes(f.normalised @ run.weights, p.positions)
            sal.append(1e3 * (time.perf_counter() - t0))
        obs = run.inputs.observations(run.weights)
        vit = []
        for X in obs:
            t0 = time.perf_counter()
            al.model.decode(X)
            vit.append(1e3 * (time.perf_counter() - t0))
        cal = run.calibration
        cma = f"{cal.n_calls} × {cal.time_per_call:.2f}" if cal is not None else "–"
        n_iter = getattr(al.model, "n_iter_", "–")
        e2e = run.timings["calibration_s"] + run.timings["full_align_s"]
        figures[name] = {
            "M": len(run.prepared),
            "T_median": int(np.median(run.data.lengths)),
            "N": int(run.data.n_phases),
            "decimation": getattr(al.model, "decimation_", None),
            "t_keyframes_ms": sal,
            "hsmm_fit_s": float(run.timings["full_align_s"]),
            "em_iterations": n_iter if isinstance(n_iter, int) else None,
            "t_viterbi_ms": vit,
            "cma_calls": int(cal.n_calls) if cal is not None else None,
            "cma_time_per_call_s": float(cal.time_per_call) if cal is not None else None,
            "end_to_end_s": float(e2e),
        }
        lines.append(
            f"| {name} | {len(run.prepared)} | {int(np.median(run.data.lengths))} | {run.data.n_phases} | "
            f"{getattr(al.model, 'decimation_', '–')} | {np.median(sal):.1f} [{np.percentile(sal, 25):.1f}, "
            f"{np.percentile(sal, 75):.1f}] | {run.timings['full_align_s']:.1f} | {n_iter} | {np.median(vit):.0f} | "
            f"{cma} | {e2e:.1f} | {PAPER_TABLE2.get(name, '–')} |"
        )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    figures["peak_rss_mb"] = float(rss)
    figures["profilers"] = {}
    lines.append("")
    lines.append(
        f"Peak RSS of the whole report process: {rss:.0f} MB.  Timings are wall-clock on this machine "
        "(shared CPU), single process; the HSMM fit includes restarts and EM (t_fb and t_M are not "
        "separated here)."
    )
    extra = []
    quick = profile.name != "full"
    for mod, fn, kwargs in (
        ("benchmarks.profile_frontend", "profile_frontend", {"repeats": 5 if quick else 50}),
        ("benchmarks.profile_hsmm", "profile_hsmm", {"quick": quick}),
        ("benchmarks.profile_calibration", "profile_calibration", {"quick": quick}),
    ):
        try:
            module = __import__(mod, fromlist=[fn])
            res = getattr(module, fn)(**kwargs)
        except (ImportError, AttributeError):
            extra.append(f"- `{mod}.{fn}`: not available in this checkout.")
            continue
        except Exception as exc:  # a profiler of another part failing must not sink the report
            extra.append(f"- `{mod}.{fn}` failed: {type(exc).__name__}: {exc}")
            continue
        figures["profilers"][f"{mod}.{fn}"] = (
            {k: v for k, v in res.items() if isinstance(v, int | float | str)} if isinstance(res, dict) else str(res)
        )
        if isinstance(res, dict):
            shown = ", ".join(
                f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                for k, v in res.items()
                if isinstance(v, int | float | str)
            )
        else:
            shown = str(res)[:400]
        extra.append(f"- `{mod}.{fn}({', '.join(f'{k}={v}' for k, v in kwargs.items())})`: {shown}")
    return "\n".join(lines + ["", "Profilers of the other parts:", *extra]), figures


# ----------------------------------------------------------------------------------------------- the report


_CONVENTIONS = """
- **Ground truth** (synthetic suites): the sample at which the simulated operator's state machine switched phase —
its decision, recorded by the simulator — on the demonstration's uniform grid.  Moves ramp up and down over
0.4–1.2 s (the subject's style), so a detector that places a boundary mid-ramp is off by 0.2–0.6 s, comparable to
or larger than δ at 100 Hz (0.2 s).
- **δ** = max(5 frames, 0.2 s) (`core.metrics.boundary_tolerance`); F1@δ and AAR use the Hungarian one-to-one
matching of `core.metrics.boundary_scores`.
- **F1@δ** is computed twice: *raw* on each method's own detections (signal-level detectors return any number;
precision penalises over-detection) and *(N − 1)* on exactly N − 1 boundaries per demonstration after the documented
reduction (`benchmarks.baselines.base.reduce_to`: keep the N − 1 strongest, pad by splitting the longest segment);
**AAR** = Recall@δ of those N − 1.  For the pipeline methods, KernelCPD and Dynp (`n_bkps = N − 1`) both sets are the
same; PELT's raw set is its penalised optimum (β = 2·d·log T, a BIC-type penalty for unknown N) and its N − 1 keep
the largest cost reductions; the hmmlearn GaussianHMM's raw set is its Viterbi state changes (≤ N − 1; padded).
- **Peers not in the paper** (`benchmarks.baselines.changepoint`, `.gaussian_hmm`, `.pelt`): ruptures KernelCPD
(rbf) and the exact L2 (Dynp) partition per demonstration on z-scored [speed, velocity, channels]; PELT on the
robustly standardised velocity; a plain left-to-right `hmmlearn` GaussianHMM fitted jointly on the pipeline's
observation columns (no minimum duration, no decimation).
- **AE** = mean over demonstrations of ‖τ^(m) − τ̄‖₂·Δt (Eq 19 divided by M); the ground truth has a non-zero AE of
its own (dwell times vary by design) — it is listed as a reference row.  **BE** = mean |τ − τ_true| in seconds
(boundaries paired in order), our addition, because a low AE alone can be achieved by boundaries that agree across
demonstrations but are wrong.
- **SOD** (Eq 9) on the smoothed positions resampled on 50 semantic nodes per phase; per-demonstration SOD_m is the
mean distance to the other demonstrations.  **GRE** = RMSE of a demonstration against the leave-one-out phase-wise
template (the mean of the other demonstrations on the semantic nodes read back at its own semantic time) — the same
generator-free reconstruction for every method.  **Jerk** = `core.metrics.normalised_jerk` of that reconstruction,
divided by the full method's mean.
- **TCR** = 1 − K/T with K the keyframes a method keeps (front-end keyframes for pipeline methods, raw detections for
signal-level ones).  **CR** = 2σ coverage of each demonstration by per-phase ProMPs (`core.primitives.promp.ProMP`,
12 basis functions) fitted on the *other* demonstrations, predictive band, segment-averaged and length-weighted
(`core.metrics.coverage_rate`); computed for every method because the generator is the same given boundaries.
- **Tests**: per suite, the full method vs every baseline on AE, SOD and F1@δ over demonstrations (paired),
Shapiro–Wilk + Levene → paired t or Wilcoxon, Holm–Bonferroni over the whole family of the suite, Cohen's d with the
pooled SD; BCa 95 % CIs with {bootstrap} resamples.
- **w\\*** is learned once per suite by `core.segmentation.calibration.calibrate_weights` with {calibration}
(a reduced CMA-ES budget so the run fits its time limit) and reused by the ablations that keep w\\*.  Table 6 is
computed in-sample on the whole suite (each variant fitted on all demonstrations), not under LOSO as in the paper — a
budget decision.
- HMM = `core.hsmm.HSMM(duration="geometric")`, left-to-right; HSMM = the default gamma durations.  HSMM options of
this profile: {hsmm}.  Observations o_t of every pipeline method: the library default {observation}
(`core.segmentation`), the least-squares keyframe initialisation.
"""


def _conventions(profile: Profile) -> str:
    """The report's conventions paragraph, one bullet per line."""
    text = _CONVENTIONS.format(bootstrap=profile.bootstrap, calibration=profile.calibration,
                               hsmm=profile.hsmm or "library defaults", observation=DEFAULT_OBSERVATION)
    bullets = [b.replace("\n", " ").strip() for b in text.strip().split("\n- ")]
    return "\n".join(b if b.startswith("- ") else "- " + b for b in bullets)


def run(profile: Profile, out: Path, *, seed: int = 0, data_dir: Path | None = None) -> Path:
    """Run every study of the profile and write the report; returns the path of ``REPORT.md``."""
    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    data_dir = data_dir or Path(__file__).resolve().parent / "data"
    results: dict[str, Any] = {"profile": profile.name, "seed": seed}
    suites = {
        "UAV-Sim": (uav(seed=seed, **profile.uav), 1.0, "m"),
        "AV-Sim": (av(seed=seed + 1, **profile.av), 1.0, "m"),
        "Manip-Sim": (manip(seed=seed + 2, **profile.manip), 1000.0, "mm"),
    }
    sections: list[str] = []
    runs: dict[str, SuiteRun] = {}
    verdicts: list[str] = []
    for name, (data, scale, unit) in suites.items():
        log.info("suite %s: %d demos", name, len(data))
        run_ = run_methods(data, profile, seed=seed, ablations=(name == "UAV-Sim"))
        runs[name] = run_
        table, res = _results_table(run_, profile, scale, unit)
        tests, beats, rows = _tests(run_)
        targets = _targets(run_, beats)
        common, common_res = _common_boundary_table(run_)
        verdicts += [f"{name}: {t[2:]}" for t in targets]
        results[name] = {
            "metrics": res,
            "tests": rows,
            "weights": run_.weights.tolist(),
            "timings": run_.timings,
            "lengths": run_.data.lengths.tolist(),
            "common boundaries": common_res,
        }
        number = {"UAV-Sim": 3, "AV-Sim": 4, "Manip-Sim": 5}[name]
        sections += [
            f"## Table {number} — {name} (M = {len(data)}, {data.metadata['rate_hz']:g} Hz, N = {data.n_phases}; "
            f"SOD/GRE in {unit})",
            "",
            "Ours (this run, mean ± std over demonstrations):",
            "",
            table,
            "",
            "BCa 95 % confidence intervals of the means:",
            "",
            _ci_table(run_, scale, profile.bootstrap),
            "",
            "Paired tests, full method vs each baseline (Holm–Bonferroni over the table):",
            "",
            tests,
            "",
            "Targets:",
            "",
            *targets,
            "",
            "Label-free reference (Sec 3.8): clustering the pooled candidates of every method and demonstration "
            "in absolute time.",
            "",
            common,
            "",
            f"w* = {np.round(run_.weights, 3).tolist()} (velocity, acceleration, curvature, DCR).",
            "",
            "The paper's values (reference, typed in from the paper):",
            "",
            _paper_table(name),
            "",
        ]
        if name == "UAV-Sim":
            abl, abl_res = _ablation_table(run_)
            results["Table 6"] = abl_res
            sections += [
                "## Table 6 — ablations on UAV-Sim (relative change vs the full method)",
                "",
                "Positive Δ = degradation for SOD/AE/GRE; TCR and AAR in percentage points.  Computed "
                "in-sample (see conventions).  The last column is the paper's (reference).",
                "",
                abl,
                "",
            ]

    log.info("Table 7 perturbations")
    t7, t7_res = _perturbations(suites["AV-Sim"][0], profile, seed)
    results["Table 7"] = t7_res
    sections += [
        "## Table 7 — AE (s) under perturbations (AV-Sim), every method re-run end to end",
        "",
        "p = paired test of HSMM vs HMM AE over demonstrations, Holm over the five rows.",
        "",
        t7,
        "",
    ]

    log.info("Table A1 LOSO selection")
    a1_sections, curves = [], {}
    for name, (data, scale, unit) in suites.items():
        folds = stats.leave_one_subject_out(data.subjects)
        if profile.loso_folds is not None:
            folds = folds[: profile.loso_folds]
        res = selection_study(data, profile, seed, folds=folds)
        curves[name] = res["curves"]
        table, out_res = _selection_table(name, res, scale, unit, profile.bootstrap)
        results.setdefault("Table A1", {})[name] = out_res
        a1_sections += [f"### {name} ({len(folds)} LOSO folds, N ∈ {list(profile.n_values)})", "", table, ""]
    sections += [
        "## Table A1 — leave-one-subject-out selection of N",
        "",
        "Test-AE of a held-out demonstration = ‖τ_test − τ̄_train‖₂·Δt with the training boundaries of the "
        "selected model; test-GRE against the training template at the held-out demonstration's decoded "
        "semantic time; CR of the held-out demonstration by ProMPs fitted on the training folds.  The "
        "observations are standardised with statistics pooled over all demonstrations (no labels involved).  The "
        "reference row is the same test-AE computed from the simulator's true boundaries (true N).",
        "",
        *a1_sections,
    ]

    log.info("Table A2 stress")
    sections += [
        "## Table A2 — synthetic stress test (1-DoF, non-geometric dwell, warps 0.9–1.1, σ = 0.02, "
        f"10 % drops, {profile.stress_n} sequences per family, 80/20 split)",
        "",
    ]
    for fam in ("2seg", "3seg"):
        table, res = stress_study(fam, profile, seed)
        results.setdefault("Table A2", {})[fam] = res
        sections += [f"### GT-{fam}", "", table, ""]

    log.info("real data")
    try:
        rd_table, rd_res = realdata_study(profile, seed, data_dir)
        results["real data"] = rd_res
        sections += [
            "## Real data — boundary F1@δ against the ICSC-HMM hand labels",
            "",
            "Mean F1@δ over demonstrations, raw detections / exactly N − 1 boundaries (Hungarian matching, "
            "δ = max(5 frames, 0.2 s)); N = the number of labelled segments.  See `benchmarks/realdata.py` for "
            "the channels used.",
            "",
            rd_table,
            "",
        ]
    except FileNotFoundError as exc:
        sections += ["## Real data", "", f"Not run: {exc}", ""]

    log.info("figures")
    figures = _figures(out, runs["UAV-Sim"], curves)
    runtime, results["Table 2"] = _runtime_table(runs, profile)
    elapsed = time.perf_counter() - t_start
    cpu = ev.cpu_model()
    results.update(cpu=cpu, wall_s=elapsed, verdicts=verdicts)
    header = [
        "# Cadence — Section 3 re-run (benchmarks.paper)",
        "",
        f"Profile **{profile.name}**, seed {seed}, wall time {elapsed / 60:.1f} min on {cpu} ({platform.machine()}) / "
        f"Python {platform.python_version()}.  Every number in the tables below is computed by this run, except the "
        "columns and tables explicitly labelled as the paper's (typed in from the paper for comparison).",
        "",
        "## Verdict on the targets",
        "",
        *[f"- {v}" for v in verdicts],
        "",
        "## Conventions",
        "",
        _conventions(profile),
        "",
        "## Table 2 — runtime",
        "",
        runtime,
        "",
    ]
    figs = ["## Figures", "", *[f"![{f}]({f})" for f in figures], ""]
    text = "\n".join(header + sections + figs)
    path = out / "REPORT.md"
    path.write_text(text)
    (out / "results.json").write_text(json.dumps(results, indent=1, default=_json_default))
    return path


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.integer | np.floating):
        return x.item()
    return str(x)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``--quick`` / ``--smoke`` / full (default), ``--out DIR``, ``--seed S``."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.paper", description=__doc__.splitlines()[0])
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="smaller suites and budgets (< 5 min)")
    size.add_argument("--smoke", action="store_true", help="tiny suites, for the CI smoke test")
    parser.add_argument("--out", default="bench-report", help="output folder (default bench-report)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data-dir", default=None, help="folder with the ICSC-HMM .npz files")
    args = parser.parse_args(list(argv) if argv is not None else None)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", stream=sys.stderr)
    profile = PROFILES["smoke" if args.smoke else "quick" if args.quick else "full"]
    path = run(
        profile, Path(args.out), seed=args.seed, data_dir=Path(args.data_dir) if args.data_dir else None
    )
    print(path)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
