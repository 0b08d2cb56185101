"""Coverage report: leave-one-out coverage of the skills' 2σ regions, per axis, joint and angular, on three sets.

``python -m benchmarks.coverage_report --out docs/coverage.json`` runs :func:`planning.coverage.loo_coverage`
(positions: ProMP and GMR; orientations: the ProMP and GMR tangent-space models) on

- ``hammer`` — the bundled hammering demonstrations (M = 6, orientation as poses), N = 4 (the tests' setting);
- ``letters`` — all 15 handwritten "S" of :func:`core.datasets.load_letters` (2-D), N = 5 (the tests' setting);
- ``simulator`` — :mod:`benchmarks.domains.phased` family ``orientation-twist`` (positions and orientations,
  M = 8–16), the true N given: the dev seeds (``DEV_SEEDS``: the calibration was chosen on these) and test
  seeds drawn when the report runs (their entropy is written, ``--entropy`` repeats a draw);
- ``simulator-dev-6`` — the few-demonstration regime of the hammer data on simulated ground: each dev suite cut
  to its first and to its last ``CUT`` = 6 demonstrations (M = 6, as the hammer's), segmented and evaluated as
  a set of its own.

Every region is computed from each fold's training demonstrations only, under the calibrations of
:data:`planning.coverage.CALIBRATIONS`; ``"cross-validated"`` is what :func:`core.skill.learn.learn_skill` gives
a skill (:data:`core.skill.envelopes.DEFAULT_CALIBRATION`).  The folds of one (set, target, model) run in one
process; ``--jobs`` spreads those runs over processes.  The JSON carries the CPU model, Python, the date and the
wall time of every run.

Each pooled figure carries two spreads: the standard error over its folds (:func:`fold_standard_error`) and the
joint region's *resolution* (:func:`nominal_resolution`), the standard error with which an exactly calibrated
region would be measured on those folds when a held-out demonstration lies wholly inside or outside it — the
usual case, its error being mostly its own offset.  Six demonstrations measure a joint figure to ± 8.5 %, the
two test suites (≈ 25 demonstrations) to ± 4 %; when every fold happens to be inside, the fold standard error is
≈ 0 while the resolution stays.  ``--from`` recomputes the summary of an earlier JSON from its runs.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import textwrap
import time
from concurrent.futures import ProcessPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

FAMILY = "orientation-twist"
HAMMER_N, LETTERS_N = 4, 5
#: demonstrations in a cut of a dev suite (the hammer data's M)
CUT = 6


def cut_names(seed: int) -> list[str]:
    """Set names of the first and the last ``CUT`` demonstrations of the dev suite ``seed``."""
    from benchmarks.domains.phased import phased_suite

    m = len(phased_suite(FAMILY, int(seed)).demos)
    return [f"simulator:{seed}:{start}" for start in (0, m - CUT)]


def _suite(name: str) -> tuple[list[Any], int]:
    """Demonstrations and N of one set name: "hammer", "letters", "simulator:<seed>" or "simulator:<seed>:<start>"
    (``CUT`` demonstrations of the suite from ``start``)."""
    if name == "hammer":
        from core.datasets import load_hammer

        return load_hammer(orientation="pose"), HAMMER_N
    if name == "letters":
        from core.datasets import load_letters

        return load_letters("S"), LETTERS_N
    from benchmarks.domains.phased import phased_suite

    parts = name.split(":")
    suite = phased_suite(FAMILY, int(parts[1]))
    demos = list(suite.demos)
    if len(parts) == 3:
        start = int(parts[2])
        if not 0 <= start <= len(demos) - CUT:
            raise SystemExit(f"{name}: a cut of {CUT} from {start} does not fit {len(demos)} demonstrations")
        demos = demos[start:start + CUT]
    return demos, int(suite.n_phases)


def _run(task: tuple[str, str, str]) -> dict[str, Any]:
    """One (set, target, model): segmentation (seeded, weights not learned) and the leave-one-out coverage."""
    from core.segmentation import segment
    from planning.coverage import loo_coverage

    name, target, primitive = task
    demos, n_phases = _suite(name)
    start = time.perf_counter()
    cpu = time.process_time()
    seg = segment(demos, n_phases, learn_weights=False, random_state=0)
    rep = loo_coverage(demos, primitive=primitive, target=target, segmentation=seg, random_state=0)
    out = rep.to_dict()
    out.update(set=name, wall_s=time.perf_counter() - start, cpu_s=time.process_time() - cpu)
    return out


def tasks_for(names: list[str]) -> list[tuple[str, str, str]]:
    tasks = []
    for name in names:
        targets = ("position",) if name == "letters" else ("position", "orientation")
        for target in targets:
            for primitive in ("promp", "gmr"):
                tasks.append((name, target, primitive))
    return tasks


def run(names: list[str], jobs: int = 1, log: Any = print) -> list[dict[str, Any]]:
    tasks = tasks_for(names)
    if jobs <= 1:
        results = []
        for t in tasks:
            results.append(_run(t))
            log(_line(results[-1]))
        return results
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        results = []
        for r in pool.map(_run, tasks):
            results.append(r)
            log(_line(r))
    return results


def _line(r: dict[str, Any]) -> str:
    pa, jt = r["per_axis"], r["joint"]
    cells = "  ".join(f"{c} {100 * pa[c]:5.1f}/{100 * jt[c]:5.1f}" for c in pa)
    return f"{r['set']:18s} {r['target']:11s} {r['primitive']:5s} M={r['n_demos']:2d} N={r['n_phases']}  {cells}  " \
           f"({r['wall_s']:.0f} s)"


def summary(results: list[dict[str, Any]], dev: list[str], test: list[str],
            dev6: list[str] | None = None) -> dict[str, Any]:
    """Per (set group, target, model) the pooled per-axis and joint coverage of every calibration.

    The simulator's dev and test seeds (and the dev suites' six-demonstration cuts) are pooled per group by sample
    (the folds' sample counts), so a suite with more demonstrations weighs more, as in one larger leave-one-out.
    """
    groups = {"hammer": ["hammer"], "letters": ["letters"], "simulator-dev": dev, "simulator-test": test,
              "simulator-dev-6": list(dev6 or [])}
    out: dict[str, Any] = {}
    for group, names in groups.items():
        for r in results:
            if r["set"] not in names:
                continue
            key = f"{group}/{r['target']}/{r['primitive']}"
            acc = out.setdefault(key, {"sets": [], "per_axis": {}, "joint": {}, "by_set": {}, "_w": {}})
            acc["sets"].append(r["set"])
            acc["by_set"][r["set"]] = {c: {"per_axis": r["per_axis"][c], "joint": r["joint"][c]} for c in r["per_axis"]}
            samples = np.array([f["samples"] for f in r["folds"]], dtype=float)
            for c in r["per_axis"]:
                ax = np.array([f[c]["per_axis"] for f in r["folds"]])
                jt = np.array([f[c]["joint"] for f in r["folds"]])
                w = acc["_w"].get(c, 0.0)
                acc["per_axis"][c] = (acc["per_axis"].get(c, 0.0) * w + float(ax @ samples)) / (w + samples.sum())
                acc["joint"][c] = (acc["joint"].get(c, 0.0) * w + float(jt @ samples)) / (w + samples.sum())
                acc["_w"][c] = w + float(samples.sum())
    for key, acc in out.items():
        del acc["_w"]
        group = key.split("/")[0]
        folds = [(f["samples"], f) for r in results if r["set"] in groups[group]
                 and f"{group}/{r['target']}/{r['primitive']}" == key for f in r["folds"]]
        w = np.array([n for n, _ in folds], dtype=float)
        acc["folds"] = len(folds)
        acc["se"] = {region: {c: fold_standard_error(w, np.array([f[c][region] for _, f in folds]))
                              for c in acc[region]} for region in ("per_axis", "joint")}
        acc["resolution"] = nominal_resolution(w, float(results[0].get("confidence", Q2_DEFAULT)))
    return out


#: the nominal confidence of the 2σ region, P(|Z| ≤ 2) (what the runs carry; used when one does not)
Q2_DEFAULT = 0.9544997361036416


def nominal_resolution(weights: np.ndarray, confidence: float) -> float:
    """How finely these folds can measure a joint coverage: the standard error of the sample-weighted mean
    coverage of a region that is exactly calibrated (``q``) when each held-out demonstration lies inside or
    outside it as a whole.

    A demonstration's errors are strongly correlated in time (its offset from the mean dominates them), so a
    held-out demonstration is in effect one draw: with weights ``w_i`` (samples) the mean of K Bernoulli(q) folds
    has ``SE = √(q(1 − q)·Σ w_i²) / Σ w_i`` (equal weights: ``√(q(1 − q)/K)``, ± 8.5 % at K = 6, ± 3.4 % at
    K = 38).  Unlike :func:`fold_standard_error` it does not collapse when every fold happens to be wholly
    inside; it is an upper bound for regions whose demonstrations are partly inside.
    """
    w = np.asarray(weights, dtype=float)
    q = float(confidence)
    if w.size == 0 or not 0.0 < q < 1.0:
        return float("nan")
    return float(np.sqrt(q * (1.0 - q) * np.sum(w**2)) / w.sum())


def fold_standard_error(weights: np.ndarray, values: np.ndarray) -> float:
    """Standard error of the sample-weighted mean of per-fold coverages, the folds taken as the independent units.

    A held-out demonstration's samples are strongly correlated (a whole trajectory tends to lie inside or outside
    a joint region), so the fold, not the sample, is the unit: with weights ``w_i`` (samples) and fold coverages
    ``x_i`` the mean is ``p = Σ w_i x_i / Σ w_i`` and ``SE² = K/(K − 1) · Σ w_i² (x_i − p)² / (Σ w_i)²`` (the
    ratio estimator's linearised variance; equal weights give the usual ``s/√K``).  NaN with fewer than 2 folds.
    """
    w = np.asarray(weights, dtype=float)
    x = np.asarray(values, dtype=float)
    k = w.size
    if k < 2:
        return float("nan")
    p = float(w @ x / w.sum())
    return float(np.sqrt(k / (k - 1) * np.sum(w**2 * (x - p) ** 2)) / w.sum())


def main(argv: list[str] | None = None) -> int:
    from benchmarks.domains.phased import DEV_SEEDS, draw_test_seeds
    from benchmarks.evaluation import cpu_model
    from core.skill.envelopes import DEFAULT_CALIBRATION

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="write the report as JSON")
    parser.add_argument("--jobs", type=int, default=1, help="processes for the (set, target, model) runs")
    parser.add_argument("--entropy", type=int, default=None, help="repeat an earlier run's test seeds")
    parser.add_argument("--test-seeds", type=int, default=2, help="simulator test seeds to draw")
    parser.add_argument("--readme", type=Path, default=None,
                        help="rewrite the coverage block of this README (with --from: without re-running)")
    parser.add_argument("--from", dest="from_json", type=Path, default=None,
                        help="an earlier report's JSON: its summary recomputed from its runs (no re-run)")
    parser.add_argument("--sets", default="hammer,letters,dev,dev6,test",
                        help="comma-separated subset of hammer, letters, dev, dev6, test")
    args = parser.parse_args(argv)
    if args.from_json is not None:
        report = json.loads(args.from_json.read_text())
        # the summary again from the runs' folds (the pooling and its standard errors as this version computes them)
        report["summary"] = summary(report["runs"], [f"simulator:{s}" for s in report.get("dev_seeds", [])],
                                    [f"simulator:{s}" for s in report.get("test_seeds", [])],
                                    list(report.get("dev_cuts", [])))
        print(table(report))
        if args.out is not None:
            args.out.write_text(json.dumps(report, indent=1) + "\n")
        if args.readme is not None:
            write_readme(args.readme, report)
        return 0
    chosen = set(args.sets.split(","))
    test_seeds, entropy = draw_test_seeds(args.test_seeds, entropy=args.entropy)
    dev = [f"simulator:{s}" for s in DEV_SEEDS] if "dev" in chosen else []
    test = [f"simulator:{s}" for s in test_seeds] if "test" in chosen else []
    dev6 = [c for s in DEV_SEEDS for c in cut_names(s)] if "dev6" in chosen else []
    names = dev + dev6 + [n for n in ("hammer", "letters") if n in chosen] + test  # dev first: chosen on them
    started = datetime.now(UTC)
    t0 = time.perf_counter()
    results = run(names, args.jobs, log=lambda s: print(s, flush=True))
    report = {
        "cpu": cpu_model(), "python": platform.python_version(), "date": started.strftime("%Y-%m-%d %H:%M UTC"),
        "wall_s": time.perf_counter() - t0, "jobs": int(args.jobs), "skill_calibration": DEFAULT_CALIBRATION,
        "family": FAMILY, "dev_seeds": list(DEV_SEEDS) if dev else [], "test_seeds": test_seeds if test else [],
        "dev_cuts": dev6, "cut": CUT,
        "test_entropy": entropy, "confidence": results[0]["confidence"] if results else None,
        "summary": summary(results, dev, test, dev6), "runs": results,
    }
    print(table(report))
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=1) + "\n")
    if args.readme is not None:
        write_readme(args.readme, report)
    return 0


BEGIN, END = "<!-- coverage:begin -->", "<!-- coverage:end -->"
MODEL_NAMES = {"gmr": "GMR", "promp": "ProMP"}


def _cell(report: dict[str, Any], key: str) -> str:
    acc = report["summary"].get(key)
    if acc is None:
        return "–"
    c = report["skill_calibration"]
    return f"{100 * acc['per_axis'][c]:.1f} / {100 * acc['joint'][c]:.1f}"


def readme_block(report: dict[str, Any]) -> str:
    """The README's coverage block (between ``BEGIN`` and ``END``), generated from a report."""
    groups = (("hammer", "hammer (M = 6, N = 4)"), ("letters", "letters “S” (M = 15, N = 5)"),
              ("simulator-test", f"{report['family']}, test seeds {', '.join(map(str, report['test_seeds']))}"),
              ("simulator-dev", f"{report['family']}, dev seeds {', '.join(map(str, report['dev_seeds']))}"),
              ("simulator-dev-6", f"{report['family']}, dev suites cut to their first / last {report.get('cut', 6)}"
                                  " demonstrations"))
    c = report["skill_calibration"]
    outside = []
    for key, _ in groups:
        for t in ("position", "orientation"):
            for p in ("promp", "gmr"):
                acc = report["summary"].get(f"{key}/{t}/{p}")
                for region in ("per_axis", "joint"):
                    if acc is not None and not 0.94 <= acc[region][c] <= 0.96:
                        name = MODEL_NAMES[p]
                        se = acc.get("se", {}).get(region, {}).get(c)
                        spread = f" (± {100 * se:.1f}" if se is not None and np.isfinite(se) else ""
                        res = acc.get("resolution") if region == "joint" else None
                        if spread and res is not None and np.isfinite(res):
                            spread += f"; resolution ± {100 * res:.1f}"
                        spread += ")" if spread else ""
                        figure = f"{100 * acc[region][c]:.1f}{spread}"
                        outside.append(f"{key} {name} {t} {region.replace('_', ' ')} {figure}")
    text = (
        f"Leave-one-demonstration-out coverage of the skills' 2σ regions (nominal {100 * report['confidence']:.2f} %),"
        f" each fold's model calibrated on its own training demonstrations ({c}, what `learn_skill` does); per axis"
        " / joint (the ellipsoid of the full covariance), in %.  Generated by `python -m benchmarks.coverage_report"
        f" --out docs/coverage.json --readme README.md` on {report['date']} ({report['cpu']}); the calibration was "
        "chosen on the dev seeds.  Outside 94–96 % (± one standard error over the folds, a held-out demonstration "
        "taken as the unit; for the joint figures also the resolution, the standard error an exactly calibrated "
        "region would be measured with on these folds if each held-out demonstration lay wholly inside or outside "
        "it): " + ("; ".join(outside) if outside else "none") + "."
        + _spread_sentence(report)
    )
    lines = [BEGIN, *textwrap.wrap(text, 115, break_on_hyphens=False), "",
             "| data | ProMP position | GMR position | ProMP orientation | GMR orientation |", "|---|---|---|---|---|"]
    for key, label in groups:
        cells = [_cell(report, f"{key}/{t}/{p}") for t in ("position", "orientation") for p in ("promp", "gmr")]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append(END)
    return "\n".join(lines)


def _spread_sentence(report: dict[str, Any]) -> str:
    """How far one six-demonstration set's joint figure moves: its range over the dev cuts (empty without them)."""
    c = report["skill_calibration"]
    parts = []
    for t in ("position", "orientation"):
        for p in ("promp", "gmr"):
            acc = report["summary"].get(f"simulator-dev-6/{t}/{p}")
            if acc is None or "by_set" not in acc:
                continue
            joint = [100 * v[c]["joint"] for v in acc["by_set"].values()]
            parts.append(f"{MODEL_NAMES[p]} {t} {min(joint):.1f}–{max(joint):.1f}")
    if not parts:
        return ""
    return (f"  One set of {report.get('cut', 6)} demonstrations is a coarse measurement of a joint region: over the "
            f"{len(report.get('dev_cuts', []))} dev cuts one cut's joint figure ranged " + ", ".join(parts) + " %.")


def write_readme(path: Path, report: dict[str, Any]) -> None:
    text = path.read_text()
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{path} has no {BEGIN} … {END} block")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(head + readme_block(report) + tail)


def table(report: dict[str, Any]) -> str:
    """Markdown table of the summary: the skill's calibration first, the others after it."""
    skill = report["skill_calibration"]
    lines = [f"Leave-one-out coverage of the 2σ regions (nominal {100 * report['confidence']:.2f} %), per axis / "
             f"joint; CPU {report['cpu']}, {report['date']}",
             "", "| set / target / model | skill (" + skill + ") | student-t | previous | plug-in |",
             "|---|---|---|---|---|"]
    for key, acc in report["summary"].items():
        cells = [f"{100 * acc['per_axis'][c]:.1f} / {100 * acc['joint'][c]:.1f}"
                 for c in (skill, "student-t", "previous", "plug-in") if c in acc["per_axis"]]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
