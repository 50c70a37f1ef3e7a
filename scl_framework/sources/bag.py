"""ROS bags as a source: a tracker topic (and a map) of a ROS 1 ``.bag``, a ROS 2 bag folder (db3 or
MCAP storage with its ``metadata.yaml``) or a bare ``.db3`` / ``.mcap`` file, read with rosbags.

A bag gives the same :class:`~scl_framework.sources.recorded.Recording` a tracker
CSV file gives (the rows go through the same resampling), so the rest of the
pipeline does not know where its frames came from.

- **Topics.** The tracker topic is the one topic of a supported type
  (:data:`~scl_framework.sources.bag_types.TRACKER_TYPES`), or the one named;
  several candidates and no name is an error listing them. The map is the
  ``nav_msgs/OccupancyGrid`` topic (``/map`` among several), or the one named:
  its latest message stamped before the first track, else its first message.
- **Time.** Each message's ``header.stamp``; where it is zero, the bag's time of
  the message (said once per bag, counted as ``stamp_from_bag_time``).
- **Frames.** Positions and velocities are brought into the map's frame (the
  grid's ``header.frame_id``) with the bag's ``/tf`` and ``/tf_static``,
  interpolated at each stamp (:mod:`scl_framework.sources.tf_lookup`); a moving
  transform adds its own motion to the velocities. Without a map they stay in
  the tracker's frame.
- **Bad input** is a one-line :class:`DataError` naming the bag and the topic,
  type or frames: no supported topic (the bag's topics and types listed), a
  topic of an unknown type, a missing transform (both frames and the stamp), a
  map topic without messages, an unreadable or truncated bag.
"""
from __future__ import annotations

import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from scl_framework.core.errors import DataError, UserError
from scl_framework.core.frame import DT, Frame
from scl_framework.core.maps import OccupancyMap
from scl_framework.sources import bag_types
from scl_framework.sources.bag_map import grid_to_map
from scl_framework.sources.recorded import (Recording, _label, _track_id, back_to_back, recording_from_rows,
                                            split_recording, val_stride_steps)
from scl_framework.sources.tasks import TaskSpec
from scl_framework.sources.tf_lookup import TransformBuffer

TF_TOPICS = {"/tf": False, "/tf_static": True}
"""Transform topics and whether they are static."""
MAP_TOPIC = "/map"


@dataclass
class BagRows:
    """A bag's tracker rows in the target frame, before resampling."""

    path: Path
    topic: str
    msgtype: str
    frame: str
    """The frame the rows are in (the map's, or the tracker's without a map)."""
    times: np.ndarray
    ids: np.ndarray
    values: np.ndarray
    """[N, 4] x, y, vx, vy, or [N, 2] x, y for a type without velocities."""
    occupancy: OccupancyMap | None
    map_topic: str | None
    stats: Counter


def _fail(path: Path, message: str) -> DataError:
    return DataError(f"{path}: {message}")


def _open(path: Path):
    """(reader, is ROS 1) for any of the bag layouts; a one-line error where it cannot be opened."""
    if not path.exists():
        raise FileNotFoundError(f"{path}: bag not found")
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import Reader as Reader2

    ros1 = path.is_file() and path.suffix == ".bag"
    if path.is_file() and path.suffix not in (".bag", ".db3", ".mcap"):
        raise _fail(path, "not a bag (expected a ROS 1 .bag, a ROS 2 bag folder, or a .db3 / .mcap file)")
    try:
        reader = (Reader1 if ros1 else Reader2)(path)
        reader.open()
    except UserError:
        raise
    except Exception as exc:  # rosbags' ReaderError, sqlite3 and struct errors of a damaged file
        raise _fail(path, f"unreadable or truncated bag ({_reason(exc)})") from None
    return reader, ros1


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 160 else text[:157] + "..."


