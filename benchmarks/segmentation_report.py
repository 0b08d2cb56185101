"""Segmentation report: Cadence against per-demonstration change-point peers on dev and test seeds, N given.

``python -m benchmarks.segmentation_report [--out docs/segmentation_report.json] [--test-seeds 2] [--entropy E]``

For every family of :mod:`benchmarks.domains.phased` it scores, at the true N, boundary F1@δ (δ = max(5 samples,
0.2 s), one-to-one matching, pooled over demonstrations) of

- ``cadence`` — :func:`core.segment` with its defaults (``boundaries``; at the other instant its ``onsets``);
- ``kernelcpd`` — ``ruptures.KernelCPD(kernel="rbf")`` on each demonstration alone, ``n_bkps = N − 1``, on the
  standardised [speed, velocity, channels] of the prepared demonstration;
- ``dynp`` — the exact L2 partition of ``ruptures.Dynp(model="l2")``, same inputs and ``n_bkps``, computed by
  ``KernelCPD(kernel="linear")`` (C code; :mod:`benchmarks.baselines.changepoint`, tested equal to ``Dynp``);

against the documented instant (a transport has covered 2 % / 98 % of its way) and the other one (0 % / 100 %).
Dev seeds are ``DEV_SEEDS``; test seeds are drawn when the report runs (their entropy is written so the run can be
repeated) and nothing in the pipeline was chosen on them.  The hand-labelled ICSC-HMM recordings
(:mod:`benchmarks.realdata`: wiping, grating, and the two peeling recordings — one demonstration each, 45 and 33
segments) are scored at δ = 0.2 s, never tuned on.

Writes a JSON file with every figure; ``--markdown`` prints the README table generated from it and
``--readme README.md`` rewrites the README's block between ``<!-- segmentation-report:begin -->`` and
``<!-- segmentation-report:end -->`` from the JSON (``tests/test_readme.py`` fails when the two disagree).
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

from benchmarks.domains.phased import DEV_SEEDS, FAMILIES, draw_test_seeds, phased_suite
from benchmarks.evaluation import cpu_model, pooled_f1, rewrite_block
from core.demos import PreparedDemonstration, prepare
from core.metrics import boundary_tolerance

__all__ = ["pooled_f1", "peer_boundaries", "run", "markdown", "readme_block", "main"]

BEGIN, END = "<!-- segmentation-report:begin -->", "<!-- segmentation-report:end -->"

METHODS = ("cadence", "kernelcpd", "dynp")


def peer_boundaries(method: str, prepared: Sequence[PreparedDemonstration], n_phases: int) -> list[np.ndarray]:
    """N − 1 boundaries per demonstration from a ruptures peer run on each demonstration alone
    (:func:`benchmarks.baselines.changepoint.optimal_partition` on its z-scored [speed, velocity, channels])."""
    from benchmarks.baselines.changepoint import KERNELS, optimal_partition, peer_signal

    return [optimal_partition(peer_signal(d), n_phases - 1, kernel=KERNELS[method]) for d in prepared]


def _score_suite(demos: Sequence[Any], n_phases: int, dt: float, truths: dict[str, Sequence[np.ndarray]],
                 tolerance: int, auto: bool = True) -> dict[str, Any]:
    from core import segment

    prepared = prepare(list(demos))
    row: dict[str, Any] = {}
    if auto:  # model order: the default criterion, the paper's J(N) and Eq (20) alone, from one sweep
        t0 = time.perf_counter()
        sel = segment(prepared, n_phases="auto").selection
        assert sel is not None
        row.update(n_auto=sel.best_bic_eff, n_j=sel.best_j, n_bic=sel.best_bic,
                   auto_seconds=time.perf_counter() - t0)
    t0 = time.perf_counter()
    seg = segment(prepared, n_phases=n_phases)
    detections: dict[str, tuple[Sequence[np.ndarray], Sequence[np.ndarray]]] = {
        "cadence": (seg.boundaries, seg.onsets)
    }
    row["cadence_seconds"] = time.perf_counter() - t0
    for peer in ("kernelcpd", "dynp"):
        t0 = time.perf_counter()
        b = peer_boundaries(peer, prepared, n_phases)
        row[f"{peer}_seconds"] = time.perf_counter() - t0
        detections[peer] = (b, b)
    for method, (settled, onsets) in detections.items():
        for instant, truth in truths.items():
            det = settled if instant == "settled" else onsets
            row[f"{method}_{instant}"] = pooled_f1(det, truth, tolerance)
    return row


def _suite_rows(seeds: Sequence[int], split: str, log: Callable[[str], None]) -> list[dict[str, Any]]:
    rows = []
    for family in FAMILIES:
        for seed in seeds:
            s = phased_suite(family, seed)
            row = dict(family=family, seed=int(seed), split=split, n_phases=s.n_phases, n_demos=len(s.demos),
                       rate_hz=1.0 / s.dt)
            row.update(_score_suite(s.demos, s.n_phases, s.dt, {"settled": s.boundaries, "onset": s.onsets},
                                    boundary_tolerance(s.dt)))
            rows.append(row)
            log(f"{split:4s} {family:18s} seed {seed:>10d}  N={s.n_phases}  " + "  ".join(
                f"{m} {row[f'{m}_settled']:.3f}/{row[f'{m}_onset']:.3f}" for m in METHODS))
    return rows


def _real_rows(log: Callable[[str], None]) -> list[dict[str, Any]]:
    from benchmarks.realdata import load

    rows = []
    for name in ("wiping_fender", "grating_robotframe", "peeling"):
        for group in load(name):
            data = group.as_domain()
            tol = int(np.ceil(0.2 / data.dt - 1e-9))
            row = dict(family=group.name, seed=-1, split="real", n_phases=group.n_phases, n_demos=len(data.demos),
                       rate_hz=1.0 / data.dt)
            row.update(_score_suite(data.demos, group.n_phases, data.dt,
                                    {"settled": data.boundaries, "onset": data.boundaries}, tol, auto=False))
            rows.append(row)
            log(f"real {group.name:18s}  N={group.n_phases}  " + "  ".join(
                f"{m} {row[f'{m}_settled']:.3f}" for m in METHODS))
    return rows


def run(n_test_seeds: int = 2, entropy: int | None = None, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Every figure of the report as a JSON-able dict."""
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    test_seeds, used_entropy = draw_test_seeds(n_test_seeds, entropy=entropy)
    rows = _suite_rows(DEV_SEEDS, "dev", log) + _suite_rows(test_seeds, "test", log) + _real_rows(log)
    summary: dict[str, Any] = {}
    for split in ("dev", "test"):
        sub = [r for r in rows if r["split"] == split]
        summary[split] = {
            f"{m}_{i}": {"mean": float(np.mean([r[f"{m}_{i}"] for r in sub])),
                         "min": float(np.min([r[f"{m}_{i}"] for r in sub]))}
            for m in METHODS for i in ("settled", "onset")
        }
        summary[split]["cadence_beats_best_peer"] = int(sum(
            r["cadence_settled"] >= max(r["kernelcpd_settled"], r["dynp_settled"]) for r in sub))
        summary[split]["n_suites"] = len(sub)
        for key in ("n_auto", "n_j", "n_bic"):
            summary[split][f"{key}_correct"] = int(sum(r[key] == r["n_phases"] for r in sub))
    return dict(cpu=cpu_model(), python=platform.python_version(), test_entropy=used_entropy, test_seeds=test_seeds,
                dev_seeds=list(DEV_SEEDS), rows=rows, summary=summary)


