"""Import speed of a ROS 2 MCAP bag: 10 minutes of a 100 Hz tool pose (PoseStamped) and wrench (WrenchStamped).

The bag (60 000 + 60 000 messages) is written once with ``rosbags``' own writer into a temporary folder, then read
with :func:`core.demos.load_demonstrations` (pose topic + wrench channel interpolated onto the pose stamps, into a
validated :class:`~core.demos.Demonstration`) ``--repeats`` times in this process; the figure is the median wall
time and the goal is ≤ 2 s.  Usage: ``python -m benchmarks.profile_import [--minutes 10] [--rate 100]``.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from core.demos import load_demonstrations

GOAL_S = 2.0
SEED = 3


def cpu_model() -> str:
    """The CPU model as ``lscpu`` names it (the platform's processor string when lscpu is unavailable)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor() or "unknown"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def write_bag(path: Path, minutes: float, rate: float, seed: int = SEED) -> int:
    """A ROS 2 MCAP bag with /tool_pose and /wrench at ``rate`` Hz for ``minutes``; returns the message count."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    n = int(round(minutes * 60 * rate))
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(scale=1e-3, size=(n, 3)), axis=0)
    ang = np.cumsum(rng.normal(scale=1e-3, size=n))
    force = rng.normal(size=(n, 6))
    period = int(round(1e9 / rate))
    t0 = 1_700_000_000 * 10**9
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cp = w.add_connection("/tool_pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        cw = w.add_connection("/wrench", "geometry_msgs/msg/WrenchStamped", typestore=ts)
        for i in range(n):
            ns = t0 + i * period
            header = t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="world")
            pose = t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=pos[i, 0], y=pos[i, 1], z=pos[i, 2]),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(ang[i] / 2), w=np.cos(ang[i] / 2)),
            )
            v3 = t["geometry_msgs/msg/Vector3"]
            wrench = t["geometry_msgs/msg/Wrench"](force=v3(x=force[i, 0], y=force[i, 1], z=force[i, 2]),
                                                   torque=v3(x=force[i, 3], y=force[i, 4], z=force[i, 5]))
            w.write(cp, ns, ts.serialize_cdr(t["geometry_msgs/msg/PoseStamped"](header=header, pose=pose),
                                             "geometry_msgs/msg/PoseStamped"))
            w.write(cw, ns, ts.serialize_cdr(t["geometry_msgs/msg/WrenchStamped"](header=header, wrench=wrench),
                                             "geometry_msgs/msg/WrenchStamped"))
    return 2 * n


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "recording"
        start = time.perf_counter()
        n_msgs = write_bag(bag, args.minutes, args.rate)
        write_s = time.perf_counter() - start
        size = sum(f.stat().st_size for f in bag.iterdir())
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            demos = load_demonstrations(bag, channels={"wrench": "/wrench"})
            times.append(time.perf_counter() - start)
    demo = demos[0]
    median = float(np.median(times))
    print(f"CPU: {cpu_model()}")
    print(f"bag: ROS 2 MCAP, {args.minutes:g} min at {args.rate:g} Hz, {n_msgs} messages, {size / 1e6:.1f} MB "
          f"(written in {write_s:.1f} s)")
    print(f"loaded: {demo.n_samples} samples, positions {demo.positions.shape}, orientations "
          f"{None if demo.orientations is None else demo.orientations.shape}, wrench {demo.channels['wrench'].shape}")
    print(f"load_demonstrations: median {median:.3f} s over {args.repeats} (all: "
          + ", ".join(f"{x:.3f}" for x in times) + f"); goal ≤ {GOAL_S:g} s: {'met' if median <= GOAL_S else 'MISSED'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
