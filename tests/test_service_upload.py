"""Multipart ``POST /v1/skills``: recording files written by each ecosystem's own writer (rosbags, h5py, pyarrow)
uploaded with the import options as form fields; the stored demonstrations equal core.load_demonstrations' of the
same files; bad files are 422 naming the file and the topic/key, and store nothing; the body limit holds."""

from __future__ import annotations

import io
import json
import tarfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from _recordings import make_demos, write_lerobot, write_robomimic, write_ros1, write_ros2
from fastapi.testclient import TestClient

from core.demos import load_demonstrations
from service.app import create_app
from service.settings import Settings


def _tar_gz(folder: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        tf.add(folder, arcname=folder.name)
    return buf.getvalue()


def _zip(folder: Path, *, wrap: bool = False) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                rel = p.relative_to(folder.parent if wrap else folder)
                zf.write(p, str(rel))
    return buf.getvalue()


def _part(name: str, data: bytes) -> tuple[str, tuple[str, bytes, str]]:
    return ("files", (name, data, "application/octet-stream"))


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("recordings")
    demos = make_demos(3, 60, seed=11)
    out: dict = {"demos": demos, "tmp": tmp}
    out["ros2"] = [write_ros2(tmp / f"ros2_{i}", d, storage="mcap") for i, d in enumerate(demos)]
    out["ros2_sqlite"] = write_ros2(tmp / "ros2_sqlite", demos[0], storage="sqlite3")
    out["ros1"] = [write_ros1(tmp / f"take{i}.bag", d) for i, d in enumerate(demos)]
    out["tf"] = [write_ros2(tmp / f"tf{i}", d, kind="tf", storage="sqlite3") for i, d in enumerate(demos)]
    out["hdf5"] = write_robomimic(tmp / "lift.hdf5", demos)
    out["lerobot"] = write_lerobot(tmp / "lerobot_ds", demos)
    out["empty_bag"] = write_ros1(tmp / "empty.bag", make_demos(1, 60, seed=2)[0], pose_topic="/other")
    return out


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("upload")
    settings = Settings(
        database_url=f"sqlite:///{tmp / 'u.sqlite'}", executor="serial", training_workers=1, compute_workers=1
    )
    with TestClient(create_app(settings)) as c:
        yield c


def _assert_same(stored: list, expected: list) -> None:
    assert len(stored) == len(expected)
    for a, b in zip(stored, expected):
        assert a.positions.tobytes() == b.positions.tobytes()
        assert (a.timestamps is None) == (b.timestamps is None) and a.dt == b.dt
        if a.timestamps is not None:
            assert a.timestamps.tobytes() == b.timestamps.tobytes()
        assert (a.orientations is None) == (b.orientations is None)
        if a.orientations is not None:
            assert a.orientations.tobytes() == b.orientations.tobytes()
        assert sorted(a.channels) == sorted(b.channels)
        for k in a.channels:
            assert a.channels[k].tobytes() == b.channels[k].tobytes()


def _stored(client, response) -> list:  # type: ignore[no-untyped-def]
    assert response.status_code in (201, 202), response.text
    sid = response.json().get("skill_id") or response.json()["id"]
    return client.app.state.cadence.store.load_demonstrations(sid)


# ------------------------------------------------------------------------------------------------ each format


def test_ros2_mcap_bag_folders_as_archives(client, recordings) -> None:  # type: ignore[no-untyped-def]
    parts = [_part(f"{p.name}.tar.gz", _tar_gz(p)) for p in recordings["ros2"]]
    r = client.post("/v1/skills", data={"name": "mcap", "channel": "wrench=/wrench"}, files=parts)
    expected = load_demonstrations(recordings["ros2"], channels={"wrench": "/wrench"})
    stored = _stored(client, r)
    _assert_same(stored, expected)
    assert stored[0].orientations is not None and stored[0].channels["wrench"].shape == (60, 6)


def test_ros2_sqlite_bag_as_a_zip_and_cut_into_segments(client, recordings) -> None:  # type: ignore[no-untyped-def]
    folder = recordings["ros2_sqlite"]
    r = client.post(
        "/v1/skills",
        data={"name": "db3", "topic": "/tool_pose", "cuts": ["1.0", "2.0"]},
        files=[_part("bag.zip", _zip(folder, wrap=True))],
    )
    expected = load_demonstrations(folder, topic="/tool_pose", cuts=[1.0, 2.0])
    assert len(expected) == 3
    _assert_same(_stored(client, r), expected)


def test_ros1_bags_trained_equal_cadence_learn(client, recordings, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from service.cli import main

    parts = [_part(p.name, p.read_bytes()) for p in recordings["ros1"]]
    form = {"name": "ros1", "topic": "/tool_pose", "config": json.dumps({"n_phases": 2, "seed": 3})}
    r = client.post("/v1/skills?wait=true", data=form, files=parts)
    assert r.status_code == 201, r.text
    skill = r.json()
    assert skill["status"] == "ready" and skill["has_orientation"] and skill["config"]["seed"] == 3
    _assert_same(_stored(client, r), load_demonstrations(recordings["ros1"], topic="/tool_pose"))
    out = tmp_path / "skill.json"
    args = ["learn", *map(str, recordings["ros1"]), "--topic", "/tool_pose", "--n-phases", "2", "--seed", "3"]
    assert main([*args, "--out", str(out), "--executor", "serial", "--quiet"]) == 0
    assert client.get(f"/v1/skills/{skill['id']}/model").text == out.read_text()


def test_tf_bags_with_a_child_frame(client, recordings) -> None:  # type: ignore[no-untyped-def]
    parts = [_part(f"{p.name}.tgz", _tar_gz(p)) for p in recordings["tf"]]
    r = client.post("/v1/skills", data={"name": "tf", "frame": "tool"}, files=parts)
    _assert_same(_stored(client, r), load_demonstrations(recordings["tf"], frame="tool"))


def test_robomimic_hdf5_with_keys_and_episodes(client, recordings) -> None:  # type: ignore[no-untyped-def]
    path = recordings["hdf5"]
    form = {
        "name": "lift",
        "position": "obs/robot0_eef_pos",
        "orientation": "obs/robot0_eef_quat",
        "channel": ["gripper=obs/robot0_gripper_qpos", "action=actions"],
        "episode": ["demo_0", "demo_2"],
    }
    r = client.post("/v1/skills", data=form, files=[_part(path.name, path.read_bytes())])
    expected = load_demonstrations(
        path,
        position="obs/robot0_eef_pos",
        orientation="obs/robot0_eef_quat",
        channels={"gripper": "obs/robot0_gripper_qpos", "action": "actions"},
        episodes=["demo_0", "demo_2"],
    )
    stored = _stored(client, r)
    _assert_same(stored, expected)
    assert len(stored) == 2 and stored[0].dt == pytest.approx(0.05)


def test_lerobot_dataset_as_a_zip_positions_only(client, recordings) -> None:  # type: ignore[no-untyped-def]
    root = recordings["lerobot"]
    form = {"name": "lerobot", "position": "observation.state[0:3]", "orientation": "none", "channel": "act=action"}
    r = client.post("/v1/skills", data=form, files=[_part("dataset.zip", _zip(root))])
    expected = load_demonstrations(root, position="observation.state[0:3]", orientation=None,
                                   channels={"act": "action"})
    stored = _stored(client, r)
    _assert_same(stored, expected)
    assert stored[0].orientations is None
    r = client.post("/v1/skills", data={"name": "lerobot-q", "orientation": "observation.state[3:7]",
                                         "position": "observation.state[0:3]"},
                    files=[_part("dataset.tgz", _tar_gz(root))])
    assert _stored(client, r)[0].orientations is not None


def test_idempotency_key_with_an_upload(client, recordings) -> None:  # type: ignore[no-untyped-def]
    parts = [_part(p.name, p.read_bytes()) for p in recordings["ros1"][:2]]
    headers = {"Idempotency-Key": "upload-once"}
    first = client.post("/v1/skills", data={"name": "once"}, files=parts, headers=headers)
    again = client.post("/v1/skills", data={"name": "once"}, files=parts, headers=headers)
    assert first.status_code == again.status_code == 202
    assert again.json()["skill_id"] == first.json()["skill_id"] and again.headers["Idempotent-Replayed"] == "true"
    other = client.post("/v1/skills", data={"name": "once", "topic": "/tool_pose"}, files=parts, headers=headers)
    assert other.status_code == 422 and other.json()["errors"][0]["field"] == "header.Idempotency-Key"


# ------------------------------------------------------------------------------------------------ bad input


def _refused(client, data, files, field: str, *words: str) -> dict:  # type: ignore[no-untyped-def]
    store = client.app.state.cadence.store
    before = (store.count_rows("skills"), store.count_rows("demonstrations"))
    r = client.post("/v1/skills", data=data, files=files)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["errors"][0]["field"] == field or body["errors"][0]["field"].startswith(field + "."), body
    for w in words:
        assert w in body["detail"], body["detail"]
    assert "cadence-upload-" not in body["detail"]  # no temporary paths in messages
    assert (store.count_rows("skills"), store.count_rows("demonstrations")) == before  # nothing stored
    return body


def test_missing_topic_names_the_file_and_the_topic(client, recordings) -> None:  # type: ignore[no-untyped-def]
    parts = [_part(p.name, p.read_bytes()) for p in recordings["ros1"]]
    _refused(client, {"name": "x", "topic": "/nope"}, parts, "body.files.0", "take0.bag", "/nope")


def test_a_bad_second_file_stores_nothing_and_names_that_file(client, recordings) -> None:  # type: ignore[no-untyped-def]
    good = recordings["ros1"][0]
    parts = [_part(good.name, good.read_bytes()), _part("empty.bag", recordings["empty_bag"].read_bytes())]
    _refused(client, {"name": "x", "topic": "/tool_pose"}, parts, "body.files.1", "empty.bag", "/tool_pose")


def test_wrong_hdf5_key_and_episode(client, recordings) -> None:  # type: ignore[no-untyped-def]
    path = recordings["hdf5"]
    part = [_part(path.name, path.read_bytes())]
    _refused(client, {"name": "x", "position": "obs/no_such_key"}, part, "body.files.0", "lift.hdf5",
             "obs/no_such_key")
    _refused(client, {"name": "x", "episode": "demo_9"}, part, "body.files.0", "demo_9")


def test_files_that_are_not_what_their_name_says(client) -> None:  # type: ignore[no-untyped-def]
    junk = b"\x00not a recording\xff" * 40
    for name in ("take.bag", "lift.hdf5", "data.zip", "data.tar.gz", "demos.json"):
        _refused(client, {"name": "x"}, [_part(name, junk)] * 2, "body.files.0", name)


def test_unknown_types_bare_mcap_and_unsafe_archives(client, recordings) -> None:  # type: ignore[no-untyped-def]
    _refused(client, {"name": "x"}, [_part("notes.txt", b"hello")], "body.files.0", "notes.txt", "unknown file type")
    mcap = next(recordings["ros2"][0].glob("*.mcap"))
    _refused(client, {"name": "x"}, [_part(mcap.name, mcap.read_bytes())], "body.files.0", "metadata.yaml",
             "archive")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("../escape/meta/info.json", "{}")
    _refused(client, {"name": "x"}, [_part("evil.zip", buf.getvalue())], "body.files.0", "outside the archive")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tf:
        link = tarfile.TarInfo("ds/link")
        link.type = tarfile.SYMTYPE
        link.linkname = "/etc/passwd"
        tf.addfile(link)
    _refused(client, {"name": "x"}, [_part("evil.tar", buf.getvalue())], "body.files.0", "link")


def test_bad_form_fields(client, recordings) -> None:  # type: ignore[no-untyped-def]
    part = [_part(recordings["ros1"][0].name, recordings["ros1"][0].read_bytes())] * 2
    _refused(client, {"name": "x", "colour": "red"}, part, "body.colour", "Extra inputs")
    _refused(client, {"name": "x", "cuts": "soon"}, part, "body.cuts.0")
    _refused(client, {"name": "x", "channel": "wrench"}, part, "body.channel", "NAME=SOURCE")
    _refused(client, {"name": "x", "config": "{n_phases: 3"}, part, "body.config", "not JSON")
    _refused(client, {"name": "x", "config": '{"n_phases": 99}'}, part, "body.config.n_phases")
    _refused(client, {}, part, "body.name")
    _refused(client, {"name": "x", "files": "take0.bag"}, part, "body.files.0", "not a file")
    r = client.post("/v1/skills", data={"name": "x"}, files={"other": ("a.bag", b"1")})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.other"
    one = [_part(recordings["ros1"][0].name, recordings["ros1"][0].read_bytes())]
    body = _refused(client, {"name": "x"}, one, "body.demonstrations")  # one demonstration: SkillCreate's rule
    assert "at least 2" in body["detail"]


def test_body_limit_holds_for_uploads(recordings, tmp_path) -> None:  # type: ignore[no-untyped-def]
    settings = Settings(
        database_url=f"sqlite:///{tmp_path / 'l.sqlite'}", executor="serial", compute_workers=1, max_body_bytes=4096
    )
    with TestClient(create_app(settings)) as c:
        big = recordings["hdf5"].read_bytes()
        assert len(big) > 4096
        r = c.post("/v1/skills", data={"name": "big"}, files=[_part("lift.hdf5", big)])
        assert r.status_code == 413 and "4096 bytes" in r.json()["detail"]
        assert c.app.state.cadence.store.count_rows("skills") == 0


def test_archive_unpacking_is_capped(recordings, tmp_path) -> None:  # type: ignore[no-untyped-def]
    settings = Settings(
        database_url=f"sqlite:///{tmp_path / 'z.sqlite'}", executor="serial", compute_workers=1, max_body_bytes=65536
    )
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("ds/meta/info.json", "{}")
        zf.writestr("ds/data/chunk-000/zeros.parquet", b"\0" * (17 * 65536))  # compresses to ~1 kB
    assert len(buf.getvalue()) < 65536
    with TestClient(create_app(settings)) as c:
        r = c.post("/v1/skills", data={"name": "bomb"}, files=[_part("bomb.zip", buf.getvalue())] * 2)
        assert r.status_code == 422 and "unpacks to more than the upload allows" in r.json()["detail"]


def test_openapi_documents_both_bodies(client) -> None:  # type: ignore[no-untyped-def]
    spec = client.get("/openapi.json").json()
    content = spec["paths"]["/v1/skills"]["post"]["requestBody"]["content"]
    assert set(content) == {"application/json", "multipart/form-data"}
    schemas = spec["components"]["schemas"]
    assert {"SkillCreate", "SkillUpload", "DemonstrationCreate", "SkillConfig"} <= set(schemas)
    upload = schemas["SkillUpload"]["properties"]
    assert upload["files"]["items"]["format"] == "binary"
    assert {"topic", "frame", "cuts", "position", "orientation", "channel", "episode"} <= set(upload)
    assert np.all([c.startswith("#/components/schemas/") for c in _refs(spec)])


def _refs(node: object) -> list[str]:
    if isinstance(node, dict):
        return [v for k, v in node.items() if k == "$ref"] + [r for v in node.values() for r in _refs(v)]
    if isinstance(node, list):
        return [r for v in node for r in _refs(v)]
    return []
