"""Onset study: alternative rules for the other boundary instant (onset / arrival), scored on dev seeds only.

``python -m benchmarks.onset_study [--seeds 0-7] [--cache /tmp/cadence_onset_study] [--out docs/onset_study.json]``

:func:`core.segment` runs once per dev suite of :mod:`benchmarks.domains.phased` (seeds from ``DEV_SEEDS`` and the
further dev seeds 3–7; test seeds are never drawn here) and once per labelled real recording
(:mod:`benchmarks.realdata`); its smoothed positions, Viterbi boundaries and both instants are cached on disk, so
every onset rule is then scored on the same segmentation in seconds.  Rules:

- ``baseline`` — the onsets :func:`core.segment` returned when the cache was built (the code it ran);
- ``threshold`` — the earlier rule of :mod:`core.boundaries`: λ leaves 3 σ of the neighbour's λ (capped at 2 %);
- ``fit`` — :func:`core.boundaries.transport_instants` as the code stands now (the two-regime fit), and its
  variants (one option changed at a time: ``rise``, ``periodic_r2``, the exponent grid, one fixed exponent).

The same rules are also scored with the HSMM left out (``summary_true_boundaries``): the simulator's documented
boundaries stand in for the Viterbi ones, so what is left is the rule's own error.

Scores are boundary F1@δ (δ = max(5 samples, 0.2 s)) pooled over demonstrations against the onset ground truth
(0 % / 100 % of a move) and, as a check that nothing else moved, the documented instant (2 % / 98 %).  The real
recordings are scored against their labels (δ = 0.2 s) for both instants; they are reported, never tuned on.
"""

from __future__ import annotations

import argparse
import json
import pickle
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.domains.phased import DEV_SEEDS, FAMILIES, phased_suite
from benchmarks.evaluation import cpu_model, parse_seeds, pooled_f1
from core.metrics import boundary_tolerance

__all__ = ["build_cache", "load_cache", "threshold_rule", "score", "run", "main"]

CACHE = Path("/tmp/cadence_onset_study")
MORE_DEV_SEEDS = (3, 4, 5, 6, 7)


def _segment_suite(demos: Sequence[Any], n_phases: int) -> dict[str, Any]:
    from core import segment
    from core.demos import prepare

    prepared = prepare(list(demos))
    t0 = time.perf_counter()
    seg = segment(prepared, n_phases=n_phases)
    return dict(
        positions=[np.asarray(d.positions) for d in seg.inputs.demos],
        viterbi=[np.asarray(b) for b in seg.alignment.boundaries],
        boundaries=[np.asarray(b) for b in seg.boundaries],
        onsets=[np.asarray(b) for b in seg.onsets],
        seconds=time.perf_counter() - t0,
    )


def build_cache(
    seeds: Sequence[int], cache: Path = CACHE, log: Callable[[str], None] = print, real: bool = True
) -> None:
    """Segment every dev suite (and the real recordings) once; one pickle per suite under ``cache``."""
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    cache.mkdir(parents=True, exist_ok=True)
    for seed in seeds:
        if int(seed) >= 10_000:
            raise ValueError(f"seed {seed} is a test seed (≥ 10 000); the onset study uses dev seeds only")
        for family in FAMILIES:
            path = cache / f"{family}-{seed}.pkl"
            if path.exists():
                continue
            s = phased_suite(family, int(seed))
            entry = dict(
                family=family,
                seed=int(seed),
                split="dev",
                dt=s.dt,
                n_phases=s.n_phases,
                tolerance=boundary_tolerance(s.dt),
                truth_settled=list(s.boundaries),
                truth_onset=list(s.onsets),
                kinds=list(s.kinds),
            )
            entry.update(_segment_suite(s.demos, s.n_phases))
            path.write_bytes(pickle.dumps(entry))
            log(f"cached {family} seed {seed} ({entry['seconds']:.1f} s)")
    if real:
        from benchmarks.realdata import load

        for name in ("wiping_fender", "grating_robotframe", "peeling"):
            for k, group in enumerate(load(name)):
                path = cache / f"real-{name}-{k}.pkl"
                if path.exists():
                    continue
                data = group.as_domain()
                entry = dict(
                    family=group.name,
                    seed=-1,
                    split="real",
                    dt=data.dt,
                    n_phases=group.n_phases,
                    tolerance=int(np.ceil(0.2 / data.dt - 1e-9)),
                    truth_settled=list(data.boundaries),
                    truth_onset=list(data.boundaries),
                    kinds=[],
                )
                entry.update(_segment_suite(data.demos, group.n_phases))
                path.write_bytes(pickle.dumps(entry))
                log(f"cached {group.name}")


