"""The ``cadence`` command line.

    cadence learn DEMOS --out SKILL.json       learn a skill from demonstrations (.json, .npz or a CSV folder)
    cadence segment DEMOS [--json]             phases and per-demo boundaries only
    cadence generate SKILL --goal X Y Z [--obstacle sphere:cx,cy,cz,r] [--out TRAJ.json]
    cadence risk SKILL [--trajectory TRAJ.json]   envelope summary, or score a trajectory
    cadence simulate SKILL|TRAJ --robot uav    closed-loop check (TRAJ: a generate --out file)
    cadence serve [--host 127.0.0.1 --port 8000] [--no-worker]
    cadence worker [--slots N]                 train jobs claimed from CADENCE_DATABASE_URL (no HTTP)
    cadence keys create NAME | list | revoke ID   API keys per team (CADENCE_DATABASE_URL)
    cadence bench profile|paper ...
    cadence demo [--out demo-output]

Progress goes to stderr; ``--json`` prints one JSON document on stdout.  Exit codes: 0 success, 2 bad input
(demonstrations, options, files), 3 infeasible request, 1 internal error.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_INFEASIBLE = 3

log = logging.getLogger("cadence")


class _BadInput(Exception):
    """A command-line problem (exit 2)."""


# ------------------------------------------------------------------------------------------------ helpers


class _Progress:
    """``progress(stage, **info)`` shown on stderr: a tqdm bar when tqdm is installed, else one line per stage."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self._stage: str | None = None
        self._bar: Any = None
        self._started = time.monotonic()
        try:
            from tqdm import tqdm

            self._tqdm: Any = tqdm
        except ImportError:
            self._tqdm = None

    def __call__(self, stage: str, **info: Any) -> None:
        if not self.enabled:
            return
        detail = " ".join(f"{k}={_short(v)}" for k, v in info.items() if _is_scalar(v))
        if stage != self._stage:
            self.close()
            self._stage = stage
            if self._tqdm is not None:
                total = info.get("total")
                self._bar = self._tqdm(
                    total=total if isinstance(total, int) else None,
                    desc=stage,
                    file=sys.stderr,
                    leave=False,
                    dynamic_ncols=True,
                )
            else:
                sys.stderr.write(f"[{time.monotonic() - self._started:7.1f}s] {stage} {detail}\n")
        if self._bar is not None:
            self._bar.set_postfix_str(detail, refresh=False)
            self._bar.update(1)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _is_scalar(v: Any) -> bool:
    return isinstance(v, (int, float, str, bool)) or hasattr(v, "item")


def _short(v: Any) -> str:
    if hasattr(v, "item"):
        v = v.item()
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _emit(data: Any, as_json: bool, text: str) -> None:
    if as_json:
        from service.jsonable import to_jsonable

        sys.stdout.write(json.dumps(to_jsonable(data), indent=2) + "\n")
    else:
        sys.stdout.write(text.rstrip() + "\n")


def _floats(text: str, what: str) -> list[float]:
    try:
        values = [float(x) for x in text.replace(",", " ").split()]
    except ValueError:
        raise _BadInput(f"{what}: {text!r} is not a list of numbers") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise _BadInput(f"{what}: give finite numbers, got {text!r}")
    return values


def _vector(values: Sequence[str] | None, what: str) -> list[float] | None:
    if not values:
        return None
    return _floats(" ".join(values), what)