def _stored_definitions(reader: Any, ros1: bool) -> dict[str, Any]:
    """The message definitions stored in the bag, parsed (those that do not parse are skipped)."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    types: dict[str, Any] = {}
    for connection in reader.connections:
        definition = connection.msgdef
        try:
            if definition.format == MessageDefinitionFormat.MSG and definition.data.strip():
                types.update(get_types_from_msg(definition.data, connection.msgtype))
            elif definition.format == MessageDefinitionFormat.IDL and definition.data.strip():
                sep = "=" * 80 + "\n"
                parts = definition.data.split(sep)[1:] if definition.data.startswith(f"{sep}IDL: ") else [
                    "IDL: \n" + definition.data]
                for part in parts:
                    types.update(get_types_from_idl(part.split("\n", 1)[1]))
        except Exception:  # a definition rosbags cannot parse: the shipped or standard one is used
            continue
    return types


def _topics(reader: Any) -> dict[str, str]:
    return {c.topic: bag_types.normalise(c.msgtype) for c in reader.connections}


def _listing(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "no topics"


def choose_topics(path: Path, topics: dict[str, str], tracks_topic: str | None, map_topic: str | None
                  ) -> tuple[str, str | None]:
    """The tracker topic and the map topic (or None) of a bag (see module docstring)."""
    if tracks_topic is not None:
        if tracks_topic not in topics:
            raise _fail(path, f"no topic {tracks_topic}; the bag has {_listing(topics)}")
        if topics[tracks_topic] not in bag_types.TRACKER_TYPES:
            raise _fail(path, f"topic {tracks_topic} has message type {topics[tracks_topic]}, which is no supported "
                              f"tracker type ({', '.join(bag_types.TRACKER_TYPES)})")
    else:
        candidates = [t for t, m in sorted(topics.items()) if m in bag_types.TRACKER_TYPES]
        if not candidates:
            raise _fail(path, f"no topic of a supported tracker type ({', '.join(bag_types.TRACKER_TYPES)}); "
                              f"the bag has {_listing(topics)}")
        if len(candidates) > 1:
            raise _fail(path, "several tracker topics: " + ", ".join(f"{t} ({topics[t]})" for t in candidates)
                        + "; choose one with --tracks-topic")
        tracks_topic = candidates[0]
    if map_topic is not None:
        if map_topic not in topics:
            raise _fail(path, f"no map topic {map_topic}; the bag has {_listing(topics)}")
        if topics[map_topic] != bag_types.OCCUPANCY_GRID:
            raise _fail(path, f"map topic {map_topic} has message type {topics[map_topic]}, "
                              f"not {bag_types.OCCUPANCY_GRID}")
        return tracks_topic, map_topic
    grids = [t for t, m in sorted(topics.items()) if m == bag_types.OCCUPANCY_GRID]
    if len(grids) > 1 and MAP_TOPIC in grids:
        grids = [MAP_TOPIC]
    if len(grids) > 1:
        raise _fail(path, f"several map topics: {', '.join(grids)}; choose one with --map-topic")
    return tracks_topic, (grids[0] if grids else None)


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def read_bag_rows(path: str | Path, tracks_topic: str | None = None, map_topic: str | None = None) -> BagRows:
    """Read the tracker rows, the map and the transforms of one bag; rows in the map's frame."""
    path = Path(path)
    reader, ros1 = _open(path)
    try:
        return _read(path, reader, ros1, tracks_topic, map_topic)
    finally:
        try:
            reader.close()
        except Exception:
            pass


class _Collected:
    """What the messages of one bag give, in the order read: per tracker message its stamp, frame and
    row count (apart for the messages the fast decoder read, as structured records), their rows, the
    maps and the transforms."""

    def __init__(self, path: Path, ros1: bool) -> None:
        self.path, self.ros1 = path, ros1
        self.messages: tuple[list[int], list[str], list[int]] = ([], [], [])
        self.fast_messages: tuple[list[int], list[str], list[int]] = ([], [], [])
        self.ids: list[Any] = []
        self.chunks: list[np.ndarray] = []
        self.records: list[bytes] = []
        self.maps: list[tuple[int, Any]] = []
        self.tf = TransformBuffer(str(path))
        self.zero_topics: set[str] = set()
        self.stats: Counter = Counter()
        self.epoch: int | None = None  # transforms are looked up in seconds from here: Unix seconds in float lose the ns

    def tracks(self, topic: str, bag_time: int, raw: bytes, message: Callable[[], Any], tracker: Any,
               fast: bool) -> None:
        parsed = bag_types.fast_tracked_persons(raw, self.ros1) if fast else None
        if parsed is not None:
            sec, nsec, frame, n, payload = parsed
            stamp = sec * 1_000_000_000 + nsec
            self.records.append(payload)
            into = self.fast_messages
        else:
            msg = message()
            stamp, frame = _stamp(msg.header), msg.header.frame_id
            rows = list(tracker.rows(msg))
            self.ids.extend(r[0] for r in rows)
            self.chunks.append(np.array([r[1:] for r in rows], np.float64).reshape(-1, 6))
            into, n = self.messages, len(rows)
        if stamp == 0:
            stamp = bag_time
            self.zero_topics.add(topic)
            self.stats["stamp_from_bag_time"] += 1
        for column, value in zip(into, (stamp, frame, n)):
            column.append(value)

    def transforms(self, msg: Any, bag_time: int, static: bool) -> None:
        for transform in msg.transforms:
            stamp = _stamp(transform.header) or bag_time
            t, r = transform.transform.translation, transform.transform.rotation
            if self.epoch is None:
                self.epoch = stamp
            self.tf.add(transform.header.frame_id, transform.child_frame_id, (stamp - self.epoch) * 1e-9,
                        (t.x, t.y, t.z), (r.x, r.y, r.z, r.w), static=static)

    def joined(self) -> tuple[list[int], list[str], list[int], list[Any], list[np.ndarray]]:
        """(stamps, frames, counts, ids, value chunks): the fast decoder's first, then the generic ones
        (rows are keyed by their stamps)."""
        (stamps, frames, counts), ids, chunks = self.messages, self.ids, self.chunks
        if self.records:
            joined = bag_types.tracked_person_records(b"".join(self.records), self.ros1)
            ids = joined["id"].tolist() + ids
            chunks = [np.stack([joined[k] for k in ("px", "py", "pz", "vx", "vy", "vz")], 1), *chunks]
            stamps, frames, counts = (fast + generic for fast, generic in zip(self.fast_messages, self.messages))
        return stamps, frames, counts, ids, chunks


