"""End-to-end demonstration through the HTTP API, as a client would use it.

:func:`run_demo_client` starts the server on loopback (uvicorn subprocess, temporary SQLite database), posts the
bundled hammer demonstrations (``core.datasets.load_hammer``) and a synthetic UAV-like set (take-off, cruise,
landing), waits for training, asks each skill for a trajectory to a new goal around an obstacle, queries the risk
envelope, runs the closed-loop simulation check of the UAV trajectory, writes plots (matplotlib, Agg) and a short
summary to the output folder, stops the server and returns 0 (1 when a step failed; the summary says which).
"""

from __future__ import annotations

import json
import logging
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np

__all__ = ["run_demo_client", "uav_demonstrations", "hammer_body", "uav_body", "save_view"]

log = logging.getLogger(__name__)


def uav_demonstrations(
    n_demos: int = 5, *, dt: float = 0.05, seed: int = 7, time_scale: float = 1.0
) -> list[dict[str, Any]]:
    """Synthetic UAV flights in three phases: climb to ~1.5 m, cruise ~3 m forward, descend and land.

    Each demonstration varies the phase durations (±15 %), the cruise altitude and lateral offset, and carries
    small sensor noise; positions in metres, ``dt`` seconds apart.  The phases last 1.5, 3 and 1.5 s times
    ``time_scale`` (5 and ``dt=0.01`` give UAV-Sim-sized flights of about 3000 samples).
    """
    rng = np.random.default_rng(seed)
    demos = []
    for i in range(n_demos):
        t_up, t_cruise, t_down = rng.uniform(0.85, 1.15, 3) * np.array([1.5, 3.0, 1.5]) * time_scale
        alt = 1.5 + rng.normal(0.0, 0.05)
        dx = 3.0 + rng.normal(0.0, 0.05)
        lateral = rng.normal(0.0, 0.05)
        t = np.arange(0.0, t_up + t_cruise + t_down, dt)
        s_up = np.clip(t / t_up, 0, 1)
        s_cr = np.clip((t - t_up) / t_cruise, 0, 1)
        s_dn = np.clip((t - t_up - t_cruise) / t_down, 0, 1)

        def smooth(s: np.ndarray) -> np.ndarray:
            return s * s * (3 - 2 * s)

        x = dx * smooth(s_cr)
        y = lateral * np.sin(np.pi * s_cr)
        z = alt * smooth(s_up) - alt * smooth(s_dn)
        pos = np.stack([x, y, z], axis=1) + rng.normal(0.0, 0.003, (t.size, 3))
        demos.append({"positions": pos.round(5).tolist(), "name": f"uav[{i}]"})
    return demos


def hammer_body() -> dict[str, Any]:
    from core.datasets import load_hammer

    demos = [d.to_dict() for d in load_hammer(orientation="channel")]
    return {"name": "hammer", "demonstrations": demos, "config": {"n_phases": "auto", "learn_weights": True}}


def uav_body() -> dict[str, Any]:
    return {
        "name": "uav-flight",
        "dt": 0.05,
        "demonstrations": uav_demonstrations(),
        "config": {"n_phases": "auto", "learn_weights": True, "robot": "uav"},
    }


class _StepFailed(Exception):
    pass


class _Notes(list):
    """The summary lines, each also handed to ``say`` as it is added."""

    def __init__(self, say: Callable[[str], None]) -> None:
        super().__init__()
        self._say = say

    def append(self, line: str) -> None:
        super().append(line)
        self._say(line)


def _check(r: httpx.Response, *expected: int) -> dict[str, Any]:
    if r.status_code not in expected:
        raise _StepFailed(f"{r.request.method} {r.request.url.path} answered {r.status_code}: {r.text[:500]}")
    return r.json() if r.content else {}


def _wait_ready(client: httpx.Client, skill_id: str, *, timeout: float, out: list[str]) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    last_stage = None
    while time.monotonic() < deadline:
        skill = _check(client.get(f"/v1/skills/{skill_id}"), 200)
        stage = (skill.get("progress") or {}).get("stage")
        if stage != last_stage:
            out.append(f"  [{skill['name']}] {skill['status']}: {stage}")
            last_stage = stage
        if skill["status"] == "ready":
            return skill
        if skill["status"] == "failed":
            raise _StepFailed(f"training {skill['name']} failed: {skill.get('reason')}")
        time.sleep(0.5)
    raise _StepFailed(f"skill {skill_id} was not ready after {timeout:.0f} s")


