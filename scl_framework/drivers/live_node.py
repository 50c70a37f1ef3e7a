"""``scl live``: the live learner as a ROS 2 node on DDS: a tracker's topic in, predictions, markers and status out.

In, from :class:`~scl_framework.sources.ros2_tracker.TrackerInput`: each tracker message, in the
map's frame, goes to :meth:`OnlineLearner.observe <scl_framework.drivers.online_learner.OnlineLearner.observe>`
and the map to ``set_map``. Out, for every frame the learner predicts for (one per 0.2 s: a faster
tracker's messages in between are skipped, as the learner reads them), stamped with the tracker
message's stamp and in its frame:

- **predictions** (``trajectory_msgs/MultiDOFJointTrajectory``, ``--predictions-topic``): one
  message for every tracked person: ``joint_names`` the tracker's ids, ``points[k]`` the predicted
  positions of all of them (``transforms[i].translation``) at ``time_from_start`` (k + 1) x 0.2 s,
  3 s ahead. A core ROS 2 type (common_interfaces, the same in every distribution since Foxy) that
  keeps the ids and times every point, so one message per frame carries every path a planner needs;
  ``nav_msgs/Path`` has no id and needs one message per person, and Autoware's ``PredictedObjects``
  changed its layout between releases.
- **markers** (``visualization_msgs/MarkerArray``, ``--markers-topic``): one orange LINE_LIST
  marker (``ns`` ``scl``, ``id`` 0, replaced frame by frame, lifetime 1 s) of every person's path,
  from where it is along its prediction: what RViz 2 draws.
- **status** (``std_msgs/String``, ``--status-topic``): JSON of :meth:`OnlineLearner.status` (the
  model that serves, each candidate's live error, the task, the last boundary) with ``time`` and
  ``tasks_learned``; once a second of stream time, and at once when the served model or the task changes.

Latency (:attr:`LiveNode.latency_ms`): from a tracker message's DDS source timestamp (its writer's
clock: this machine's, for a tracker on it) to the end of writing its predictions. They are written
as soon as the served model has predicted (``OnlineLearner.observe``'s ``served``), before the learner
aggregates the frame and the other candidates predict, and the node sets the process's GIL switch
interval to ``SWITCH_INTERVAL_S``.
"""
from __future__ import annotations

import json
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from scl_framework.core.frame import DT
from scl_framework.core.json_io import json_safe
from scl_framework.drivers.online_learner import OnlineLearner
from scl_framework.sources.ros2_tracker import TrackedFrame, TrackerInput
from scl_framework.sources.ros2_types import Participant, new, stamp, store

TRAJECTORY = "trajectory_msgs/msg/MultiDOFJointTrajectory"
MARKERS = "visualization_msgs/msg/MarkerArray"
STATUS = "std_msgs/msg/String"
STATUS_EVERY_S = 1.0
SWITCH_INTERVAL_S = 5e-4
"""The process's GIL switch interval while the node runs (Python's default: 5 ms): the adaptation
thread's Python code hands the GIL to the node within 0.5 ms of it asking (docs/performance.md)."""
ORANGE = (1.0, 0.5, 0.05, 1.0)
"""The adapted model's colour in the Foxglove scene, here too."""


@dataclass
class LiveTopics:
    """Where ``scl live`` publishes (the defaults of docs/cli-contract.md)."""

    predictions: str = "/scl/predictions"
    markers: str = "/scl/markers"
    status: str = "/scl/status"