def load_cache(cache: Path = CACHE, seeds: Sequence[int] | None = None) -> list[dict[str, Any]]:
    """Every cached suite (dev suites of ``seeds`` if given, and the real recordings)."""
    out = []
    for path in sorted(cache.glob("*.pkl")):
        entry = pickle.loads(path.read_bytes())
        if entry["split"] == "dev" and seeds is not None and entry["seed"] not in seeds:
            continue
        out.append(entry)
    return out


def threshold_rule(positions: np.ndarray, viterbi: np.ndarray) -> np.ndarray:
    """The earlier onset rule (main at cc61bab): λ leaves 3 σ of the stationary neighbour's λ, capped at 2 %."""
    from core.boundaries import SETTLE, _strictly_increasing, transports

    P = np.asarray(positions, dtype=float)
    b = np.asarray(viterbi, dtype=np.int64)
    ons = b.copy()
    edges = np.concatenate([[0], b, [P.shape[0]]]).astype(np.int64)

    def level(tr: Any, begin: int, end: int) -> float:
        q = (end - begin) // 4
        lam = (P[begin + q : end - q] - tr.origin) @ tr.chord / float(np.linalg.norm(tr.chord)) ** 2
        return SETTLE if lam.size < 3 else min(SETTLE, max(3.0 * float(np.std(lam)), 1e-3))

    for tr in transports(P, b):
        k, lam, t50 = tr.phase, tr.covered, tr.half_way
        quiet = np.flatnonzero(lam[:t50] <= level(tr, edges[k - 1], edges[k]))
        onset = int(quiet[-1]) + 1 if quiet.size else tr.start
        arrived = np.flatnonzero(lam[t50:] >= 1.0 - level(tr, edges[k + 1], edges[k + 2]))
        arrival = t50 + int(arrived[0]) if arrived.size else tr.end
        ons[k - 1], ons[k] = tr.offset + min(onset, tr.start), tr.offset + max(arrival, tr.end)
    return _strictly_increasing(ons, P.shape[0]) if b.size >= 2 else ons


