"""ROS 1 (``.bag``) and ROS 2 (sqlite3 ``.db3`` or MCAP storage) bags → recordings, through ``rosbags``.

No ROS installation is needed: ``rosbags`` reads and deserialises the messages in pure Python, with the message
definitions stored in the bag (ROS 2 bags without them fall back to the ROS 2 Humble standard types).

The pose comes from one topic (``topic``; when None, the bag's only topic of a pose type):

=====================================  ==========================================================================
message type                           positions (and orientations)
=====================================  ==========================================================================
``geometry_msgs/PoseStamped``          ``pose.position`` (``pose.orientation``)
``geometry_msgs/PoseWithCovarianceStamped``, ``nav_msgs/Odometry``   ``pose.pose.position`` (``pose.pose.orientation``)
``geometry_msgs/TransformStamped``     ``transform.translation`` (``transform.rotation``); only ``child_frame_id ==
                                       frame`` when ``frame`` is given
``tf2_msgs/TFMessage`` (``/tf``)       the transforms whose ``child_frame_id`` is ``frame`` (required); no chaining
``sensor_msgs/JointState``             ``position`` (the joint angles; no orientation), joint order of the first
                                       message (a later message with other names is an error)
=====================================  ==========================================================================

Extra channels (``channels={"wrench": "/ft_sensor"}``) come from ``geometry_msgs/WrenchStamped`` (force x y z,
torque x y z), ``sensor_msgs/JointState`` (joint positions) or ``geometry_msgs/Vector3Stamped`` topics and are
interpolated linearly onto the pose stamps (:func:`core.io.base.align_channel`).

Times are the messages' header stamps (integer nanoseconds, made relative to the first pose stamp before the
conversion to seconds, so no precision is lost), which must be strictly increasing per topic.  One bag gives one
recording, or ``len(cuts) + 1`` recordings when it is cut at ``cuts`` (seconds after the first pose stamp).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import ConfigurationError, DemonstrationError
from core.io.base import Recording, align_channel, check_increasing

__all__ = ["read_rosbag", "POSE_TYPES", "CHANNEL_TYPES"]

#: Message types that can carry the pose (names without the ``/msg/`` part).
POSE_TYPES = (
    "geometry_msgs/PoseStamped",
    "geometry_msgs/PoseWithCovarianceStamped",
    "nav_msgs/Odometry",
    "geometry_msgs/TransformStamped",
    "tf2_msgs/TFMessage",
    "sensor_msgs/JointState",
)
#: Message types that can be an extra channel.
CHANNEL_TYPES = ("geometry_msgs/WrenchStamped", "sensor_msgs/JointState", "geometry_msgs/Vector3Stamped")


def _plain(msgtype: str) -> str:
    return msgtype.replace("/msg/", "/")


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _bag_path(path: Path) -> Path:
    """The path ``AnyReader`` opens: a ``.bag`` file, or the folder of a ROS 2 bag (given it or a file in it)."""
    if path.is_dir() or path.suffix.lower() == ".bag":
        return path
    if (path.parent / "metadata.yaml").is_file():
        return path.parent
    raise DemonstrationError(
        f"{path}: a ROS 2 {path.suffix} file needs the bag's metadata.yaml beside it; pass the bag folder"
    )


class _Series:
    """Stamps (ns) and rows collected from one topic."""

    def __init__(self, topic: str, msgtype: str) -> None:
        self.topic, self.msgtype = topic, msgtype
        self.stamps: list[int] = []
        self.rows: list[Sequence[float] | np.ndarray] = []
        self.quats: list[Sequence[float]] = []
        self.names: list[str] | None = None

    def times(self, t0: int) -> np.ndarray:
        return (np.asarray(self.stamps, dtype=np.int64) - t0).astype(float) * 1e-9


def _pose_rows(series: _Series, msg: Any, frame: str | None) -> None:
    kind = _plain(series.msgtype)
    if kind == "tf2_msgs/TFMessage":
        for tf in msg.transforms:
            if tf.child_frame_id == frame:
                _transform_row(series, tf)
        return
    if kind == "geometry_msgs/TransformStamped":
        if frame is None or msg.child_frame_id == frame:
            _transform_row(series, msg)
        return
    if kind == "sensor_msgs/JointState":
        _joint_row(series, msg)
        return
    pose = msg.pose if kind == "geometry_msgs/PoseStamped" else msg.pose.pose
    p, q = pose.position, pose.orientation
    series.stamps.append(_stamp_ns(msg.header))
    series.rows.append((p.x, p.y, p.z))
    series.quats.append((q.x, q.y, q.z, q.w))


def _transform_row(series: _Series, tf: Any) -> None:
    p, q = tf.transform.translation, tf.transform.rotation
    series.stamps.append(_stamp_ns(tf.header))
    series.rows.append((p.x, p.y, p.z))
    series.quats.append((q.x, q.y, q.z, q.w))


def _joint_row(series: _Series, msg: Any) -> None:
    names = [str(n) for n in msg.name]
    if series.names is None:
        series.names = names
    elif names != series.names:
        raise DemonstrationError(
            f"topic {series.topic}: message {len(series.stamps)} names the joints {names}, the first message "
            f"{series.names}; record one fixed joint order"
        )
    position = np.asarray(msg.position, dtype=float)
    if position.shape[0] != len(names) or position.shape[0] == 0:
        raise DemonstrationError(
            f"topic {series.topic}: message {len(series.stamps)} has {position.shape[0]} positions for "
            f"{len(names)} joint names"
        )
    series.stamps.append(_stamp_ns(msg.header))
    series.rows.append(position)


def _channel_row(series: _Series, msg: Any) -> None:
    kind = _plain(series.msgtype)
    if kind == "sensor_msgs/JointState":
        _joint_row(series, msg)
        return
    if kind == "geometry_msgs/WrenchStamped":
        f, t = msg.wrench.force, msg.wrench.torque
        row: tuple[float, ...] = (f.x, f.y, f.z, t.x, t.y, t.z)
    else:  # Vector3Stamped
        v = msg.vector
        row = (v.x, v.y, v.z)
    series.stamps.append(_stamp_ns(msg.header))
    series.rows.append(row)


def _describe(topics: Mapping[str, str]) -> str:
    return ", ".join(f"{t} ({_plain(m)})" for t, m in sorted(topics.items())) or "none"


def read_rosbag(
    path: Path,
    *,
    topic: str | None = None,
    frame: str | None = None,
    channels: Mapping[str, str] | None = None,
    cuts: Sequence[float] = (),
    orientation: str | None = "pose",
) -> list[Recording]:
    """Recordings from one ROS 1 or ROS 2 bag (see the module docstring).

    Parameters
    ----------
    path : Path
        A ``.bag`` file, a ROS 2 bag folder (``metadata.yaml`` + ``.db3``/``.mcap``), or a storage file inside one.
    topic : str, optional
        The pose topic; default: the bag's only topic of a type in :data:`POSE_TYPES`.
    frame : str, optional
        ``child_frame_id`` to take from TF / TransformStamped topics (required for ``tf2_msgs/TFMessage``).
    channels : mapping of str to str, optional
        Channel name → topic of a type in :data:`CHANNEL_TYPES`.
    cuts : sequence of float
        Times (s after the first pose stamp, increasing) where the bag is cut into separate demonstrations.
    orientation : {"pose", None}
        ``"pose"``: the pose topic's quaternions are the recording's orientations; None: positions only.

    Returns
    -------
    list of Recording

    Raises
    ------
    DemonstrationError
        The bag cannot be read; a topic is missing, of the wrong type, has no messages, or stamps going back; a
        segment between cuts has fewer than two samples.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    if orientation not in ("pose", None):
        raise ConfigurationError(f'orientation for a bag is "pose" (its quaternion) or None, got {orientation!r}')
    path = Path(path)
    bag = _bag_path(path)
    label = path.name
    chan_topics = dict(channels or {})
    try:
        reader_ctx = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader_ctx.open()
    except (AnyReaderError, FileNotFoundError, OSError) as exc:
        raise DemonstrationError(f"{label}: cannot read the bag ({exc})") from None
    try:
        available = {c.topic: c.msgtype for c in reader_ctx.connections}
        if topic is None:
            poses = [t for t, m in available.items() if _plain(m) in POSE_TYPES and t not in chan_topics.values()]
            if len(poses) != 1:
                raise DemonstrationError(
                    f"{label}: {'no' if not poses else 'several'} pose topics ({', '.join(sorted(poses)) or '—'}); "
                    f"name one with topic=… (--topic); topics in the bag: {_describe(available)}"
                )
            topic = poses[0]
        wanted = {topic: "pose", **{t: f"channel {name!r}" for name, t in chan_topics.items()}}
        for t, role in wanted.items():
            if t not in available:
                raise DemonstrationError(
                    f"{label}: no topic {t} (the {role}); topics in the bag: {_describe(available)}"
                )
        kind = _plain(available[topic])
        if kind not in POSE_TYPES:
            raise DemonstrationError(
                f"{label}: topic {topic} is {kind}, not a pose; use one of {', '.join(POSE_TYPES)}"
            )
        if kind == "tf2_msgs/TFMessage" and frame is None:
            raise DemonstrationError(
                f"{label}: topic {topic} is a TF tree; name the child frame with frame=… (--frame)"
            )
        for name, t in chan_topics.items():
            if _plain(available[t]) not in CHANNEL_TYPES:
                raise DemonstrationError(
                    f"{label}: topic {t} (channel {name!r}) is {_plain(available[t])}; channels take "
                    f"{', '.join(CHANNEL_TYPES)}"
                )
        pose = _Series(topic, available[topic])
        chans = {name: _Series(t, available[t]) for name, t in chan_topics.items()}
        by_topic: dict[str, list[_Series]] = {topic: [pose]}
        for s in chans.values():
            by_topic.setdefault(s.topic, []).append(s)
        conns = [c for c in reader_ctx.connections if c.topic in by_topic]
        for conn, _, raw in reader_ctx.messages(connections=conns):
            try:
                msg = reader_ctx.deserialize(raw, conn.msgtype)
            except AnyReaderError as exc:
                raise DemonstrationError(f"{label}: topic {conn.topic}: cannot decode a message ({exc})") from None
            for series in by_topic[conn.topic]:
                if series is pose:
                    _pose_rows(series, msg, frame)
                else:
                    _channel_row(series, msg)
    finally:
        reader_ctx.close()

    if not pose.stamps:
        tf_kinds = ("tf2_msgs/TFMessage", "geometry_msgs/TransformStamped")
        extra = f" with child frame {frame!r}" if kind in tf_kinds and frame else ""
        raise DemonstrationError(f"{label}: topic {topic} has no messages{extra}")
    t0 = pose.stamps[0]
    times = pose.times(t0)
    check_increasing(times, f"{label}: topic {topic} (header stamps)")
    positions = np.asarray(pose.rows, dtype=float)
    quats = np.asarray(pose.quats, dtype=float) if (orientation == "pose" and pose.quats) else None
    chan_values: dict[str, np.ndarray] = {}
    for name, series in chans.items():
        if not series.stamps:
            raise DemonstrationError(f"{label}: topic {series.topic} (channel {name!r}) has no messages")
        ct = series.times(t0)
        check_increasing(ct, f"{label}: topic {series.topic} (channel {name!r}, header stamps)")
        chan_values[name] = align_channel(times, ct, np.asarray(series.rows, dtype=float))
    return _cut(label, topic, times, positions, quats, chan_values, cuts)


