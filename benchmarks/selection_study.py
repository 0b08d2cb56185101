"""How the constants of ``n_phases="auto"`` were chosen: a grid over the effective-sample BIC's correlation time,
the transitional-state rule (separation and brevity) and the skipped-state limit, scored on dev seeds only.

``python -m benchmarks.selection_study [--out docs/selection_study.json] [--seeds 8]``, then
``python -m benchmarks.selection_study --check 70-83`` (a held-out dev fold, below)

For every family of :mod:`benchmarks.domains.phased` and every dev seed, and for the paper's UAV-, AV- and
Manip-Sim at seeds 100.. (half as many), it runs the N sweep of :func:`core.segment` once (diagonal covariances,
candidates 2..8) and keeps, per candidate N, the log-likelihood, the parameter count, the model steps, the
decimation, every interior state's :func:`core.selection.state_separation`, D_min and every demonstration's decoded
phase durations.  These constants only enter the choice, not the fits — except the second start above the choice
(:func:`core.selection.select_n_phases`, ``restart``), which the sweep makes for the pipeline's own cell, so other
cells see the candidates as that cell left them — and one sweep serves the whole grid: each
cell (c, s, ρ, θ, f) re-chooses N* with :func:`core.selection.effective_bic`,
:func:`core.selection.transition_separation`, :func:`core.selection.collapsed_fraction` and
:func:`core.selection.choose_admitted`, exactly as :func:`core.selection.select_n_phases` does, and counts the
suites where N* is the true N.  Seeds 0..13 (``DEV_SEEDS`` and the next eleven) and 100.. are dev seeds; test
seeds are drawn from 10 000 up, and ``benchmarks.profile_learn`` uses UAV-Sim seed 7.  The pipeline's
``SELECTION_CORRELATION_S``, ``SELECTION_MIN_SEPARATION``, ``SELECTION_TRANSITION_RATIO``,
``SELECTION_MAX_COLLAPSED`` and ``SELECTION_COLLAPSE_FACTOR`` are the best cell (``tests/test_selection_study.py``
fails when they are not).  Test seeds are never used here.

A grid chosen on 189 suites is optimistic about the suites it was chosen on.  ``--check A-B`` sweeps the dev seeds
A..B (and the paper's simulators at 100 + A..), which no choice was made on, and adds to the report how many of
those suites the chosen cell gets right and the best any cell gets there (``check``); the grid and the cell stay.
The fold must be one that no choice in the pipeline was made on: seeds 14–69 have since been used to design and
measure the alignment's restarts, so the committed check is seeds 70–83.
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

from benchmarks.domains import av, manip, uav
from benchmarks.domains.phased import FAMILIES, phased_suite
from benchmarks.evaluation import cpu_model, parse_seeds
from core.selection import (
    choose_admitted,
    collapsed_fraction,
    effective_bic,
    state_separation,
    transition_separation,
)

__all__ = ["CORRELATION_TIMES", "SEPARATIONS", "TRANSITION_RATIOS", "MAX_COLLAPSED", "COLLAPSE_FACTORS",
           "sweep_rows", "choose", "grid", "run", "main"]

CORRELATION_TIMES = (0.25, 0.35, 0.5, 0.75, 1.0, 1.5, 2.0)
SEPARATIONS: tuple[float | None, ...] = (None, 0.25, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
TRANSITION_RATIOS: tuple[float | None, ...] = (None, 0.35, 0.5, 0.65, 0.8)
MAX_COLLAPSED: tuple[float | None, ...] = (None, 0.1, 0.2, 0.3, 0.4, 0.5)
COLLAPSE_FACTORS = (1.0, 1.5, 2.0)
STUDY_SEEDS = tuple(range(14))
PAPER_SIMULATORS = {"uav-sim": uav, "av-sim": av, "manip-sim": manip}
PAPER_SEED_OFFSET = 100


def _suites(seeds: Sequence[int]) -> Any:
    """(family, seed, demos, true N, dt) of every dev suite: the phased families, then the paper's simulators."""
    for family in FAMILIES:
        for seed in seeds:
            s = phased_suite(family, int(seed))
            yield family, int(seed), s.demos, int(s.n_phases), float(s.dt)
    for family, make in PAPER_SIMULATORS.items():
        for seed in seeds[: max(1, len(seeds) // 2)]:
            d = make(seed=PAPER_SEED_OFFSET + int(seed))
            yield family, PAPER_SEED_OFFSET + int(seed), d.demos, int(d.n_phases), float(d.dt)


def sweep_rows(seeds: Sequence[int], log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """One row per (family, seed): the true N, the period and the per-candidate statistics of the sweep."""
    from core import segment
    from core.demos import prepare

    rows = []
    for family, seed, demos, n_true, dt in _suites(seeds):
        t0 = time.perf_counter()
        prepared = prepare(list(demos))
        lengths = [d.positions.shape[0] for d in prepared]
        sel = segment(prepared, n_phases="auto").selection
        assert sel is not None
        rows.append(dict(
            family=family, seed=seed, n_true=n_true, dt=dt,
            candidates=[dict(n=int(c.n_states), log_likelihood=float(c.log_likelihood),
                             n_parameters=int(c.n_parameters), n_obs=int(c.n_obs),
                             decimation=int(c.model.decimation_),
                             separations=state_separation(c.model.means_).tolist(),
                             min_duration=int(c.model.min_duration_ * c.model.decimation_),
                             durations=[np.diff(np.r_[0, b, T]).astype(int).tolist()
                                        for b, T in zip(c.boundaries, lengths)])
                        for c in sel.candidates],
            seconds=time.perf_counter() - t0,
        ))
        log(f"{family:18s} seed {seed}: true N {n_true}, default N* {sel.best}")
    return rows


def _bic_eff(row: dict[str, Any], correlation_time: float) -> np.ndarray:
    return np.array([
        effective_bic(c["log_likelihood"], c["n_parameters"], c["n_obs"],
                      correlation_time / (row["dt"] * c["decimation"]))
        for c in row["candidates"]
    ])


def _collapsed(row: dict[str, Any], collapse_factor: float) -> np.ndarray:
    return np.array([
        collapsed_fraction([np.cumsum(d)[:-1] for d in c["durations"]], [int(np.sum(d)) for d in c["durations"]],
                           c["min_duration"], collapse_factor)
        for c in row["candidates"]
    ])


def _separation(row: dict[str, Any], ratio: float | None) -> np.ndarray:
    return np.array([
        transition_separation(np.array(c["separations"], dtype=float), np.array(c["durations"]), ratio)
        for c in row["candidates"]
    ])


def choose(row: dict[str, Any], correlation_time: float, min_separation: float | None,
           max_collapsed: float | None = None, collapse_factor: float = 1.0,
           transition_ratio: float | None = None) -> int:
    """N* of one sweep for one grid cell, by the rule of :func:`core.selection.select_n_phases`."""
    cands = row["candidates"]
    collapsed = None if max_collapsed is None else _collapsed(row, collapse_factor)
    chosen, _ = choose_admitted(_bic_eff(row, correlation_time), _separation(row, transition_ratio),
                                min_separation, collapsed, max_collapsed)
    return int(cands[chosen]["n"])


def grid(rows: Sequence[dict[str, Any]], correlation_times: Sequence[float] = CORRELATION_TIMES,
         separations: Sequence[float | None] = SEPARATIONS,
         max_collapsed: Sequence[float | None] = MAX_COLLAPSED,
         collapse_factors: Sequence[float] = COLLAPSE_FACTORS,
         transition_ratios: Sequence[float | None] = TRANSITION_RATIOS) -> list[dict[str, Any]]:
    """Every cell: (c, s, ρ, θ, f), how many suites get the true N, and how many get too few / too many phases
    (s = None: no transitional rule, listed once with ρ = None; θ = None: no skipped-state limit, listed once with
    f = 1).  The same choice as :func:`choose`, with each row's BIC_eff curve, separations and skipped-state
    fractions computed once per c, ρ and f."""
    bic = {c: [_bic_eff(r, c) for r in rows] for c in correlation_times}
    coll = {f: [_collapsed(r, f) for r in rows] for f in collapse_factors}
    seps = {rho: [_separation(r, rho) for r in rows] for rho in transition_ratios}
    ns = [np.array([c["n"] for c in r["candidates"]]) for r in rows]
    cells = []
    for c in correlation_times:
        for s in separations:
            for rho in (transition_ratios[:1] if s is None else transition_ratios):
                for theta in max_collapsed:
                    for f in (collapse_factors[:1] if theta is None else collapse_factors):
                        picks = [int(ns[i][choose_admitted(bic[c][i], seps[rho][i], s, coll[f][i], theta)[0]])
                                 - r["n_true"] for i, r in enumerate(rows)]
                        cells.append(dict(correlation_time=float(c), min_separation=s, transition_ratio=rho,
                                          max_collapsed=theta, collapse_factor=float(f),
                                          right=int(sum(p == 0 for p in picks)), under=int(sum(p < 0 for p in picks)),
                                          over=int(sum(p > 0 for p in picks))))
    return cells


def run(seeds: Sequence[int] = STUDY_SEEDS, log: Callable[[str], None] = print) -> dict[str, Any]:
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    rows = sweep_rows(seeds, log)
    cells = grid(rows)
    best = max(cells, key=lambda cell: cell["right"])
    return dict(cpu=cpu_model(), python=platform.python_version(), seeds=list(seeds), n_suites=len(rows),
                rows=rows, grid=cells, best=best)


def _table(report: dict[str, Any], max_collapsed: float | None, collapse_factor: float,
           transition_ratio: float | None) -> str:
    """N right per (c, s) at one skipped-state cell (θ, f) and one brevity ratio ρ (s = None at any ρ)."""
    cells_here = [cell for cell in report["grid"] if cell["max_collapsed"] == max_collapsed
                  and cell["collapse_factor"] == collapse_factor
                  and (cell["min_separation"] is None or cell["transition_ratio"] == transition_ratio)]
    seps = list(dict.fromkeys(cell["min_separation"] for cell in cells_here))
    head = "| c (s) | " + " | ".join("none" if s is None else f"s = {s:g}" for s in seps) + " |"
    lines = [head, "|---" * (len(seps) + 1) + "|"]
    for c in dict.fromkeys(cell["correlation_time"] for cell in cells_here):
        cells = {cell["min_separation"]: cell for cell in cells_here if cell["correlation_time"] == c}
        lines.append(f"| {c:g} | " + " | ".join(str(cells[s]["right"]) for s in seps) + " |")
    return "\n".join(lines)


def dumps(report: dict[str, Any]) -> str:
    """The report as JSON with one line per sweep row and per grid cell (the rows carry every duration)."""
    parts = []
    for key, value in report.items():
        if key in ("rows", "grid"):
            body = ",\n".join("  " + json.dumps(item, separators=(",", ":")) for item in value)
            parts.append(f'"{key}": [\n{body}\n ]')
        elif key == "check":  # its rows one per line too
            head = {k: v for k, v in value.items() if k != "rows"}
            body = ",\n".join("   " + json.dumps(item, separators=(",", ":")) for item in value["rows"])
            parts.append(f'"check": {json.dumps(head)[:-1]}, "rows": [\n{body}\n ]}}')
        else:
            parts.append(f"{json.dumps(key)}: {json.dumps(value)}")
    return "{\n " + ",\n ".join(parts) + "\n}\n"


def check(report: dict[str, Any], seeds: Sequence[int], log: Callable[[str], None] = print) -> dict[str, Any]:
    """The chosen cell on a held-out dev fold: the sweep on ``seeds`` (none of them among the report's), how many of
    its suites the report's best cell gets right, and the best any cell of the grid gets there."""
    if set(seeds) & set(report["seeds"]):
        raise ValueError(f"the check fold must not share seeds with the study's {report['seeds']}")
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    rows = sweep_rows(seeds, log)
    best = report["best"]
    right = sum(choose(r, best["correlation_time"], best["min_separation"], best["max_collapsed"],
                       best["collapse_factor"], best["transition_ratio"]) == r["n_true"] for r in rows)
    return dict(seeds=list(seeds), n_suites=len(rows), right=int(right),
                best_any_cell=max(c["right"] for c in grid(rows)), rows=rows)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/selection_study.json"))
    parser.add_argument("--seeds", type=int, default=len(STUDY_SEEDS), help="dev seeds 0..K-1")
    parser.add_argument("--check", default=None, metavar="A-B",
                        help="only sweep the held-out dev fold A..B and add it to --out's report (the grid and the "
                             "chosen cell stay)")
    args = parser.parse_args(argv)
    if args.check is not None:
        report = json.loads(args.out.read_text())
        report.pop("check", None)
        report["check"] = check(report, tuple(parse_seeds(args.check)))
        args.out.write_text(dumps(report))
        c = report["check"]
        print(f"held-out dev fold {args.check}: the chosen cell right on {c['right']} of {c['n_suites']} "
              f"(best any cell {c['best_any_cell']}), against {report['best']['right']} of {report['n_suites']} "
              f"on the seeds it was chosen on; wrote {args.out}")
        return 0
    report = run(tuple(range(args.seeds)))
    args.out.write_text(dumps(report))
    best = report["best"]
    for theta, f, rho in ((None, 1.0, None), (best["max_collapsed"], best["collapse_factor"], None),
                          (best["max_collapsed"], best["collapse_factor"], best["transition_ratio"])):
        print(f"N right out of {report['n_suites']} dev suites, per correlation time c and separation s, "
              f"brevity ratio {rho}, skipped-state limit {theta} (factor {f:g}):")
        print(_table(report, theta, f, rho))
    print(f"best: {report['best']}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