def _plot_skill(
    path: Path,
    title: str,
    body: dict[str, Any],
    skill: dict[str, Any],
    env: dict[str, Any],
    traj: dict[str, Any] | None,
    obstacle: dict[str, Any] | None,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(env["t"], float)
    mean = np.asarray(env["mean"], float)
    lower = np.asarray(env["lower"], float)
    upper = np.asarray(env["upper"], float)
    d = mean.shape[1]
    fig, axes = plt.subplots(d + 1, 1, figsize=(8, 2.2 * (d + 1)), constrained_layout=True)
    ax0 = axes[0]
    for demo, b in zip(body["demonstrations"], skill.get("boundaries") or []):
        pos = np.array([[np.nan if v is None else v for v in row] for row in demo["positions"]], float)
        line = ax0.plot(pos[:, 0], pos[:, 1 if d > 1 else 0], lw=0.8, alpha=0.7)[0]
        idx = [s for s in b["samples"] if s < len(pos)]
        ax0.scatter(pos[idx, 0], pos[idx, 1 if d > 1 else 0], color=line.get_color(), s=18, zorder=3)
    if traj is not None:
        p = np.asarray(traj["position"], float)
        ax0.plot(p[:, 0], p[:, 1 if d > 1 else 0], "k-", lw=2, label="planned (new goal)")
    if obstacle is not None and obstacle.get("type") == "sphere" and d > 1:
        ax0.add_patch(plt.Circle(obstacle["center"][:2], obstacle["radius"], color="r", alpha=0.3, label="obstacle"))
    ax0.set_title(f"{title}: demonstrations (dots: phase boundaries) and planned trajectory")
    ax0.set_xlabel("x")
    ax0.set_ylabel("y" if d > 1 else "x")
    ax0.legend(loc="best", fontsize=8)
    for j in range(d):
        ax = axes[j + 1]
        ax.fill_between(t, lower[:, j], upper[:, j], color="C0", alpha=0.25, label=f"{env['confidence']:.0%} envelope")
        ax.plot(t, mean[:, j], "C0-", lw=1, label="learned mean")
        if traj is not None:
            ax.plot(traj["t"], np.asarray(traj["position"], float)[:, j], "k-", lw=1.5, label="planned")
        for ph in env["phases"][1:]:
            ax.axvline(ph["t_start"], color="grey", ls=":", lw=0.8)
        ax.set_ylabel("xyz"[j] if d <= 3 else f"x{j}")
        if j == 0:
            ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_simulation(path: Path, report: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    states = report.get("states") or {}
    if not states.get("t"):
        return
    t = np.asarray(states["t"], float)
    pos = np.asarray(states["position"], float)
    ref = np.asarray(states["reference_position"], float)
    fig, ax = plt.subplots(figsize=(8, 3.5), constrained_layout=True)
    for j in range(min(pos.shape[1], ref.shape[1])):
        ax.plot(t, ref[:, j], ls="--", color=f"C{j}", lw=1)
        ax.plot(t, pos[:, j], color=f"C{j}", lw=1.5, label="xyz"[j] if j < 3 else str(j))
    ax.set_title(
        f"closed loop ({report.get('robot')}): success={report.get('success')}, "
        f"RMSE={report.get('tracking_rmse') or float('nan'):.3f} m"
    )
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _goal_and_obstacle(env: dict[str, Any], shift: float, offset: float = 0.08) -> tuple[list[float], dict[str, Any]]:
    mean = np.asarray(env["mean"], float)
    span = float(np.max(np.ptp(mean, axis=0))) or 1.0
    goal = mean[-1].copy()
    goal[0] += shift * span
    mid = mean[len(mean) // 2].copy()
    normal = np.zeros_like(mid)
    normal[-1] = 1.0
    center = mid + offset * span * normal  # just beside the learned path: the planner must bend around it
    return goal.round(4).tolist(), {"type": "sphere", "center": center.round(4).tolist(), "radius": 0.05 * span}


def _exercise(
    client: httpx.Client,
    name: str,
    body: dict[str, Any],
    skill: dict[str, Any],
    out_dir: Path,
    summary: dict[str, Any],
    notes: list[str],
    *,
    robot: str | None,
) -> None:
    skill_id = skill["skill_id"]
    entry: dict[str, Any] = {
        "skill_id": skill_id,
        "n_phases": skill["n_phases"],
        "n_demonstrations": skill["n_demonstrations"],
        "phase_durations_s": [{"mean": d.get("mean_s"), "std": d.get("std_s")} for d in skill.get("durations") or []],
        "weights": skill.get("weights"),
        "boundaries_s": [b["seconds"] for b in skill.get("boundaries") or []],
    }
    summary["skills"][name] = entry
    env = _check(client.get(f"/v1/skills/{skill_id}/risk", params={"confidence": 0.95}), 200)
    entry["envelope"] = {
        "samples": len(env["t"]),
        "duration_s": env["t"][-1],
        "max_std_per_phase": [p["max_std"] for p in env["phases"]],
    }
    goal, obstacle = _goal_and_obstacle(env, 0.1)
    request = {"goal": goal, "obstacles": [obstacle], "risk": 0.05}
    r = client.post(f"/v1/skills/{skill_id}/trajectories", json=request)
    if r.status_code == 422 and r.json().get("reasons"):
        notes.append(
            f"  [{name}] infeasible with the obstacle close to the path ({r.json()['reasons'][0]}); "
            "moving it further out"
        )
        entry["first_attempt_infeasible"] = r.json()["reasons"]
        goal, obstacle = _goal_and_obstacle(env, 0.1, offset=0.2)
        request = {"goal": goal, "obstacles": [obstacle], "risk": 0.05}
        r = client.post(f"/v1/skills/{skill_id}/trajectories", json=request)
    traj = None
    if r.status_code == 201:
        traj = r.json()
        entry["trajectory"] = {
            "id": traj["id"],
            "goal": goal,
            "obstacle": obstacle,
            "samples": len(traj["t"]),
            "duration_s": traj["t"][-1],
            "final_position": traj["position"][-1],
            "feasible": traj["feasible"],
            "risk": traj.get("risk"),
        }
        scored = _check(
            client.post(f"/v1/skills/{skill_id}/risk", json={"position": traj["position"], "t": traj["t"]}), 200
        )
        entry["trajectory"]["max_mahalanobis"] = scored["max_mahalanobis"]
        entry["trajectory"]["fraction_outside_envelope"] = scored["fraction_outside_envelope"]
        notes.append(
            f"  [{name}] trajectory {traj['id'][:8]}: {len(traj['t'])} samples, {traj['t'][-1]:.2f} s, "
            f"max Mahalanobis {scored['max_mahalanobis']:.2f}"
        )
    elif r.status_code == 422:
        entry["trajectory"] = {"infeasible": r.json().get("reasons") or r.json().get("detail")}
        notes.append(f"  [{name}] trajectory request infeasible: {entry['trajectory']['infeasible']}")
    else:
        _check(r, 201)
    _plot_skill(out_dir / f"{name}_skill.png", name, body, skill, env, traj, obstacle)
    if robot is not None and traj is not None:
        report = _check(
            client.post(
                f"/v1/skills/{skill_id}/simulations",
                json={
                    "trajectory_id": traj["id"],
                    "robot": robot,
                    "disturbances": {"position_noise": 0.002, "seed": 1},
                },
            ),
            201,
        )
        entry["simulation"] = {
            k: report.get(k)
            for k in (
                "robot",
                "success",
                "collisions",
                "tracking_rmse",
                "max_deviation",
                "inside_envelope",
                "limit_violations",
                "goal_reached",
                "reasons",
            )
        }
        _plot_simulation(out_dir / f"{name}_simulation.png", report)
        rmse_mm = 1e3 * float(report.get("tracking_rmse", float("nan")))
        notes.append(
            f"  [{name}] simulation on {robot}: success={report.get('success')}, "
            f"collisions={report.get('collisions')}, tracking RMSE {rmse_mm:.1f} mm"
        )
    saved = save_view(client, skill, out_dir / f"{name}_view.html")
    entry["view_url"] = skill.get("view_url")
    entry["view_file"] = str(saved)
    notes.append(f"  [{name}] viewer: {skill.get('view_url')} (while the server runs; offline copy: {saved})")


def save_view(client: httpx.Client, skill: dict[str, Any], path: Path) -> Path:
    """The skill's viewer page with its stylesheet and script inlined: one file that opens offline."""
    page = _check_text(client.get(skill["view_url"]))
    css = _check_text(client.get("/viewer-assets/viewer.css"))
    js = _check_text(client.get("/viewer-assets/viewer.js"))
    page = page.replace('<link rel="stylesheet" href="/viewer-assets/viewer.css">', f"<style>\n{css}</style>")
    page = page.replace('<script src="/viewer-assets/viewer.js"></script>', f"<script>\n{js}</script>")
    path.write_text(page, encoding="utf-8")
    return path


def _check_text(r: httpx.Response) -> str:
    if r.status_code != 200:
        raise _StepFailed(f"GET {r.request.url.path} answered {r.status_code}: {r.text[:300]}")
    return r.text


def _stderr(message: str) -> None:
    sys.stderr.write(message + "\n")
    sys.stderr.flush()


def run_demo_client(
    out: str | Path = "demo-output",
    *,
    timeout: float = 900.0,
    executor: str = "serial",
    say: Callable[[str], None] | None = None,
) -> int:
    """Run the whole demo against a fresh server; returns 0 on success, 1 if a step failed.

    Parameters
    ----------
    out : folder for ``hammer_skill.png``, ``uav_skill.png``, ``uav_simulation.png``, the viewer pages
        ``hammer_view.html`` and ``uav_view.html`` (offline copies), ``summary.json``, ``summary.md`` and the server's
        log.
    timeout : seconds to wait for each skill to train.
    executor : ``CADENCE_EXECUTOR`` of the server (``serial`` keeps the demo to one training process).
    say : called with each progress line (default: written to stderr).
    """
    say = say or _stderr
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    from service.server import ServerProcess

    notes = _Notes(say)
    summary: dict[str, Any] = {"skills": {}, "ok": False}
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="cadence-demo-") as tmp:
        server = ServerProcess(
            f"sqlite:///{Path(tmp) / 'demo.sqlite'}",
            env={"CADENCE_EXECUTOR": executor},
            log_path=out_dir / "server.log",
        )
        try:
            server.start()
            notes.append(f"server on {server.url}")
            with httpx.Client(base_url=server.url, timeout=300.0) as client:
                bodies = {"hammer": hammer_body(), "uav": uav_body()}
                ids = {}
                for name, body in bodies.items():
                    created = _check(client.post("/v1/skills", json=body), 202)
                    ids[name] = created["skill_id"]
                    notes.append(
                        f"posted {name}: {len(body['demonstrations'])} demonstrations -> {created['skill_id']}"
                    )
                skills = {name: _wait_ready(client, sid, timeout=timeout, out=notes) for name, sid in ids.items()}
                for name, skill in skills.items():
                    notes.append(f"{name}: N* = {skill['n_phases']} phases")
                    _exercise(
                        client,
                        name,
                        bodies[name],
                        skill,
                        out_dir,
                        summary,
                        notes,
                        robot="uav" if name == "uav" else None,
                    )
            summary["ok"] = True
        except (_StepFailed, httpx.HTTPError, TimeoutError, RuntimeError) as exc:
            summary["error"] = str(exc)
            notes.append(f"FAILED: {exc}")
        finally:
            server.stop()
    summary["wall_time_s"] = round(time.monotonic() - started, 1)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    (out_dir / "summary.md").write_text("# Cadence demo (HTTP API)\n\n" + "\n".join(f"    {n}" for n in notes) + "\n")
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    sys.exit(run_demo_client(sys.argv[1] if len(sys.argv) > 1 else "demo-output"))
