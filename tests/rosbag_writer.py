"""Write ROS 1 bags, ROS 2 bags (sqlite3, mcap) with rosbags' own writers, for the reader tests.

Messages are built from the typestore of the bag's ROS version (``sensor_msgs/PointCloud2``,
``nav_msgs/Odometry``, ``tf2_msgs/TFMessage``) and written with ``rosbags.rosbag1.Writer`` or
``rosbags.rosbag2.Writer``; nothing of sigmaslam is used to write them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sigmaslam.geometry import matrix_to_quaternion

SEC = 1_000_000_000


@dataclass
class Cloud:
    """One cloud to write: points ``(H, W, 3)`` (organized) or ``(N, 3)``, stamp in ns."""

    stamp: int
    points: np.ndarray
    frame: str = "lidar"
    dtype: str = "f4"  # x, y, z datatype: f4, f8, i2 (scaled), ...
    bigendian: bool = False
    padding: int = 0  # extra bytes at the end of each point
    row_padding: int = 0  # extra bytes at the end of each row
    intensity: np.ndarray | None = None
    log_time: int | None = None


@dataclass
class BagContent:
    clouds: list[Cloud]
    odometry: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (stamp ns, 4×4 T_odom_base)
    odom_topic: str = "/odom"
    odom_frames: tuple[str, str] = ("odom", "lidar")
    tf: list[tuple[int, str, str, np.ndarray]] = field(default_factory=list)  # (stamp, parent, child, T)
    tf_static: list[tuple[str, str, np.ndarray]] = field(default_factory=list)
    points_topic: str = "/points"
    extra_clouds: dict[str, list[Cloud]] = field(default_factory=dict)  # more PointCloud2 topics
    extra_odometry: dict[str, list[tuple[int, np.ndarray]]] = field(default_factory=dict)


_DATATYPE = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


def _time(types, ns: int, ros1: bool):
    return types["builtin_interfaces/msg/Time"](sec=int(ns // SEC), nanosec=int(ns % SEC))


def _header(types, ns: int, frame: str, ros1: bool):
    Header = types["std_msgs/msg/Header"]
    if ros1:
        return Header(seq=0, stamp=_time(types, ns, ros1), frame_id=frame)
    return Header(stamp=_time(types, ns, ros1), frame_id=frame)


def cloud_message(types, c: Cloud, ros1: bool):
    """A PointCloud2 with fields x, y, z (and intensity as f4) laid out as ``c`` says."""
    pts = np.asarray(c.points)
    height, width = (pts.shape[0], pts.shape[1]) if pts.ndim == 3 else (1, pts.shape[0])
    flat = pts.reshape(-1, 3)
    order = ">" if c.bigendian else "<"
    size = np.dtype(c.dtype).itemsize
    # deliberately not x, y, z in order: z first, then a gap, then x and y
    offsets = {"z": 0, "x": size + 2, "y": 2 * size + 2}
    names, formats, offs = ["z", "x", "y"], [order + c.dtype] * 3, [offsets["z"], offsets["x"], offsets["y"]]
    step = 3 * size + 2
    if c.intensity is not None:
        names.append("intensity")
        formats.append(order + "f4")
        offs.append(step)
        step += 4
    step += c.padding
    dt = np.dtype({"names": names, "formats": formats, "offsets": offs, "itemsize": step})
    rec = np.zeros(flat.shape[0], dtype=dt)
    for k, n in enumerate("xyz"):
        rec[n] = flat[:, k]
    if c.intensity is not None:
        rec["intensity"] = np.asarray(c.intensity).reshape(-1)
    row_step = width * step + c.row_padding
    data = np.zeros(height * row_step, dtype=np.uint8)
    raw = rec.view(np.uint8).reshape(height, width * step)
    data.reshape(height, row_step)[:, : width * step] = raw
    PointField = types["sensor_msgs/msg/PointField"]
    fields = [PointField(name=n, offset=o, datatype=_DATATYPE["f4" if n == "intensity" else c.dtype], count=1)
              for n, o in zip(names, offs)]
    return types["sensor_msgs/msg/PointCloud2"](
        header=_header(types, c.stamp, c.frame, ros1), height=height, width=width, fields=fields,
        is_bigendian=c.bigendian, point_step=step, row_step=row_step, data=data, is_dense=False)


def _quat(types, T):
    q = matrix_to_quaternion(np.asarray(T)[:3, :3])
    return types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])


def odometry_message(types, stamp: int, T: np.ndarray, frames: tuple[str, str], ros1: bool):
    p = np.asarray(T)[:3, 3]
    g = types
    pose = g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                       orientation=_quat(types, T))
    vec = g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return g["nav_msgs/msg/Odometry"](
        header=_header(types, stamp, frames[0], ros1), child_frame_id=frames[1],
        pose=g["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=g["geometry_msgs/msg/TwistWithCovariance"](
            twist=g["geometry_msgs/msg/Twist"](linear=vec, angular=vec), covariance=np.zeros(36)))


def tf_message(types, items, ros1: bool):
    g = types
    out = []
    for stamp, parent, child, T in items:
        p = np.asarray(T)[:3, 3]
        translation = g["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2])
        tr = g["geometry_msgs/msg/Transform"](translation=translation, rotation=_quat(types, T))
        out.append(g["geometry_msgs/msg/TransformStamped"](header=_header(types, stamp, parent, ros1),
                                                           child_frame_id=child, transform=tr))
    return g["tf2_msgs/msg/TFMessage"](transforms=out)


def write_bag(path: Path, content: BagContent, kind: str = "sqlite3") -> Path:
    """Write ``content`` as a ROS 1 bag (``kind="ros1"``, ``path`` ends in .bag) or a ROS 2 bag folder
    (``"sqlite3"`` or ``"mcap"``). Returns ``path``."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1 and "tf2_msgs/msg/TFMessage" not in store.types:  # not in rosbags' noetic store
        from rosbags.typesys import get_types_from_msg

        definition = "geometry_msgs/TransformStamped[] transforms"
        store.register(get_types_from_msg(definition, "tf2_msgs/msg/TFMessage"))
    types = store.types
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
    messages = []  # (log time, topic, msgtype, message)
    pc2, odo, tfm = "sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage"
    for topic, clouds in {content.points_topic: content.clouds, **content.extra_clouds}.items():
        for c in clouds:
            log_time = c.stamp if c.log_time is None else c.log_time
            messages.append((log_time, topic, pc2, cloud_message(types, c, ros1)))
    for topic, odometry in {content.odom_topic: content.odometry, **content.extra_odometry}.items():
        for stamp, T in odometry:
            msg = odometry_message(types, stamp, T, content.odom_frames, ros1)
            messages.append((stamp + 1000, topic, odo, msg))
    for stamp, parent, child, T in content.tf:
        messages.append((stamp + 1000, "/tf", tfm, tf_message(types, [(stamp, parent, child, T)], ros1)))
    if content.tf_static:
        t0 = min(m[0] for m in messages) if messages else 0
        static = tf_message(types, [(0, p, c, T) for p, c, T in content.tf_static], ros1)
        messages.append((t0, "/tf_static", tfm, static))
    with writer:
        conns = {}
        for _, topic, msgtype, _ in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for t, topic, msgtype, msg in sorted(messages, key=lambda m: m[0]):
            writer.write(conns[topic], int(t), serialize(msg, msgtype))
    return path
