"""Write a stream of frames as a ROS bag (ROS 1 ``.bag``, ROS 2 db3 or MCAP folder), with rosbags.

The inverse of :mod:`scl_framework.sources.bag`, for tests, benchmarks and for
handing a simulated stream to ROS tools: a tracker topic of one of the types
:data:`WRITABLE`, optionally in a frame that moves against the map (``odom``,
with ``map -> odom`` on ``/tf`` and a fixed ``odom -> tracker`` on
``/tf_static``), and the occupancy map on ``/map``. Positions and velocities
are written as a tracker fixed in that frame would see them (a moving frame's
own motion taken out of the velocities). :func:`stream_messages` gives the same
messages without writing them (``scl play --ros2`` publishes them on DDS).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from scl_framework.core.frame import Frame
from scl_framework.core.maps import OccupancyMap
from scl_framework.sources import bag_types

WRITABLE = ("spencer_tracking_msgs/msg/TrackedPersons", "pedsim_msgs/msg/TrackedPersons", "people_msgs/msg/People",
            "leg_tracker/msg/PersonArray")
FORMATS = ("ros1", "db3", "mcap")
Pose2D = tuple[float, float, float]
"""(x, y, yaw) of a frame in its parent."""


def _quat(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2))


def _inverse_apply(pose: Pose2D, points: np.ndarray) -> np.ndarray:
    """Points in the parent -> in the frame at ``pose``."""
    x, y, yaw = pose
    c, s = np.cos(yaw), np.sin(yaw)
    d = points - (x, y)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], 1)


class _Messages:
    """Message builders on one type store (ROS 1 headers carry ``seq``)."""

    def __init__(self, ros1: bool) -> None:
        self.store = bag_types.build_typestore(ros1, {})
        self.T = self.store.types
        self.ros1 = ros1

    def time(self, ns: int) -> Any:
        return self.T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def header(self, ns: int, frame: str) -> Any:
        fields = {"stamp": self.time(ns), "frame_id": frame}
        return self.T["std_msgs/msg/Header"](**({"seq": 0, **fields} if self.ros1 else fields))

    def point(self, x: float, y: float, name: str = "geometry_msgs/msg/Point") -> Any:
        return self.T[name](x=float(x), y=float(y), z=0.0)

    def pose(self, x: float, y: float, yaw: float = 0.0) -> Any:
        qx, qy, qz, qw = _quat(yaw)
        return self.T["geometry_msgs/msg/Pose"](position=self.point(x, y),
                                                orientation=self.T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz,
                                                                                                   w=qw))

    def tracker(self, msgtype: str, ns: int, frame: str, ids: Sequence[int], pos: np.ndarray, vel: np.ndarray) -> Any:
        T = self.T
        if msgtype.endswith("/TrackedPersons"):
            package = msgtype.split("/")[0]
            cov = np.zeros(36)
            zero = self.point(0.0, 0.0, "geometry_msgs/msg/Vector3")
            tracks = [T[f"{package}/msg/TrackedPerson"](
                track_id=int(i), is_occluded=False, is_matched=True, detection_id=int(i),
                age=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(p[0], p[1]), covariance=cov),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=self.point(v[0], v[1], "geometry_msgs/msg/Vector3"),
                                                       angular=zero), covariance=cov))
                for i, p, v in zip(ids, pos, vel)]
            return T[msgtype](header=self.header(ns, frame), tracks=tracks)
        if msgtype == "people_msgs/msg/People":
            people = [T["people_msgs/msg/Person"](name=str(i), position=self.point(*p), velocity=self.point(*v),
                                                  reliability=1.0, tagnames=[], tags=[])
                      for i, p, v in zip(ids, pos, vel)]
            return T[msgtype](header=self.header(ns, frame), people=people)
        if msgtype == "leg_tracker/msg/PersonArray":
            people = [T["leg_tracker/msg/Person"](pose=self.pose(*p), id=int(i)) for i, p in zip(ids, pos)]
            return T[msgtype](header=self.header(ns, frame), people=people)
        raise ValueError(f"cannot write message type {msgtype}; writable: {', '.join(WRITABLE)}")

    def transforms(self, ns: int, edges: Sequence[tuple[str, str, Pose2D]]) -> Any:
        T = self.T
        items = [T["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=self.point(x, y, "geometry_msgs/msg/Vector3"),
                rotation=T["geometry_msgs/msg/Quaternion"](**dict(zip("xyzw", _quat(yaw))))))
            for parent, child, (x, y, yaw) in edges]
        return T[bag_types.TF_MESSAGE](transforms=items)

    def grid(self, ns: int, frame: str, occupancy: OccupancyMap) -> Any:
        T = self.T
        rows, cols = occupancy.shape
        info = T["nav_msgs/msg/MapMetaData"](map_load_time=self.time(ns), resolution=float(occupancy.resolution),
                                             width=cols, height=rows, origin=self.pose(*occupancy.origin))
        data = np.where(occupancy.occupied, 100, 0).astype(np.int8).reshape(-1)
        return T[bag_types.OCCUPANCY_GRID](header=self.header(ns, frame), info=info, data=data)


@dataclass(frozen=True)
class BagLayout:
    """How a written bag lays out the stream: the tracker topic and its type, frames and stamps."""

    msgtype: str = "spencer_tracking_msgs/msg/TrackedPersons"
    topic: str = "/tracked_persons"
    frame: str = "map"
    """The map's frame, and the tracks' without ``odom``."""
    odom: Callable[[float], Pose2D] | None = None
    """The pose of ``odom`` in ``frame`` at stream time t; with it the tracks are written in ``odom``
    (or in ``tracker``, placed at ``tracker_in_odom`` on /tf_static), and /tf samples it every
    ``tf_period`` s from before the first to after the last frame."""
    tracker_in_odom: Pose2D | None = None
    time_offset: float = 0.0
    """Stamps are ``time + time_offset`` seconds."""
    tf_period: float = 0.1


def stream_messages(frames: Sequence[Frame], layout: BagLayout, occupancy: OccupancyMap | None = None,
                    ros1: bool = False) -> tuple[Any, list[tuple[int, str, Any, str]]]:
    """(type store, ``(stamp ns, topic, message, type)`` in time order): the tracker topic, ``/tf``,
    ``/tf_static`` and ``/map`` (``occupancy``) messages of ``frames`` laid out as :func:`write_bag` writes them
    (rosbags message objects; ``scl play --ros2`` publishes the same on DDS)."""
    msgs = _Messages(ros1)
    messages: list[tuple[int, str, Any, str]] = []
    odom, tracker_in_odom, frame = layout.odom, layout.tracker_in_odom, layout.frame

    def ns(t: float) -> int:  # offset apart: Unix seconds in a float resolve only ~0.2 us
        return int(round(t * 1e9)) + int(round(layout.time_offset * 1e9))

    source = frame
    if odom is not None and frames:
        source = "tracker" if tracker_in_odom is not None else "odom"
        t0, t1 = frames[0].time - 1.0, frames[-1].time + 1.0
        for t in np.arange(t0, t1 + layout.tf_period / 2, layout.tf_period):
            messages.append((ns(t), "/tf", msgs.transforms(ns(t), [(frame, "odom", odom(float(t)))]),
                             bag_types.TF_MESSAGE))
        if tracker_in_odom is not None:
            messages.append((ns(t0), "/tf_static", msgs.transforms(ns(t0), [("odom", "tracker", tracker_in_odom)]),
                             bag_types.TF_MESSAGE))
    if occupancy is not None:
        first = frames[0].time - 0.5 if frames else 0.0
        messages.append((ns(first), "/map", msgs.grid(ns(first), frame, occupancy), bag_types.OCCUPANCY_GRID))
    h = 1e-4
    for f in frames:
        pos, vel = np.asarray(f.positions, np.float64), np.asarray(f.velocities, np.float64)
        if odom is not None:
            def local(t: float, p: np.ndarray) -> np.ndarray:
                q = _inverse_apply(odom(t), p)
                return _inverse_apply(tracker_in_odom, q) if tracker_in_odom is not None else q

            vel = (local(f.time + h, pos + vel * h) - local(f.time - h, pos - vel * h)) / (2 * h)
            pos = local(f.time, pos)
        messages.append((ns(f.time), layout.topic, msgs.tracker(layout.msgtype, ns(f.time), source, f.ids.tolist(),
                                                                 pos, vel), layout.msgtype))
    messages.sort(key=lambda m: m[0])
    return msgs.store, messages


def write_bag(path: str | Path, frames: Iterable[Frame], fmt: str = "mcap", occupancy: OccupancyMap | None = None,
              layout: BagLayout = BagLayout()) -> Path:
    """Write ``frames`` (and ``occupancy`` on /map) to a new bag at ``path`` (``fmt``: ros1 -> a
    ``.bag`` file; db3 or mcap -> a ROS 2 bag folder), laid out as ``layout`` says. Returns the path."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown bag format {fmt!r}; known: {', '.join(FORMATS)}")
    path = Path(path)
    store, messages = stream_messages(list(frames), layout, occupancy, fmt == "ros1")
    serialize = store.serialize_ros1 if fmt == "ros1" else store.serialize_cdr
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3)
    with writer:
        connections: dict[str, Any] = {}
        for stamp, name, message, kind in messages:
            if name not in connections:
                connections[name] = writer.add_connection(name, kind, typestore=store)
            writer.write(connections[name], stamp, serialize(message, kind))
    return path
