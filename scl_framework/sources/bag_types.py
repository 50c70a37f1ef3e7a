"""The ROS message types a bag's tracker topic may have, and the type store that decodes them.

Each supported tracker type says how to get ``(id, position, velocity)`` rows out
of one message (:data:`TRACKER_TYPES`); types without velocity give None, and
velocities are then backward differences, as for a CSV file without velocity
columns. The ``.msg`` text of each type ships in ``ros_msgs/`` and is
registered, so that a bag without stored definitions (a db3 whose
``message_definitions`` rows are gone, an old recorder) still reads; a
definition stored in the bag wins over the shipped one.

``spencer_tracking_msgs/TrackedPersons`` (and pedsim's copy) has a fixed-size
element, so it is decoded with one numpy view per message instead of the
generic deserializer (:func:`fast_tracked_persons`), when the bag's definition
is the shipped one and the CDR is little-endian; the generic path gives the
same numbers (tests/test_bag_roundtrip.py checks both).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

MSG_DIR = Path(__file__).resolve().parent / "ros_msgs"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
PEDESTRIAN = 4
"""derived_object_msgs/Object classification of a pedestrian."""
ZED_TRACKING_OK = 1

Row = tuple[Any, float, float, float, float, float, float]
"""(id, x, y, z, vx, vy, vz); velocity NaN where the type has none."""
_NAN = float("nan")


def _tracked_persons(msg: Any) -> Iterable[Row]:
    for t in msg.tracks:
        p, v = t.pose.pose.position, t.twist.twist.linear
        yield t.track_id, p.x, p.y, p.z, v.x, v.y, v.z


def _people(msg: Any) -> Iterable[Row]:
    for person in msg.people:
        p, v = person.position, person.velocity
        yield person.name, p.x, p.y, p.z, v.x, v.y, v.z


def _objects(msg: Any) -> Iterable[Row]:
    for obj in msg.objects:
        if obj.classification == PEDESTRIAN:
            p, v = obj.pose.position, obj.twist.linear
            yield obj.id, p.x, p.y, p.z, v.x, v.y, v.z


def _zed(msg: Any) -> Iterable[Row]:
    for obj in msg.objects:
        if obj.tracking_state == ZED_TRACKING_OK and obj.label.lower() in ("person", ""):
            p, v = obj.position, obj.velocity
            yield int(obj.label_id), float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2])


def _legs(msg: Any) -> Iterable[Row]:
    for person in msg.people:
        p = person.pose.position
        yield person.id, p.x, p.y, p.z, _NAN, _NAN, _NAN


def _detections(msg: Any) -> Iterable[Row]:
    for det in msg.detections:
        p = det.bbox.center.position
        yield det.id, p.x, p.y, p.z, _NAN, _NAN, _NAN


@dataclass(frozen=True)
class TrackerType:
    """A supported tracker message type: its rows and whether it carries velocities."""

    name: str
    rows: Callable[[Any], Iterable[Row]]
    velocity: bool


TRACKER_TYPES: dict[str, TrackerType] = {t.name: t for t in (
    TrackerType("spencer_tracking_msgs/msg/TrackedPersons", _tracked_persons, True),
    TrackerType("pedsim_msgs/msg/TrackedPersons", _tracked_persons, True),
    TrackerType("people_msgs/msg/People", _people, True),
    TrackerType("derived_object_msgs/msg/ObjectArray", _objects, True),
    TrackerType("zed_msgs/msg/ObjectsStamped", _zed, True),
    TrackerType("leg_tracker/msg/PersonArray", _legs, False),
    TrackerType("vision_msgs/msg/Detection3DArray", _detections, False),
)}


def normalise(msgtype: str) -> str:
    """``pkg/Type`` (ROS 1 spelling) -> ``pkg/msg/Type``."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else msgtype


@lru_cache(maxsize=None)
def shipped_definitions() -> dict[str, Any]:
    """The parsed ``.msg`` texts of ``ros_msgs/`` (``pkg/msg/Type`` -> rosbags field definitions)."""
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for path in sorted(MSG_DIR.glob("*/*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{path.parent.name}/msg/{path.stem}"))
    return types


def build_typestore(ros1: bool, stored: dict[str, Any]):
    """A rosbags type store: the definitions stored in the bag (``stored``) first, then the shipped
    tracker types, then the distribution's standard ones (ROS 1 Noetic or ROS 2 Humble). Kept per
    set of definitions (generating a store's code is not free, docs/performance.md; bags of one robot share theirs)."""
    key = (ros1, repr(sorted(stored.items())))
    if key not in _STORES:
        if len(_STORES) >= 8:
            _STORES.pop(next(iter(_STORES)))
        _STORES[key] = _new_typestore(ros1, stored)
    return _STORES[key]