def _cut(
    label: str,
    topic: str,
    times: np.ndarray,
    positions: np.ndarray,
    quats: np.ndarray | None,
    channels: dict[str, np.ndarray],
    cuts: Sequence[float],
) -> list[Recording]:
    edges = [float(c) for c in cuts]
    if any(not np.isfinite(c) for c in edges) or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ConfigurationError(f"cuts must be finite, strictly increasing times in seconds, got {list(cuts)}")
    bounds = np.searchsorted(times, edges, side="left")
    starts = np.concatenate([[0], bounds]).astype(int)
    stops = np.concatenate([bounds, [times.shape[0]]]).astype(int)
    out = []
    for i, (a, b) in enumerate(zip(starts, stops)):
        name = f"{label}:{topic}" if not edges else f"{label}:{topic}[{i}]"
        if b - a < 2:
            lo = 0.0 if i == 0 else edges[i - 1]
            hi = "end" if i == len(edges) else f"{edges[i]} s"
            raise DemonstrationError(f"{name}: the segment from {lo} s to {hi} has {b - a} samples, needs 2")
        out.append(
            Recording(
                positions=positions[a:b].copy(),
                timestamps=times[a:b] - times[a],
                dt=None,
                orientations=None if quats is None else quats[a:b].copy(),
                channels={k: v[a:b].copy() for k, v in channels.items()},
                name=name,
            )
        )
    return out
