"""``scl play FILE --ros2``: a bag, or a tracks CSV with its map, published onto DDS at the recorded rate.

- **A bag** (ROS 1 ``.bag``, ROS 2 folder, ``.db3``, ``.mcap``): its tracker topic and map topic
  (chosen as the bag reader chooses them, :func:`~scl_framework.sources.bag.choose_topics`),
  ``/tf`` and ``/tf_static``, each message at its recorded time (the bag's log time) with its
  header stamps as recorded, as ``ros2 bag play`` plays them.
- **A tracks CSV**: read as ``scl stream --tracks`` reads it (on the 0.2 s grid), published as
  ``spencer_tracking_msgs/TrackedPersons`` on ``/tracked_persons``, stamped as a tracker stamps them
  (the wall clock at the start plus the file's time since its first row: its 0-based times would
  give zero stamps, which mean none), in
  the frame ``odom``, which drifts against ``map`` as a robot's localisation corrects its odometry
  (:func:`odom_drift`: up to 0.5 m and 3 degrees over a minute), with ``map -> odom`` on ``/tf`` every
  0.1 s: a subscriber must apply the transforms to get the map's coordinates back. ``--map``: the
  map_server map, published on ``/map``.
- **QoS**: ROS 2's defaults; ``/map`` and ``/tf_static`` transient local (map_server's, tf2's).
  Before the first message it waits up to :data:`WAIT_S` for a subscriber of the tracker topic and
  of ``/tf`` (where it has transforms), so that a node started first hears the whole stream: a
  volatile topic keeps nothing for those who join late.
- ``rate``: times the recorded speed; ``loop``: play again from the start, stamps going back, as
  ``ros2 bag play --loop`` does.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from scl_framework.core.errors import UserError
from scl_framework.core.maps import load_ros_map
from scl_framework.sources import bag_types
from scl_framework.sources.ros2_types import Participant, stamp

WAIT_S = 30.0
MATCH_GRACE_S = 1.0
DRIFT_PERIOD_S = 60.0
Message = tuple[int, str, Any, str]
"""(time ns, topic, message: a rosbags object or its CDR bytes, ROS 2 type)."""


def odom_drift(t: float) -> tuple[float, float, float]:
    """The pose (x, y, yaw) of ``odom`` in ``map`` at stream time ``t``: a slow, smooth drift."""
    phase = 2 * math.pi * t / DRIFT_PERIOD_S
    return 0.5 * math.sin(phase), 0.3 * (1 - math.cos(phase)), 0.05 * math.sin(phase)


def csv_messages(path: str | Path, map_path: str | Path | None = None) -> list[Message]:
    """The messages of a tracks CSV (module docstring), in time order."""
    from scl_framework.sources.bag_write import BagLayout, stream_messages
    from scl_framework.sources.recorded import read_tracks

    occupancy = load_ros_map(map_path) if map_path else None
    recording = read_tracks(path, occupancy=occupancy)
    if not recording.frames:
        raise UserError(f"{path}: no usable rows")
    _, messages = stream_messages(recording.frames, BagLayout(odom=odom_drift), occupancy)
    return messages


def bag_messages(path: str | Path, tracks_topic: str | None = None, map_topic: str | None = None) -> list[Message]:
    """The tracker, map and transform messages of a bag (module docstring): a ROS 2 bag's CDR as
    stored, a ROS 1 bag's converted to CDR."""
    from scl_framework.sources.bag import TF_TOPICS, _fail, _open, _reason, _stored_definitions, _topics, choose_topics

    path = Path(path)
    reader, ros1 = _open(path)
    try:
        topics = _topics(reader)
        tracks_topic, map_topic = choose_topics(path, topics, tracks_topic, map_topic)
        wanted = {tracks_topic, map_topic, *(t for t in TF_TOPICS if topics.get(t) == bag_types.TF_MESSAGE)} - {None}
        store = bag_types.build_typestore(ros1, _stored_definitions(reader, ros1))
        messages = []
        for connection, bag_time, raw in reader.messages(connections=[c for c in reader.connections
                                                                      if c.topic in wanted]):
            try:
                data = store.ros1_to_cdr(raw, connection.msgtype) if ros1 else raw
            except Exception as exc:
                raise _fail(path, f"topic {connection.topic}: cannot convert its messages ({_reason(exc)})") from None
            messages.append((bag_time, connection.topic, bytes(data), topics[connection.topic]))
    finally:
        reader.close()
    return messages


def play(messages: Sequence[Message], participant: Participant, rate: float = 1.0, loop: bool = False,
         restamp: bool = False, say: Callable[[str], None] = print, wait_s: float = WAIT_S) -> int:
    """Publish ``messages`` at their times (``rate`` x the recorded speed; ``loop``: forever);
    returns how many were written. Waits for subscribers first (module docstring). ``restamp``:
    stamp each message with the wall clock when it is due, as a tracker stamps what it sees (a CSV
    has no stamps of its own): the wall clock at the start plus the recorded time since the first
    message (a stream played faster keeps its 0.2 s steps); otherwise the recorded stamps go out, as
    ``ros2 bag play`` sends them."""
    if not (rate > 0 and math.isfinite(rate)):
        raise UserError(f"--rate must be a positive number, got {rate}")
    if not messages:
        raise UserError("nothing to play")
    writers: dict[str, Any] = {}
    for _, topic, _, kind in messages:
        if topic not in writers:
            latched = topic == "/tf_static" or kind == bag_types.OCCUPANCY_GRID
            writers[topic] = participant.writer(topic, kind, "latched" if latched else "tf" if topic == "/tf"
                                                else "default")
    tracker = next(topic for _, topic, _, kind in messages if kind in bag_types.TRACKER_TYPES)
    _wait_for_subscribers([writers[t] for t in (tracker, "/tf") if t in writers], wait_s, say)
    written, first, clock = 0, messages[0][0], time.time_ns()
    while True:
        start = time.monotonic()
        for ns, topic, message, _ in messages:
            delay = start + (ns - first) * 1e-9 / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if restamp and not isinstance(message, bytes):
                _stamp_all(message, clock + ns - first)
            writers[topic].write(message)
            written += 1
        if not loop:
            break
        clock = max(time.time_ns(), clock + messages[-1][0] - first + 1_000_000_000)  # the next round goes on
    _wait_for_acks(writers.values())
    return written


def _stamp_all(message: Any, ns: int) -> None:
    """Give ``message`` (a tracker's, ``/tf``'s or the map) the stamp ``ns`` throughout."""
    for item in [message, *getattr(message, "transforms", [])]:
        if hasattr(item, "header"):
            item.header.stamp = stamp(ns)
    if hasattr(message, "info"):
        message.info.map_load_time = stamp(ns)


def _wait_for_subscribers(writers: Sequence[Any], wait_s: float, say: Callable[[str], None]) -> None:
    """Until every writer has a reader, then :data:`MATCH_GRACE_S` more: a writer knows its reader
    before the reader knows the writer, and a reader drops what comes from a writer it does not know."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and not all(w.matched() for w in writers):
        time.sleep(0.05)
    if all(w.matched() for w in writers):
        time.sleep(MATCH_GRACE_S)
    else:
        say(f"scl play: no subscriber after {wait_s:g} s; playing anyway")


def _wait_for_acks(writers, timeout_s: float = 5.0) -> None:
    """Let reliable readers receive the last messages before the participant goes."""
    for writer in writers:
        try:
            writer.wait_for_acks(timeout_s)
        except Exception:  # no reader left: nothing to wait for
            pass
