"""The demo in K separate processes, compared run by run (issue 13's must-show).

    python -m tools.demo_identity [--runs 5] [--out demo-identity] [--clone] [--tolerance 1e-9]

Each run is ``cadence demo --out <out>/run_<k>`` in a process of its own (sequentially: the runs must not share
anything but the code).  ``--clone`` first makes a fresh ``git clone`` of the repository's committed HEAD into
``<out>/clone`` and runs the demo there, so uncommitted or untracked files take no part.  Then:

- **identity**: every ``plan_*.json`` of every run is compared with run 1's — every numeric value (arrays and
  scalars: times, positions, covariances, joints, risk figures, solver counters) by the largest absolute
  difference, everything else (feasibility, reasons, statuses) exactly; only timings (keys starting with
  ``time_``, ``plan_time_s``, ``wall_time_s``) are left out;
- **feasibility**: from each run's ``summary.json``, every planning stage feasible, its MuJoCo closed loop a
  success, the Panda's closed loop free of collisions, the HTTP stage's exit code 0;
- **quiet output**: the run's output (stdout and stderr together, plus the demo server's log) has no line with
  ``WARNING`` and no nanobind/OMPL leak message (``leaked ...``).

It prints one row per run and the verdicts, and exits with 1 when anything differs or fails (2 for a usage
error).  The comparison functions (:func:`compare_plan_folders`, :func:`scan_output`, :func:`stage_problems`) work
on folders and text alone, so they can be tested without running the demo.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: keys whose values are wall-clock measurements and legitimately differ between runs
TIMING_KEYS = re.compile(r"^(time_.*|plan_time_s|wall_time_s|solve_time|wall_time|real_time_factor.*)$")
WARNING_LINE = re.compile(r"\bWARNING\b")
LEAK_LINE = re.compile(r"\bleak(ed|s|ing)?\b", re.IGNORECASE)


@dataclass
class PlanComparison:
    """One plan file of one run against run 1's.

    Attributes
    ----------
    max_abs : float
        Largest absolute difference over every numeric value (``inf`` when a shape or a number's presence
        differs, ``nan`` never: a NaN on one side only counts as ``inf``).
    mismatches : list of str
        Paths (``/risk/max_mahalanobis``, ``/position``) whose values differ beyond the tolerance, or whose
        non-numeric values (or structure) differ.
    """

    max_abs: float = 0.0
    mismatches: list[str] = field(default_factory=list)


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _numeric_array(x: Any) -> list[float] | None:
    """``x`` flattened when it is a (nested, rectangular) list of numbers, else None."""
    flat: list[float] = []

    def walk(v: Any, depth: int, shape: list[int]) -> bool:
        if _is_number(v):
            if depth != len(shape):
                return False
            flat.append(float(v))
            return True
        if not isinstance(v, list):
            return False
        if depth == len(shape):
            shape.append(len(v))
        elif shape[depth] != len(v):
            return False
        return all(walk(e, depth + 1, shape) for e in v)

    shape: list[int] = []
    if isinstance(x, list) and x and walk(x, 0, shape):
        return flat
    return None


def _leaves(obj: Any, path: str = "") -> Iterator[tuple[str, Any]]:
    """``(path, value)`` for every numeric array, list of plain values, number or other leaf; timings left out."""
    if isinstance(obj, dict):
        for key in sorted(obj):
            if TIMING_KEYS.match(str(key)):
                continue
            yield from _leaves(obj[key], f"{path}/{key}")
        return
    if isinstance(obj, list):
        if _numeric_array(obj) is not None or all(not isinstance(e, list | dict) for e in obj):
            yield path, obj  # a numeric array, or a list of strings/flags compared as a whole
            return
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{path}[{i}]")
        return
    yield path, obj


def _difference(a: Any, b: Any) -> float:
    """Largest |a − b| of two numbers or equally shaped numeric arrays; ``inf`` when they cannot be compared."""
    if _is_number(a) and _is_number(b):
        fa, fb = float(a), float(b)
        if math.isnan(fa) or math.isnan(fb):
            return 0.0 if math.isnan(fa) and math.isnan(fb) else math.inf
        if math.isinf(fa) or math.isinf(fb):
            return 0.0 if fa == fb else math.inf
        return abs(fa - fb)
    fa_list, fb_list = _numeric_array(a), _numeric_array(b)
    if fa_list is None or fb_list is None or json.dumps(_shape(a)) != json.dumps(_shape(b)):
        return math.inf
    return max((_difference(x, y) for x, y in zip(fa_list, fb_list)), default=0.0)


def _shape(x: Any) -> list[int]:
    shape = []
    while isinstance(x, list):
        shape.append(len(x))
        x = x[0] if x else None
    return shape


def compare_plans(reference: Any, other: Any, tolerance: float = 1e-9) -> PlanComparison:
    """Compare two decoded plan files (``ExecutableTrajectory.to_dict()``), timings left out.

    Parameters
    ----------
    reference, other : dict
    tolerance : float
        Largest absolute difference of a numeric value that still counts as identical.

    Returns
    -------
    PlanComparison
    """
    ref, oth = dict(_leaves(reference)), dict(_leaves(other))
    out = PlanComparison()
    for path in sorted(set(ref) | set(oth)):
        if path not in ref or path not in oth:
            out.max_abs = math.inf
            out.mismatches.append(f"{path} (only in {'run 1' if path in ref else 'this run'})")
            continue
        a, b = ref[path], oth[path]
        numeric = (_is_number(a) or _numeric_array(a) is not None) and (_is_number(b) or _numeric_array(b) is not None)
        if numeric:
            diff = _difference(a, b)
            out.max_abs = max(out.max_abs, diff)
            if diff > tolerance:
                out.mismatches.append(f"{path} (max |Δ| {diff:.3g})")
        elif a != b:
            out.mismatches.append(f"{path} ({json.dumps(a)[:60]} vs {json.dumps(b)[:60]})")
    return out


def compare_plan_folders(reference: Path, other: Path, tolerance: float = 1e-9) -> dict[str, PlanComparison]:
    """Every ``plan_*.json`` of ``reference`` against the same file in ``other`` (a missing or extra file is a
    mismatch).

    Returns
    -------
    dict
        File name → :class:`PlanComparison`.
    """
    names = sorted({p.name for folder in (reference, other) for p in Path(folder).glob("plan_*.json")})
    out = {}
    for name in names:
        a, b = Path(reference) / name, Path(other) / name
        if not a.exists() or not b.exists():
            out[name] = PlanComparison(math.inf, [f"{name} missing in {'run 1' if not a.exists() else 'this run'}"])
            continue
        out[name] = compare_plans(json.loads(a.read_text()), json.loads(b.read_text()), tolerance)
    return out


def scan_output(text: str) -> tuple[list[str], list[str]]:
    """The lines of a run's output with ``WARNING`` and those with a leak message (nanobind's ``leaked ...``)."""
    lines = text.splitlines()
    return [ln for ln in lines if WARNING_LINE.search(ln)], [ln for ln in lines if LEAK_LINE.search(ln)]


def stage_problems(summary: dict[str, Any]) -> list[str]:
    """What a run's ``summary.json`` says went wrong: an infeasible planning stage, a closed loop that failed, a
    Panda collision in MuJoCo, a failed HTTP stage (empty: nothing)."""
    problems = []
    execution = summary.get("execution")
    if not isinstance(execution, dict) or not execution:
        return ["summary.json has no planning stages"]
    for name, result in sorted(execution.items()):
        if not result.get("feasible"):
            problems.append(f"{name}: infeasible ({'; '.join(result.get('reasons', []))[:200]})")
            continue
        loop = result.get("closed_loop")
        if not isinstance(loop, dict):
            problems.append(f"{name}: no closed-loop report")
            continue
        if not loop.get("success"):
            problems.append(f"{name}: closed loop failed ({'; '.join(loop.get('reasons', []))[:200]})")
        if name.startswith("panda") and loop.get("collisions", 0):
            problems.append(f"{name}: {loop.get('collisions')} collisions in MuJoCo")
    service = summary.get("service", {})
    if service.get("exit_code", 1) != 0:
        problems.append(f"the HTTP stage exited with {service.get('exit_code')}")
    return problems


@dataclass
class Run:
    """One demo process: its folder, exit code, wall time and output."""

    index: int
    folder: Path
    exit_code: int
    wall_s: float
    output: str


def run_demo_process(index: int, folder: Path, cwd: Path, timeout: float) -> Run:
    """``cadence demo --out folder`` in a new process started in ``cwd`` (stdout and stderr kept together)."""
    folder.mkdir(parents=True, exist_ok=True)
    # the code of ``cwd`` first, also in the processes the demo starts (its HTTP server, spawned OMPL workers)
    path = os.pathsep.join(p for p in (str(cwd), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=path)
    code = "import sys; from service.cli import main; sys.exit(main(['demo', '--out', sys.argv[1]]))"
    started = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-c", code, str(folder.resolve())], cwd=cwd, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=timeout)  # fmt: skip
        exit_code, output = proc.returncode, proc.stdout
    except subprocess.TimeoutExpired as exc:
        partial = exc.stdout.decode(errors="replace") if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        exit_code, output = -1, partial + f"\n[demo_identity] timed out after {timeout:g} s\n"
    wall = time.perf_counter() - started
    (folder / "demo.log").write_text(output)
    return Run(index, folder, exit_code, wall, output)


def fresh_clone(root: Path, target: Path) -> Path:
    """``git clone`` of ``root``'s committed HEAD into ``target`` (replaced if present); returns ``target``."""
    if target.exists():
        subprocess.run(["rm", "-rf", str(target)], check=True)
    subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(root), str(target)], check=True)
    return target