def markdown(report: dict[str, Any]) -> str:
    """The README's results table, generated from a report."""
    fams = list(dict.fromkeys(r["family"] for r in report["rows"] if r["split"] != "real"))
    lines = ["| family | Cadence test (dev) | KernelCPD test (dev) | Dynp test (dev) | Cadence onsets test | N* right, "
             "test (dev): BIC_eff / J(N) |", "|---|---|---|---|---|---|"]
    for fam in fams:
        cells = []
        for m in METHODS:
            t = np.mean([r[f"{m}_settled"] for r in report["rows"] if r["family"] == fam and r["split"] == "test"])
            d = np.mean([r[f"{m}_settled"] for r in report["rows"] if r["family"] == fam and r["split"] == "dev"])
            cells.append(f"{t:.2f} ({d:.2f})")
        test = [r for r in report["rows"] if r["family"] == fam and r["split"] == "test"]
        dev = [r for r in report["rows"] if r["family"] == fam and r["split"] == "dev"]
        o = np.mean([r["cadence_onset"] for r in test])

        def right(rows: list[dict[str, Any]], key: str) -> str:
            return f"{sum(r[key] == r['n_phases'] for r in rows)}/{len(rows)}"

        lines.append(f"| {fam} | " + " | ".join(cells) + f" | {o:.2f} | {right(test, 'n_auto')} "
                     f"({right(dev, 'n_auto')}) / {right(test, 'n_j')} ({right(dev, 'n_j')}) |")
    for r in report["rows"]:
        if r["split"] == "real":
            lines.append(f"| real: {r['family']} (δ = 0.2 s) | {r['cadence_settled']:.2f} | "
                         f"{r['kernelcpd_settled']:.2f} | {r['dynp_settled']:.2f} | – | – |")
    return "\n".join(lines)


