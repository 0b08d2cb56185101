"""Recurrent-phase report: :func:`core.segmentation.segment_recurrent` against per-demonstration change-point peers.

``python -m benchmarks.recurrent_report [--out docs/recurrent_report.json] [--test-seeds 2] [--entropy E]``

Tasks whose phases recur (wiping strokes, peeling cycles) have no common number of segments, so the left-to-right
pipeline of :func:`core.segment` does not apply to them as they are.  For every family of
:mod:`benchmarks.domains.recurrent`, on dev seeds 0–3 (every choice of the recurrent segmentation was made on
these) and on test seeds drawn when the report runs (their entropy is written), it scores boundary F1@δ (δ =
max(5 samples, 0.2 s), one-to-one matching, pooled over demonstrations) of

- ``cadence`` — :func:`core.segmentation.segment_recurrent` given K, the number of kinds of phase (its documented
  instants; ``cadence_viterbi``: the Viterbi boundaries before :mod:`core.boundaries` moves them);
- ``kernelcpd`` and ``dynp`` — the peers of :mod:`benchmarks.segmentation_report` on each demonstration alone,
  given that demonstration's true number of boundaries (more than K tells: the count of every demonstration);

and the same on the ICSC-HMM recordings whose labels recur (:mod:`benchmarks.realdata`: wiping, 2 kinds in 9
segments; the two peeling recordings, 4 and 5 kinds in 45 and 33 segments), at δ = 0.2 s, never tuned on.  The
left-to-right pipeline's figures on the same recordings (given the number of segments) are in
``docs/segmentation_report.json``.

Writes a JSON file with every figure; ``--readme README.md`` rewrites the README's block between
``<!-- recurrent-report:begin -->`` and ``<!-- recurrent-report:end -->`` from it (``tests/test_readme.py`` fails
when the two disagree).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.domains.phased import draw_test_seeds
from benchmarks.domains.recurrent import DEV_SEEDS, RECURRENT_FAMILIES, recurrent_suite
from benchmarks.evaluation import cpu_model, pooled_f1, rewrite_block
from core.demos import prepare
from core.metrics import boundary_tolerance

__all__ = ["run", "markdown", "readme_block", "main", "REAL_SETS"]

BEGIN, END = "<!-- recurrent-report:begin -->", "<!-- recurrent-report:end -->"
METHODS = ("cadence", "kernelcpd", "dynp")
REPORT_DEV_SEEDS = DEV_SEEDS[:4]
REAL_SETS = ("wiping_fender", "peeling")


def _score(demos: Sequence[Any], n_kinds: int, truth: Sequence[np.ndarray], tolerance: int) -> dict[str, Any]:
    from benchmarks.baselines.changepoint import KERNELS, optimal_partition, peer_signal
    from core.segmentation.recurrent import segment_recurrent

    prepared = prepare(list(demos))
    t0 = time.perf_counter()
    seg = segment_recurrent(prepared, n_kinds)
    row: dict[str, Any] = dict(cadence_seconds=time.perf_counter() - t0)
    row["cadence"] = pooled_f1(seg.boundaries, truth, tolerance)
    row["cadence_viterbi"] = pooled_f1([p.boundaries for p in seg.paths], truth, tolerance)
    row["n_detected"] = int(sum(b.size for b in seg.boundaries))
    row["n_true"] = int(sum(np.asarray(b).size for b in truth))
    for peer in ("kernelcpd", "dynp"):
        t0 = time.perf_counter()
        det = [optimal_partition(peer_signal(d), int(np.asarray(b).size), kernel=KERNELS[peer])
               for d, b in zip(prepared, truth)]
        row[f"{peer}_seconds"] = time.perf_counter() - t0
        row[peer] = pooled_f1(det, truth, tolerance)
    return row


def _suite_rows(seeds: Sequence[int], split: str, log: Callable[[str], None]) -> list[dict[str, Any]]:
    rows = []
    for family in RECURRENT_FAMILIES:
        for seed in seeds:
            s = recurrent_suite(family, int(seed))
            row = dict(family=family, seed=int(seed), split=split, n_kinds=s.n_kinds, n_demos=len(s.demos),
                       rate_hz=1.0 / s.dt)
            row.update(_score(s.demos, s.n_kinds, s.boundaries, boundary_tolerance(s.dt)))
            rows.append(row)
            log(f"{split:4s} {family:14s} seed {seed:>10d}  K={s.n_kinds}  "
                + "  ".join(f"{m} {row[m]:.3f}" for m in METHODS))
    return rows


def _real_rows(log: Callable[[str], None]) -> list[dict[str, Any]]:
    from benchmarks.realdata import load

    rows = []
    for name in REAL_SETS:
        for group in load(name):
            data = group.as_domain()
            tol = int(np.ceil(0.2 / data.dt - 1e-9))
            row = dict(family=group.name, seed=-1, split="real", n_kinds=group.n_kinds, n_demos=len(data.demos),
                       rate_hz=1.0 / data.dt)
            row.update(_score(data.demos, group.n_kinds, data.boundaries, tol))
            rows.append(row)
            log(f"real {group.name:14s}  K={group.n_kinds}  " + "  ".join(f"{m} {row[m]:.3f}" for m in METHODS))
    return rows


def wiping_figure(path: Path) -> Path:
    """The README's picture: :func:`core.segmentation.segment_recurrent` on the wiping recordings (K = 2)."""
    from benchmarks.realdata import load
    from core.plotting import plot_recurrent
    from core.segmentation.recurrent import segment_recurrent

    group = load("wiping_fender")[0]
    data = group.as_domain()
    seg = segment_recurrent(prepare(list(data.demos)), group.n_kinds)
    demos = seg.inputs.demos
    return plot_recurrent(path, [np.arange(d.n_samples) * d.dt for d in demos],
                          [np.linalg.norm(d.velocity, axis=1) for d in demos], seg.labels,
                          reference=list(group.boundaries),
                          names=[f"wiping recording {m + 1}: decoded kinds; the author's labels as ticks"
                                 for m in range(len(demos))])


