"""How the two constants of ``n_phases="auto"`` were chosen: a grid over the effective-sample BIC's correlation time
and the smallest state separation, scored on dev seeds only.

``python -m benchmarks.selection_study [--out docs/selection_study.json] [--seeds 0-7]``

For every family of :mod:`benchmarks.domains.phased` and every dev seed it runs the N sweep of
:func:`core.segment` once (diagonal covariances, candidates 2..8) and keeps, per candidate N, the log-likelihood,
the parameter count, the model steps, the decimation and the smallest :func:`core.selection.state_separation`.
The correlation time only enters the choice, not the fits, so one sweep serves the whole grid: each cell
(c, s) re-chooses N* with :func:`core.selection.effective_bic` and :func:`core.selection.choose_admitted`,
exactly as :func:`core.selection.select_n_phases` does, and counts the suites where N* is the true N.  Seeds 0..7
are dev seeds (``DEV_SEEDS`` and the next five; test seeds are drawn from 10 000 up).  The
pipeline's ``SELECTION_CORRELATION_S`` and ``SELECTION_MIN_SEPARATION`` are the best cell
(``tests/test_selection_study.py`` fails when they are not).  Test seeds are never used here.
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

from benchmarks.domains.phased import FAMILIES, phased_suite
from benchmarks.evaluation import cpu_model
from core.selection import choose_admitted, effective_bic, state_separation

__all__ = ["CORRELATION_TIMES", "SEPARATIONS", "sweep_rows", "choose", "grid", "run", "main"]

CORRELATION_TIMES = (0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0)
SEPARATIONS: tuple[float | None, ...] = (None, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
STUDY_SEEDS = tuple(range(8))


def sweep_rows(seeds: Sequence[int], log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """One row per (family, seed): the true N, the period and the per-candidate statistics of the sweep."""
    from core import segment
    from core.demos import prepare

    rows = []
    for family in FAMILIES:
        for seed in seeds:
            suite = phased_suite(family, int(seed))
            t0 = time.perf_counter()
            sel = segment(prepare(list(suite.demos)), n_phases="auto").selection
            assert sel is not None
            rows.append(dict(
                family=family, seed=int(seed), n_true=int(suite.n_phases), dt=float(suite.dt),
                candidates=[dict(n=int(c.n_states), log_likelihood=float(c.log_likelihood),
                                 n_parameters=int(c.n_parameters), n_obs=int(c.n_obs),
                                 decimation=int(c.model.decimation_),
                                 separation=float(np.min(state_separation(c.model.means_), initial=np.inf)))
                            for c in sel.candidates],
                seconds=time.perf_counter() - t0,
            ))
            log(f"{family:18s} seed {seed}: true N {suite.n_phases}, default N* {sel.best}")
    return rows


def choose(row: dict[str, Any], correlation_time: float, min_separation: float | None) -> int:
    """N* of one sweep for one grid cell, by the rule of :func:`core.selection.select_n_phases`."""
    cands = row["candidates"]
    bic_eff = np.array([
        effective_bic(c["log_likelihood"], c["n_parameters"], c["n_obs"],
                      correlation_time / (row["dt"] * c["decimation"]))
        for c in cands
    ])
    chosen, _ = choose_admitted(bic_eff, np.array([c["separation"] for c in cands]), min_separation)
    return int(cands[chosen]["n"])


def grid(rows: Sequence[dict[str, Any]], correlation_times: Sequence[float] = CORRELATION_TIMES,
         separations: Sequence[float | None] = SEPARATIONS) -> list[dict[str, Any]]:
    """Every cell: (c, s), how many suites get the true N, and how many get too few / too many phases."""
    cells = []
    for c in correlation_times:
        for s in separations:
            picks = [choose(r, c, s) - r["n_true"] for r in rows]
            cells.append(dict(correlation_time=float(c), min_separation=s, right=int(sum(p == 0 for p in picks)),
                              under=int(sum(p < 0 for p in picks)), over=int(sum(p > 0 for p in picks))))
    return cells


def run(seeds: Sequence[int] = STUDY_SEEDS, log: Callable[[str], None] = print) -> dict[str, Any]:
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    rows = sweep_rows(seeds, log)
    cells = grid(rows)
    best = max(cells, key=lambda cell: cell["right"])
    return dict(cpu=cpu_model(), python=platform.python_version(), seeds=list(seeds), n_suites=len(rows),
                rows=rows, grid=cells, best=best)


def _table(report: dict[str, Any]) -> str:
    seps = list(dict.fromkeys(cell["min_separation"] for cell in report["grid"]))
    head = "| c (s) | " + " | ".join("none" if s is None else f"s = {s:g}" for s in seps) + " |"
    lines = [head, "|---" * (len(seps) + 1) + "|"]
    for c in dict.fromkeys(cell["correlation_time"] for cell in report["grid"]):
        cells = {cell["min_separation"]: cell for cell in report["grid"] if cell["correlation_time"] == c}
        lines.append(f"| {c:g} | " + " | ".join(str(cells[s]["right"]) for s in seps) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/selection_study.json"))
    parser.add_argument("--seeds", type=int, default=len(STUDY_SEEDS), help="dev seeds 0..K-1")
    args = parser.parse_args(argv)
    report = run(tuple(range(args.seeds)))
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"N right out of {report['n_suites']} dev suites, per correlation time c and separation s:")
    print(_table(report))
    print(f"best: {report['best']}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