def fit_rule(**options: Any) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The onsets of :func:`core.boundaries.transport_instants` with its onset options overridden."""
    from core.boundaries import transport_instants

    def rule(positions: np.ndarray, viterbi: np.ndarray) -> np.ndarray:
        return transport_instants(positions, viterbi, **options)[1]

    return rule


def _current_settled(positions: np.ndarray, viterbi: np.ndarray) -> np.ndarray:
    from core.boundaries import boundary_instants

    return boundary_instants(positions, viterbi)[0]


RULES: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "threshold": threshold_rule,
    "fit": fit_rule(),
}


def variants() -> dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]]:
    """One option of the fit changed at a time around the defaults (the sensitivity the constants were chosen on)."""
    from core.boundaries import EXPONENTS

    out: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {}
    for rise in (0.1, 0.2, 0.3, 0.4):
        out[f"rise={rise}"] = fit_rule(rise=rise)
    for r2 in (0.4, 0.8, 1.0):
        out[f"periodic_r2={r2}"] = fit_rule(periodic_r2=r2)
    for top in (4.0, 6.0, 12.0):
        out[f"p<={top:g}"] = fit_rule(exponents=np.arange(1.0, top + 1e-9, 0.25))
    out["p=3 only"] = fit_rule(exponents=np.array([3.0]))
    assert EXPONENTS[-1] == 8.0
    return out


def score(
    entries: Sequence[dict[str, Any]], rules: dict[str, Callable[..., np.ndarray]] | None = None
) -> list[dict[str, Any]]:
    """One row per cached suite: F1 at the onset of every rule, and F1 at the documented instant (cached and now)."""
    rules = RULES if rules is None else rules
    rows = []
    for e in entries:
        tol = e["tolerance"]
        row: dict[str, Any] = dict(
            family=e["family"],
            seed=e["seed"],
            split=e["split"],
            baseline_onset=pooled_f1(e["onsets"], e["truth_onset"], tol),
            baseline_settled=pooled_f1(e["boundaries"], e["truth_settled"], tol),
        )
        settled_now = [_current_settled(p, v) for p, v in zip(e["positions"], e["viterbi"])]
        row["current_settled"] = pooled_f1(settled_now, e["truth_settled"], tol)
        row["settled_unchanged"] = bool(all(np.array_equal(a, b) for a, b in zip(settled_now, e["boundaries"])))
        for name, rule in rules.items():
            det = [rule(p, v) for p, v in zip(e["positions"], e["viterbi"])]
            row[f"{name}_onset"] = pooled_f1(det, e["truth_onset"], tol)
        rows.append(row)
    return rows


def summarise(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> dict[str, Any]:
    """Per family (dev) mean / min of every key, the dev totals, and the real rows."""
    out: dict[str, Any] = {"families": {}, "dev": {}, "real": {}}
    dev = [r for r in rows if r["split"] == "dev"]
    for fam in dict.fromkeys(r["family"] for r in dev):
        sub = [r for r in dev if r["family"] == fam]
        out["families"][fam] = {
            k: {"mean": float(np.mean([r[k] for r in sub])), "min": float(np.min([r[k] for r in sub]))} for k in keys
        }
    for k in keys:
        vals = [r[k] for r in dev]
        out["dev"][k] = {
            "mean": float(np.mean(vals)),
            "min": float(np.min(vals)),
            "suites_ge_0.80": int(sum(v >= 0.80 for v in vals)),
            "n_suites": len(vals),
        }
    for r in rows:
        if r["split"] == "real":
            out["real"][r["family"]] = {k: r[k] for k in keys}
    return out


def true_boundary_rows(
    seeds: Sequence[int], rules: dict[str, Callable[..., np.ndarray]] | None = None
) -> list[dict[str, Any]]:
    """The rules with the HSMM left out: the simulator's documented boundaries stand in for the Viterbi ones, so
    what is left of the onset error is the rule's own (one row per dev suite; no cache, no segmentation)."""
    from core.demos import prepare

    rules = RULES if rules is None else rules
    rows = []
    for seed in seeds:
        if int(seed) >= 10_000:
            raise ValueError(f"seed {seed} is a test seed (≥ 10 000); the onset study uses dev seeds only")
        for family in FAMILIES:
            s = phased_suite(family, int(seed))
            prepared = prepare(list(s.demos))
            tol = boundary_tolerance(s.dt)
            row: dict[str, Any] = dict(family=family, seed=int(seed), split="dev")
            for name, rule in rules.items():
                det = [rule(d.positions, b) for d, b in zip(prepared, s.boundaries)]
                row[f"{name}_onset"] = pooled_f1(det, s.onsets, tol)
            rows.append(row)
    return rows


def _timing(entries: Sequence[dict[str, Any]], repeats: int = 3) -> float:
    """Median over ``repeats`` runs of the seconds :func:`core.boundaries.boundary_instants` takes per
    demonstration (both instants), over every cached dev demonstration."""
    from core.boundaries import boundary_instants

    demos = [(p, v) for e in entries if e["split"] == "dev" for p, v in zip(e["positions"], e["viterbi"])]
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for p, v in demos:
            boundary_instants(p, v)
        runs.append((time.perf_counter() - t0) / max(len(demos), 1))
    return float(np.median(runs))


