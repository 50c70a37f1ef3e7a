"""How fast ``scl live`` answers: from a tracker message's arrival to its predictions' publication, and
the node's CPU share, with 20 pedestrians at 20 Hz while an adaptation runs.

A child process publishes ``spencer_tracking_msgs/TrackedPersons`` at 20 Hz (the synthetic
environment's 0.2 s steps, interpolated to 0.05 s; in the map frame, stamped with the wall clock)
onto a DDS domain of its own, on the loopback interface only. The node
(:class:`~scl_framework.drivers.live_node.LiveNode` around an ``OnlineLearner`` as ``scl live`` builds
it: serving ``best``, a held-out fifth, the paper's model with random weights: latency does not
depend on their values) runs in this process. After 8 s an adaptation starts whose budget outlasts
the measurement (sized as :mod:`~scl_framework.experiments.bench_latency` sizes it), and each round
measures ``round_s`` seconds of stream inside it:

- ``live_latency_p50_ms`` / ``live_latency_p99_ms``: per prediction, from the tracker message's DDS
  source timestamp to the end of writing its predictions (``LiveNode.latency_ms``): receiving,
  decoding, the learner's frame, publishing. One message in four is predicted for (the learner reads
  a 20 Hz tracker at 5 Hz); the other three are read and skipped.
- ``live_cpu_share``: the process's CPU time less the adaptation thread's, over wall time: the share
  of one core the node takes to receive, predict and publish at that load (Cyclone DDS's own threads
  included), whatever the adaptation takes beside it.

On a machine whose cores other jobs hold, the node gets less than the CPU it needs and the latency
grows with its queue; ``cpu_ms_per_message`` (the node's CPU per tracker message) and
``messages_per_s`` (how many it got through) say what it would need and whether it kept up.
"""
from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
import time

import numpy as np

from scl_framework.core.frame import DT
from scl_framework.sources.environment import build_environment

RATE_HZ = 20.0
PEDESTRIANS = 20
WARMUP_S = 8.0
TOPIC = "/tracked_persons"
TYPE = "spencer_tracking_msgs/msg/TrackedPersons"