class LiveNode:
    """``step()`` reads what arrived and publishes what the learner predicts; ``run(stop)`` steps until
    ``stop`` is set; ``finish()`` learns the task in progress and returns the run result."""

    def __init__(self, learner: OnlineLearner, participant: Participant, source: TrackerInput,
                 topics: LiveTopics = LiveTopics(), switch_interval_s: float | None = SWITCH_INTERVAL_S) -> None:
        if switch_interval_s is not None:
            sys.setswitchinterval(switch_interval_s)
        self.learner, self.source, self.topics, self.participant = learner, source, topics, participant
        self._predictions = participant.writer(topics.predictions, TRAJECTORY)
        self._markers = participant.writer(topics.markers, MARKERS)
        self._status = participant.writer(topics.status, STATUS)
        self.counts: Counter = Counter()
        self.latency_ms: deque[float] = deque(maxlen=100_000)
        self._map = None
        self._said: tuple[float, Any, Any] | None = None  # (time, serving, task) of the last status
        self._first: float | None = None
        self._last: float | None = None
        self._point = store().types["geometry_msgs/msg/Point"]
        self._pose = new("geometry_msgs/msg/Pose", orientation=new("geometry_msgs/msg/Quaternion", w=1.0))
        self._scale = new("geometry_msgs/msg/Vector3", x=0.05)
        self._color = new("std_msgs/msg/ColorRGBA", r=ORANGE[0], g=ORANGE[1], b=ORANGE[2], a=ORANGE[3])
        self._lifetime = new("builtin_interfaces/msg/Duration", sec=1)

    def run(self, stop: threading.Event, poll_s: float = 0.05) -> None:
        while not stop.is_set():
            self.step(poll_s)

    def step(self, timeout: float = 0.05) -> int:
        """Wait up to ``timeout`` s for messages, feed them to the learner, publish; frames heard."""
        frames = self.source.poll(timeout)
        if self.source.map is not None and self.source.map is not self._map:
            self._map = self.source.map
            self.learner.set_map(self._map)
        for frame in frames:
            self._observe(frame)
        return len(frames)

    def _observe(self, frame: TrackedFrame) -> None:
        self.counts["frames"] += 1
        published: list[tuple[list[int], np.ndarray]] = []
        self.learner.observe(frame.time, frame.ids, frame.positions, frame.velocities,
                             served=lambda futures: published.append(self._publish(frame, futures)))
        if not published:
            return  # not a frame the learner predicts for
        ids, paths = published[0]
        now = dict(zip(frame.ids.tolist(), frame.positions))
        header = new("std_msgs/msg/Header", stamp=stamp(frame.stamp_ns), frame_id=frame.frame)
        self._markers.write(self._marker_array(header, [now[i] for i in ids], paths))
        self.counts["markers_published"] += 1
        self._publish_status(frame.time)

    def _publish(self, frame: TrackedFrame, futures: dict[int, np.ndarray]) -> tuple[list[int], np.ndarray]:
        """Write the served predictions (called by the learner before it does anything else with the frame)."""
        self._first = frame.time if self._first is None else self._first
        self._last = frame.time
        labels = dict(zip(frame.ids.tolist(), frame.labels))
        ids = [i for i in frame.ids.tolist() if i in futures]
        paths = np.stack([futures[i] for i in ids]) if ids else np.zeros((0, self.learner.config.t_pred, 2))
        self._predictions.write(trajectory_cdr(frame.stamp_ns, frame.frame, [labels[i] for i in ids], paths))
        self.latency_ms.append((time.time_ns() - frame.sent_ns) * 1e-6)
        self.counts["predictions_published"] += 1
        return ids, paths

    def _marker_array(self, header: Any, now: list[np.ndarray], paths: np.ndarray) -> Any:
        """One LINE_LIST marker of every path (from where each person is), replaced frame by frame."""
        P, segments = self._point, []
        for start, path in zip(now, paths):
            line = np.vstack([np.asarray(start)[None, :2], path]).tolist()
            for (ax, ay), (bx, by) in zip(line[:-1], line[1:]):
                segments += (P(x=ax, y=ay, z=0.0), P(x=bx, y=by, z=0.0))
        marker = new("visualization_msgs/msg/Marker", header=header, ns="scl", id=0, type=5, action=0,
                     pose=self._pose, scale=self._scale, color=self._color, lifetime=self._lifetime, points=segments)
        return new(MARKERS, markers=[marker])

    def _publish_status(self, now: float) -> None:
        status = self.learner.status()
        key = (status["serving"], status["task"])
        if self._said is not None and now - self._said[0] < STATUS_EVERY_S and key == self._said[1:]:
            return
        self._said = (now, *key)
        body = {"time": round(now, 6), **status, "tasks_learned": self.learner.tasks_learned}
        self._status.write(new(STATUS, data=json.dumps(json_safe(body))))
        self.counts["status_published"] += 1

    def summary(self) -> dict[str, Any]:
        """The run result's ``live``: what was heard and published, the latency, every warning."""
        latency = np.asarray(self.latency_ms, np.float64)
        return {**{k: self.counts[k] for k in ("frames", "predictions_published", "markers_published",
                                                "status_published")},
                "tracks_topic": self.source.topic, "tracks_type": self.source.msgtype,
                "latency_ms": {"p50": float(np.percentile(latency, 50)) if len(latency) else None,
                               "p99": float(np.percentile(latency, 99)) if len(latency) else None, "n": len(latency)},
                "input": dict(self.source.counts), "warnings": dict(self.source.warn.counts)}

    def finish(self, detector: str) -> dict[str, Any]:
        """Learn the task in progress, end the run (checkpoint written, tracking run ended) and return
        its result: a task-free ``scl stream`` result's keys (``true_boundaries`` empty: a live stream
        knows none) and ``live`` (:meth:`summary`)."""
        learner = self.learner
        learner.end_task()
        learner.wait()
        stream_s = 0.0 if self._first is None else round(self._last + DT - self._first, 6)
        return learner.close(extra={
            "boundary_detector": detector, "true_boundaries": [], "boundary_scores": None,
            "adapt_every": learner._adapt_every, "stream_s": stream_s,
            "timing": {"adapt_s": list(learner.adapt_s), "task_s": learner.task_length,
                       "eval_s": learner.session.trainer.eval_s},
            "data_stats": dict(learner.stats), "live": self.summary()})


