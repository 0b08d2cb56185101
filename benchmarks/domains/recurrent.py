"""Tasks whose phases recur: the suites the recurrent segmentation (:mod:`core.segmentation.recurrent`) is chosen on.

Wiping, peeling, sanding, stirring: one demonstration goes through a few kinds of phase again and again — a stroke
with the tool pressed, a stroke back, a pause, now and then a reposition — and the number of repetitions differs
from one demonstration to the next.  Each suite is one task demonstrated M = 2–8 times in 3-D:

- a task draws K = 2–3 cycle phases from *stroke* (a move of 4–25 cm along a direction of its own, pressed with
  a force or not), *dwell* (hold still, or work in place — a periodic motion of a few mm to cm) and *lift* (a move
  back towards the cycle's start, off the surface); the cycle's moves add up to a small advance per cycle;
- with probability ``extra`` an occasional phase (a dwell or a sideways reposition) is inserted after every 2–4
  cycles, irregularly; with probability ``approach`` the task starts with a transport from a home site (a phase of
  its own), and with probability ``retract`` it ends with one;
- each demonstration repeats the cycle 3–9 times; every phase's duration is drawn around a task-level mean (CV
  0.15–0.35, at least 0.12 s) and scaled by a tempo per demonstration (and, in ``fast-strokes``, by a task-level
  factor of 0.25–0.5: strokes of a few tenths of a second); every move has a velocity profile of its own (minimum jerk,
  trapezoidal, asymmetric bell, abrupt — :func:`benchmarks.domains.phased.move_progress`) and an amplitude
  jittered by ±20 %;
- sensor: 10–100 Hz by family, white noise 0.3–2 mm plus slow drift, force noise 0.3 N, 0–5 % dropped samples.

Ground truth, per demonstration: the label of every sample (the phase kind's index, 0..K_total − 1) and the
boundaries where the label changes.  A dwell → move boundary is where the move has covered ``settle`` = 2 % of
its way and a move → dwell one where it has covered 98 % (the documented instant of :mod:`core.boundaries`); a
move → move boundary (a reversal) is the instant the first move ends and the next begins.

Dev seeds are 0..7; test seeds are drawn at report time (:func:`benchmarks.domains.phased.draw_test_seeds`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from benchmarks.domains.phased import PROFILES, move_progress
from core.demos import Demonstration
from core.errors import ConfigurationError

__all__ = ["RECURRENT_FAMILIES", "RecurrentSuite", "recurrent_suite", "DEV_SEEDS"]

# family → settings: "rate" (Hz range), "drop" (dropped fraction range), "extra" / "approach" / "retract"
# (probabilities of an occasional phase, a leading and a trailing transport), "pause" (probability that a dwell
# sits between two strokes of the cycle), "demos" (range of M), "tempo" (a task-level factor on every mean
# phase duration; default 1)
RECURRENT_FAMILIES: dict[str, dict[str, Any]] = {
    "back-forth": dict(rate=(80, 100), drop=(0.0, 0.02), extra=0.0, approach=0.5, retract=0.0, pause=0.0,
                       demos=(2, 6)),
    "stroke-pause": dict(rate=(40, 60), drop=(0.0, 0.03), extra=0.3, approach=0.5, retract=0.3, pause=1.0,
                         demos=(2, 6)),
    "occasional": dict(rate=(60, 100), drop=(0.0, 0.03), extra=1.0, approach=1.0, retract=0.5, pause=0.5,
                       demos=(1, 4)),
    "slow-rate": dict(rate=(10, 15), drop=(0.0, 0.03), extra=0.5, approach=0.5, retract=0.5, pause=0.5,
                      demos=(3, 8)),
    "fast-strokes": dict(rate=(80, 100), drop=(0.0, 0.02), extra=0.5, approach=0.5, retract=0.0, pause=0.5,
                         demos=(2, 5), tempo=(0.25, 0.5)),
}
DEV_SEEDS = tuple(range(8))


@dataclass(frozen=True, eq=False)
class RecurrentSuite:
    """One simulated task: demonstrations, every sample's true phase label, the label-change boundaries."""

    name: str
    demos: tuple[Demonstration, ...]
    n_kinds: int
    labels: tuple[np.ndarray, ...]
    boundaries: tuple[np.ndarray, ...]
    dt: float
    kinds: tuple[str, ...]
    info: dict[str, Any] = field(default_factory=dict)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _task(rng: np.random.Generator, cfg: dict[str, Any]) -> tuple[list[dict[str, Any]], list[int], int, int, int]:
    """The phase kinds (dicts) and the cycle (indices into them), plus the indices of the extra, approach and
    retract kinds (−1 when absent)."""
    kinds: list[dict[str, Any]] = []
    surface = _unit(rng)
    d1 = np.cross(surface, _unit(rng))
    d1 /= np.linalg.norm(d1)
    length = float(rng.uniform(0.04, 0.25))
    pressed = rng.random() < 0.7
    force = float(rng.uniform(3.0, 15.0))
    kinds.append(dict(kind="move", disp=d1 * length, force=force if pressed else 0.0, dur=rng.uniform(0.5, 2.0)))
    back_lifted = rng.random() < 0.5
    advance = rng.normal(scale=0.01, size=3)
    back = -d1 * length + advance + (surface * float(rng.uniform(0.0, 0.02)) if back_lifted else 0.0)
    kinds.append(dict(kind="move", disp=back, force=0.0 if back_lifted else force * float(rng.uniform(0.3, 1.0)),
                      dur=rng.uniform(0.4, 1.8)))
    cycle = [0, 1]
    if rng.random() < cfg["pause"]:
        kinds.append(dict(kind="dwell", work=bool(rng.random() < 0.5), amp=float(rng.uniform(0.003, 0.02)),
                          freq=float(rng.uniform(1.0, 3.0)), force=force * float(rng.uniform(0.0, 1.0)),
                          dur=rng.uniform(0.4, 2.0)))
        cycle.insert(int(rng.integers(1, 3)), 2)  # after the stroke or after the return
    extra = approach = retract = -1
    if rng.random() < cfg["extra"]:
        if rng.random() < 0.5:
            kinds.append(dict(kind="dwell", work=bool(rng.random() < 0.5), amp=float(rng.uniform(0.005, 0.03)),
                              freq=float(rng.uniform(0.8, 2.5)), force=0.0, dur=rng.uniform(1.0, 4.0)))
        else:
            side = np.cross(surface, d1) * float(rng.uniform(0.03, 0.12)) * rng.choice([-1.0, 1.0])
            kinds.append(dict(kind="move", disp=side, force=0.0, dur=rng.uniform(0.6, 2.0)))
        extra = len(kinds) - 1
    if rng.random() < cfg["approach"]:
        kinds.append(dict(kind="move", disp=None, force=0.0, dur=rng.uniform(1.0, 3.0), travel=rng.uniform(0.2, 0.6)))
        approach = len(kinds) - 1
    if rng.random() < cfg["retract"]:
        kinds.append(dict(kind="move", disp=None, force=0.0, dur=rng.uniform(1.0, 3.0), travel=rng.uniform(0.2, 0.6)))
        retract = len(kinds) - 1
    return kinds, cycle, extra, approach, retract


