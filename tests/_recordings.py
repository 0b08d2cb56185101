"""Small real recording files written with each ecosystem's own writer (rosbags, h5py, pyarrow), for the tests."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

T0_NS = 1_700_000_000_123_456_789  # an epoch-scale first stamp: relative times must lose no precision


@dataclass
class Demo:
    t_ns: np.ndarray  # (T,) int64 stamps relative to T0_NS
    positions: np.ndarray  # (T, 3)
    quats: np.ndarray  # (T, 4) x y z w
    wrench: np.ndarray  # (T, 6)


def make_demos(n_demos: int = 3, n: int = 60, seed: int = 0, period_ns: int = 50_000_000) -> list[Demo]:
    """Reach-then-turn demonstrations: a smooth move, then a rotation about z in place; jittered stamps."""
    rng = np.random.default_rng(seed)
    demos = []
    for m in range(n_demos):
        jitter = rng.integers(-2_000_000, 2_000_000, size=n)
        jitter[0] = 0
        t_ns = np.arange(n, dtype=np.int64) * period_ns + jitter
        u = np.linspace(0.0, 1.0, n)
        move = np.clip(u / 0.5, 0.0, 1.0)
        s = move**3 * (10 - 15 * move + 6 * move**2)
        goal = np.array([0.4, 0.2, 0.1]) + rng.normal(scale=0.01, size=3)
        pos = s[:, None] * goal + rng.normal(scale=1e-4, size=(n, 3))
        turn = np.clip((u - 0.5) / 0.5, 0.0, 1.0)
        angle = (0.8 + 0.05 * m) * turn**3 * (10 - 15 * turn + 6 * turn**2)
        rot = Rotation.from_rotvec(np.outer(angle, [0.0, 0.0, 1.0])) * Rotation.from_rotvec([0.1, -0.2, 0.05 * m])
        quats = rot.as_quat()
        wrench = np.hstack([np.outer(np.sin(4 * u), [1.0, 0.5, -2.0]), np.outer(u, [0.1, 0.0, 0.2])])
        demos.append(Demo(t_ns, pos, quats, wrench))
    return demos


def _ros_msgs(typestore, demo: Demo, i: int, frame: str = "world"):  # type: ignore[no-untyped-def]
    t = typestore.types
    stamp = T0_NS + int(demo.t_ns[i])
    st = t["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
    header = t["std_msgs/msg/Header"](stamp=st, frame_id=frame) if "seq" not in t[
        "std_msgs/msg/Header"
    ].__dataclass_fields__ else t["std_msgs/msg/Header"](seq=i, stamp=st, frame_id=frame)
    p, q, w = demo.positions[i], demo.quats[i], demo.wrench[i]
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )
    v3 = t["geometry_msgs/msg/Vector3"]
    wrench = t["geometry_msgs/msg/WrenchStamped"](
        header=header,
        wrench=t["geometry_msgs/msg/Wrench"](force=v3(x=float(w[0]), y=float(w[1]), z=float(w[2])),
                                             torque=v3(x=float(w[3]), y=float(w[4]), z=float(w[5]))),
    )
    return stamp, header, pose, wrench


def write_ros2(path: Path, demo: Demo, *, storage: str = "mcap", kind: str = "pose",
               pose_topic: str = "/tool_pose", wrench_topic: str | None = "/wrench") -> Path:
    """A ROS 2 bag (folder) with the demo's pose as ``kind`` ("pose", "odom", "tf") and its wrench."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        _write_all(w, ts, demo, kind, pose_topic, wrench_topic, ts.serialize_cdr)
    return path