def _obstacle(text: str) -> dict[str, Any]:
    """``sphere:cx,cy,cz,r`` or ``box:cx,cy,cz,hx,hy,hz``."""
    kind, _, rest = text.partition(":")
    numbers = _floats(rest, f"--obstacle {text}")
    if kind == "sphere":
        if len(numbers) < 2 or numbers[-1] <= 0:
            raise _BadInput(f"--obstacle {text!r}: write sphere:cx,cy,...,radius with a positive radius")
        return {"type": "sphere", "center": numbers[:-1], "radius": numbers[-1]}
    if kind == "box":
        if len(numbers) < 2 or len(numbers) % 2 or any(h <= 0 for h in numbers[len(numbers) // 2 :]):
            raise _BadInput(f"--obstacle {text!r}: write box:cx,cy,...,hx,hy,... with positive half-extents")
        half = len(numbers) // 2
        return {"type": "box", "center": numbers[:half], "half_extents": numbers[half:]}
    raise _BadInput(f"--obstacle {text!r}: start with sphere: or box:")


def _via(text: str) -> dict[str, Any]:
    """``phase:K:S:x,y,z`` or ``t:SECONDS:x,y,z``."""
    parts = text.split(":")
    if parts[0] == "phase" and len(parts) == 4:
        try:
            phase, s = int(parts[1]), float(parts[2])
        except ValueError:
            raise _BadInput(f"--via {text!r}: phase must be an integer and the fraction a number") from None
        if not 0.0 <= s <= 1.0:
            raise _BadInput(f"--via {text!r}: the fraction must be in [0, 1]")
        return {"phase": phase, "fraction": s, "position": _floats(parts[3], f"--via {text}")}
    if parts[0] == "t" and len(parts) == 3:
        t = _floats(parts[1], f"--via {text}")[0]
        return {"t": t, "position": _floats(parts[2], f"--via {text}")}
    raise _BadInput(f"--via {text!r}: write phase:K:S:x,y,z or t:SECONDS:x,y,z")


def _read_json(path: str) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise _BadInput(f"{path}: no such file")
    try:
        data = json.loads(p.read_text(), parse_constant=lambda c: (_ for _ in ()).throw(_BadInput(f"{path}: {c}")))
    except json.JSONDecodeError as exc:
        raise _BadInput(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise _BadInput(f"{path}: expected a JSON object")
    return data


def _load_skill(path: str) -> Any:
    from core.skill import Skill

    p = Path(path)
    if not p.is_file():
        raise _BadInput(f"{path}: no such skill file")
    return Skill.from_json(p.read_text())


def _is_trajectory(data: dict[str, Any]) -> bool:
    return "position" in data and "t" in data


def _plan_request(args: argparse.Namespace) -> dict[str, Any]:
    request: dict[str, Any] = {
        "start": _vector(args.start, "--start"),
        "goal": _vector(args.goal, "--goal"),
        "via_points": [_via(v) for v in args.via or ()],
        "obstacles": [_obstacle(o) for o in args.obstacle or ()],
        "duration_scale": args.duration_scale,
        "risk": args.risk,
        "dt": args.dt,
        "robot": args.robot,
        "planning_time": args.planning_time,
        "seed": args.seed,
    }
    limits = {
        k: v
        for k, v in (("velocity", args.max_velocity), ("acceleration", args.max_acceleration), ("jerk", args.max_jerk))
        if v is not None
    }
    request["limits"] = limits or None
    if not 0 < args.risk < 0.5:
        raise _BadInput("--risk must be in (0, 0.5)")
    return request


def _plan(skill: Any, request: dict[str, Any]) -> Any:
    from planning import plan
    from service.compute import build_plan_request

    return plan(skill, build_plan_request(request, None))


# ------------------------------------------------------------------------------------------------ commands


def _cmd_learn(args: argparse.Namespace) -> int:
    from core.demos import load_demonstrations
    from service.executors import make_executor
    from service.jobs import train

    demos = load_demonstrations(args.demos, dt=args.dt, **_reader_options(args))
    config = {
        "n_phases": "auto" if args.n_phases == "auto" else _int(args.n_phases, "--n-phases"),
        "primitive": args.primitive,
        "learn_weights": bool(args.learn_weights) and not args.fixed_weights,
        "refine_onsets": args.refine_onsets,
        "seed": args.seed,
    }
    progress = _Progress(enabled=not args.quiet)
    executor = make_executor(args.executor)
    try:
        skill, summary = train(demos, config, executor=executor, progress=progress)
    finally:
        progress.close()
        shutdown = getattr(executor, "shutdown", None)
        if callable(shutdown):
            shutdown()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(skill.to_json())
    lines = [f"learned {summary['n_phases']} phases from {len(demos)} demonstrations -> {args.out}"]
    for d in summary["durations"]:
        lines.append(f"  phase {d['phase']}: {d.get('mean_s') or 0:.3f} ± {d.get('std_s') or 0:.3f} s")
    _emit({"skill": args.out, **summary}, args.json, "\n".join(lines))
    return EXIT_OK


_REFINE_HELP = "move dwell/move boundaries onto the movement's onset or end (core.onsets)"
_DEMOS_HELP = (".json, .npz, a folder of .csv files, ROS bags (.bag, ROS 2 bag folder, .db3, .mcap), robomimic .hdf5 "
               "or a LeRobot dataset folder; several give all their demonstrations")


def _add_reader_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the recording readers (core.io): bags, robomimic HDF5, LeRobot."""
    g = p.add_argument_group("recordings (ROS bags, robomimic, LeRobot)")
    g.add_argument("--topic", help="bag: the pose topic (default: the only pose-type topic)")
    g.add_argument("--frame", help="bag: child frame of TF / TransformStamped topics")
    g.add_argument("--cut", type=float, action="append", default=[], metavar="SECONDS",
                   help="bag: cut into separate demonstrations at this time after the first stamp (repeat)")
    g.add_argument("--position", help="HDF5 / LeRobot: position key, e.g. obs/robot0_eef_pos, observation.state[0:3]")
    g.add_argument("--orientation", help="HDF5 / LeRobot: quaternion key (x y z w), e.g. observation.state[3:7]")
    g.add_argument("--no-orientation", action="store_true", help="read positions only")
    g.add_argument("--channel", action="append", default=[], metavar="NAME=SOURCE",
                   help="an extra channel from a topic or key (repeat), e.g. wrench=/ft_sensor")
    g.add_argument("--episode", action="append", default=[], metavar="EPISODE",
                   help="HDF5 / LeRobot: read only this episode (repeat)")


def _reader_options(args: argparse.Namespace) -> dict[str, Any]:
    """Reader keyword options from the command line (only those given, so JSON/.npz/CSV take none)."""
    opts: dict[str, Any] = {}
    for key in ("topic", "frame", "position"):
        if getattr(args, key) is not None:
            opts[key] = getattr(args, key)
    if args.cut:
        opts["cuts"] = list(args.cut)
    if args.no_orientation and args.orientation is not None:
        raise _BadInput("give --orientation KEY or --no-orientation, not both")
    if args.no_orientation:
        opts["orientation"] = None
    elif args.orientation is not None:
        opts["orientation"] = args.orientation
    if args.channel:
        channels = {}
        for item in args.channel:
            name, sep, source = item.partition("=")
            if not sep or not name or not source:
                raise _BadInput(f"--channel must look like NAME=SOURCE, got {item!r}")
            channels[name] = source
        opts["channels"] = channels
    if args.episode:
        opts["episodes"] = [int(e) if e.isdigit() else e for e in args.episode]
    return opts


def _int(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise _BadInput(f'{what} must be "auto" or an integer, got {text!r}') from None


def _cmd_segment(args: argparse.Namespace) -> int:
    from core.demos import load_demonstrations
    from core.segmentation import segment
    from service.executors import make_executor

    demos = load_demonstrations(args.demos, dt=args.dt, **_reader_options(args))
    if args.recurrent is not None:
        return _segment_recurrent(args, demos)
    n_phases: Any = "auto" if args.n_phases == "auto" else _int(args.n_phases, "--n-phases")
    progress = _Progress(enabled=not args.quiet)
    executor = make_executor(args.executor)
    try:
        seg = segment(
            demos,
            n_phases=n_phases,
            learn_weights=args.learn_weights,
            random_state=args.seed,
            executor=executor,
            progress=progress,
            refine_onsets=args.refine_onsets,
        )
    finally:
        progress.close()
        shutdown = getattr(executor, "shutdown", None)
        if callable(shutdown):
            shutdown()
    dt = float(seg.inputs.dt)
    rows = []
    for demo, b in zip(seg.inputs.demos, seg.boundaries):
        samples = [int(x) for x in b]
        rows.append({"name": demo.name, "samples": samples, "seconds": [s * dt for s in samples]})
    text = [f"{seg.n_phases} phases"]
    text += [
        f"  {r['name']}: " + ", ".join(f"{s} ({t:.2f} s)" for s, t in zip(r["samples"], r["seconds"])) for r in rows
    ]
    _emit({"n_phases": int(seg.n_phases), "weights": seg.weights, "boundaries": rows}, args.json, "\n".join(text))
    return EXIT_OK


def _segment_recurrent(args: argparse.Namespace, demos: Any) -> int:
    """``cadence segment --recurrent K``: segments and their kinds of a task whose phases recur."""
    from core.segmentation import segment_recurrent

    if args.n_phases != "auto" or args.learn_weights or args.refine_onsets:
        raise _BadInput("--recurrent K takes the number of kinds of phase; it cannot be combined with --n-phases, "
                        "--learn-weights or --refine-onsets")
    seg = segment_recurrent(demos, args.recurrent, random_state=args.seed)
    dt = float(seg.inputs.dt)
    rows = []
    for demo, b, kinds in zip(seg.inputs.demos, seg.boundaries, seg.segment_labels):
        samples = [int(x) for x in b]
        rows.append({"name": demo.name, "samples": samples, "seconds": [s * dt for s in samples],
                     "kinds": [int(k) for k in kinds]})
    text = [f"{seg.n_kinds} kinds of phase"]
    text += [f"  {r['name']}: kinds {r['kinds']}, boundaries " + ", ".join(
        f"{s} ({t:.2f} s)" for s, t in zip(r["samples"], r["seconds"])) for r in rows]
    data = {"n_kinds": seg.n_kinds, "transitions": seg.model.transmat_.tolist(), "boundaries": rows}
    _emit(data, args.json, "\n".join(text))
    return EXIT_OK


def _cmd_generate(args: argparse.Namespace) -> int:
    skill = _load_skill(args.skill)
    request = _plan_request(args)
    trajectory = _plan(skill, request)
    data = trajectory.to_dict()
    from service.jsonable import to_jsonable

    data = {**to_jsonable(data), "request": request}
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(data))
    t = data.get("t") or [0.0]
    text = (
        f"{'feasible' if data.get('feasible') else 'INFEASIBLE'} trajectory: {len(t)} samples, {t[-1]:.2f} s"
        + (f" -> {args.out}" if args.out else "")
        + "".join(f"\n  reason: {r}" for r in data.get("reasons") or [])
    )
    _emit(data if args.json else None, args.json, text)
    return EXIT_OK if data.get("feasible") else EXIT_INFEASIBLE


def _cmd_risk(args: argparse.Namespace) -> int:
    from service.compute import envelope_for, score_for

    skill = _load_skill(args.skill)
    if not 0 < args.confidence < 1:
        raise _BadInput("--confidence must be strictly between 0 and 1")
    if args.trajectory:
        traj = _read_json(args.trajectory)
        if not _is_trajectory(traj):
            raise _BadInput(f"{args.trajectory}: not a trajectory (needs t and position)")
        scored = score_for(
            skill,
            {
                "position": traj["position"],
                "t": traj["t"],
                "confidence": args.confidence,
                "velocity": traj.get("velocity"),
                "acceleration": traj.get("acceleration"),
                **(
                    {"trajectory_request": traj["request"]}
                    if traj.get("request")
                    else {"risk": args.risk, "obstacles": [], "limits": None}
                ),
            },
        )
        text = (
            f"max Mahalanobis {scored['max_mahalanobis']:.3f}, outside the {args.confidence:.0%} envelope "
            f"{scored['fraction_outside_envelope']:.1%} of the time, "
            f"max P(outside) {scored['max_probability_outside']:.3f}"
            + "".join(f"\n  violates {v['constraint']} at {v['count']} samples" for v in scored["violations"])
        )
        _emit(scored, args.json, text)
        return EXIT_OK
    env = envelope_for(skill, {"confidence": args.confidence, "dt": args.dt})
    lines = [f"{args.confidence:.0%} envelope, {len(env['t'])} samples, {env['t'][-1]:.2f} s"]
    for p in env["phases"]:
        std = ", ".join(f"{x:.3g}" for x in p["mean_std"] if x is not None)
        lines.append(f"  phase {p['phase']}: {p['t_start']:.2f}-{p['t_end']:.2f} s, mean std [{std}]")
    _emit(env, args.json, "\n".join(lines))
    return EXIT_OK


def _mm(metres: Any) -> str:
    """A distance in metres as millimetres with sensible precision (``n/a`` when missing)."""
    if metres is None:
        return "n/a"
    value = 1000.0 * float(metres)
    return f"{value:.2f} mm" if abs(value) < 10 else f"{value:.1f} mm"


def _cmd_simulate(args: argparse.Namespace) -> int:
    from core.errors import InfeasibleRequestError
    from planning.closed_loop import check
    from service.compute import executable_from_dict, simulation_options

    data = _read_json(args.file)
    if _is_trajectory(data):
        trajectory: Any = executable_from_dict(data)
        feasible, reasons = bool(data.get("feasible", True)), list(data.get("reasons") or [])
    else:
        trajectory = _plan(_load_skill(args.file), _plan_request(args))
        feasible, reasons = bool(trajectory.feasible), list(trajectory.reasons)
    if not feasible:
        raise InfeasibleRequestError("the trajectory is infeasible; nothing to simulate", reasons or None)
    if not (0 <= args.position_noise <= 1 and 0.2 <= args.mass_scale <= 5):
        raise _BadInput("--position-noise must be in [0, 1] and --mass-scale in [0.2, 5]")
    options = simulation_options(
        {"position_noise": args.position_noise, "mass_scale": args.mass_scale, "seed": args.seed}
    )
    report = check(trajectory, args.robot, options=options).to_dict(include_states=False)
    text = (
        f"{'SUCCESS' if report.get('success') else 'FAILURE'} on {args.robot}: collisions {report.get('collisions')}, "
        f"tracking RMSE {_mm(report.get('tracking_rmse'))}, max deviation {_mm(report.get('max_deviation'))}, "
        f"goal reached {report.get('goal_reached')}"
    )
    _emit(report, args.json, text)
    return EXIT_OK if report.get("success") else EXIT_INFEASIBLE


def _cmd_serve(args: argparse.Namespace) -> int:
    import os

    import uvicorn

    if not 0 < args.port < 65536:
        raise _BadInput("--port must be between 1 and 65535")
    if args.no_worker:
        os.environ["CADENCE_SERVE_WORKER"] = "false"
    uvicorn.run("service.app:create_app", factory=True, host=args.host, port=args.port, log_level=args.log_level)
    return EXIT_OK


def _settings() -> Any:
    from pydantic import ValidationError

    from service.settings import Settings

    try:
        return Settings()
    except ValidationError as exc:
        raise _BadInput(f"the CADENCE_* settings are invalid: {exc}") from None


def _open_store(settings: Any) -> Any:
    from service.store import Store, StoreError

    try:
        store = Store(settings.database_url)
        store.init_schema()
    except StoreError as exc:
        raise _BadInput(str(exc)) from None
    return store


def _cmd_worker(args: argparse.Namespace) -> int:
    """Claim and train jobs until SIGTERM/SIGINT; then release the jobs in hand back to the queue."""
    import signal
    import threading

    from service.worker import Worker

    settings = _settings()
    store = _open_store(settings)
    slots = args.slots or settings.training_workers
    worker = Worker(
        store,
        slots=slots,
        executor_spec=settings.executor,
        lease_s=settings.job_lease_s,
        heartbeat_s=settings.job_heartbeat_s,
        poll_s=settings.job_poll_s,
    )
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    worker.start()
    where = settings.database_url.split("@")[-1]
    sys.stderr.write(
        f"cadence worker {worker.name} ready: {slots} slot(s), lease {worker.lease_s:g} s, "
        f"heartbeat {worker.heartbeat_s:g} s, database {where}\n"
    )
    sys.stderr.flush()
    try:
        while not stop.wait(0.5):
            pass
    finally:
        worker.stop(release=True)
        store.dispose()
    sys.stderr.write(f"cadence worker {worker.name} stopped\n")
    return EXIT_OK


def _cmd_keys(args: argparse.Namespace) -> int:
    """API keys per team; the token is printed once, on creation, and stored only as its SHA-256."""
    store = _open_store(_settings())
    try:
        if args.action == "create":
            try:
                record, token = store.create_api_key(args.name)
            except ValueError as exc:
                raise _BadInput(str(exc)) from None
            _emit(
                {"id": record.id, "name": record.name, "token": token},
                args.json,
                f"created key {record.id} for {record.name!r}; send it as X-API-Key (shown only now):\n{token}",
            )
            return EXIT_OK
        if args.action == "revoke":
            if not store.revoke_api_key(args.key_id):
                raise _BadInput(f"no active key with id {args.key_id!r} (cadence keys list)")
            _emit({"id": args.key_id, "revoked": True}, args.json, f"revoked key {args.key_id}")
            return EXIT_OK
        keys = store.list_api_keys()
        rows = [
            {"id": k.id, "name": k.name, "created_at": k.created_at, "revoked_at": k.revoked_at} for k in keys
        ]
        lines = [
            f"{k.id}  {'revoked' if k.revoked else 'active '}  "
            f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime(k.created_at))} UTC  {k.name}"
            for k in keys
        ]
        _emit(rows, args.json, "\n".join(lines) or "no keys (requests need none unless CADENCE_API_KEY is set)")
        return EXIT_OK
    finally:
        store.dispose()


# ------------------------------------------------------------------------------------------------ parser


def _add_plan_options(p: argparse.ArgumentParser, *, goal_required: bool) -> None:
    p.add_argument("--goal", nargs="+", required=goal_required, metavar="X", help="goal position")
    p.add_argument("--start", nargs="+", metavar="X", help="start position")
    p.add_argument("--via", action="append", metavar="SPEC", help="phase:K:S:x,y,z or t:SECONDS:x,y,z (repeatable)")
    p.add_argument(
        "--obstacle", action="append", metavar="SPEC", help="sphere:cx,cy,cz,r or box:cx,cy,cz,hx,hy,hz (repeatable)"
    )
    p.add_argument("--max-velocity", type=float)
    p.add_argument("--max-acceleration", type=float)
    p.add_argument("--max-jerk", type=float)
    p.add_argument("--duration-scale", type=float, default=1.0)
    p.add_argument("--risk", type=float, default=0.05, help="risk level ε")
    p.add_argument("--dt", type=float)
    p.add_argument("--planning-time", type=float, default=1.0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cadence", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level on stderr")
    sub = parser.add_subparsers(dest="command", required=True)

    learn = sub.add_parser("learn", help="learn a skill from demonstrations")
    learn.add_argument("demos", nargs="+", help=_DEMOS_HELP)
    learn.add_argument("--out", required=True, help="where to write the skill JSON")
    learn.add_argument("--n-phases", default="auto", help='"auto" or an integer')
    learn.add_argument("--primitive", choices=["promp", "gmr", "dmp"], default="promp")
    learn.add_argument("--learn-weights", action="store_true",
                       help="calibrate the saliency weights with CMA-ES (off by default: with the default observations "
                            "they change nothing, see core.skill.learn_skill)")
    learn.add_argument("--fixed-weights", action="store_true", help="equal saliency weights (the default)")
    learn.add_argument("--refine-onsets", action="store_true", help=_REFINE_HELP)
    learn.add_argument("--seed", type=int, default=0)
    learn.add_argument("--dt", type=float, help="sample period for files without timing")
    learn.add_argument("--executor", default="local", help="local | serial | dask://host:port | ray://host:port")
    learn.add_argument("--json", action="store_true")
    learn.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    _add_reader_arguments(learn)

    seg = sub.add_parser("segment", help="phases and boundaries of demonstrations")
    seg.add_argument("demos", nargs="+", help=_DEMOS_HELP)
    seg.add_argument("--n-phases", default="auto")
    seg.add_argument("--learn-weights", action="store_true")
    seg.add_argument("--refine-onsets", action="store_true", help=_REFINE_HELP)
    seg.add_argument("--recurrent", type=int, metavar="K", default=None,
                     help="the task's phases recur (wiping strokes): K kinds of phase in an ergodic HSMM; each "
                          "demonstration gets its own number of segments, each segment a kind 0..K-1")
    seg.add_argument("--seed", type=int, default=0)
    seg.add_argument("--dt", type=float)
    seg.add_argument("--executor", default="local")
    seg.add_argument("--json", action="store_true")
    seg.add_argument("-q", "--quiet", action="store_true")
    _add_reader_arguments(seg)

    gen = sub.add_parser("generate", help="plan a trajectory from a skill")
    gen.add_argument("skill")
    _add_plan_options(gen, goal_required=True)
    gen.add_argument("--robot", choices=["uav", "car", "panda"])
    gen.add_argument("--seed", type=int, default=0, help="planner seed: the same request and seed give the same plan")
    gen.add_argument("--out", help="write the trajectory JSON here")
    gen.add_argument("--json", action="store_true")

    risk = sub.add_parser("risk", help="risk envelope of a skill, or the score of a trajectory")
    risk.add_argument("skill")
    risk.add_argument("--trajectory", help="trajectory JSON (from generate --out) to score")
    risk.add_argument("--confidence", type=float, default=0.95)
    risk.add_argument("--risk", type=float, default=0.05)
    risk.add_argument("--dt", type=float)
    risk.add_argument("--json", action="store_true")

    sim = sub.add_parser("simulate", help="closed-loop simulation of a skill's trajectory or a trajectory file")
    sim.add_argument("file", metavar="SKILL|TRAJ")
    sim.add_argument("--robot", required=True, choices=["uav", "car", "panda"])
    _add_plan_options(sim, goal_required=False)
    sim.add_argument("--position-noise", type=float, default=0.0, help="std of position sensor noise (m)")
    sim.add_argument("--mass-scale", type=float, default=1.0, help="plant mass / nominal mass")
    sim.add_argument("--seed", type=int, default=0, help="seed of the planner (when planning) and of the noise")
    sim.add_argument("--json", action="store_true")

    serve = sub.add_parser("serve", help="run the HTTP API with uvicorn (settings from CADENCE_* variables)")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    serve.add_argument(
        "--no-worker", action="store_true", help="API only: leave training to `cadence worker` processes"
    )

    worker = sub.add_parser("worker", help="train jobs claimed from the database (settings from CADENCE_* variables)")
    worker.add_argument("--slots", type=int, help="jobs trained at once (default CADENCE_TRAINING_WORKERS)")

    keys = sub.add_parser("keys", help="API keys per team: create NAME | list | revoke ID")
    keys_sub = keys.add_subparsers(dest="action", required=True)
    keys_create = keys_sub.add_parser("create", help="a new key; its token is printed once")
    keys_create.add_argument("name", help="the team or client the key is for")
    keys_create.add_argument("--json", action="store_true")
    keys_list = keys_sub.add_parser("list", help="every key: id, state, created, name")
    keys_list.add_argument("--json", action="store_true")
    keys_revoke = keys_sub.add_parser("revoke", help="revoke a key by id (its requests get 401)")
    keys_revoke.add_argument("key_id")
    keys_revoke.add_argument("--json", action="store_true")

    demo = sub.add_parser("demo", help="run the end-to-end demo on the bundled real data")
    demo.add_argument("--out", default="demo-output", help="folder for the figures and summary")

    bench = sub.add_parser("bench", help="benchmarks: profile | paper")
    bench.add_argument("suite", choices=["profile", "paper"])
    bench.add_argument("rest", nargs=argparse.REMAINDER)
    return parser


_COMMANDS = {
    "learn": _cmd_learn,
    "segment": _cmd_segment,
    "generate": _cmd_generate,
    "risk": _cmd_risk,
    "simulate": _cmd_simulate,
    "serve": _cmd_serve,
    "worker": _cmd_worker,
    "keys": _cmd_keys,
}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 2 for usage errors, 0 for --help
        return int(exc.code or 0)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        stream=sys.stderr,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if args.command == "demo":
        from tools.demo import run_demo

        return run_demo(args.out)
    if args.command == "bench":
        if args.suite == "profile":
            from benchmarks.profile import main as profile_main

            return profile_main(args.rest)
        from benchmarks.paper import main as paper_main

        return paper_main(args.rest)
    from core.errors import CadenceError, InfeasibleRequestError

    try:
        return _COMMANDS[args.command](args)
    except InfeasibleRequestError as exc:
        sys.stderr.write(f"cadence: infeasible: {exc}\n" + "".join(f"  - {r}\n" for r in exc.reasons))
        return EXIT_INFEASIBLE
    except (CadenceError, _BadInput) as exc:
        sys.stderr.write(f"cadence: {exc}\n")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        sys.stderr.write("cadence: interrupted\n")
        return 130
    except Exception as exc:
        log.debug("internal error", exc_info=True)
        sys.stderr.write(f"cadence: internal error: {type(exc).__name__}: {exc}\n")
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