def live_latency(quick: bool = False, predictor: str = "lstm_grid", rounds: int | None = None,
                 round_s: float | None = None) -> dict[str, list[float]]:
    """``{"live_latency_p50_ms": [...], "live_latency_p99_ms": [...], "live_cpu_share": [...]}``, one
    value per round (module docstring; quick: 2 rounds of 10 s, else 3 of 20 s), and beside them
    ``cpu_ms_per_message`` and ``messages_per_s`` (how many the node got through: 20 if it kept up)."""
    rounds, round_s = rounds or (2 if quick else 3), round_s or (10.0 if quick else 20.0)
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(random.randint(1, 232))}
    env.pop("CYCLONEDDS_URI", None)
    seconds = WARMUP_S + rounds * round_s + 5.0
    node, learner = _node(predictor, env, seconds)
    child = subprocess.Popen([sys.executable, "-m", "scl_framework.experiments.bench_live", env["ROS_DOMAIN_ID"],
                              str(seconds)], env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    try:
        return _measure(node, learner, rounds, round_s, child)
    finally:
        child.kill()
        child.wait()
        learner.close()


def _node(predictor: str, env: dict[str, str], seconds: float):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.live_node import LiveNode
    from scl_framework.drivers.online_learner import OnlineLearner
    from scl_framework.experiments.bench_latency import _steps_outlasting
    from scl_framework.learning.trainer import TrainConfig
    from scl_framework.sources.ros2_tracker import TrackerInput
    from scl_framework.sources.ros2_types import Participant

    options = {"checkpoint": None} if predictor == "lstm_grid" else {}
    warmup = list(build_environment("synthetic", agents=PEDESTRIANS, seed=0).frames(WARMUP_S))
    steps = _steps_outlasting(seconds, predictor, options, warmup)
    config = RunConfig(predictor=predictor, predictor_options=options, task_length=math.inf,
                       train=TrainConfig(steps=steps, eval_every=0), plugins=[])
    learner = OnlineLearner(config, serve="best", val_fraction=0.2)
    participant = Participant(env=env)
    return LiveNode(learner, participant, TrackerInput(participant, TOPIC, TYPE)), learner


def _measure(node, learner, rounds: int, round_s: float, child: subprocess.Popen) -> dict[str, list[float]]:
    deadline = time.monotonic() + 300
    while node.counts["frames"] == 0:  # the publisher has started
        node.step(0.1)
        if time.monotonic() > deadline or child.poll() is not None:
            raise RuntimeError(f"the bench's tracker never arrived (publisher exit {child.poll()})")
    while node.counts["predictions_published"] < WARMUP_S / DT:  # 8 s of frames: examples to adapt on
        node.step(0.05)
    learner.end_task()  # the adaptation the rounds run inside
    while not learner.adapting:
        node.step(0.01)
    worker = next(iter(learner._worker._threads))
    clock = time.pthread_getcpuclockid(worker.ident)
    out: dict[str, list[float]] = {"live_latency_p50_ms": [], "live_latency_p99_ms": [], "live_cpu_share": [],
                                   "cpu_ms_per_message": [], "messages_per_s": []}
    for _ in range(rounds):
        node.latency_ms.clear()
        wall, cpu, trained = time.monotonic(), time.process_time(), time.clock_gettime(clock)
        heard = node.counts["frames"]
        while time.monotonic() - wall < round_s:
            node.step(0.05)
        elapsed, heard = time.monotonic() - wall, node.counts["frames"] - heard
        share = (time.process_time() - cpu - (time.clock_gettime(clock) - trained)) / elapsed
        out["cpu_ms_per_message"].append(share * elapsed / max(heard, 1) * 1e3)
        out["messages_per_s"].append(heard / elapsed)
        if not learner.adapting:
            raise RuntimeError("the adaptation ended before the measurement did")
        latency = np.asarray(node.latency_ms)
        out["live_latency_p50_ms"].append(float(np.percentile(latency, 50)))
        out["live_latency_p99_ms"].append(float(np.percentile(latency, 99)))
        out["live_cpu_share"].append(float(share))
    return out


def publish(domain: int, seconds: float) -> None:
    """The child: 20 pedestrians at 20 Hz for ``seconds`` on ``domain`` (module docstring)."""
    from scl_framework.sources.ros2_types import Participant, new, stamp, store

    participant = Participant(domain)
    writer = participant.writer(TOPIC, TYPE)
    frames = list(build_environment("synthetic", agents=PEDESTRIANS, seed=0).frames(seconds + 1.0))
    while not writer.matched():
        time.sleep(0.05)
    time.sleep(1.0)  # the reader knows the writer too
    step, begin = 1.0 / RATE_HZ, time.time_ns()
    person = store().types["spencer_tracking_msgs/msg/TrackedPerson"]
    for k in range(int(seconds * RATE_HZ)):
        t = k * step
        a, b = frames[int(t / DT)], frames[min(int(t / DT) + 1, len(frames) - 1)]
        w = t / DT - int(t / DT)
        positions = a.positions * (1 - w) + b.positions * w  # the synthetic crowd keeps its ids and order
        tracks = [person(track_id=int(i), is_occluded=False, is_matched=True, detection_id=int(i),
                         age=new("builtin_interfaces/msg/Duration"),
                         pose=new("geometry_msgs/msg/PoseWithCovariance", pose=new(
                             "geometry_msgs/msg/Pose", position=new("geometry_msgs/msg/Point", x=float(x), y=float(y)),
                             orientation=new("geometry_msgs/msg/Quaternion", w=1.0))),
                         twist=new("geometry_msgs/msg/TwistWithCovariance", twist=new(
                             "geometry_msgs/msg/Twist", linear=new("geometry_msgs/msg/Vector3", x=float(vx), y=float(vy)))))
                  for i, (x, y), (vx, vy) in zip(a.ids, positions, a.velocities)]
        due = begin + int(t * 1e9)
        writer.write(new(TYPE, header=new("std_msgs/msg/Header", stamp=stamp(due), frame_id="map"), tracks=tracks))
        time.sleep(max(0.0, (due + int(step * 1e9) - time.time_ns()) * 1e-9))


if __name__ == "__main__":
    if len(sys.argv) == 3:
        publish(int(sys.argv[1]), float(sys.argv[2]))
    else:
        print(json.dumps(live_latency(quick=True, predictor=sys.argv[1] if len(sys.argv) > 1 else "lstm_grid")))
