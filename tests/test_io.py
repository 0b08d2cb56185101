"""Recording import: ROS 1/2 bags (sqlite3, MCAP), robomimic HDF5, LeRobot parquet — files written by each
ecosystem's own writer, read back exactly; bad inputs named; `cadence learn FILE` equals learning from JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _recordings import T0_NS, Demo, make_demos, write_lerobot, write_robomimic, write_ros1, write_ros2

from core.demos import Demonstration, demonstrations_from_dict, load_demonstrations
from core.errors import DemonstrationError

SEED = 14


@pytest.fixture(scope="module")
def demos() -> list[Demo]:
    return make_demos(3, 60, seed=SEED)


def _assert_same(got: Demonstration, demo: Demo, *, stamps: bool = True) -> None:
    np.testing.assert_array_equal(got.positions, demo.positions)
    assert got.orientations is not None
    np.testing.assert_allclose(got.orientations, demo.quats, rtol=0, atol=1e-15)  # only the idempotent normalisation
    if stamps:
        assert got.timestamps is not None
        # integer-nanosecond stamps made relative before the conversion: exact to the nanosecond
        np.testing.assert_allclose(got.timestamps, (demo.t_ns - demo.t_ns[0]) * 1e-9, rtol=0, atol=1e-15)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("kind", ["pose", "odom", "tf"])
def test_ros2_bags_read_exactly(tmp_path: Path, demos: list[Demo], storage: str, kind: str) -> None:
    bag = write_ros2(tmp_path / "bag", demos[0], storage=storage, kind=kind)
    frame = "tool" if kind == "tf" else None
    got = load_demonstrations(bag, frame=frame, channels={"wrench": "/wrench"})
    assert len(got) == 1 and got[0].name == "bag:/tool_pose"
    _assert_same(got[0], demos[0])
    np.testing.assert_array_equal(got[0].channels["wrench"], demos[0].wrench)  # same stamps: interpolation exact
    storage_file = next(bag.glob("*.mcap" if storage == "mcap" else "*.db3"))
    again = load_demonstrations(storage_file, frame=frame, channels={"wrench": "/wrench"})
    np.testing.assert_array_equal(again[0].positions, got[0].positions)


@pytest.mark.parametrize("kind", ["pose", "odom"])
def test_ros1_bag_reads_exactly(tmp_path: Path, demos: list[Demo], kind: str) -> None:
    got = load_demonstrations(write_ros1(tmp_path / "d.bag", demos[1], kind=kind), channels={"wrench": "/wrench"})
    _assert_same(got[0], demos[1])
    np.testing.assert_array_equal(got[0].channels["wrench"], demos[1].wrench)


def test_bag_cut_into_segments_and_channel_interpolated(tmp_path: Path, demos: list[Demo]) -> None:
    bag = write_ros2(tmp_path / "bag", demos[0], wrench_topic=None)
    parts = load_demonstrations(bag, cuts=[1.0, 2.0])
    times = (demos[0].t_ns - demos[0].t_ns[0]) * 1e-9
    expected = np.split(np.arange(60), np.searchsorted(times, [1.0, 2.0]))
    assert [p.name for p in parts] == ["bag:/tool_pose[0]", "bag:/tool_pose[1]", "bag:/tool_pose[2]"]
    for part, idx in zip(parts, expected):
        np.testing.assert_array_equal(part.positions, demos[0].positions[idx])
        assert part.timestamps is not None and part.timestamps[0] == 0.0
    with pytest.raises(DemonstrationError, match=r"tool_pose\[1\]: the segment from 1.0 s to 1.001 s has 0 samples"):
        load_demonstrations(bag, cuts=[1.0, 1.001])


def test_robomimic_episodes_in_numeric_order(tmp_path: Path, demos: list[Demo]) -> None:
    path = write_robomimic(tmp_path / "low_dim.hdf5", demos * 4, control_freq=20)  # demo_0 … demo_11
    got = load_demonstrations(path, channels={"gripper": "obs/robot0_gripper_qpos", "action": "actions[0:3]"})
    assert [g.name.rsplit("/", 1)[1] for g in got] == [f"demo_{k}" for k in range(12)]
    for g, d in zip(got, demos * 4):
        _assert_same(g, d, stamps=False)
        assert g.dt == 0.05
        np.testing.assert_array_equal(g.channels["gripper"], d.wrench[:, :2])
        np.testing.assert_array_equal(g.channels["action"], d.wrench[:, :3])
    assert load_demonstrations(path, dt=0.1, episodes=["demo_3"])[0].dt == 0.1


def test_lerobot_dataset(tmp_path: Path, demos: list[Demo]) -> None:
    root = write_lerobot(tmp_path / "ds", demos, fps=20)
    got = load_demonstrations(root, position="observation.state[0:3]", orientation="observation.state[3:7]",
                              channels={"action": "action"})
    assert [g.name for g in got] == ["ds:episode 0", "ds:episode 1", "ds:episode 2"]
    for g, d in zip(got, demos):
        np.testing.assert_array_equal(g.positions, d.positions.astype(np.float32).astype(float))
        assert g.timestamps is not None
        np.testing.assert_allclose(g.timestamps, np.arange(60) / 20, atol=1e-6)
        assert g.orientations is not None
        np.testing.assert_allclose(g.orientations, d.quats, atol=1e-6)
    assert [g.name for g in load_demonstrations(root, episodes=[2])] == ["ds:episode 2"]


def test_joint_state_and_transform_stamped_topics(tmp_path: Path) -> None:
    def build(w, ts):  # type: ignore[no-untyped-def]
        t = ts.types
        cj = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        ct = w.add_connection("/tool_tf", "geometry_msgs/msg/TransformStamped", typestore=ts)
        cv = w.add_connection("/accel", "geometry_msgs/msg/Vector3Stamped", typestore=ts)
        v3 = t["geometry_msgs/msg/Vector3"]
        for k in range(10):
            ns = T0_NS + k * 10**7
            header = t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base")
            js = t["sensor_msgs/msg/JointState"](header=header, name=["j1", "j2"],
                                                 position=np.array([0.1 * k, -0.2 * k]), velocity=np.zeros(2),
                                                 effort=np.zeros(2))
            w.write(cj, ns, ts.serialize_cdr(js, "sensor_msgs/msg/JointState"))
            for child in ("camera", "tool"):
                tf = t["geometry_msgs/msg/TransformStamped"](
                    header=header, child_frame_id=child,
                    transform=t["geometry_msgs/msg/Transform"](
                        translation=v3(x=float(k) if child == "tool" else -1.0, y=0.0, z=0.0),
                        rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
                w.write(ct, ns, ts.serialize_cdr(tf, "geometry_msgs/msg/TransformStamped"))
            acc = t["geometry_msgs/msg/Vector3Stamped"](header=header, vector=v3(x=float(k), y=1.0, z=2.0))
            w.write(cv, ns, ts.serialize_cdr(acc, "geometry_msgs/msg/Vector3Stamped"))

    bag = _ros2_with(tmp_path, build)
    joints = load_demonstrations(bag, topic="/joint_states", channels={"accel": "/accel"})[0]
    np.testing.assert_array_equal(joints.positions, np.stack([0.1 * np.arange(10), -0.2 * np.arange(10)], axis=1))
    assert joints.orientations is None
    np.testing.assert_array_equal(joints.channels["accel"][:, 0], np.arange(10.0))
    tool = load_demonstrations(bag, topic="/tool_tf", frame="tool", channels={"q": "/joint_states"})[0]
    np.testing.assert_array_equal(tool.positions[:, 0], np.arange(10.0))
    assert tool.channels["q"].shape == (10, 2)


def test_lerobot_file_with_several_episodes_and_robomimic_without_rate(tmp_path: Path, demos: list[Demo]) -> None:
    import h5py
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = tmp_path / "v3"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"fps": 10, "codebase_version": "v3.0"}))
    (root / "data" / "chunk-000").mkdir(parents=True)
    state = np.arange(24, dtype=np.float64).reshape(12, 2)
    order = np.array([5, 4, 3, 2, 1, 0, 11, 10, 9, 8, 7, 6])  # rows out of order: frame_index sorts them
    pq.write_table(pa.table({
        "observation.state": pa.array(list(state[order]), type=pa.list_(pa.float64(), 2)),
        "frame_index": pa.array(np.tile(np.arange(6), 2)[order]),
        "episode_index": pa.array(np.repeat([3, 7], 6)[order]),
    }), root / "data" / "chunk-000" / "file-000.parquet")
    got = load_demonstrations(root)
    assert [g.name for g in got] == ["v3:episode 3", "v3:episode 7"]
    np.testing.assert_array_equal(got[1].positions, state[6:])
    assert got[0].timestamps is not None
    np.testing.assert_allclose(got[0].timestamps, np.arange(6) / 10)  # frame_index / fps without a timestamp

    path = write_robomimic(tmp_path / "norate.hdf5", demos)
    with h5py.File(path, "a") as f:
        del f["data"].attrs["env_args"]
    with pytest.raises(DemonstrationError, match=r"no control_freq .*pass the sample period dt"):
        load_demonstrations(path)
    assert load_demonstrations(path, dt=0.1)[0].dt == 0.1


# ------------------------------------------------------------------------------------------- bad inputs


def _ros2_with(tmp_path: Path, build) -> Path:  # type: ignore[no-untyped-def]
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "bad"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        build(w, ts)
    return path


def _pose(ts, stamp_ns: int, q=(0.0, 0.0, 0.0, 1.0), frame: str = "w", x: float = 1.0):  # type: ignore[no-untyped-def]
    t = ts.types
    header = t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame)
    pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=2.0, z=3.0),
                                       orientation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
    return ts.serialize_cdr(t["geometry_msgs/msg/PoseStamped"](header=header, pose=pose),
                            "geometry_msgs/msg/PoseStamped")


def test_bag_errors_name_the_topic(tmp_path: Path, demos: list[Demo]) -> None:
    bag = write_ros2(tmp_path / "ok", demos[0])
    with pytest.raises(DemonstrationError, match=r"no topic /missing \(the pose\); topics in the bag: /tool_pose"):
        load_demonstrations(bag, topic="/missing")
    with pytest.raises(DemonstrationError, match=r"no topic /ft \(the channel 'force'\)"):
        load_demonstrations(bag, channels={"force": "/ft"})
    with pytest.raises(DemonstrationError, match="topic /wrench is geometry_msgs/WrenchStamped, not a pose"):
        load_demonstrations(bag, topic="/wrench")

    def string_and_empty(w, ts):  # type: ignore[no-untyped-def]
        c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        w.write(c, T0_NS, ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
        w.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)

    bad = _ros2_with(tmp_path, string_and_empty)
    with pytest.raises(DemonstrationError, match="topic /chatter is std_msgs/String, not a pose"):
        load_demonstrations(bad, topic="/chatter")
    with pytest.raises(DemonstrationError, match="topic /pose has no messages"):
        load_demonstrations(bad)


def test_bag_stamps_going_back_and_zero_quaternion(tmp_path: Path) -> None:
    def backwards(w, ts):  # type: ignore[no-untyped-def]
        c = w.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for k, stamp in enumerate([0, 10, 20, 15, 30]):
            w.write(c, T0_NS + 10 * k, _pose(ts, T0_NS + stamp * 10**6))

    with pytest.raises(DemonstrationError, match=r"topic /pose \(header stamps\).*sample 3 .*does not come after"):
        load_demonstrations(_ros2_with(tmp_path, backwards))

    def zero(w, ts):  # type: ignore[no-untyped-def]
        c = w.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for k in range(5):
            w.write(c, T0_NS + k, _pose(ts, T0_NS + k * 10**7, q=(0.0, 0.0, 0.0, 0.0 if k == 2 else 1.0)))

    (tmp_path / "bad").rename(tmp_path / "bad0")
    with pytest.raises(DemonstrationError, match="bad:/pose: orientations: the quaternion at sample 2 has norm 0"):
        load_demonstrations(_ros2_with(tmp_path, zero))


def test_vectorised_decoding_matches_rosbags_and_falls_back_when_the_layout_changes(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    from core.io.rosbag import _decode_fixed, _Series

    def write(frames):  # type: ignore[no-untyped-def]
        def build(w, ts):  # type: ignore[no-untyped-def]
            c = w.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
            for k, f in enumerate(frames):
                w.write(c, T0_NS + k, _pose(ts, T0_NS + k * 10**7, frame=f, x=0.1 * k))
        return build

    same = _ros2_with(tmp_path, write(["base_link"] * 20)).rename(tmp_path / "same")
    varying = _ros2_with(tmp_path, write(["a" * (1 + k % 5) for k in range(20)]))  # frame id length changes
    for bag, fast in ((same, True), (varying, False)):
        with AnyReader([bag]) as reader:
            conn = reader.connections[0]
            series = _Series("/pose", conn.msgtype)
            series.raws = [bytes(raw) for _, _, raw in reader.messages()]
            assert _decode_fixed(series, lambda raw, c=conn: reader.deserialize(raw, c.msgtype)) is fast
        got = load_demonstrations(bag)[0]
        np.testing.assert_array_equal(got.positions[:, 0], 0.1 * np.arange(20))
        np.testing.assert_allclose(got.timestamps, np.arange(20) * 0.01, rtol=0, atol=1e-15)


def test_tf_needs_frame_and_several_pose_topics_need_topic(tmp_path: Path, demos: list[Demo]) -> None:
    bag = write_ros2(tmp_path / "tf", demos[0], kind="tf", pose_topic="/tf")
    with pytest.raises(DemonstrationError, match="topic /tf is a TF tree; name the child frame"):
        load_demonstrations(bag)
    with pytest.raises(DemonstrationError, match="topic /tf has no messages with child frame 'gripper'"):
        load_demonstrations(bag, frame="gripper")

    def two(w, ts):  # type: ignore[no-untyped-def]
        for name in ("/a", "/b"):
            c = w.add_connection(name, "geometry_msgs/msg/PoseStamped", typestore=ts)
            w.write(c, T0_NS, _pose(ts, T0_NS))

    with pytest.raises(DemonstrationError, match=r"several pose topics \(/a, /b\); name one"):
        load_demonstrations(_ros2_with(tmp_path, two))


def test_hdf5_and_lerobot_errors_name_key_and_episode(tmp_path: Path, demos: list[Demo]) -> None:
    import h5py

    path = write_robomimic(tmp_path / "x.hdf5", demos)
    with h5py.File(path, "a") as f:
        del f["data/demo_1/obs/robot0_eef_quat"]
    with pytest.raises(DemonstrationError, match=r"x.hdf5:data/demo_1: no key 'obs/robot0_eef_quat'"):
        load_demonstrations(path)
    with pytest.raises(DemonstrationError, match=r"data/demo_0: no key 'obs/nope'"):
        load_demonstrations(path, position="obs/nope")
    with pytest.raises(DemonstrationError, match="data/demo_0: obs/robot0_eef_pos has 3 columns, a quaternion"):
        load_demonstrations(path, orientation="obs/robot0_eef_pos")

    root = write_lerobot(tmp_path / "ds", demos)
    with pytest.raises(DemonstrationError, match=r"ds:episode 0: no column 'observation.pose'"):
        load_demonstrations(root, position="observation.pose")
    with pytest.raises(DemonstrationError, match=r"ds:episode 7: not in the dataset; episodes: \[0, 1, 2\]"):
        load_demonstrations(root, episodes=[7])
    import pyarrow as pa
    import pyarrow.parquet as pq

    one = root / "data" / "chunk-000" / "episode_000001.parquet"
    table = pq.read_table(one)
    stamps = table.column("timestamp").to_numpy().copy()
    stamps[10] = stamps[8]  # a timestamp going back
    pq.write_table(table.set_column(table.column_names.index("timestamp"), "timestamp", pa.array(stamps)), one)
    with pytest.raises(DemonstrationError, match=r"ds:episode 1 \(timestamp\): .*sample 10 .*does not come after"):
        load_demonstrations(root)


def test_failure_in_any_file_returns_nothing(tmp_path: Path, demos: list[Demo]) -> None:
    good = write_ros2(tmp_path / "good", demos[0])
    with pytest.raises(DemonstrationError, match="missing.bag: no such file"):
        load_demonstrations([good, tmp_path / "missing.bag"])
    assert len(load_demonstrations([good, good])) == 2


# ------------------------------------------------------------------------------------------- the command line


def _learn(args: list[str], out: Path) -> str:
    from service.cli import main

    rc = main(["learn", *args, "--out", str(out), "--fixed-weights", "--n-phases", "2", "--seed", str(SEED),
               "-q", "--executor", "serial"])
    assert rc == 0
    return out.read_text()


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2-mcap", "rosbag2-sqlite3", "robomimic", "lerobot"])
def test_cadence_learn_from_each_format_equals_learning_from_json(tmp_path: Path, demos: list[Demo],
                                                                   fmt: str) -> None:
    extra: list[str] = []
    if fmt == "rosbag1":
        files = [write_ros1(tmp_path / f"d{k}.bag", d) for k, d in enumerate(demos)]
        extra = ["--channel", "wrench=/wrench"]
    elif fmt.startswith("rosbag2"):
        files = [write_ros2(tmp_path / f"d{k}", d, storage=fmt.split("-")[1]) for k, d in enumerate(demos)]
        extra = ["--channel", "wrench=/wrench"]
    elif fmt == "robomimic":
        files = [write_robomimic(tmp_path / "d.hdf5", demos)]
    else:
        files = [write_lerobot(tmp_path / "ds", demos)]
        extra = ["--position", "observation.state[0:3]", "--orientation", "observation.state[3:7]"]
    from_file = _learn([*map(str, files), *extra], tmp_path / "skill.json")
    kw: dict = {"channels": {"wrench": "/wrench"}} if fmt.startswith("rosbag") else {}
    if fmt == "lerobot":
        kw = {"position": "observation.state[0:3]", "orientation": "observation.state[3:7]"}
    loaded = load_demonstrations(files, **kw)
    payload = {"demonstrations": [d.to_dict() for d in loaded]}
    (tmp_path / "demos.json").write_text(json.dumps(payload))
    assert all(a.orientations is not None for a in demonstrations_from_dict(payload))
    from_json = _learn([str(tmp_path / "demos.json")], tmp_path / "skill_json.json")
    a, b = json.loads(from_file), json.loads(from_json)
    assert a == b  # every array bit-identical (floats round-trip exactly through JSON)
    assert a["n_phases"] == 2
    assert a["orientation"] is not None and len(a["orientation"]["means"]) == 2  # the pose's orientation is learned


def test_cadence_learn_bad_bag_exits_2_naming_the_topic(tmp_path: Path, demos: list[Demo],
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from service.cli import main

    bag = write_ros2(tmp_path / "bag", demos[0])
    rc = main(["learn", str(bag), "--topic", "/nope", "--out", str(tmp_path / "s.json"), "-q"])
    assert rc == 2
    assert "no topic /nope" in capsys.readouterr().err
    assert not (tmp_path / "s.json").exists()
