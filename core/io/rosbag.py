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

ROS 2 topics of the fixed-layout types PoseStamped, WrenchStamped and Vector3Stamped are decoded in one vectorised
pass over their raw CDR bytes (:func:`_decode_fixed`, checked against ``rosbags`` on three messages, falling back to
``rosbags`` message by message when a frame id changes length or a check fails); everything else goes through
``rosbags``' deserialiser.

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
    """Stamps (ns) and rows collected from one topic (message by message, or raw for :func:`_decode_fixed`)."""

    def __init__(self, topic: str, msgtype: str) -> None:
        self.topic, self.msgtype = topic, msgtype
        self.stamps: list[int] = []
        self.rows: list[Sequence[float] | np.ndarray] = []
        self.quats: list[Sequence[float]] = []
        self.names: list[str] | None = None
        self.raws: list[bytes] = []
        self.stamp_arr = np.zeros(0, dtype=np.int64)
        self.row_arr = np.zeros((0, 0))
        self.quat_arr: np.ndarray | None = None

    def finish(self) -> None:
        """Arrays from the collected lists (unless :func:`_decode_fixed` already set them)."""
        if self.raws:
            return
        self.stamp_arr = np.asarray(self.stamps, dtype=np.int64)
        self.row_arr = np.asarray(self.rows, dtype=float)
        self.quat_arr = np.asarray(self.quats, dtype=float) if self.quats else None

    def times(self, t0: int) -> np.ndarray:
        return (self.stamp_arr - t0).astype(float) * 1e-9


#: ROS 2 message types of fixed layout after the header — number of float64 fields — for :func:`_decode_fixed`.
_FIXED_CDR = {"geometry_msgs/PoseStamped": 7, "geometry_msgs/WrenchStamped": 6, "geometry_msgs/Vector3Stamped": 3}


def _decode_fixed(series: _Series, decode_one: Any) -> bool:
    """Vectorised decoding of a topic of a :data:`_FIXED_CDR` type from its raw little-endian CDR messages.

    Layout after the 4-byte encapsulation header: ``stamp.sec`` int32, ``stamp.nanosec`` uint32, ``frame_id``
    (uint32 length L incl. NUL, L bytes), padding to 8 bytes, then the float64 fields in message order.  Used only
    when every message has the same length, encapsulation and L; the first, middle and last messages are decoded by
    ``rosbags`` too and must agree exactly.  Returns False (nothing set) when any check fails, so the caller falls
    back to decoding message by message.
    """
    n_float = _FIXED_CDR[_plain(series.msgtype)]
    raws = series.raws
    size = len(raws[0])
    if any(len(r) != size for r in raws) or size < 16:
        return False
    buf = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(len(raws), size)
    if not (np.all(buf[:, 0] == 0) and np.all(buf[:, 1] == 1)):  # CDR little endian
        return False
    lengths = buf[:, 12:16].copy().view("<u4").ravel()
    if not np.all(lengths == lengths[0]):
        return False
    start = 4 + 8 * ((12 + int(lengths[0]) + 7) // 8)
    if start + 8 * n_float > size or size - (start + 8 * n_float) > 3:
        return False
    sec = buf[:, 4:8].copy().view("<i4").ravel().astype(np.int64)
    nsec = buf[:, 8:12].copy().view("<u4").ravel().astype(np.int64)
    values = buf[:, start : start + 8 * n_float].copy().view("<f8").reshape(len(raws), n_float)
    stamps = sec * 1_000_000_000 + nsec
    kind = _plain(series.msgtype)
    for i in sorted({0, len(raws) // 2, len(raws) - 1}):
        msg = decode_one(raws[i])
        if _stamp_ns(msg.header) != int(stamps[i]) or not np.array_equal(_fixed_values(kind, msg), values[i]):
            return False
    series.stamp_arr = stamps
    if kind == "geometry_msgs/PoseStamped":
        series.row_arr, series.quat_arr = values[:, :3].copy(), values[:, 3:].copy()
    else:
        series.row_arr, series.quat_arr = values, None
    return True


def _fixed_values(kind: str, msg: Any) -> np.ndarray:
    if kind == "geometry_msgs/PoseStamped":
        p, q = msg.pose.position, msg.pose.orientation
        return np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w])
    if kind == "geometry_msgs/WrenchStamped":
        f, t = msg.wrench.force, msg.wrench.torque
        return np.array([f.x, f.y, f.z, t.x, t.y, t.z])
    v = msg.vector
    return np.array([v.x, v.y, v.z])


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
        # ROS 2 topics of a fixed layout are collected raw and decoded in one go (checked against rosbags).
        raw_topics = {t for t, group in by_topic.items()
                      if reader_ctx.is2 and len(group) == 1 and _plain(available[t]) in _FIXED_CDR}

        def decode(raw: bytes, conn: Any) -> Any:
            try:
                return reader_ctx.deserialize(raw, conn.msgtype)
            except AnyReaderError as exc:
                raise DemonstrationError(f"{label}: topic {conn.topic}: cannot decode a message ({exc})") from None

        for conn, _, raw in reader_ctx.messages(connections=conns):
            if conn.topic in raw_topics:
                by_topic[conn.topic][0].raws.append(bytes(raw))
                continue
            msg = decode(raw, conn)
            for series in by_topic[conn.topic]:
                if series is pose:
                    _pose_rows(series, msg, frame)
                else:
                    _channel_row(series, msg)
        by_conn = {c.topic: c for c in conns}
        for t in raw_topics:
            series = by_topic[t][0]
            if series.raws and not _decode_fixed(series, lambda raw, c=by_conn[t]: decode(raw, c)):
                for raw in series.raws:  # fall back: message by message
                    msg = decode(raw, by_conn[t])
                    if series is pose:
                        _pose_rows(series, msg, frame)
                    else:
                        _channel_row(series, msg)
                series.raws = []
    finally:
        reader_ctx.close()
    for series in [pose, *chans.values()]:
        series.finish()

    if pose.stamp_arr.size == 0:
        tf_kinds = ("tf2_msgs/TFMessage", "geometry_msgs/TransformStamped")
        extra = f" with child frame {frame!r}" if kind in tf_kinds and frame else ""
        raise DemonstrationError(f"{label}: topic {topic} has no messages{extra}")
    t0 = int(pose.stamp_arr[0])
    times = pose.times(t0)
    check_increasing(times, f"{label}: topic {topic} (header stamps)")
    positions = pose.row_arr
    quats = pose.quat_arr if orientation == "pose" else None
    chan_values: dict[str, np.ndarray] = {}
    for name, series in chans.items():
        if series.stamp_arr.size == 0:
            raise DemonstrationError(f"{label}: topic {series.topic} (channel {name!r}) has no messages")
        ct = series.times(t0)
        check_increasing(ct, f"{label}: topic {series.topic} (channel {name!r}, header stamps)")
        chan_values[name] = align_channel(times, ct, series.row_arr)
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
