"""A ROS 2 tracker over DDS as a source of frames: its topic, ``/tf`` and ``/tf_static``, and the map.

- **Rows** come out of a message as the bag reader takes them
  (:data:`~scl_framework.sources.bag_types.TRACKER_TYPES`: id, position and, where the type has
  one, velocity; a ``TrackedPersons`` with its numpy decoder); ids that are labels
  (``people_msgs``' names) get integer track ids as in a CSV file.
- **Frames.** Positions and velocities are brought into the map's frame (the OccupancyGrid's
  ``header.frame_id``; without a map they stay in the tracker's) with the transforms heard on
  ``/tf`` and ``/tf_static`` (:class:`~scl_framework.sources.tf_lookup.TransformBuffer`, 10 s of
  them kept). A message whose transform is not known yet waits for it up to :data:`TF_WAIT_S`, as
  tf2's message filter makes a message wait, and is then dropped.
- **QoS**: ROS 2's defaults, the tracker's reader 100 messages deep (5 s of a 20 Hz tracker), so
  that a learner briefly slower than the tracker loses nothing; one slower for longer loses the
  oldest messages, as a ROS 2 subscriber does.
- **Time** is each message's ``header.stamp`` (its writer's time where that is zero). A stamp more
  than :data:`JUMP_BACK_S` before the last one (a bag that loops, a tracker restarted with another
  clock) shifts the learner's clock so that the stream goes on one second later, where every track
  restarts, as between two files; the transforms are forgotten, as tf2 does. A smaller step back is
  left to the learner, which skips the frame.
- **Defects** (an undecodable message, a missing transform, a zero stamp, a jump back) are counted
  in :attr:`TrackerInput.counts` and said in one warning line per kind at most every
  :data:`WARN_EVERY_S` seconds (:class:`Warnings`); nothing raises.
"""
from __future__ import annotations

import sys
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from scl_framework.core.errors import DataError
from scl_framework.core.maps import OccupancyMap
from scl_framework.sources.bag_map import grid_to_map
from scl_framework.sources.bag_types import (OCCUPANCY_GRID, TF_MESSAGE, TRACKER_TYPES, fast_decoder_fits,
                                             fast_tracked_persons, tracked_person_records)
from scl_framework.sources.recorded import _track_id
from scl_framework.sources.ros2_types import Participant, stamp_ns, store
from scl_framework.sources.tf_lookup import TransformBuffer

TF_WAIT_S = 0.5
TF_KEEP_S = 10.0
JUMP_BACK_S = 1.0
WARN_EVERY_S = 10.0


class Warnings:
    """One line per kind of trouble at most every ``every`` seconds (with the count since), all counted."""

    def __init__(self, every: float = WARN_EVERY_S, out: TextIO | None = None, prefix: str = "scl live") -> None:
        self.every, self.out, self.prefix = every, out, prefix
        self.counts: Counter = Counter()
        self._said: dict[str, tuple[float, int]] = {}

    def __call__(self, kind: str, text: str) -> None:
        self.counts[kind] += 1
        now = time.monotonic()
        last = self._said.get(kind)
        if last is None or now - last[0] >= self.every:
            more = self.counts[kind] - (last[1] if last else 0) - 1
            print(f"{self.prefix}: warning: {text}" + (f" ({more} more since the last such line)" if more else ""),
                  file=self.out or sys.stderr, flush=True)
            self._said[kind] = (now, self.counts[kind])


@dataclass
class TrackedFrame:
    """One tracker message as a frame: ``time`` on the learner's clock, ``positions`` [n, 2] and
    ``velocities`` [n, 2] (None: the type has none) in ``frame``; ``labels`` the tracker's ids."""

    time: float
    stamp_ns: int
    frame: str
    ids: np.ndarray
    labels: list[str]
    positions: np.ndarray
    velocities: np.ndarray | None
    sent_ns: int
    """When its writer wrote it (DDS source timestamp, ns of the Unix clock)."""