def _collect(path: Path, reader: Any, ros1: bool, store: Any, topics: dict[str, str], tracks_topic: str,
             map_topic: str | None) -> _Collected:
    """Every message of the tracker, map and transform topics of the bag, decoded."""
    msgtype = topics[tracks_topic]
    tracker = bag_types.TRACKER_TYPES[msgtype]
    wanted = {tracks_topic, *([map_topic] if map_topic else []), *(t for t in TF_TOPICS if t in topics
                                                                    and topics[t] == bag_types.TF_MESSAGE)}
    connections = [c for c in reader.connections if c.topic in wanted]
    decode = store.deserialize_ros1 if ros1 else store.deserialize_cdr
    fast = bag_types.fast_decoder_fits(store, msgtype, ros1)
    collected = _Collected(path, ros1)
    try:
        for connection, bag_time, raw in reader.messages(connections=connections):
            topic = connection.topic
            if topic == tracks_topic:
                collected.tracks(topic, bag_time, raw, lambda: decode(raw, connection.msgtype), tracker, fast)
            elif topic == map_topic:
                msg = decode(raw, connection.msgtype)
                collected.maps.append((_stamp(msg.header) or bag_time, msg))
            else:
                collected.transforms(decode(raw, connection.msgtype), bag_time, TF_TOPICS[topic])
    except UserError:
        raise
    except Exception as exc:
        raise _fail(path, f"unreadable or truncated bag ({_reason(exc)})") from None
    return collected


def _read(path: Path, reader: Any, ros1: bool, tracks_topic: str | None, map_topic: str | None) -> BagRows:
    topics = _topics(reader)
    tracks_topic, map_topic = choose_topics(path, topics, tracks_topic, map_topic)
    msgtype = topics[tracks_topic]
    store = bag_types.build_typestore(ros1, _stored_definitions(reader, ros1))
    if msgtype not in store.fielddefs:
        raise _fail(path, f"topic {tracks_topic}: unknown message type {msgtype} (no definition in the bag)")
    tracker = bag_types.TRACKER_TYPES[msgtype]
    collected = _collect(path, reader, ros1, store, topics, tracks_topic, map_topic)
    stats, maps, epoch, tf = collected.stats, collected.maps, collected.epoch, collected.tf
    if collected.zero_topics:
        print(f"{path}: {stats['stamp_from_bag_time']} messages on {', '.join(sorted(collected.zero_topics))} have "
              "a zero header.stamp: the bag's time of those messages is used", file=sys.stderr)
    stamps, frames, counts, ids, chunks = collected.joined()
    stats["messages"] = len(stamps)
    if map_topic is not None and not maps:
        raise _fail(path, f"map topic {map_topic} has no message")
    start = min(stamps) if stamps else 0
    occupancy, target = None, None
    if maps:
        before = [m for m in maps if m[0] <= start]
        chosen = max(before, key=lambda m: m[0]) if before else min(maps, key=lambda m: m[0])
        occupancy, target = grid_to_map(chosen[1]), chosen[1].header.frame_id.lstrip("/")
    row_stamps = np.repeat(np.asarray(stamps, np.int64), counts)
    per_row_time = row_stamps * 1e-9
    values = np.concatenate(chunks, 0) if chunks else np.zeros((0, 6))
    names = {f: f.lstrip("/") for f in set(frames)}
    row_frames = np.repeat(np.asarray([names[f] for f in frames], dtype=object), counts)
    if target is None:
        target = row_frames[0] if len(row_frames) else ""
    positions, velocities = values[:, :3], values[:, 3:]
    for source in sorted(set(row_frames.tolist()) - {target}):
        rows = np.flatnonzero(row_frames == source)
        since = (row_stamps[rows] - (epoch or 0)) * 1e-9
        tf.epoch = (epoch or 0) * 1e-9
        moved, turned = tf.transform_points(target, source, since, positions[rows],
                                            velocities[rows] if tracker.velocity else None)
        positions[rows] = moved
        if turned is not None:
            velocities[rows] = turned
    labels: dict[str, int] = {}
    if all(type(i) is int for i in ids):
        int_ids = np.array(ids, np.int64)
    else:
        int_ids = np.array([i if isinstance(i, (int, np.integer)) else _track_id(str(i).strip(), labels)
                            for i in ids], np.int64)
    columns = [positions[:, 0], positions[:, 1]]
    if tracker.velocity:
        columns += [velocities[:, 0], velocities[:, 1]]
    stats["rows"] = len(int_ids)
    return BagRows(path, tracks_topic, msgtype, target, per_row_time, int_ids, np.stack(columns, 1), occupancy,
                   map_topic, stats)