def run(n_test_seeds: int = 2, entropy: int | None = None, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Every figure of the report as a JSON-able dict."""
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    test_seeds, used_entropy = draw_test_seeds(n_test_seeds, entropy=entropy)
    rows = _suite_rows(REPORT_DEV_SEEDS, "dev", log) + _suite_rows(test_seeds, "test", log) + _real_rows(log)
    summary: dict[str, Any] = {}
    for split in ("dev", "test"):
        sub = [r for r in rows if r["split"] == split]
        summary[split] = {m: {"mean": float(np.mean([r[m] for r in sub])), "min": float(np.min([r[m] for r in sub]))}
                          for m in (*METHODS, "cadence_viterbi")}
        summary[split]["cadence_beats_best_peer"] = int(
            sum(r["cadence"] >= max(r["kernelcpd"], r["dynp"]) for r in sub))
        summary[split]["n_suites"] = len(sub)
    return dict(cpu=cpu_model(), python=platform.python_version(), test_entropy=used_entropy, test_seeds=test_seeds,
                dev_seeds=list(REPORT_DEV_SEEDS), rows=rows, summary=summary)


def markdown(report: dict[str, Any]) -> str:
    """The README's table, generated from a report."""
    lines = ["| family | Cadence test (dev) | Cadence, Viterbi boundaries, test (dev) | KernelCPD test (dev) "
             "| Dynp test (dev) |",
             "|---|---|---|---|---|"]
    for fam in RECURRENT_FAMILIES:
        cells = []
        for m in ("cadence", "cadence_viterbi", "kernelcpd", "dynp"):
            t = np.mean([r[m] for r in report["rows"] if r["family"] == fam and r["split"] == "test"])
            d = np.mean([r[m] for r in report["rows"] if r["family"] == fam and r["split"] == "dev"])
            cells.append(f"{t:.2f} ({d:.2f})")
        lines.append(f"| {fam} | " + " | ".join(cells) + " |")
    for r in report["rows"]:
        if r["split"] == "real":
            lines.append(f"| real: {r['family']} (K = {r['n_kinds']}, δ = 0.2 s) | {r['cadence']:.2f} | "
                         f"{r['cadence_viterbi']:.2f} | {r['kernelcpd']:.2f} | {r['dynp']:.2f} |")
    return "\n".join(lines)


def readme_block(report: dict[str, Any]) -> str:
    """What stands between the README's markers: the machine and seeds line, the summary, the table."""
    dev, test = report["summary"]["dev"], report["summary"]["test"]
    head = (
        f"Phases that recur, K kinds given (the peers get every demonstration's true number of boundaries), F1@δ "
        f"(δ = max(5 samples, 0.2 s)); test seeds {report['test_seeds']} (entropy {report['test_entropy']}), dev "
        f"seeds {report['dev_seeds']}; {report['cpu']}, Python {report['python']}.  Mean over the "
        f"{test['n_suites']} test suites: Cadence {test['cadence']['mean']:.3f} (worst {test['cadence']['min']:.3f}), "
        f"KernelCPD {test['kernelcpd']['mean']:.3f} (worst {test['kernelcpd']['min']:.3f}), Dynp "
        f"{test['dynp']['mean']:.3f}; Cadence ≥ the best peer on {test['cadence_beats_best_peer']} of "
        f"{test['n_suites']} (dev: {dev['cadence_beats_best_peer']} of {dev['n_suites']})."
    )
    return f"{BEGIN}\n{head}\n\n{markdown(report)}\n{END}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/recurrent_report.json"))
    parser.add_argument("--test-seeds", type=int, default=2)
    parser.add_argument("--entropy", type=int, default=None, help="repeat an earlier run's test seeds")
    parser.add_argument("--readme", type=Path, default=None, help="rewrite this README's report block from --out")
    parser.add_argument("--figure", type=Path, default=None,
                        help="only draw the wiping recordings' segmentation (kinds as bands, hand labels as ticks)")
    args = parser.parse_args(argv)
    if args.figure is not None:
        print(wiping_figure(args.figure))
        return 0
    if args.readme is not None:
        rewrite_block(args.readme, BEGIN, END, readme_block(json.loads(args.out.read_text())))
        return 0
    report = run(args.test_seeds, args.entropy)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(json.dumps(report["summary"], indent=1))
    print(markdown(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