def write_ros1(path: Path, demo: Demo, *, kind: str = "pose", pose_topic: str = "/tool_pose",
               wrench_topic: str | None = "/wrench") -> Path:
    """A ROS 1 ``.bag`` file."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as w:
        _write_all(w, ts, demo, kind, pose_topic, wrench_topic, ts.serialize_ros1)
    return path


def _write_all(w, ts, demo, kind, pose_topic, wrench_topic, serialize):  # type: ignore[no-untyped-def]
    t = ts.types
    msgtype = {"pose": "geometry_msgs/msg/PoseStamped", "odom": "nav_msgs/msg/Odometry",
               "tf": "tf2_msgs/msg/TFMessage"}[kind]
    cp = w.add_connection(pose_topic, msgtype, typestore=ts)
    cw = w.add_connection(wrench_topic, "geometry_msgs/msg/WrenchStamped", typestore=ts) if wrench_topic else None
    for i in range(demo.t_ns.shape[0]):
        stamp, header, pose, wrench = _ros_msgs(ts, demo, i)
        if kind == "pose":
            msg = t[msgtype](header=header, pose=pose)
        elif kind == "odom":
            pwc = t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
            twc = t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                                   angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36))
            msg = t[msgtype](header=header, child_frame_id="base", pose=pwc, twist=twc)
        else:
            tf_type = t["geometry_msgs/msg/TransformStamped"]
            tr = t["geometry_msgs/msg/Transform"]
            v3 = t["geometry_msgs/msg/Vector3"]
            real = tf_type(header=header, child_frame_id="tool",
                           transform=tr(translation=v3(x=pose.position.x, y=pose.position.y, z=pose.position.z),
                                        rotation=pose.orientation))
            other = tf_type(header=header, child_frame_id="camera",
                            transform=tr(translation=v3(x=1.0, y=2.0, z=3.0), rotation=pose.orientation))
            msg = t[msgtype](transforms=[other, real])
        w.write(cp, stamp, serialize(msg, msgtype))
        if cw is not None:
            w.write(cw, stamp, serialize(wrench, "geometry_msgs/msg/WrenchStamped"))


def write_robomimic(path: Path, demos: list[Demo], control_freq: int = 20) -> Path:
    """A robomimic-layout HDF5 file (no timestamps: the period is 1 / control_freq)."""
    import h5py

    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        env_args = {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": control_freq}}
        data.attrs["env_args"] = json.dumps(env_args)
        for k, d in enumerate(demos):
            g = data.create_group(f"demo_{k}")
            g.create_dataset("obs/robot0_eef_pos", data=d.positions)
            g.create_dataset("obs/robot0_eef_quat", data=d.quats)
            g.create_dataset("obs/robot0_gripper_qpos", data=d.wrench[:, :2])
            g.create_dataset("actions", data=d.wrench)
            g.attrs["num_samples"] = d.positions.shape[0]
    return path


def write_lerobot(root: Path, demos: list[Demo], fps: int = 20) -> Path:
    """A LeRobot v2-layout dataset: meta/info.json and one parquet file per episode (state = pos + quat)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    (root / "meta").mkdir(parents=True)
    info = {"codebase_version": "v2.1", "fps": fps, "total_episodes": len(demos),
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "features": {"observation.state": {"dtype": "float32", "shape": [7]},
                         "action": {"dtype": "float32", "shape": [6]}}}
    (root / "meta" / "info.json").write_text(json.dumps(info))
    chunk = root / "data" / "chunk-000"
    chunk.mkdir(parents=True)
    for k, d in enumerate(demos):
        n = d.positions.shape[0]
        state = np.hstack([d.positions, d.quats]).astype(np.float32)
        table = pa.table({
            "observation.state": pa.array(list(state), type=pa.list_(pa.float32(), 7)),
            "action": pa.array(list(d.wrench.astype(np.float32)), type=pa.list_(pa.float32(), 6)),
            "timestamp": pa.array((np.arange(n) / fps).astype(np.float32)),
            "frame_index": pa.array(np.arange(n, dtype=np.int64)),
            "episode_index": pa.array(np.full(n, k, dtype=np.int64)),
            "index": pa.array(np.arange(n, dtype=np.int64)),
        })
        pq.write_table(table, chunk / f"episode_{k:06d}.parquet")
    return root
