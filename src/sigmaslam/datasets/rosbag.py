"""ROS 1 bags, ROS 2 bags (sqlite3 or mcap storage) and MCAP files as a scan dataset.

Read through the optional ``rosbags`` package (pure Python, extra ``ros``). The scans are the
``sensor_msgs/PointCloud2`` messages of one topic; the fields ``x``, ``y``, ``z`` are decoded
whatever their datatype, offset, ``point_step``, ``row_step`` and byte order (``is_bigendian``),
NaN and out-of-range points are dropped, and a cloud with ``height > 1`` keeps its organized grid
(``grid_shape = (height, width)`` with the mask of the kept cells). A field ``intensity`` becomes
``scan.extra["intensity"]``. Given a :class:`~.range_image.SpinningLidar`, clouds of height 1
(unorganized) are put on their spinning-lidar range image (:func:`~.range_image.organize_scan`).
Points stay in the cloud's frame (ROS frames are right-handed, x
forward, y left, z up: sigmaslam's), in metres.

The odometry pose of each scan is the pose of the cloud's frame at the cloud's header stamp, from
one of

* a ``nav_msgs/Odometry`` topic: the pose of its ``child_frame_id`` in its ``header.frame_id``,
  composed with the transform from the child frame to the cloud's frame when they differ (read
  from ``/tf_static`` or ``/tf``);
* ``/tf`` (``tf2_msgs/TFMessage``): the chain of transforms from the cloud's frame up to the frame
  ``odom`` (or to the root of the tree when there is no ``odom`` above it).

Dynamic transforms are interpolated to the stamp (linear in translation, SLERP in rotation,
:mod:`.interpolation`); scans stamped outside the time span of their odometry are left out (their
count is ``dataset.dropped``). With no odometry at all every pose is the identity
(``dataset.has_odometry`` is False) and an odometry source of its own can be given (``run
--odometry``). A topic is chosen automatically when there is exactly one of its type (one
``Odometry`` topic is preferred over ``/tf``), else by name (``points_topic``, ``odom_topic``).

The bag is indexed once when the dataset is opened (every cloud's header is read, the odometry
messages are decoded); a scan's points are read when the scan is asked for. The dataset pickles
without its open reader, and a forked worker process does not use its parent's: each process
opens the bag itself.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError, require
from ..geometry import make_pose, quaternion_to_matrix
from .base import ScanDataset, check_range_limits, range_mask
from .interpolation import interpolate_poses
from .range_image import SpinningLidar, organize_scan
from .scan import Scan

Array = NDArray[np.float64]

__all__ = ["POINTCLOUD2", "RosbagDataset", "decode_pointcloud2", "is_rosbag"]

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
ODOMETRY = "nav_msgs/msg/Odometry"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
TF_STATIC = "/tf_static"
#: PointField datatypes (sensor_msgs/PointField): INT8 .. FLOAT64
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
ROSBAG_SUFFIXES = (".bag", ".mcap", ".db3")


def _rosbags_highlevel():
    """``rosbags.highlevel`` (optional extra ``ros``), imported when a bag is opened."""
    return require("rosbags.highlevel", "ros", "reading ROS bags and MCAP files")


def is_rosbag(path: str | os.PathLike[str]) -> bool:
    """A ``.bag`` (ROS 1), ``.mcap`` or ``.db3`` file, or a ROS 2 bag folder (``metadata.yaml``)."""
    p = Path(path)
    if p.is_file():
        return p.suffix.lower() in ROSBAG_SUFFIXES
    return p.is_dir() and (p / "metadata.yaml").is_file()


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _pose(position: Any, orientation: Any) -> Array:
    q = np.array([orientation.x, orientation.y, orientation.z, orientation.w], dtype=float)
    if not (np.all(np.isfinite(q)) and np.linalg.norm(q) > 0):
        raise ValueError("quaternion with zero or non-finite norm")
    return make_pose(quaternion_to_matrix(q), [position.x, position.y, position.z])


def decode_pointcloud2(msg: Any, names: Iterable[str] = ("x", "y", "z"),
                       optional: Iterable[str] = ("intensity",)) -> dict[str, Array]:
    """The fields ``names`` (required) and ``optional`` of a ``sensor_msgs/PointCloud2`` as float64
    arrays ``(height, width)``.

    Each field is read at its ``offset`` within each point's ``point_step`` bytes, each row of
    ``width`` points starts ``row_step`` bytes after the previous one, and the byte order is
    ``is_bigendian``. A field with ``count > 1`` gives its first element. Raises ``ValueError``
    (naming the problem) for a missing field, an unknown datatype, a field past the end of a point
    or a data buffer shorter than ``height · row_step``.
    """
    height, width = int(msg.height), int(msg.width)
    step, row_step = int(msg.point_step), int(msg.row_step)
    data = np.frombuffer(memoryview(msg.data).cast("B"), dtype=np.uint8)
    fields = {f.name: f for f in msg.fields}
    if height * width == 0:
        return {name: np.zeros((height, width)) for name in [*names, *(n for n in optional if n in fields)]}
    if step <= 0 or row_step < width * step:
        raise ValueError(f"point_step {step} and row_step {row_step} do not hold {width} points per row")
    if data.size < (height - 1) * row_step + width * step:
        raise ValueError(f"data has {data.size} bytes, {height} rows of {row_step} need "
                         f"{(height - 1) * row_step + width * step}")
    order = ">" if msg.is_bigendian else "<"
    wanted = [(n, True) for n in names] + [(n, False) for n in optional if n in fields]
    formats, offsets, out_names = [], [], []
    for name, required in wanted:
        if name not in fields:
            if required:
                raise ValueError(f"no field {name!r} (fields: {', '.join(fields) or 'none'})")
            continue
        f = fields[name]
        code = POINTFIELD_TYPES.get(int(f.datatype))
        if code is None:
            raise ValueError(f"field {name!r} has unknown datatype {f.datatype}")
        if int(f.offset) + np.dtype(code).itemsize > step:
            raise ValueError(f"field {name!r} at offset {f.offset} lies past the point_step {step}")
        formats.append(order + code)
        offsets.append(int(f.offset))
        out_names.append(name)
    point = np.dtype({"names": out_names, "formats": formats, "offsets": offsets, "itemsize": step})
    rows = np.lib.stride_tricks.as_strided(data, shape=(height, width * step), strides=(row_step, 1))
    records = np.ascontiguousarray(rows).view(point).reshape(height, width)
    return {name: records[name].astype(np.float64) for name in out_names}


@dataclass
class _Edge:
    """One edge of the transform tree: the pose of ``child`` in ``parent`` over time (or static)."""

    parent: str
    static: bool
    times: list[int]
    poses: list[Array]


class _TransformTree:
    """Transforms from ``/tf`` and ``/tf_static``, child → parent, and chains through them."""

    def __init__(self) -> None:
        self.edges: dict[str, _Edge] = {}

    def add(self, parent: str, child: str, stamp: int, pose: Array, static: bool) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        edge = self.edges.get(child)
        if edge is None:
            self.edges[child] = _Edge(parent, static, [stamp], [pose])
        elif edge.parent == parent:  # a child re-parented is ignored, as tf2 would refuse it
            if static:
                edge.times, edge.poses, edge.static = [stamp], [pose], True
            elif not edge.static:
                edge.times.append(stamp)
                edge.poses.append(pose)

    def chain(self, frame: str, top: str | None) -> list[str]:
        """Frames from ``frame`` up to ``top`` (``top`` included), or up to the root when ``top`` is
        None or not above ``frame``."""
        frames = [frame.lstrip("/")]
        while frames[-1] in self.edges and frames[-1] != top:
            parent = self.edges[frames[-1]].parent
            if parent in frames:
                raise ValueError(f"the transforms form a loop through {parent!r}")
            frames.append(parent)
        return frames

    def poses(self, frames: list[str], query: NDArray[np.int64],
              origin: int) -> tuple[Array, NDArray[np.bool_]]:
        """``T_top_frame`` ``(M, 4, 4)`` along the chain ``frames`` (bottom first) at ``query`` ns,
        and which query times every dynamic edge of the chain covers."""
        T = np.broadcast_to(np.eye(4), (query.size, 4, 4)).copy()
        ok = np.ones(query.size, dtype=bool)
        for child in frames[:-1]:  # T_top_child = T_top_parent · T_parent_child, built bottom-up
            edge = self.edges[child]
            if edge.static:
                step = np.broadcast_to(edge.poses[-1], T.shape)
            else:
                order = np.argsort(np.asarray(edge.times), kind="stable")
                times = (np.asarray(edge.times, dtype=np.int64)[order] - origin).astype(float)
                step, inside = interpolate_poses(times, np.asarray(edge.poses)[order],
                                                 (query - origin).astype(float))
                ok &= inside
            T = step @ T  # NaN where a dynamic edge has no pose (outside its span)
        return T, ok


def _pick(path: Path, kind: str, candidates: list[str], given: str | None, option: str) -> str | None:
    """The topic ``given`` (checked against ``candidates``), or the only candidate, or None."""
    if given is not None:
        if given not in candidates:
            listed = ", ".join(candidates) or "none"
            raise InputError(path, f"{option} {given}: not a {kind} topic of this bag (candidates: {listed})")
        return given
    if len(candidates) > 1:
        raise InputError(path, f"several {kind} topics ({', '.join(candidates)}): choose one with {option}")
    return candidates[0] if candidates else None



def _seconds(stamps_ns):
    """Stamps in integer nanoseconds as float seconds (whole seconds exact, nanoseconds rounded once)."""
    return (stamps_ns // 1_000_000_000).astype(float) + (stamps_ns % 1_000_000_000) / 1e9

class RosbagDataset(ScanDataset):
    """The ``PointCloud2`` scans of a ROS 1 bag, ROS 2 bag or MCAP file, one :class:`Scan` at a time.

    Args:
        path: a ``.bag`` file, a ROS 2 bag folder, or a ``.mcap`` / ``.db3`` file.
        min_range, max_range: range limits in metres.
        points_topic: the ``PointCloud2`` topic (needed when the bag has several).
        odom_topic: an ``Odometry`` topic or ``/tf`` (needed when the bag has several odometry
            topics; ``/tf`` is used when it is the only source).
        lidar: the clouds come from this spinning lidar: unorganized ones are organized (opt-in).

    Attributes:
        points_topic, odom_topic: the topics read (``odom_topic`` None: no odometry).
        frame: the clouds' frame; odometry_frame: the frame the poses are in.
        timestamps: ``(N,)`` header stamps of the scans in seconds.
        dropped: scans left out because no odometry covers their stamp.
    """

    def __init__(self, path: str | os.PathLike[str], min_range: float = 0.0, max_range: float = np.inf,
                 points_topic: str | None = None, odom_topic: str | None = None,
                 lidar: SpinningLidar | None = None):
        root = Path(path)
        if not root.exists():
            raise InputError(root, "no such file or folder")
        check_range_limits(min_range, max_range)
        name = root.stem if root.is_file() else root.resolve().name
        super().__init__(root, name, [])
        self.min_range, self.max_range = float(min_range), float(max_range)
        self.lidar = lidar
        self._reader: Any = None
        self._reader_pid = 0
        highlevel = _rosbags_highlevel()
        try:
            with self._open_reader(highlevel, root) as reader:
                self._index(root, reader, points_topic, odom_topic)
        except (highlevel.AnyReaderError, ValueError, KeyError, AssertionError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(root, f"cannot read this bag: {exc}") from None
        self.numbers = list(range(len(self._log_times)))

    # ------------------------------------------------------------------ opening and indexing

    @staticmethod
    def _open_reader(highlevel, root: Path):
        from rosbags.typesys import Stores, get_typestore  # rosbags is there: highlevel imported

        store = get_typestore(Stores.ROS1_NOETIC if root.suffix == ".bag" else Stores.ROS2_HUMBLE)
        return highlevel.AnyReader([root], default_typestore=store)

    def _index(self, root: Path, reader, points_topic: str | None, odom_topic: str | None) -> None:
        by_type: dict[str, list[str]] = {}
        for topic, info in reader.topics.items():
            by_type.setdefault(info.msgtype or "", []).append(topic)
        clouds = sorted(by_type.get(POINTCLOUD2, []))
        tf_topics = sorted(t for t in by_type.get(TFMESSAGE, []) if t.lstrip("/") != TF_STATIC.lstrip("/"))
        odometry = sorted(by_type.get(ODOMETRY, []))
        topic = _pick(root, "sensor_msgs/PointCloud2", clouds, points_topic, "--points-topic")
        if topic is None:
            raise InputError(root, "no sensor_msgs/PointCloud2 topic in this bag")
        odom_kind = "odometry (nav_msgs/Odometry or tf2_msgs/TFMessage)"
        if odom_topic is not None:
            odom = _pick(root, odom_kind, sorted(odometry + tf_topics), odom_topic, "--odom-topic")
        elif odometry:  # one Odometry topic is taken over /tf; several need a choice
            odom = _pick(root, "nav_msgs/Odometry", odometry, None, "--odom-topic")
        else:
            odom = _pick(root, odom_kind, tf_topics, None, "--odom-topic")
        self.points_topic, self.odom_topic = topic, odom

        # every cloud: its log time (to find it again), its rank among messages of that log time,
        # its header stamp and frame
        log_times, ranks, stamps, frames = [], [], [], set()
        cloud_conns = [c for c in reader.connections if c.topic == topic]
        last, rank = None, 0
        for conn, log_time, raw in reader.messages(connections=cloud_conns):
            msg = reader.deserialize(raw, conn.msgtype)
            rank = rank + 1 if log_time == last else 0
            last = log_time
            stamp = _stamp_ns(msg.header)
            log_times.append(int(log_time))
            ranks.append(rank)
            stamps.append(stamp if stamp > 0 else int(log_time))
            frames.add(msg.header.frame_id.lstrip("/"))
        if not log_times:
            raise InputError(root, f"topic {topic} has no messages")
        if len(frames) > 1:
            raise InputError(root, f"the clouds of {topic} come in several frames "
                                   f"({', '.join(sorted(frames))})")
        self.frame = frames.pop()
        stamps_ns = np.asarray(stamps, dtype=np.int64)
        self._origin = int(stamps_ns.min())

        tree = _TransformTree()
        tf_conns = [c for c in reader.connections if c.msgtype == TFMESSAGE]
        odom_conns = [c for c in reader.connections if c.topic == odom and c.msgtype == ODOMETRY]
        odo_times, odo_poses, odo_frames = [], [], set()
        wanted = tf_conns + odom_conns
        for conn, _, raw in reader.messages(connections=wanted) if wanted else ():  # () would read all
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype == ODOMETRY:
                odo_times.append(_stamp_ns(msg.header))
                odo_poses.append(_pose(msg.pose.pose.position, msg.pose.pose.orientation))
                odo_frames.add((msg.header.frame_id.lstrip("/"), msg.child_frame_id.lstrip("/")))
                continue
            static = conn.topic.lstrip("/") == TF_STATIC.lstrip("/")
            if not static and conn.topic != odom and odom is not None and odom in tf_topics:
                continue  # another TF topic than the chosen one
            for tr in msg.transforms:
                tree.add(tr.header.frame_id, tr.child_frame_id, _stamp_ns(tr.header),
                         _pose(tr.transform.translation, tr.transform.rotation), static)

        if odom is None:
            poses = np.broadcast_to(np.eye(4), (stamps_ns.size, 4, 4)).copy()
            ok = np.ones(stamps_ns.size, dtype=bool)
            self.odometry_frame = self.frame
        elif odom in odometry:
            poses, ok = self._odometry_poses(root, tree, stamps_ns, odo_times, odo_poses, odo_frames)
        else:
            frames_up = tree.chain(self.frame, "odom")
            if len(frames_up) < 2:
                raise InputError(root, f"{odom} has no transform from the clouds' frame {self.frame!r} "
                                       "to a parent frame")
            poses, ok = tree.poses(frames_up, stamps_ns, self._origin)
            self.odometry_frame = frames_up[-1]
        if not ok.any():
            raise InputError(root, f"no scan of {topic} lies within the time span of the odometry {odom}")
        self.has_odometry = odom is not None
        self.dropped = int((~ok).sum())
        self._log_times = np.asarray(log_times, dtype=np.int64)[ok]
        self._ranks = np.asarray(ranks, dtype=np.int64)[ok]
        self._stamps = stamps_ns[ok]
        self._poses = poses[ok]

    def _odometry_poses(self, root: Path, tree: _TransformTree, stamps: NDArray[np.int64], times: list[int],
                        poses: list[Array], frames: set[tuple[str, str]]) -> tuple[Array, NDArray[np.bool_]]:
        """``T_world_cloud`` at the scan stamps from Odometry messages and the child → cloud transform."""
        if len(frames) > 1:
            raise InputError(root, f"{self.odom_topic}: the messages change frames ({sorted(frames)})")
        world, child = frames.pop()
        self.odometry_frame = world
        order = np.argsort(np.asarray(times, dtype=np.int64), kind="stable")
        t = (np.asarray(times, dtype=np.int64)[order] - self._origin).astype(float)
        query = (stamps - self._origin).astype(float)
        T_world_child, ok = interpolate_poses(t, np.asarray(poses)[order], query)
        if child in ("", self.frame) or self.frame == "":
            return T_world_child, ok
        frames_up = tree.chain(self.frame, child)
        if frames_up[-1] != child:
            raise InputError(root, f"the clouds' frame {self.frame!r} is not linked to the odometry's "
                                   f"child frame {child!r} by /tf_static or /tf")
        T_child_cloud, ok_tf = tree.poses(frames_up, stamps, self._origin)
        ok &= ok_tf
        return T_world_child @ T_child_cloud, ok

    # ------------------------------------------------------------------ reading scans

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_reader"] = None  # an open bag does not pickle: a worker process opens its own
        return state

    def _open(self):
        if self._reader is not None and self._reader_pid != os.getpid():
            self._reader = None  # inherited by a forked worker: its file handles are the parent's
        if self._reader is None:
            reader = self._open_reader(_rosbags_highlevel(), self.root)
            reader.open()
            self._reader, self._reader_pid = reader, os.getpid()
        return self._reader

    def close(self) -> None:
        """Close the bag (it is reopened when a scan is read again)."""
        if self._reader is not None and self._reader_pid == os.getpid():
            self._reader.close()
        self._reader = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass

    def _message(self, i: int) -> Any:
        reader = self._open()
        conns = [c for c in reader.connections if c.topic == self.points_topic]
        t = int(self._log_times[i])
        for k, (conn, _, raw) in enumerate(reader.messages(connections=conns, start=t, stop=t + 1)):
            if k == int(self._ranks[i]):
                return reader.deserialize(raw, conn.msgtype)
        raise InputError(self.root, f"{self.points_topic}: message {i} at log time {t} ns vanished")

    def load(self, i: int) -> Scan:
        msg = self._message(i)
        where = f"{self.root}:{self.points_topic}[{i}]"
        try:
            fields = decode_pointcloud2(msg)
        except ValueError as exc:
            raise InputError(where, f"PointCloud2: {exc}") from None
        xyz = np.stack([fields["x"], fields["y"], fields["z"]], axis=-1).reshape(-1, 3)
        keep = range_mask(xyz, self.min_range, self.max_range)
        organized = int(msg.height) > 1
        extra = {}
        if "intensity" in fields:
            extra["intensity"] = fields["intensity"].reshape(-1)[keep]
        scan = Scan(index=self.numbers[i], points=xyz[keep], odometry_pose=self._poses[i].copy(),
                    grid_shape=(int(msg.height), int(msg.width)) if organized else None,
                    valid=keep if organized else None, timestamp=float(_seconds(self._stamps[i])),
                    source=where, extra=extra)
        return scan if self.lidar is None else organize_scan(scan, self.lidar)

    @property
    def timestamps(self) -> Array:
        """``(N,)`` header stamps of the scans in seconds (whole seconds exact, nanoseconds rounded once)."""
        return _seconds(self._stamps)

    @property
    def stamps_ns(self) -> NDArray[np.int64]:
        """``(N,)`` header stamps of the scans, integer nanoseconds."""
        return self._stamps.copy()

    @cached_property
    def odometry_poses(self) -> Array:
        """``(N, 4, 4)`` the pose of the clouds' frame at each scan's stamp (identities without odometry)."""
        return self._poses.copy()
