"""Measured and not adopted: carrying the joint region's law by a shrink measured inside each fold, at M = 6.

``python -m benchmarks.calibration_study [--out docs/calibration_study.json] [--targets position,orientation]
[--primitives promp,gmr]``

The skill's joint region (:mod:`core.primitives.calibration`) fits the held-out squared Mahalanobis distances of
the models of ``n − 1`` demonstrations with ``c·F_{d,k}`` and carries that law to the model of n by one degree of
freedom per demonstration (Hotelling's region for Gaussian draws).  At M = 6 (a fold's model of n = 5, its inner
models of 4) the carry is a large step — the pooled 95.45 % quantile of the distances of 4-demonstration position
models is 10³–10⁴, that of 5-demonstration ones 10²: measuring that step inside each fold was the proposed fix.
This study measures it, on the six-demonstration cuts of the simulator dev suites only
(:func:`benchmarks.coverage_report.cut_names`; the real data sets are never read here).

For every cut and every held-out demonstration i, the fold's model is fitted on the other n = 5 and, from those
five only, two levels of inner models: without each one of them (n − 1 = 4, what ``learn_skill``'s calibration
reads) and without each cyclic pair of them (n − 2 = 3; n more fits).  Joint thresholds compared (the per-axis
band is the skill's in all):

- ``"one-dof"`` — the skill's (:func:`core.primitives.calibration.cross_validated_calibration`);
- ``"measured-dof"`` — the F law fitted at both levels; the degrees of freedom gained per demonstration
  ``β = k_{n−1} − k_{n−2}`` (0 if negative) replace the one of the carry (:func:`measured_dof_quantile`);
- ``"geometric"`` — the empirical quantile at ``n − 1`` times its ratio to the one at ``n − 2`` (at most 1).

The JSON carries, per (cut, target, model), the joint coverage of each threshold, the pooled quantiles of each
level and the fitted k; the summary pools the cuts by sample, as the coverage report does.

``--wide FAMILY[,FAMILY…] --seeds LO-HI [--cuts]`` measures instead the skill's calibration itself on many dev
suites at once (:func:`wide_suite`, :func:`pool`): a handful of suites cannot tell a calibrated joint region from
one a point or two off, since a held-out demonstration is in effect one draw (the coverage report's
*resolution*).  It prints the pooled per-axis and joint coverage of every (set, target, model) with the fold
standard error and the resolution, and the spread of the figure that a draw of two or three of these suites
gives (:func:`draw_spread`: what the report's test draw and its dev seeds 0–2 are).  Dev seeds only.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy import special

from core.primitives.calibration import Q2, cross_validated_calibration, fit_scaled_f, normalised_errors

__all__ = ["THRESHOLDS", "measured_dof_quantile", "geometric_quantile", "study_cut", "wide_suite", "pool",
           "draw_spread", "main"]

THRESHOLDS = ("one-dof", "measured-dof", "geometric")


def measured_dof_quantile(c: float, k: float, d: int, n: int, n_j: float, beta: float, confidence: float = Q2) -> float:
    """The carry of :func:`core.primitives.calibration.joint_quantile` with ``β`` degrees of freedom gained per
    demonstration instead of one: ``ν' = ν + β(n − n_j)``, ``k' = k + β(n − n_j)`` and the quantile
    ``c·(1 + 1/n)/(1 + 1/n_j)·(ν'/ν)·(k/k')·F_{d,k'}(q)`` (β = 1 is ``joint_quantile``)."""
    nu = k + d - 1
    step = float(beta) * (n - n_j)
    k2, nu2 = k + step, nu + step
    return float(c * (1 + 1 / n) / (1 + 1 / n_j) * (nu2 / nu) * (k / k2) * special.fdtri(d, k2, confidence))


def geometric_quantile(level_1: np.ndarray, level_2: np.ndarray, confidence: float = Q2) -> float:
    """``Q₁·min(Q₁/Q₂, 1)`` with ``Q_ℓ`` the empirical ``confidence`` quantile of the distances of level ℓ."""
    q1, q2 = float(np.quantile(level_1, confidence)), float(np.quantile(level_2, confidence))
    return q1 * min(q1 / q2, 1.0)


def _thresholds(level_1: list[tuple[np.ndarray, np.ndarray, int]], level_2: list[np.ndarray], n: int, d: int,
                confidence: float) -> dict[str, float]:
    cal = cross_validated_calibration(level_1, n, confidence)
    m1 = np.concatenate([normalised_errors(e, cov)[1] for e, cov, _ in level_1])
    m2 = np.concatenate(level_2)
    c1, k1 = fit_scaled_f(m1, d)
    _, k2 = fit_scaled_f(m2, d)
    return {"one-dof": cal.variance_factor * cal.joint_r2,
            "measured-dof": measured_dof_quantile(c1, k1, d, n, n - 1, max(k1 - k2, 0.0), confidence),
            "geometric": geometric_quantile(m1, m2, confidence)}


def study_cut(name: str, target: str, primitive: str, confidence: float = Q2) -> dict[str, Any]:
    """One (cut, target, model): the joint coverage of every threshold over the cut's leave-one-out."""
    from benchmarks.coverage_report import _suite
    from core.segmentation import segment
    from core.skill.envelopes import Target

    demos, n_phases = _suite(name)
    start = time.perf_counter()
    seg = segment(demos, n_phases, learn_weights=False, random_state=0)
    prepared = seg.inputs.demos
    values = [np.asarray(p.orientations if target == "orientation" else p.positions, dtype=float) for p in prepared]
    tgt = Target(target, primitive, values, [np.asarray(b, dtype=np.int64) for b in seg.boundaries],
                 float(seg.inputs.dt), 0, {})
    m, d = len(values), tgt.n_dims
    inside: dict[str, list[np.ndarray]] = {t: [] for t in THRESHOLDS}
    levels: dict[str, list[np.ndarray]] = {"n-2": [], "n-1": [], "n": []}
    ks = []
    for i in range(m):
        train = [j for j in range(m) if j != i]
        _, m2 = normalised_errors(*tgt.held_out(list(range(m)), i))
        level_1 = [(*tgt.held_out(train, j), len(train) - 1) for j in train]
        level_2 = []
        for a in range(len(train)):
            pair = (train[a], train[(a + 1) % len(train)])
            rest = [j for j in train if j not in pair]
            model, durations = tgt.fit(rest)
            level_2.extend(normalised_errors(*tgt.read(model, durations, j))[1] for j in pair)
        thr = _thresholds(level_1, level_2, len(train), d, confidence)
        for t in THRESHOLDS:
            inside[t].append(m2 <= thr[t])
        levels["n"].append(m2)
        levels["n-1"].extend(normalised_errors(e, cov)[1] for e, cov, _ in level_1)
        levels["n-2"].extend(level_2)
        ks.append([fit_scaled_f(np.concatenate(levels["n-1"][-len(train):]), d)[1],
                   fit_scaled_f(np.concatenate(level_2), d)[1]])
    return {"set": name, "target": target, "primitive": primitive, "n_demos": m, "samples": int(sum(len(v) for v in
            inside["one-dof"])), "joint": {t: float(np.mean(np.concatenate(v))) for t, v in inside.items()},
            "quantile": {lv: float(np.quantile(np.concatenate(v), confidence)) for lv, v in levels.items()},
            "k_median": [float(x) for x in np.median(np.array(ks), axis=0)], "wall_s": time.perf_counter() - start}


def wide_suite(family: str, seed: int, target: str = "position", primitive: str = "promp",
               start: int | None = None, size: int = 6) -> dict[str, Any]:
    """Leave-one-out coverage of the skill's calibration (``"cross-validated"``) on one dev suite of a
    :mod:`benchmarks.domains.phased` family, the true N given (``start``: only ``size`` demonstrations from it)."""
    from benchmarks.domains.phased import DEV_SEEDS, phased_suite
    from core.segmentation import segment
    from planning.coverage import loo_coverage

    if int(seed) >= 10_000 and int(seed) not in DEV_SEEDS:
        raise SystemExit(f"seed {seed} looks like a test seed: this study reads dev seeds only")
    suite = phased_suite(family, int(seed))
    demos = list(suite.demos)
    if start is not None:
        demos = demos[int(start):int(start) + size]
    t0 = time.perf_counter()
    seg = segment(demos, suite.n_phases, learn_weights=False, random_state=0)
    rep = loo_coverage(demos, primitive=primitive, target=target, segmentation=seg, random_state=0,
                       calibrations=("cross-validated",))
    c = "cross-validated"
    return {"family": family, "seed": int(seed), "start": start, "target": target, "primitive": primitive,
            "n_demos": rep.n_demos, "n_phases": rep.n_phases,
            "folds": [{"samples": f["samples"], "per_axis": f[c]["per_axis"], "joint": f[c]["joint"]}
                      for f in rep.folds], "wall_s": time.perf_counter() - t0}


def pool(rows: list[dict[str, Any]], confidence: float = Q2) -> dict[str, float]:
    """Sample-weighted per-axis and joint coverage of the folds of ``rows`` (:func:`wide_suite`'s), with the fold
    standard error of each and the joint figure's resolution (:mod:`benchmarks.coverage_report`)."""
    from benchmarks.coverage_report import fold_standard_error, nominal_resolution

    folds = [f for r in rows for f in r["folds"]]
    w = np.array([f["samples"] for f in folds], dtype=float)
    out: dict[str, float] = {"suites": float(len(rows)), "folds": float(len(folds))}
    for region in ("per_axis", "joint"):
        x = np.array([f[region] for f in folds])
        out[region] = float(x @ w / w.sum())
        out[f"{region}_se"] = fold_standard_error(w, x)
    out["resolution"] = nominal_resolution(w, confidence)
    return out


def draw_spread(rows: list[dict[str, Any]], k: int, draws: int = 20_000, seed: int = 0,
                region: str = "joint") -> dict[str, float]:
    """The pooled figure of ``k`` suites drawn without replacement from ``rows``: its 5 %, 50 % and 95 % points."""
    if not 1 <= k <= len(rows):
        raise ValueError(f"cannot draw {k} of {len(rows)} suites")
    w = np.array([sum(f["samples"] for f in r["folds"]) for r in rows], dtype=float)
    inside = np.array([sum(f["samples"] * f[region] for f in r["folds"]) for r in rows])
    rng = np.random.default_rng(seed)
    idx = np.array([rng.choice(len(rows), size=k, replace=False) for _ in range(draws)])
    v = inside[idx].sum(axis=1) / w[idx].sum(axis=1)
    return {"p05": float(np.quantile(v, 0.05)), "median": float(np.median(v)), "p95": float(np.quantile(v, 0.95))}


def _wide(args: argparse.Namespace) -> int:
    from benchmarks.domains.phased import phased_suite
    from benchmarks.evaluation import cpu_model

    lo, hi = (int(v) for v in args.seeds.split("-"))
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for family in args.wide.split(","):
        for seed in range(lo, hi + 1):
            m = len(phased_suite(family, seed).demos)
            for start in ((0, m - 6) if args.cuts else (None,)):
                for target in args.targets.split(","):
                    if target == "orientation" and family != "orientation-twist":
                        continue
                    for primitive in args.primitives.split(","):
                        r = wide_suite(family, seed, target, primitive, start)
                        rows.append(r)
                        p = pool([r])
                        print(f"{family}:{seed}:{start} {target:11s} {primitive:5s} M={r['n_demos']:2d} "
                              f"N={r['n_phases']}  {100 * p['per_axis']:5.1f} / {100 * p['joint']:5.1f}  "
                              f"({r['wall_s']:.0f} s)", flush=True)
    summary: dict[str, Any] = {}
    for key in sorted({f"{r['target']}/{r['primitive']}" for r in rows}):
        group = [r for r in rows if f"{r['target']}/{r['primitive']}" == key]
        summary[key] = pool(group)
        summary[key]["draws"] = {str(k): draw_spread(group, k) for k in (2, 3) if k <= len(group)}
        s = summary[key]
        print(f"pooled {key:20s} {len(group)} suites, {int(s['folds'])} folds: per axis {100 * s['per_axis']:.2f} "
              f"(± {100 * s['per_axis_se']:.2f}), joint {100 * s['joint']:.2f} (± {100 * s['joint_se']:.2f}; "
              f"resolution ± {100 * s['resolution']:.2f}); joint of 2 / 3 suites drawn: " + "; ".join(
                  f"{d['p05'] * 100:.1f}–{d['p95'] * 100:.1f} (median {d['median'] * 100:.1f})"
                  for d in s["draws"].values()), flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps({"cpu": cpu_model(), "python": platform.python_version(), "confidence": Q2,
                                        "wall_s": time.perf_counter() - t0, "families": args.wide.split(","),
                                        "seeds": args.seeds, "cuts": bool(args.cuts), "summary": summary,
                                        "runs": rows}, indent=1) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    from benchmarks.coverage_report import cut_names
    from benchmarks.domains.phased import DEV_SEEDS
    from benchmarks.evaluation import cpu_model

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--targets", default="position,orientation")
    parser.add_argument("--primitives", default="promp,gmr")
    parser.add_argument("--wide", default=None, help="families: the skill's own coverage on many dev suites")
    parser.add_argument("--seeds", default="0-29", help="dev seeds of --wide, LO-HI")
    parser.add_argument("--cuts", action="store_true", help="--wide on each suite's first and last 6")
    args = parser.parse_args(argv)
    if args.wide is not None:
        return _wide(args)
    rows = []
    t0 = time.perf_counter()
    for seed in DEV_SEEDS:
        for name in cut_names(seed):
            for target in args.targets.split(","):
                for primitive in args.primitives.split(","):
                    r = study_cut(name, target, primitive)
                    rows.append(r)
                    print(f"{name:16s} {target:11s} {primitive:5s} " + "  ".join(
                        f"{t} {100 * r['joint'][t]:5.1f}" for t in THRESHOLDS) + "  Q(n-2, n-1, n) " + ", ".join(
                        f"{r['quantile'][lv]:.3g}" for lv in ("n-2", "n-1", "n")) + f"  ({r['wall_s']:.0f} s)",
                        flush=True)
    summary: dict[str, dict[str, float]] = {}
    for key in sorted({f"{r['target']}/{r['primitive']}" for r in rows}):
        group = [r for r in rows if f"{r['target']}/{r['primitive']}" == key]
        w = np.array([r["samples"] for r in group], dtype=float)
        summary[key] = {t: float(np.array([r["joint"][t] for r in group]) @ w / w.sum()) for t in THRESHOLDS}
        print(f"pooled {key:20s} " + "  ".join(f"{t} {100 * v:5.1f}" for t, v in summary[key].items()))
    if args.out is not None:
        args.out.write_text(json.dumps({"cpu": cpu_model(), "python": platform.python_version(),
                                        "confidence": Q2, "wall_s": time.perf_counter() - t0,
                                        "summary": summary, "runs": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