def _fmt(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.1e}" if x > 0 else "0"


def report(runs: Sequence[Run], tolerance: float) -> tuple[list[str], bool]:
    """The table and verdict lines for ``runs`` (run 1 is the reference); ``ok`` is False on any failure."""
    plans = sorted(p.name for p in runs[0].folder.glob("plan_*.json"))
    short = [n.removeprefix("plan_").removesuffix(".json") for n in plans]
    header = f"{'run':>3} {'exit':>4} {'wall s':>7} {'WARNING':>7} {'leak':>4} {'stages':>6}  " + "  ".join(
        f"{'max|Δ| ' + s:>22}" for s in short
    )
    lines, ok, details = [header], True, []
    for run in runs:
        warnings, leaks = scan_output(run.output)
        server_log = run.folder / "service" / "server.log"
        if server_log.exists():
            w2, l2 = scan_output(server_log.read_text(errors="replace"))
            warnings, leaks = warnings + w2, leaks + l2
        summary_path = run.folder / "summary.json"
        problems = stage_problems(json.loads(summary_path.read_text())) if summary_path.exists() else [
            "no summary.json"]  # fmt: skip
        comparisons = compare_plan_folders(runs[0].folder, run.folder, tolerance)
        cells = [f"{_fmt(comparisons[n].max_abs) if n in comparisons else 'missing':>22}" for n in plans]
        extra = sorted(set(comparisons) - set(plans))
        lines.append(f"{run.index:>3} {run.exit_code:>4} {run.wall_s:>7.1f} {len(warnings):>7} {len(leaks):>4} "
                     f"{'ok' if not problems else 'FAIL':>6}  " + "  ".join(cells))  # fmt: skip
        bad_plans = {n: c for n, c in comparisons.items() if c.mismatches}
        if run.exit_code != 0 or warnings or leaks or problems or bad_plans or extra:
            ok = False
        details += [f"run {run.index}: exit code {run.exit_code}"] if run.exit_code != 0 else []
        details += [f"run {run.index}: {w.strip()[:160]}" for w in warnings[:5]]
        details += [f"run {run.index}: {w.strip()[:160]}" for w in leaks[:5]]
        details += [f"run {run.index}: {p}" for p in problems]
        for n, c in bad_plans.items():
            details += [f"run {run.index}: {n} differs from run 1 at {', '.join(c.mismatches[:6])}"]
    lines += details
    lines.append(f"verdict: {'identical, feasible and quiet' if ok else 'FAILED'} over {len(runs)} runs "
                 f"(tolerance {tolerance:g})")  # fmt: skip
    return lines, ok


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.demo_identity", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="number of demo processes (≥ 2)")
    parser.add_argument("--out", default="demo-identity", help="folder for the runs' outputs")
    parser.add_argument("--clone", action="store_true", help="run in a fresh git clone of HEAD (<out>/clone)")
    parser.add_argument("--tolerance", type=float, default=1e-9, help="largest |Δ| that counts as identical")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds per demo run")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0) and 2
    if args.runs < 2 or not (args.tolerance >= 0) or not (args.timeout > 0):
        sys.stderr.write("demo_identity: --runs must be at least 2, --tolerance ≥ 0 and --timeout > 0\n")
        return 2
    root = Path(__file__).resolve().parent.parent
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    cwd = fresh_clone(root, out / "clone") if args.clone else root
    print(f"demo_identity: {args.runs} runs of `cadence demo` in {cwd}, outputs in {out}", flush=True)
    runs = []
    for k in range(1, args.runs + 1):
        run = run_demo_process(k, out / f"run_{k}", cwd, args.timeout)
        print(f"  run {k}: exit code {run.exit_code} in {run.wall_s:.1f} s", flush=True)
        runs.append(run)
    lines, ok = report(runs, args.tolerance)
    text = "\n".join(lines)
    print(text)
    (out / "report.txt").write_text(text + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