class TrackerInput:
    """The readers of one tracker topic (of ROS 2 type ``msgtype``), the transforms and the map."""

    def __init__(self, participant: Participant, topic: str, msgtype: str, map_topic: str = "/map",
                 warn: Warnings | None = None) -> None:
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet

        self.topic, self.msgtype, self.tracker = topic, msgtype, TRACKER_TYPES[msgtype]
        self._fast = fast_decoder_fits(store(), msgtype, False)
        self.warn = warn or Warnings()
        self.participant = participant  # kept: the readers live with its domain
        self._tracks = participant.reader(topic, msgtype, "deep")
        self._tf = participant.reader("/tf", TF_MESSAGE, "tf")
        self._static = participant.reader("/tf_static", TF_MESSAGE, "latched")
        self._map = participant.reader(map_topic, OCCUPANCY_GRID, "latched")
        self._waitset = WaitSet(participant.participant)
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        for reader in (self._tracks, self._tf, self._static, self._map):
            self._waitset.attach(ReadCondition(reader.reader, mask))
        self.map: OccupancyMap | None = None
        self.map_frame: str | None = None
        self.tf = TransformBuffer("tf")
        self._tf_epoch: int | None = None
        self._tf_last: int | None = None
        self._pending: deque[tuple[float, Any]] = deque()
        self._labels: dict[str, int] = {}
        self._shift = 0.0
        self._last: float | None = None
        self.counts: Counter = Counter()

    def poll(self, timeout: float) -> list[TrackedFrame]:
        """Wait up to ``timeout`` seconds for messages; the frames that are ready, in order (the map
        and the transforms heard first)."""
        from cyclonedds.util import duration

        self._waitset.wait(duration(seconds=timeout))
        for msg, _ in self._take(self._static):
            self._add_transforms(msg, static=True)
        for msg, _ in self._take(self._tf):
            self._add_transforms(msg, static=False)
        for msg, _ in self._take(self._map):
            self._set_map(msg)
        now = time.monotonic()
        self._pending.extend((now, sample) for sample in self._take(self._tracks, decode=False))
        ready = []
        while self._pending:
            arrived, msg = self._pending[0]
            try:
                frame = self._frame(msg)
            except DataError as exc:
                if time.monotonic() - arrived < TF_WAIT_S:
                    break  # wait for its transform (and keep the order)
                self.warn("no_transform", f"{self.topic}: message dropped: {exc}")
                frame = None
            except Exception as exc:  # a message this reader cannot use, whatever is wrong with it
                self.warn("malformed", f"{self.topic}: message dropped ({type(exc).__name__}: {exc})")
                frame = None
            self._pending.popleft()
            if frame is not None:
                ready.append(frame)
        return ready

    def _take(self, reader: Any, decode: bool = True) -> list[tuple[Any, int]]:
        """(message, or its CDR bytes without ``decode``; writer's time) of each sample that arrived;
        an undecodable one is dropped and said."""
        taken = []
        for data, sent in reader.take():
            try:
                taken.append((reader.decode(data) if decode else data, sent))
            except Exception as exc:
                self.warn("undecodable", f"a {reader.ros_type} dropped ({type(exc).__name__}: {exc})")
        return taken

    def _add_transforms(self, msg: Any, static: bool) -> None:
        for transform in msg.transforms:
            ns = stamp_ns(transform.header.stamp)
            if not static and self._tf_last is not None and ns < self._tf_last - JUMP_BACK_S * 1e9:
                self.warn("time_jump", "/tf went back in time (a bag that loops?): transforms forgotten")
                self.tf.clear()
                self._tf_epoch = None
            if self._tf_epoch is None:
                self._tf_epoch = ns
                self.tf.epoch = ns * 1e-9
            self._tf_last = ns if static or self._tf_last is None else max(self._tf_last, ns)
            t, r = transform.transform.translation, transform.transform.rotation
            self.tf.add(transform.header.frame_id, transform.child_frame_id, (ns - self._tf_epoch) * 1e-9,
                        (t.x, t.y, t.z), (r.x, r.y, r.z, r.w), static=static)
        if self._tf_last is not None and self.counts["tf"] % 100 == 0:
            self.tf.forget_before((self._tf_last - self._tf_epoch) * 1e-9 - TF_KEEP_S)
        self.counts["tf"] += 1

    def _set_map(self, msg: Any) -> None:
        try:
            self.map, self.map_frame = grid_to_map(msg), msg.header.frame_id.lstrip("/") or "map"
            self.counts["maps"] += 1
        except Exception as exc:
            self.warn("bad_map", f"map dropped ({type(exc).__name__}: {exc})")

    def _frame(self, sample: tuple[bytes, int]) -> TrackedFrame | None:
        """The message as a frame in the map's frame (a :class:`DataError` while its transform is missing)."""
        data, sent = sample
        ns, source, labels, ids, values = self._rows(data)
        if ns == 0:
            self.warn("zero_stamp", f"{self.topic}: header.stamp is zero: its writer's time is used")
            ns = sent
        target = self.map_frame or source
        velocities = values[:, 3:] if self.tracker.velocity else None
        positions = values[:, :3]
        if target != source and len(values):
            since = np.full(len(values), (ns - (self._tf_epoch or ns)) * 1e-9)
            positions, velocities = self.tf.transform_points(target, source, since, positions, velocities)
        self.counts["messages"] += 1
        return TrackedFrame(self._clock(ns * 1e-9), ns, target, ids, labels, positions[:, :2],
                            None if velocities is None else velocities[:, :2], sent)

    def _rows(self, data: bytes) -> tuple[int, str, list[str], np.ndarray, np.ndarray]:
        """(stamp ns, frame, the tracker's ids, track ids, [n, 6] positions and velocities) of a message."""
        fast = self._fast and fast_tracked_persons(data, False)
        if fast:
            sec, nsec, frame, _, payload = fast
            records = tracked_person_records(payload, False)
            values = np.stack([records[k] for k in ("px", "py", "pz", "vx", "vy", "vz")], 1).astype(np.float64)
            ids = records["id"].astype(np.int64)
            return sec * 1_000_000_000 + nsec, frame.lstrip("/"), [str(i) for i in ids.tolist()], ids, values
        msg = self._tracks.decode(data)
        rows = list(self.tracker.rows(msg))
        labels = [str(r[0]).strip() for r in rows]
        ids = np.array([r[0] if isinstance(r[0], (int, np.integer)) else _track_id(label, self._labels)
                        for r, label in zip(rows, labels)], np.int64)
        values = np.array([r[1:] for r in rows], np.float64).reshape(-1, 6)
        return stamp_ns(msg.header.stamp), msg.header.frame_id.lstrip("/"), labels, ids, values

    def _clock(self, seconds: float) -> float:
        """The learner's time of a stamp: shifted after a jump back (module docstring)."""
        t = seconds + self._shift
        if self._last is not None and t < self._last - JUMP_BACK_S:
            self.warn("time_jump", f"{self.topic}: time went back {self._last - t:.1f} s (a bag that loops?): "
                      "the stream goes on 1 s later, every track restarts")
            self._shift += self._last + JUMP_BACK_S - t
            t = self._last + JUMP_BACK_S
        self._last = t if self._last is None else max(self._last, t)
        return t
