"""Issue 14's bad recordings end to end: a missing topic, a message type that is not a pose, a bag with no
messages, header stamps going back and a quaternion of norm 0, each in a ROS 2 MCAP bag written with rosbags' own
writer and given after a good bag → ``cadence learn`` exits 2 naming the file and the topic and writes no skill;
``POST /v1/skills`` answers 422 naming the file and the topic and stores nothing (no skill, no demonstration)."""

from __future__ import annotations

import io
import tarfile
from collections.abc import Callable
from pathlib import Path

import pytest
from _recordings import T0_NS, make_demos, write_ros2

TOPIC = "/tool_pose"


def _bag(path: Path, build: Callable) -> Path:  # type: ignore[type-arg]
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        build(w, ts)
    return path


def _pose(ts, stamp_ns: int, q=(0.0, 0.0, 0.0, 1.0), x: float = 0.0) -> bytes:  # type: ignore[no-untyped-def]
    t = ts.types
    header = t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id="world")
    pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=0.1, z=0.2),
                                       orientation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
    return ts.serialize_cdr(t["geometry_msgs/msg/PoseStamped"](header=header, pose=pose),
                            "geometry_msgs/msg/PoseStamped")  # fmt: skip


def _poses(stamps_ms: list[int], zero_at: int | None = None) -> Callable:  # type: ignore[type-arg]
    def build(w, ts) -> None:  # type: ignore[no-untyped-def]
        c = w.add_connection(TOPIC, "geometry_msgs/msg/PoseStamped", typestore=ts)
        for k, ms in enumerate(stamps_ms):
            q = (0.0, 0.0, 0.0, 0.0) if k == zero_at else (0.0, 0.0, 0.0, 1.0)
            w.write(c, T0_NS + k, _pose(ts, T0_NS + ms * 10**6, q=q, x=0.01 * k))

    return build


def _not_a_pose(w, ts) -> None:  # type: ignore[no-untyped-def]
    c = w.add_connection(TOPIC, "std_msgs/msg/String", typestore=ts)
    for k in range(5):
        w.write(c, T0_NS + k * 10**7, ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="hi"),
                                                       "std_msgs/msg/String"))  # fmt: skip


def _no_messages(w, ts) -> None:  # type: ignore[no-untyped-def]
    w.add_connection(TOPIC, "geometry_msgs/msg/PoseStamped", typestore=ts)


#: case → (how the bad bag is written, what the message must say besides the file and the topic)
CASES = {
    "missing topic": (None, rf"no topic {TOPIC} \(the pose\); topics in the bag: /other"),
    "not a pose": (_not_a_pose, rf"topic {TOPIC} is std_msgs/String, not a pose"),
    "no messages": (_no_messages, rf"topic {TOPIC} has no messages"),
    "stamps going back": (_poses([0, 10, 20, 15, 30, 40]), rf"topic {TOPIC} \(header stamps\).*sample 3 "),
    "zero quaternion": (_poses([0, 10, 20, 30, 40], zero_at=2), "the quaternion at sample 2 has norm 0"),
}


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:  # type: ignore[no-untyped-def]
    tmp = tmp_path_factory.mktemp("bad_bags")
    demos = make_demos(2, 40, seed=5)
    out = {"good": write_ros2(tmp / "good", demos[0], pose_topic=TOPIC)}
    for name, (build, _) in CASES.items():
        folder = tmp / name.replace(" ", "_")
        out[name] = write_ros2(folder, demos[1], pose_topic="/other") if build is None else _bag(folder, build)
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_cadence_learn_exits_2_naming_file_and_topic_and_writes_nothing(bags, case: str, tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    import re

    from service.cli import main

    out = tmp_path / "skill.json"
    rc = main(["learn", str(bags["good"]), str(bags[case]), "--topic", TOPIC, "--out", str(out), "-q",
               "--executor", "serial"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2, err
    assert bags[case].name in err and TOPIC in err, err
    assert re.search(CASES[case][1], err), err
    assert not out.exists()


@pytest.fixture(scope="module")
def client(tmp_path_factory):  # type: ignore[no-untyped-def]
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.settings import Settings

    tmp = tmp_path_factory.mktemp("bad_upload")
    settings = Settings(database_url=f"sqlite:///{tmp / 'u.sqlite'}", executor="serial", training_workers=1,
                        compute_workers=1)  # fmt: skip
    with TestClient(create_app(settings)) as c:
        yield c


def _tar_gz(folder: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        tf.add(folder, arcname=folder.name)
    return buf.getvalue()


@pytest.mark.parametrize("case", list(CASES))
def test_upload_is_422_naming_file_and_topic_and_stores_nothing(client, bags, case: str) -> None:  # type: ignore[no-untyped-def]
    import re

    store = client.app.state.cadence.store
    before = (store.count_rows("skills"), store.count_rows("demonstrations"))
    parts = [("files", (f"{bags[k].name}.tar.gz", _tar_gz(bags[k]), "application/gzip")) for k in ("good", case)]
    r = client.post("/v1/skills", data={"name": "bad", "topic": TOPIC}, files=parts)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["errors"][0]["field"] == "body.files.1", body  # the second file, the bad one
    assert bags[case].name in body["detail"] and TOPIC in body["detail"], body["detail"]
    assert re.search(CASES[case][1], body["detail"]), body["detail"]
    assert (store.count_rows("skills"), store.count_rows("demonstrations")) == before
    # the good bag alone is accepted: the refusal was the bad file's
    good = client.post("/v1/skills", data={"name": "good", "topic": TOPIC}, files=parts[:1] * 2)
    assert good.status_code in (201, 202), good.text
    assert store.count_rows("skills") == before[0] + 1