def readme_block(report: dict[str, Any]) -> str:
    """What stands between the README's markers: the machine and seeds line, the summary, the table."""
    dev, test = report["summary"]["dev"], report["summary"]["test"]
    n_dev, n_test = dev["n_suites"], test["n_suites"]
    head = (
        f"N given, F1@δ (δ = max(5 samples, 0.2 s)) at the documented instant (a transport has covered 2 % / 98 %"
        f" of its way); test seeds {report['test_seeds']} (entropy {report['test_entropy']}), dev seeds "
        f"{report['dev_seeds']}; {report['cpu']}, Python {report['python']}.  Mean over the {n_test} test suites: "
        f"Cadence {test['cadence_settled']['mean']:.3f} (worst {test['cadence_settled']['min']:.3f}), KernelCPD "
        f"{test['kernelcpd_settled']['mean']:.3f} (worst {test['kernelcpd_settled']['min']:.3f}), Dynp "
        f"{test['dynp_settled']['mean']:.3f}; Cadence ≥ the best peer on {test['cadence_beats_best_peer']} of "
        f"{n_test} (dev: {dev['cadence_beats_best_peer']} of {n_dev}).  At the other instant (onset / arrival, "
        f"Cadence scored with its `onsets`): Cadence {test['cadence_onset']['mean']:.3f} (worst "
        f"{test['cadence_onset']['min']:.3f}), KernelCPD {test['kernelcpd_onset']['mean']:.3f}.  N chosen "
        f"automatically (candidates 2..8): right on {test['n_auto_correct']} of {n_test} test suites with the "
        f"effective-sample BIC, {test['n_j_correct']} with the paper's J(N), {test['n_bic_correct']} with Eq (20) "
        f"alone (dev: {dev['n_auto_correct']} / {dev['n_j_correct']} / {dev['n_bic_correct']} of {n_dev})."
    )
    return f"{BEGIN}\n{head}\n\n{markdown(report)}\n{END}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/segmentation_report.json"))
    parser.add_argument("--test-seeds", type=int, default=2)
    parser.add_argument("--entropy", type=int, default=None, help="repeat an earlier run's test seeds")
    parser.add_argument("--markdown", action="store_true", help="print the README table of --out and exit")
    parser.add_argument("--readme", type=Path, default=None, help="rewrite this README's report block from --out")
    args = parser.parse_args(argv)
    if args.markdown:
        print(markdown(json.loads(args.out.read_text())))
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