def trajectory_cdr(stamp_ns: int, frame: str, names: list[str], paths: np.ndarray, dt: float = DT) -> bytes:
    """The predictions message (module docstring) as CDR, written directly: ``paths`` [n, H, 2] of
    the persons ``names``, point k at (k + 1) ``dt``. Built here because a rosbags or cyclonedds
    object per position (n x H of them) cost milliseconds a frame; the tests read it back with rosbags."""
    out = Cdr()
    out.u32(stamp_ns // 1_000_000_000, signed=True)
    out.u32(stamp_ns % 1_000_000_000)
    out.string(frame)
    out.u32(len(names))
    for name in names:
        out.string(name)
    n, horizon = paths.shape[0], paths.shape[1]
    out.u32(horizon)
    poses = np.zeros((n, 7))
    poses[:, 6] = 1.0  # the identity rotation
    for k in range(horizon):
        poses[:, :2] = paths[:, k]
        out.u32(n)
        out.doubles(poses)
        out.u32(0)  # velocities
        out.u32(0)  # accelerations
        ahead = round((k + 1) * dt * 1e9)
        out.u32(ahead // 1_000_000_000, signed=True)
        out.u32(ahead % 1_000_000_000)
    return out.bytes()


class Cdr:
    """Little-endian plain CDR (XCDR1) written field by field, each aligned as the encoding aligns it."""

    def __init__(self) -> None:
        self._parts: list[bytes] = [b"\x00\x01\x00\x00"]
        self._size = 0

    def _put(self, data: bytes, align: int) -> None:
        pad = -self._size % align
        if pad:
            self._parts.append(b"\0" * pad)
        self._parts.append(data)
        self._size += pad + len(data)

    def u32(self, value: int, signed: bool = False) -> None:
        self._put(int(value).to_bytes(4, "little", signed=signed), 4)

    def string(self, text: str) -> None:
        data = text.encode() + b"\0"
        self.u32(len(data))
        self._put(data, 1)

    def doubles(self, values: np.ndarray) -> None:
        if values.size:
            self._put(np.ascontiguousarray(values, "<f8").tobytes(), 8)

    def bytes(self) -> bytes:
        return b"".join(self._parts)