def run(
    seeds: Sequence[int], cache: Path = CACHE, log: Callable[[str], None] = print, with_variants: bool = True
) -> dict[str, Any]:
    """Build the cache if needed, score every rule (and the variants of the fit); every figure as a JSON-able
    dict: per family and over all dev suites (``summary``), over ``DEV_SEEDS`` alone (``summary_dev_seeds``)."""
    build_cache(seeds, cache, log)
    entries = load_cache(cache, seeds)
    rules = dict(RULES, **(variants() if with_variants else {}))
    t0 = time.perf_counter()
    rows = score(entries, rules)
    keys = ["baseline_onset", *[f"{n}_onset" for n in rules], "baseline_settled", "current_settled"]
    core_rows = [r for r in rows if r["split"] != "dev" or r["seed"] in DEV_SEEDS]
    oracle = true_boundary_rows(seeds)
    return dict(
        cpu=cpu_model(),
        seeds=list(seeds),
        rules=list(rules),
        score_seconds=time.perf_counter() - t0,
        seconds_per_demonstration=_timing(entries),
        settled_unchanged_everywhere=bool(all(r["settled_unchanged"] for r in rows)),
        summary=summarise(rows, keys),
        summary_dev_seeds=summarise(core_rows, keys),
        summary_true_boundaries=summarise(oracle, [f"{n}_onset" for n in RULES]),
        rows=rows,
        rows_true_boundaries=oracle,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=parse_seeds, default=[*DEV_SEEDS, *MORE_DEV_SEEDS])
    parser.add_argument("--cache", type=Path, default=CACHE)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--no-variants", action="store_true", help="score the rules only, not the fit's variants")
    args = parser.parse_args(argv)
    report = run(args.seeds, args.cache, with_variants=not args.no_variants)
    main_keys = ["baseline_onset", "threshold_onset", "fit_onset", "baseline_settled", "current_settled"]
    for title, s in (
        ("all dev seeds", report["summary"]),
        (f"DEV_SEEDS {list(DEV_SEEDS)}", report["summary_dev_seeds"]),
    ):
        print(f"\n{title}: F1 mean/min per family")
        print(f"{'family':20s} " + " ".join(f"{k[:16]:>16s}" for k in main_keys))
        for fam, v in s["families"].items():
            print(f"{fam:20s} " + " ".join(f"{v[k]['mean']:9.3f}/{v[k]['min']:.3f}" for k in main_keys))
        print(
            f"{'dev mean/min':20s} "
            + " ".join(f"{s['dev'][k]['mean']:9.3f}/{s['dev'][k]['min']:.3f}" for k in main_keys)
        )
        print(
            f"{'dev suites >= 0.80':20s} "
            + " ".join(f"{s['dev'][k]['suites_ge_0.80']:>10d}/{s['dev'][k]['n_suites']:<5d}" for k in main_keys)
        )
        for fam, v in s["real"].items():
            print(f"{fam:20s} " + " ".join(f"{v[k]:16.3f}" for k in main_keys))
    s = report["summary_true_boundaries"]
    print("\nthe simulator's documented boundaries in place of the Viterbi ones (the rule's own error), mean/min")
    for fam, v in s["families"].items():
        print(
            f"{fam:20s} " + " ".join(f"{n} {v[f'{n}_onset']['mean']:.3f}/{v[f'{n}_onset']['min']:.3f}" for n in RULES)
        )
    d = s["dev"]
    print(f"{'dev':20s} " + " ".join(f"{n} {d[f'{n}_onset']['mean']:.3f}/{d[f'{n}_onset']['min']:.3f}" for n in RULES))
    s = report["summary"]
    print("\nvariants of the fit (all dev seeds): mean, min, suites >= 0.80; real recordings " + ", ".join(s["real"]))
    for name in report["rules"]:
        k = f"{name}_onset"
        real = " ".join(f"{v[k]:.3f}" for v in s["real"].values())
        print(
            f"{name:16s} {s['dev'][k]['mean']:.3f} {s['dev'][k]['min']:.3f} {s['dev'][k]['suites_ge_0.80']:3d}  {real}"
        )
    print(
        f"documented instant unchanged everywhere: {report['settled_unchanged_everywhere']}; both instants "
        f"{1e3 * report['seconds_per_demonstration']:.2f} ms per demonstration (median of 3; {report['cpu']})"
    )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
