"""The README's performance block, generated from ``docs/performance.json`` (``cadence bench profile --out``).

:func:`readme_block` renders the table (problem size, the paper's figure, the goal, this run's figure; a missed
goal is marked missed), the machine line (CPU model, Python, date and the load average around each part) and the
sentences that quote figures (doubling slopes, the calibration call's stages, the service's CPU per request).
The paper's figures and the goals are constants here and in the ``benchmarks.profile_<part>`` modules — they are
not measurements; every other number comes from the JSON.  ``cadence bench profile --readme README.md`` writes it
between the markers; ``tests/test_readme.py`` fails when the README and the JSON disagree.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["BEGIN", "END", "PAPER_LAPTOP", "sig", "table", "readme_block", "rewrite_readme"]

BEGIN, END = "<!-- performance:begin -->", "<!-- performance:end -->"

PAPER_LAPTOP = "paper (laptop i7, 1 thread)"
WIDTH = 118  # the README's prose width
PAPER_SLOPES = "1.98–2.05×"  # the paper's doubling slopes of forward–backward (Sec 3.5)


def sig(x: float, digits: int = 2) -> str:
    """``x`` with ``digits`` significant digits, never in exponent form and never dropping integer digits
    (``sig(0.1149) == "0.11"``, ``sig(223.4) == "223"``, ``sig(-3.0) == "−3.0"``)."""
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    decimals = max(digits - 1 - math.floor(math.log10(abs(x))), 0)
    text = f"{abs(x):.{decimals}f}"
    return ("−" if x < 0 else "") + text


def _goal(value: str, met: bool) -> str:
    return f"**{value}**" if met else f"{value} — **missed**"


def _rows(parts: dict[str, Any]) -> list[str]:
    rows: list[str] = []

    def row(what: str, paper: str, goal: str, ours: str) -> None:
        rows.append(f"| {what} | {paper} | {goal} | {ours} |")

    if "frontend" in parts:
        from benchmarks.profile_frontend import GOAL_MS, PAPER_MS

        f = parts["frontend"]["figures"]
        row(f"saliency + keyframes, 3-D, T = {f['n_samples']}", f"{PAPER_MS:g} ms", f"≤ {GOAL_MS:g} ms",
            _goal(f"{sig(f['median_ms'])} ms", f["median_ms"] <= GOAL_MS))
    if "hsmm" in parts:
        from benchmarks.profile_hsmm import GOAL, PAPER

        h = parts["hsmm"]["figures"]
        p, cpu = h["problem"], h["cpu"]
        size = f"M = {p['M']}, T = {p['T']}, N = {p['N']}, D_max = {p['D_max']}"
        row(f"HSMM forward–backward per EM iteration, {size}", f"{PAPER['t_fb']:g} s", f"≤ {GOAL['t_fb']:g} s",
            _goal(f"{sig(h['t_fb'])} s", h["t_fb"] <= GOAL["t_fb"])
            + f" (CPU {sig(cpu['t_fb'])} s; least-disturbed repeat {sig(cpu['t_fb_min'])} s)")
        row("HSMM M-step (same problem)", f"{PAPER['t_mstep']:g} s", "–", f"{sig(1e3 * h['t_mstep'])} ms")
        row("semi-Markov Viterbi per trajectory", f"{1e3 * PAPER['t_vit']:g} ms", f"≤ {1e3 * GOAL['t_vit']:g} ms",
            _goal(f"{sig(1e3 * h['t_vit'])} ms", h["t_vit"] <= GOAL["t_vit"])
            + f" (`decode()` {sig(1e3 * h['t_vit_decode'])} ms)")
        row("peak RSS of the HSMM benchmark (fresh process)", f"{PAPER['peak_rss_mb']:g} MB",
            f"≤ {GOAL['peak_rss_mb']:g} MB",
            _goal(f"{sig(h['peak_rss_mb'])} MB", h["peak_rss_mb"] <= GOAL["peak_rss_mb"]))
        peer = h.get("gaussian_hsmm")
        if peer:
            ours, theirs = peer["log_likelihood_ours"], peer["log_likelihood_peer"]
            same = abs(ours - theirs) <= 1e-6 * max(1.0, abs(ours))
            ll = (f"same log-likelihood ({sig(ours, 11)})" if same
                  else f"log-likelihood {sig(theirs, 11)} against ours {sig(ours, 11)}")
            row("gaussian-hsmm 0.1.0 on the same problem, same run (CPU time)", "–", "–",
                f"{ll}; {peer['ratio_estep']:.0f}× slower per E-step, {peer['ratio_vit']:.0f}× per Viterbi")
    if "calibration" in parts:
        from benchmarks.profile_calibration import GOAL_SECONDS_PER_CALL, PAPER_SECONDS_PER_CALL

        c = parts["calibration"]["figures"]
        p = c["problem"]
        per = c["per_call_s"]["median"]
        row(f"CMA-ES objective call J(w), M = {p['m']}, T = {p['n_samples']}, N = {p['n_phases']}",
            f"{PAPER_SECONDS_PER_CALL:g} s", f"≤ {GOAL_SECONDS_PER_CALL:g} s",
            _goal(f"{sig(per)} s", per <= GOAL_SECONDS_PER_CALL))
    if "learn" in parts:
        lf = parts["learn"]["figures"]
        med, goal, run0 = lf["median"], lf["goal"], lf["runs"][0]
        n_star = sorted({r["n_star"] for r in lf["runs"]})
        row(f"`learn_skill(n_phases=\"auto\")` end to end, M = {run0['n_demos']}, T ≈ {run0['n_samples']} "
            f"(N* = {', '.join(map(str, n_star))}; true {run0['n_true']})", f"{lf['paper']['learn_s']:g} s",
            f"≤ {goal['learn_s']:g} s, ≤ {goal['peak_rss_mb']:g} MB",
            _goal(f"{sig(med['learn_s'])} s", med["learn_s"] <= goal["learn_s"]) + ", peak RSS "
            + _goal(f"{sig(med['peak_rss_mb'])} MB", med["peak_rss_mb"] <= goal["peak_rss_mb"]))
    if "planning" in parts:
        pl = parts["planning"]["figures"]
        tg = pl["targets"]
        free, blocked, mpc = pl["plan_no_obstacles"], pl["plan_two_obstacles"], pl["mpc_step_h25"]
        hz = round(pl["samples"] / pl["duration_s"]) if pl["duration_s"] else 0
        row(f"`plan()` {sig(pl['duration_s'])} s at {hz} Hz, 6-phase skill, no obstacles", "–",
            f"p95 ≤ {tg['plan_no_obstacles_p95_ms']:g} ms",
            f"median {sig(free['median_ms'])} ms, "
            + _goal(f"p95 {sig(free['p95_ms'])} ms", free["p95_ms"] <= tg["plan_no_obstacles_p95_ms"]))
        row("`plan()` with two obstacles (OMPL + QP + Ruckig)", "–", f"p95 ≤ {tg['plan_two_obstacles_p95_ms']:g} ms",
            f"median {sig(blocked['median_ms'])} ms, "
            + _goal(f"p95 {sig(blocked['p95_ms'])} ms", blocked["p95_ms"] <= tg["plan_two_obstacles_p95_ms"]))
        row("one receding-horizon MPC step, horizon 25", "–", f"≤ {tg['mpc_step_median_ms']:g} ms",
            _goal(f"{sig(mpc['median_ms'])} ms", mpc["median_ms"] <= tg["mpc_step_median_ms"]))
        pa = pl.get("panda_sphere")
        if pa:
            row(f"Panda hammer skill, one {sig(100 * pa['radius_m'])} cm sphere at {pa['n_positions']} positions "
                "along the path", "–", "≥ 95 % feasible",
                _goal(f"{100 * pa['success_rate']:.0f} % feasible", pa["success_rate"] >= 0.95)
                + f", median {sig(pa['median_ms'] / 1e3)} s, p95 {sig(pa['p95_ms'] / 1e3)} s" + _panda_cpu(pa))
    if "simulation" in parts:
        s = parts["simulation"]["figures"]
        d = sig(s["duration"])
        for name, what, goal, target in (
            ("uav", f"{d} s UAV closed loop with the MPC in MuJoCo", "> 1× real time", "uav_faster_than_real_time"),
            ("car", f"{d} s car closed loop with the MPC", "–", None),
            ("panda", f"{d} s Panda, computed torque at 200 Hz", "≥ 10× real time", "panda_at_least_10x_real_time"),
        ):
            r = s[name]
            value = f"{sig(r['real_time_factor'])}×"
            ours = (value if target is None else _goal(value, bool(s["targets"][target]))) + " real time"
            row(what, "–", goal, ours + f" ({sig(r['cpu_real_time_factor'])}× per CPU second)")
    if "service" in parts:
        from benchmarks.profile_service import GOAL as SERVICE_GOAL

        sv = parts["service"]["figures"]
        runs, med = sv["runs"], sv["median"]
        rps = sorted(r["throughput_rps"] for r in runs)
        rps_text = sig(rps[0], 3) if rps[0] == rps[-1] else f"{sig(rps[0], 3)}–{sig(rps[-1], 3)}"
        p95s = ", ".join(sig(r["p95_ms"], 3) for r in runs)
        row(f"service: {sv['clients']} clients asking for trajectories, {sig(sv['duration_s'])} s, loopback", "–",
            f"p95 ≤ {SERVICE_GOAL['p95_ms']:g} ms",
            f"{sv['errors']} errors, {rps_text} req/s, p50 {sig(med['p50_ms'], 3)} ms, "
            + _goal(f"p95 {sig(med['p95_ms'], 3)} ms", med["p95_ms"] <= SERVICE_GOAL["p95_ms"])
            + f" (median of {len(runs)} runs: {p95s})")
    return rows


def _panda_cpu(pa: dict[str, Any]) -> str:
    """`` (CPU median …, p95 … s)`` of the Panda sphere case: the planning process's CPU time, the figure to
    compare on a shared machine ("" in reports from before it was measured)."""
    if "cpu_median_ms" not in pa:
        return ""
    return f" (CPU {sig(pa['cpu_median_ms'] / 1e3)} s, p95 {sig(pa['cpu_p95_ms'] / 1e3)} s)"


def table(report: dict[str, Any]) -> str:
    """The performance table of a ``cadence bench profile --out`` report."""
    head = [f"| what (problem size) | {PAPER_LAPTOP} | goal | Cadence |", "|---|---|---|---|"]
    return "\n".join(head + _rows(report["parts"]))


def _machine_line(report: dict[str, Any]) -> str:
    parts = report["parts"]
    loads = [x for e in parts.values() for x in (e["load_average_before"][0], e["load_average_after"][0])]
    day, start = report["started"][:10], report["started"][11:16]
    end = report["finished"][11:16] if report.get("finished") else "?"
    per_part = ", ".join(
        f"{name} {e['load_average_before'][0]:.1f}→{e['load_average_after'][0]:.1f}" for name, e in parts.items()
    )
    mode = " (`--quick`: smaller problems)" if report.get("quick") else ""
    return (
        f"Measured with `cadence bench profile --out docs/performance.json`{mode} on a shared "
        f"{report['cpu_count']}-vCPU machine ({report['cpu']}, {report['machine']}), Python {report['python']}, "
        f"no GPU, on {day} between {start} and {end} UTC; 1-minute load average {min(loads):.1f}–{max(loads):.1f} "
        f"around the parts, the benchmark's own processes included (before→after: {per_part}).  "
        "Medians over repeats; wall-clock figures include waiting for a core, so the HSMM and simulation rows "
        "also give CPU time."
    )


def _sentences(parts: dict[str, Any]) -> list[str]:
    out: list[str] = []
    if "hsmm" in parts:
        d = parts["hsmm"]["figures"]["doubling"]
        text = (f"Doubling slopes of forward–backward (CPU time): T {d['T']:.2f}×, M {d['M']:.2f}× (the paper: "
                f"{PAPER_SLOPES}); N {d['N']:.2f}× and D_max {d['D_max']:.2f}×")
        if max(d["N"], d["D_max"]) < 1.9:
            text += (" — below the paper's because the kernel skips blocks of terms that provably cannot change the "
                     "result, so its cost follows how concentrated the posterior is rather than N·D_max; the worst "
                     "case stays O(N·T·D_max)")
        out.append(text + ".")
    if "planning" in parts and parts["planning"]["figures"].get("panda_sphere") is None:
        out.append("The planning part's Panda case (one sphere moved along the hammer skill's path) was left out of "
                   "this run (`--panda-positions 0`).")
    if "calibration" in parts:
        from benchmarks.profile_calibration import GOAL_SECONDS_PER_CALL

        c = parts["calibration"]["figures"]
        st, per = c["stages_s"], c["per_call_s"]["median"]
        verdict = "meets" if per <= GOAL_SECONDS_PER_CALL else "misses"
        text = (f"The calibration call {verdict} its goal: per call, keyframes for {c['problem']['m']} "
                f"demonstrations take {sig(1e3 * st['keyframes'])} ms, the HSMM initialisation "
                f"{sig(1e3 * st['hsmm_fit'])} ms, the Viterbi decodes {sig(1e3 * st['viterbi'])} ms, resampling + SOD "
                f"{sig(1e3 * st['sod'])} ms and the saliency fusion {sig(1e3 * st['saliency'])} ms "
                "(the forward–backward pass is skipped since only the decoding enters J(w))")
        cal = c.get("calibration")
        if cal:
            text += (f"; `calibrate_weights` made {cal['n_calls']} calls in {sig(cal['wall_time_s'])} s "
                     f"({sig(cal['wall_per_call_s'])} s per call)")
        out.append(text + ".")
    if "service" in parts:
        sv = parts["service"]["figures"]
        med = sv["median"]
        if med.get("server_cpu_ms_per_request") is not None:
            cores = float(sv["runs"][0]["cpu"]["cores"])
            cpu = med["server_cpu_ms_per_request"] + med["client_cpu_ms_per_request"]
            other = [r["cpu"]["other_s"] for r in sv["runs"]]
            busy = float(np.median([r["cpu"]["other_s"] / r["duration_s"] for r in sv["runs"]]))
            free = cores - busy
            predicted = f"{sig(sv['clients'] * cpu / free, 3)} ms" if free > 0 else "no bound"
            out.append(
                f"The service is CPU-bound: with {sv['clients']} closed-loop clients the latency is about the CPU "
                f"per request times {sv['clients']}, over the cores left to it (Little's law).  "
                f"`python -m tools.loadtest` measures that CPU: {sig(med['server_cpu_ms_per_request'])} ms per "
                f"request in the server and its compute workers (API process "
                f"{sig(med['api_process_cpu_ms_per_request'])} ms, compute workers "
                f"{sig(med['workers_cpu_ms_per_request'])} ms) and {sig(med['client_cpu_ms_per_request'])} ms in "
                f"the clients (medians of the runs).  Other processes on the machine used "
                f"{', '.join(sig(o) for o in other)} CPU seconds during the {len(other)} runs (a median of "
                f"{sig(busy)} of the {cores:.0f} cores), so {sv['clients']} × {sig(cpu, 3)} ms / {sig(free, 3)} "
                f"cores = {predicted} against the measured p50 of {sig(med['p50_ms'], 3)} ms; on {cores:.0f} idle "
                f"cores the same CPU gives {sig(sv['clients'] * cpu / cores, 3)} ms."
            )
    return out


def _wrap(text: str) -> str:
    return textwrap.fill(text, width=WIDTH, break_long_words=False, break_on_hyphens=False)


def readme_block(report: dict[str, Any]) -> str:
    """What stands between the README's markers: the machine line, the table, the sentences quoting figures."""
    body = [_wrap(_machine_line(report)), "", table(report)]
    sentences = _sentences(report["parts"])
    if sentences:
        body += ["", _wrap("  ".join(sentences))]
    return f"{BEGIN}\n" + "\n".join(body) + f"\n{END}"


def rewrite_readme(readme: Path, report_path: Path) -> None:
    """Replace the block between :data:`BEGIN` and :data:`END` in ``readme`` with :func:`readme_block` of the JSON
    report at ``report_path``."""
    import json

    from benchmarks.evaluation import rewrite_block

    rewrite_block(readme, BEGIN, END, readme_block(json.loads(report_path.read_text())))