_STORES: dict[tuple[bool, str], Any] = {}


def _new_typestore(ros1: bool, stored: dict[str, Any]):
    from rosbags.typesys import Stores, get_typestore

    base = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    merged = dict(stored)
    for name, definition in shipped_definitions().items():
        merged.setdefault(name, definition)
    store = get_typestore(Stores.EMPTY)
    for name, definition in base.fielddefs.items():
        merged.setdefault(name, definition)
    store.register(merged)
    return store


def reference_digest(msgtype: str, ros1: bool) -> str:
    """The hash of ``msgtype`` as shipped (ROS 1 md5 or ROS 2 RIHS01): the fast decoder's precondition."""
    return _digest(build_reference(ros1), msgtype, ros1)


@lru_cache(maxsize=2)
def build_reference(ros1: bool):
    return build_typestore(ros1, {})


def _digest(store: Any, msgtype: str, ros1: bool) -> str:
    return store.generate_msgdef(msgtype)[1] if ros1 else store.hash_rihs01(msgtype)


def fast_decoder_fits(store: Any, msgtype: str, ros1: bool) -> bool:
    """Whether ``msgtype`` in ``store`` is a TrackedPersons laid out as shipped (so
    :func:`fast_tracked_persons` reads it exactly)."""
    if not msgtype.endswith("/msg/TrackedPersons"):
        return False
    try:
        return _digest(store, msgtype, ros1) == reference_digest(msgtype, ros1)
    except Exception:  # a type the reference store lacks: no fast path
        return False


def _element(ros1: bool) -> np.dtype:
    """One TrackedPerson: id, pose position, twist linear (ROS 1 packed, CDR 8-byte aligned)."""
    if ros1:  # u8 id, 2 bools, u8 detection, duration (8), pose (7 + 36 doubles), twist (6 + 36 doubles)
        pos, vel, size = 26, 370, 706
    else:
        pos, vel, size = 32, 376, 712
    return np.dtype({"names": ["id", "px", "py", "pz", "vx", "vy", "vz"],
                     "formats": ["<u8"] + ["<f8"] * 6,
                     "offsets": [0, pos, pos + 8, pos + 16, vel, vel + 8, vel + 16], "itemsize": size})


_ELEMENTS = {True: _element(True), False: _element(False)}


def fast_tracked_persons(raw: bytes | memoryview, ros1: bool
                         ) -> tuple[int, int, str, int, bytes] | None:
    """(stamp sec, stamp nanosec, frame_id, number of tracks, their bytes) of one serialized
    TrackedPersons, or None where the layout is not the expected one (big-endian CDR, a short
    buffer): the caller decodes it generically. :func:`tracked_person_records` reads the bytes
    (of one message, or of many joined: one numpy call for a whole bag)."""
    if ros1:  # seq, stamp (u4 secs, u4 nsecs), frame_id (u4 length + bytes), then the tracks
        sec, nsec, length = _UNPACK_ROS1(raw, 4)
        at = 16 + length
        frame = bytes(raw[16:at]).decode()
        base = 0
    else:  # 4 bytes of CDR encapsulation; alignment counts from the end of them
        if raw[0] != 0 or raw[1] != 1:
            return None
        sec, nsec, length = _UNPACK_CDR(raw, 4)
        frame = bytes(raw[16:16 + max(0, length - 1)]).decode()
        at = 12 + length
        at += -at % 4
        base = 4
    (count,) = _UNPACK_COUNT(raw, base + at)
    at += 4
    if not ros1:
        at += -at % 8
    dtype = _ELEMENTS[ros1]
    if base + at + count * dtype.itemsize > len(raw):
        return None
    start = base + at
    return sec, nsec, frame, count, bytes(raw[start:start + count * dtype.itemsize])


def tracked_person_records(payload: bytes, ros1: bool) -> np.ndarray:
    """TrackedPerson elements (bytes of :func:`fast_tracked_persons`) -> a structured array with the
    fields ``id``, ``px``, ``py``, ``pz`` (pose position) and ``vx``, ``vy``, ``vz`` (twist linear)."""
    return np.frombuffer(payload, _ELEMENTS[ros1])


_UNPACK_ROS1 = struct.Struct("<III").unpack_from
_UNPACK_CDR = struct.Struct("<iII").unpack_from
_UNPACK_COUNT = struct.Struct("<I").unpack_from