def _schedule(rng: np.random.Generator, cycle: list[int], extra: int, approach: int, retract: int) -> list[int]:
    """One demonstration's sequence of phase kinds."""
    seq = [approach] if approach >= 0 else []
    n_cycles = int(rng.integers(3, 10))
    next_extra = int(rng.integers(2, 5))
    for c in range(n_cycles):
        seq += cycle
        if extra >= 0 and c + 1 == next_extra and c < n_cycles - 1:
            seq.append(extra)
            next_extra += int(rng.integers(2, 5))
    if retract >= 0:
        seq.append(retract)
    return seq


def recurrent_suite(family: str, seed: int, *, settle: float = 0.02) -> RecurrentSuite:
    """Simulate one suite of ``family`` (a key of ``RECURRENT_FAMILIES``) from ``seed``."""
    if family not in RECURRENT_FAMILIES:
        raise ConfigurationError(f"unknown family {family!r}; use one of {sorted(RECURRENT_FAMILIES)}")
    cfg = RECURRENT_FAMILIES[family]
    rng = np.random.default_rng([seed, sum(map(ord, family)), 7])
    dt = 1.0 / float(rng.uniform(*cfg["rate"]))
    kinds, cycle, extra, approach, retract = _task(rng, cfg)
    task_tempo = float(rng.uniform(*cfg.get("tempo", (1.0, 1.0))))
    cv = float(rng.uniform(0.15, 0.35))
    home = rng.uniform(-0.4, 0.4, size=3)
    n_demos = int(rng.integers(cfg["demos"][0], cfg["demos"][1] + 1))
    demos, labels, bounds = [], [], []
    for m in range(n_demos):
        tempo = float(rng.uniform(0.8, 1.25))
        seq = _schedule(rng, cycle, extra, approach, retract)
        shape = 1.0 / cv**2
        durs = [max(0.12, float(rng.gamma(shape, kinds[k]["dur"] * tempo * task_tempo / shape))) for k in seq]
        edges = np.concatenate([[0.0], np.cumsum(durs)])
        n = int(np.floor(edges[-1] / dt)) + 1
        t = np.arange(n) * dt
        pos = np.zeros((n, 3))
        force = np.zeros((n, 3))
        lab = np.zeros(n, dtype=np.int64)
        here = home + rng.uniform(-0.1, 0.1, size=3)
        start_site = here + rng.normal(scale=0.2, size=3)
        normal = np.cross(kinds[0]["disp"], kinds[1]["disp"] + _unit(rng) * 1e-3)
        normal /= max(np.linalg.norm(normal), 1e-12)
        b_times: list[float] = []
        for j, k in enumerate(seq):
            spec, lo, hi = kinds[k], edges[j], edges[j + 1]
            sel = (t >= lo) & (t < hi) if j < len(seq) - 1 else (t >= lo)
            s = (t[sel] - lo) / (hi - lo)
            lab[sel] = k
            if spec["kind"] == "move":
                if spec["disp"] is None:  # approach from, or retract to, a site ~0.2–0.6 m away
                    away = start_site + _unit(rng) * 0.05
                    a, b = (away, here) if k == approach else (here, away)
                else:
                    a, b = here, here + spec["disp"] * float(rng.uniform(0.8, 1.2))
                profile = str(rng.choice(PROFILES))
                prm = {"minjerk": 0.0, "trapezoid": float(rng.uniform(0.1, 0.35)),
                       "asymmetric": float(rng.choice([rng.uniform(0.35, 0.7), rng.uniform(1.4, 2.5)])),
                       "abrupt": float(rng.uniform(0.01, 0.04))}[profile]
                grid = np.linspace(0.0, 1.0, 4001)
                prog_grid = move_progress(grid, profile, prm)
                prog = np.interp(s, grid, prog_grid)
                pos[sel] = a + prog[:, None] * (b - a)
                force[sel] = spec["force"] * normal
                here = b
                if j > 0:
                    prev_move = kinds[seq[j - 1]]["kind"] == "move"
                    frac = 0.0 if prev_move else float(np.interp(settle, prog_grid, grid))
                    b_times.append(lo + frac * (hi - lo))
                if j < len(seq) - 1 and kinds[seq[j + 1]]["kind"] != "move":
                    b_times.append(lo + float(np.interp(1.0 - settle, prog_grid, grid)) * (hi - lo))
                elif j < len(seq) - 1:
                    pass  # the reversal instant is the next move's start (appended by it)
            else:
                tt = t[sel] - lo
                block = np.repeat(here[None, :], int(sel.sum()), axis=0)
                if spec["work"]:
                    ramp = np.clip(np.minimum(tt, (hi - lo) - tt) / 0.15, 0.0, 1.0)
                    e1 = np.cross(normal, [1.0, 0.0, 0.0])
                    e1 /= max(np.linalg.norm(e1), 1e-12)
                    e2 = np.cross(normal, e1)
                    ph = float(rng.uniform(0, 2 * np.pi))
                    w = 2 * np.pi * spec["freq"] * float(rng.uniform(0.85, 1.15))
                    circ = np.cos(w * tt + ph)[:, None] * e1 + 0.6 * np.sin(w * tt + ph)[:, None] * e2
                    block = block + (spec["amp"] * ramp)[:, None] * circ
                pos[sel] = block
                force[sel] = spec["force"] * normal
                if j > 0 and kinds[seq[j - 1]]["kind"] != "move":  # dwell → dwell: the instant itself
                    b_times.append(lo)
        b_idx = np.array(sorted(int(np.searchsorted(t, bt - 1e-9)) for bt in b_times), dtype=np.int64)
        sigma = float(rng.uniform(3e-4, 2e-3))
        drift = np.cumsum(rng.normal(scale=sigma * 0.05, size=(n, 3)), axis=0)
        meas = pos + rng.normal(scale=sigma, size=(n, 3)) + drift
        channels = {"force": force + rng.normal(scale=0.3, size=(n, 3))}
        lost = rng.random(n) < float(rng.uniform(*cfg["drop"]))
        lost[0] = lost[-1] = False
        keep = ~lost
        demos.append(Demonstration(meas[keep], timestamps=t[keep], channels={"force": channels["force"][keep]},
                                   name=f"{family}-{seed}-{m}"))
        labels.append(lab)
        bounds.append(b_idx)
    names = [("move" if k["kind"] == "move" else "dwell") for k in kinds]
    return RecurrentSuite(
        name=f"{family}#{seed}", demos=tuple(demos), n_kinds=len(kinds), labels=tuple(labels),
        boundaries=tuple(bounds), dt=dt, kinds=tuple(names),
        info=dict(family=family, seed=seed, cycle=cycle, extra=extra, approach=approach, retract=retract),
    )
