"""Profile of the saliency front-end (Sec 2.2.2–2.2.3; paper Table 2, t_sal = 34 ms [29, 41] for UAV-Sim).

Builds a seeded UAV-like flight of T = 2900 samples at 100 Hz (take-off, hover, three cruise legs with turns, a
loiter arc, descent and landing, joined by minimum-jerk moves, plus millimetre sensor noise), pre-processes it once
(Savitzky–Golay, Sec 2.2.1) and times ``saliency`` (features + Eq 6) followed by ``extract_keyframes`` (quantile
candidates, persistence, Kneedle, NMS) with ``time.perf_counter``.  Prints median, P25 and P75 in milliseconds
against this project's goal of 3.4 ms (a tenth of the paper's figure).

Run: ``.venv/bin/python -m benchmarks.profile_frontend [--repeats N]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

from core.demos import Demonstration, PreparedDemonstration, preprocess
from core.features import saliency
from core.keyframes import extract_keyframes

__all__ = ["uav_flight", "profile_frontend", "figures", "print_table", "main"]

GOAL_MS = 3.4
PAPER_MS = 34.0


def _min_jerk(p0: np.ndarray, p1: np.ndarray, n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n, endpoint=False)[:, None]
    return p0 + (p1 - p0) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def uav_flight(n_samples: int = 2900, dt: float = 0.01, seed: int = 0) -> Demonstration:
    """A seeded UAV-like flight, positions (n_samples, 3) in metres at period ``dt``.

    Phases (fractions of the flight): take-off 12 %, hover 7 %, three cruise legs with turns 16 % each, a loiter
    arc 10 %, descent 12 %, landing dwell the rest; waypoints are jittered by the seed.
    """
    rng = np.random.default_rng(seed)
    fractions = [0.12, 0.07, 0.16, 0.16, 0.16, 0.10, 0.12]
    counts = [int(round(f * n_samples)) for f in fractions]
    counts.append(n_samples - sum(counts))
    home = np.zeros(3)
    up = np.array([0.0, 0.0, 3.0]) + rng.normal(0, 0.1, 3)
    w1 = np.array([10.0, 0.0, 3.0]) + rng.normal(0, 0.3, 3)
    w2 = np.array([10.0, 8.0, 4.0]) + rng.normal(0, 0.3, 3)
    w3 = np.array([2.0, 8.0, 3.5]) + rng.normal(0, 0.3, 3)
    parts = [
        _min_jerk(home, up, counts[0]),  # take-off
        np.repeat(up[None], counts[1], axis=0),  # hover
        _min_jerk(up, w1, counts[2]),  # cruise leg 1
        _min_jerk(w1, w2, counts[3]),  # leg 2 after a 90° turn
        _min_jerk(w2, w3, counts[4]),  # leg 3
    ]
    # Loiter: a half circle of radius 2 m around a point beside w3, at constant angular speed.
    theta = np.linspace(0.0, np.pi, counts[5], endpoint=False)
    centre = w3 + np.array([0.0, -2.0, 0.0])
    arc = centre + np.column_stack([-2.0 * np.sin(theta), 2.0 * np.cos(theta), 0.2 * np.sin(theta)])
    parts.append(arc)
    loiter_end = centre + np.array([0.0, -2.0, 0.0])
    ground = np.array([loiter_end[0], loiter_end[1], 0.0])
    parts.append(_min_jerk(loiter_end, ground, counts[6]))  # descent
    parts.append(np.repeat(ground[None], counts[7], axis=0))  # landed
    path = np.concatenate(parts)
    path = path + rng.normal(0.0, 0.002, path.shape)  # 2 mm sensor noise
    return Demonstration(path, dt=dt, name="uav-flight")


def _frontend(prepared: PreparedDemonstration) -> int:
    score = saliency(prepared)
    return len(extract_keyframes(score, prepared.positions))


def profile_frontend(repeats: int = 50, *, n_samples: int = 2900, seed: int = 0) -> dict:
    """Time saliency + keyframes on the UAV-like flight.

    Parameters
    ----------
    repeats : int
        Timed repetitions (after one warm-up call that also compiles the numba kernels if needed).

    Returns
    -------
    dict
        ``median_ms``, ``p25_ms``, ``p75_ms`` (saliency + keyframes), ``saliency_median_ms``,
        ``keyframes_median_ms``, ``preprocess_median_ms``, ``n_samples``, ``n_keyframes``, ``goal_ms``,
        ``paper_ms``, ``repeats``.
    """
    demo = uav_flight(n_samples=n_samples, seed=seed)
    prepared = preprocess(demo)
    n_keyframes = _frontend(prepared)  # warm-up (numba cache load / compile)
    total, sal, key, pre = [], [], [], []
    for _ in range(int(repeats)):
        t0 = time.perf_counter()
        score = saliency(prepared)
        t1 = time.perf_counter()
        extract_keyframes(score, prepared.positions)
        t2 = time.perf_counter()
        total.append(t2 - t0)
        sal.append(t1 - t0)
        key.append(t2 - t1)
        t3 = time.perf_counter()
        preprocess(demo)
        pre.append(time.perf_counter() - t3)
    ms = 1e3 * np.asarray(total)
    return {
        "median_ms": float(np.median(ms)),
        "p25_ms": float(np.percentile(ms, 25)),
        "p75_ms": float(np.percentile(ms, 75)),
        "saliency_median_ms": float(1e3 * np.median(sal)),
        "keyframes_median_ms": float(1e3 * np.median(key)),
        "preprocess_median_ms": float(1e3 * np.median(pre)),
        "n_samples": int(prepared.n_samples),
        "n_keyframes": int(n_keyframes),
        "goal_ms": GOAL_MS,
        "paper_ms": PAPER_MS,
        "repeats": int(repeats),
    }


def figures(quick: bool = False) -> dict:
    """The part's figures for ``cadence bench profile --out`` (``quick`` is ignored: the front end takes a second)."""
    return profile_frontend()


def print_table(r: dict) -> int:
    """Print the part's table from :func:`figures`' dict; 0."""
    verdict = "meets" if r["median_ms"] <= GOAL_MS else "MISSES"
    print(f"saliency + keyframes, T = {r['n_samples']}, d = 3, {r['repeats']} repeats, {r['n_keyframes']} keyframes")
    print(f"  median {r['median_ms']:.3f} ms  [P25 {r['p25_ms']:.3f}, P75 {r['p75_ms']:.3f}]  "
          f"— {verdict} the {GOAL_MS} ms goal (paper: {PAPER_MS:.0f} ms)")
    print(f"  of which saliency {r['saliency_median_ms']:.3f} ms, keyframes {r['keyframes_median_ms']:.3f} ms; "
          f"pre-processing (not included) {r['preprocess_median_ms']:.3f} ms")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--samples", type=int, default=2900)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    return print_table(profile_frontend(args.repeats, n_samples=args.samples, seed=args.seed))


if __name__ == "__main__":
    raise SystemExit(main())