def read_bag(path: str | Path, tracks_topic: str | None = None, map_topic: str | None = None,
             max_gap: float = 0.5, dt: float = DT) -> tuple[Recording, BagRows]:
    """One bag -> its :class:`Recording` on the ``dt`` grid (as a tracker CSV file gives one) and its rows."""
    rows = read_bag_rows(path, tracks_topic, map_topic)
    recording = recording_from_rows(rows.path, rows.times, rows.ids, rows.values, Counter(rows.stats),
                                    rows.occupancy, max_gap, dt)
    if not recording.frames:
        raise _fail(rows.path, f"topic {rows.topic}: no usable rows")
    return recording, rows


def bag_label(path: str | Path) -> str:
    """A task name from a bag: its file stem, or its folder's name for a ROS 2 bag folder."""
    path = Path(path)
    return _label(Path(path.stem if path.is_file() else path.name))


def bag_tasks(bags: Sequence[str | Path], tracks_topic: str | None = None, map_topic: str | None = None,
              task_length: float | None = None, val_fraction: float = 0.2, val_stride: float | None = 1.0
              ) -> tuple[list[TaskSpec], dict[str, dict[str, int]]]:
    """Tasks from bags, one per bag (or cut by ``task_length``), as
    :func:`~scl_framework.sources.recorded.recorded_tasks` makes them from CSV files."""
    stride = val_stride_steps(val_stride)
    if not bags:
        raise UserError("--bag: at least one bag is needed")
    if task_length is not None and not task_length > 0:
        raise UserError(f"--task-length must be positive, got {task_length}")
    if not 0 < val_fraction < 1:
        raise UserError(f"validation fraction must be in (0, 1), got {val_fraction}")
    tasks, stats = [], {}
    for path in map(Path, bags):
        recording, _ = read_bag(path, tracks_topic, map_topic)
        stats[bag_label(path)] = dict(recording.stats)
        environment = {"bag": str(path.resolve()), "tracks_topic": tracks_topic, "map_topic": map_topic}
        tasks.extend(split_recording(recording, bag_label(path), task_length, val_fraction, stride, environment))
    return tasks, stats


def bag_task(name: str, bag: str | Path, tracks_topic: str | None = None, map_topic: str | None = None,
             val_fraction: float = 0.2, val_stride: float | None = 1.0, key: str | None = None) -> TaskSpec:
    """One study environment recorded in one bag: training on its first ``1 - val_fraction`` of time,
    validation on the rest. The bag is read when the frames are asked for."""
    stride = val_stride_steps(val_stride)

    def parts() -> tuple[Recording, float]:
        recording, _ = read_bag(bag, tracks_topic, map_topic)
        return recording, recording.start + (1 - val_fraction) * (recording.end + DT - recording.start)

    def train() -> Iterator[Frame]:
        recording, cut = parts()
        return back_to_back([recording.between(recording.start, cut)])

    def held_out() -> Iterator[Frame]:
        recording, cut = parts()
        return back_to_back([recording.between(cut, recording.end + DT)])

    environment = {"bag": str(Path(bag).resolve()), "tracks_topic": tracks_topic, "map_topic": map_topic}
    return TaskSpec(name=name, train_frames=train, val_frames=held_out, key=key, val_stride=stride,
                    environment=environment)
