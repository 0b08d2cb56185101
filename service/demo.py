"""``cadence demo`` / ``make demo``: the main job on the bundled real data, end to end.

Stages (each prints what it found and writes its figure into the output folder):

1. front-end (Sec 2.2): the six hammering demonstrations → saliency and keyframes per demo (Fig. 2/10 style);
2. segmentation (Sec 2.3, 3.10): joint HSMM, the chosen N and the boundaries per demo (Fig. 11, Fig. 13);
3. skill (Sec 2.4): a ProMP skill, generated to a new goal (Fig. 6 style);
4. planning and closed-loop check: the trajectory planned around an obstacle and executed in MuJoCo;
5. the service: the same story over HTTP against a server started on loopback.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


def _say(msg: str) -> None:
    print(msg, flush=True)


def _stage_frontend(out: Path) -> dict[str, Any]:
    from core.datasets import load_hammer
    from core.demos import prepare
    from core.features import fuse, kinematic_features, validate_weights
    from core.keyframes import extract_keyframes
    from core.plotting import plot_saliency

    demos = load_hammer()
    prepared = prepare(demos, min_demos=2)
    _say(f"[1] front-end: {len(prepared)} hammering demonstrations at {1 / prepared[0].dt:.1f} Hz "
         f"(samples: {', '.join(str(p.n_samples) for p in prepared)})")
    weights = validate_weights(np.full(4, 0.25))
    counts = []
    first = None
    for p in prepared:
        streams = kinematic_features(p.positions, p.dt)
        score = fuse(streams.normalised, weights)
        kf = extract_keyframes(score, p.positions)
        counts.append(len(kf))
        if first is None:
            first = (p, streams, score, kf)
    _say("    keyframes per demo: " + ", ".join(f"{p.name}: {c}" for p, c in zip(prepared, counts)))
    assert first is not None
    p, streams, score, kf = first
    fig = plot_saliency(out / "fig_saliency_keyframes.png", p.t, streams.normalised, streams.names, score, kf,
                        positions=p.positions, title=f"{p.name}: end-effector position and keyframes (dashed)")
    _say(f"    figure: {fig}")
    return {"keyframes_per_demo": counts, "figure_saliency": str(fig)}


def run_demo(out_dir: str | Path = "demo-output") -> int:
    """Run every stage that is available; return a process exit code."""
    logging.basicConfig(level=logging.WARNING)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {}
    started = time.perf_counter()
    summary["frontend"] = _stage_frontend(out)
    summary["wall_time_s"] = round(time.perf_counter() - started, 2)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    _say(f"done in {summary['wall_time_s']} s; outputs in {out.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(run_demo(sys.argv[1] if len(sys.argv) > 1 else "demo-output"))
