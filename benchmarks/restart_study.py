"""Restart study: what the split-and-merge restart of the alignment changes, N given, on a fold of dev seeds.

``python -m benchmarks.restart_study --seeds 56-69 [--families a,b] [--out F.json]``

For every family of :mod:`benchmarks.domains.phased` and every seed of the fold, :func:`core.segment` runs at the
true N twice in one process — as it is, and with :func:`core.segmentation.alignment.split_merge_fit` switched off
(:func:`without_split_merge`) — and scores boundary F1@δ at the documented instant (``boundaries``) and at the other
one (``onsets``), δ = max(5 samples, 0.2 s).  The summary counts the suites at F1 ≥ 0.90 with and without, the
suites made better and worse, and the mean paired difference with its BCa 95 % interval (one unit per suite).
Dev seeds only: the restart's design was made on seeds 14–41 and it was measured on 14–27, 42–55 and 56–69 (issue
12's notes); a fold above 69 is one nobody has looked at.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.domains.phased import FAMILIES, phased_suite
from benchmarks.evaluation import cpu_model, parse_seeds, pooled_f1
from benchmarks.stats import bca_ci

__all__ = ["without_split_merge", "suite_row", "summarise", "run", "main"]

ARMS = ("with", "without")


@contextlib.contextmanager
def without_split_merge() -> Iterator[None]:
    """Within the block, :func:`core.segmentation.align` runs without its split-and-merge restart."""
    from core.segmentation import alignment

    original = alignment.split_merge_fit
    alignment.split_merge_fit = lambda *args, **kwargs: None
    try:
        yield
    finally:
        alignment.split_merge_fit = original


def suite_row(family: str, seed: int) -> dict[str, Any]:
    """F1 at both instants, the final log-likelihood and the time of both arms on one suite."""
    from core import segment
    from core.demos import prepare
    from core.metrics import boundary_tolerance

    suite = phased_suite(family, int(seed))
    prepared = prepare(list(suite.demos))
    tol = boundary_tolerance(suite.dt)
    row: dict[str, Any] = dict(family=family, seed=int(seed), n_phases=int(suite.n_phases))
    for arm in ARMS:
        context = without_split_merge() if arm == "without" else contextlib.nullcontext()
        with context:
            t0 = time.perf_counter()
            seg = segment(prepared, n_phases=suite.n_phases)
            row[f"{arm}_seconds"] = time.perf_counter() - t0
        row[f"{arm}_settled"] = pooled_f1(seg.boundaries, suite.boundaries, tol)
        row[f"{arm}_onset"] = pooled_f1(seg.onsets, suite.onsets, tol)
        row[f"{arm}_log_likelihood"] = float(seg.alignment.log_likelihood)
    return row


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Suites at F1 ≥ 0.90 (and onsets ≥ 0.80) per arm, better / worse, the paired mean difference and its CI."""
    diff = np.array([r["with_settled"] - r["without_settled"] for r in rows], dtype=float)
    lo, hi = bca_ci(diff, n_resamples=2000, seed=0)
    return dict(
        n_suites=len(rows),
        **{f"{arm}_at_least_0.90": int(sum(r[f"{arm}_settled"] >= 0.90 for r in rows)) for arm in ARMS},
        **{f"{arm}_onsets_at_least_0.80": int(sum(r[f"{arm}_onset"] >= 0.80 for r in rows)) for arm in ARMS},
        better=int(np.sum(diff > 1e-12)), worse=int(np.sum(diff < -1e-12)),
        mean_difference=float(diff.mean()) if diff.size else float("nan"), ci95=[lo, hi],
        seconds={arm: float(sum(r[f"{arm}_seconds"] for r in rows)) for arm in ARMS},
    )


def run(seeds: Sequence[int], families: Sequence[str] = tuple(FAMILIES),
        log: Callable[[str], None] = print) -> dict[str, Any]:
    """Every row and the summary, JSON-able."""
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    rows = []
    for family in families:
        for seed in seeds:
            row = suite_row(family, seed)
            rows.append(row)
            log(f"{family:18s} seed {seed:3d} N={row['n_phases']}  with {row['with_settled']:.3f}  "
                f"without {row['without_settled']:.3f}")
    return dict(cpu=cpu_model(), seeds=list(seeds), families=list(families), rows=rows, summary=summarise(rows))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", required=True, help="a dev fold, A-B (inclusive)")
    parser.add_argument("--families", default=",".join(FAMILIES))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    if any(s >= 10_000 for s in seeds):
        parser.error("dev seeds only (test seeds are drawn from 10 000 up)")
    families = [f for f in args.families.split(",") if f]
    unknown = sorted(set(families) - set(FAMILIES))
    if unknown:
        parser.error(f"unknown families {unknown}; choose from {sorted(FAMILIES)}")
    report = run(seeds, families)
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=1))
    print(json.dumps(report["summary"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
