"""Which topics a DDS domain has, and of which ROS 2 types: the tracker topic of ``scl live``.

The publications are read from DDS's builtin ``DCPSPublication`` topic by a child process
(``python -m scl_framework.sources.ros2_discovery DOMAIN``), which prints one JSON line per
publication it discovers and ends when its parent closes its stdin. A child, because the binding's
reader of the builtin topics crashed once on this machine (cyclonedds 11.0.1, while ``cyclonedds
ls``, which reads them too, ran): a crash there costs the probe, never the node.

The tracker topic is chosen as the bag reader chooses it
(:func:`~scl_framework.sources.bag.choose_topics`): the one topic of a supported tracker type
(:data:`~scl_framework.sources.bag_types.TRACKER_TYPES`), or the one named, whose type must be one.
"""
from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
from typing import Callable

from scl_framework.core.errors import UserError
from scl_framework.sources.bag_types import TRACKER_TYPES
from scl_framework.sources.ros2_types import ros_topic, ros_type_name

GRACE_S = 1.0
"""Seconds to wait for more candidates once the first tracker topic is seen."""


def probe(domain: int) -> None:
    """The child: print ``{"topic": ..., "type": ...}`` for every publication discovered on ``domain``."""
    from cyclonedds import builtin, core

    from scl_framework.sources.ros2_types import Participant

    threading.Thread(target=lambda: (sys.stdin.read(), _exit()), daemon=True).start()  # the parent is gone
    joined = Participant(domain)  # kept: its domain lives with it
    reader = builtin.BuiltinDataReader(joined.participant, builtin.BuiltinTopicDcpsPublication)
    condition = core.ReadCondition(reader, core.SampleState.NotRead | core.ViewState.Any | core.InstanceState.Alive)
    seen = set()
    while True:
        for sample in reader.take(N=50, condition=condition):
            topic, kind = ros_topic(sample.topic_name), ros_type_name(sample.type_name)
            if topic and kind and (topic, kind) not in seen:
                seen.add((topic, kind))
                print(json.dumps({"topic": topic, "type": kind}), flush=True)
        time.sleep(0.05)


def _exit() -> None:
    import os

    os._exit(0)


def tracker_topic(domain: int, topic: str | None = None, timeout: float | None = None,
                  say: Callable[[str], None] = print, stopped: Callable[[], bool] = lambda: False) -> tuple[str, str]:
    """(topic, ROS 2 type) of the tracker on ``domain`` (module docstring); waits for it to appear,
    saying so once (``timeout`` seconds at most; None: as long as it takes, or until ``stopped()``)."""
    child = subprocess.Popen([sys.executable, "-m", "scl_framework.sources.ros2_discovery", str(domain)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in child.stdout] and None, daemon=True).start()
    seen: dict[str, str] = {}
    wanted = f"{topic}" if topic else f"a topic of a supported tracker type ({', '.join(TRACKER_TYPES)})"
    started, first, said = time.monotonic(), None, False
    try:
        while True:
            now = time.monotonic()
            found = _choice(seen, topic, first is not None and now - first >= GRACE_S)
            if found:
                return found
            if topic is None and first is None and any(t in TRACKER_TYPES for t in seen.values()):
                first = now
            if stopped():
                raise UserError(f"stopped before {wanted} appeared on DDS domain {domain}")
            if timeout is not None and now - started > timeout:
                raise UserError(f"no {wanted} on DDS domain {domain} within {timeout:g} s; "
                                f"it has {_listing(seen)}")
            if not said and now - started > 2.0:
                say(f"scl live: waiting for {wanted} on DDS domain {domain}")
                said = True
            if child.poll() is not None and lines.empty():
                raise UserError(f"the DDS discovery probe ended (exit {child.returncode}); name the tracker "
                                "topic with --tracks-topic and see that the domain's settings are valid")
            try:
                entry = json.loads(lines.get(timeout=0.1))
                seen[entry["topic"]] = entry["type"]
            except queue.Empty:
                pass
    finally:
        child.stdin.close()
        child.terminate()
        child.wait(5)


def _choice(seen: dict[str, str], topic: str | None, settled: bool) -> tuple[str, str] | None:
    """The chosen (topic, type) once it can be told, else None; a one-line error for a named topic of
    another type or several candidates."""
    if topic is not None:
        if topic not in seen:
            return None
        if seen[topic] not in TRACKER_TYPES:
            raise UserError(f"topic {topic} has message type {seen[topic]}, which is no supported tracker type "
                            f"({', '.join(TRACKER_TYPES)})")
        return topic, seen[topic]
    candidates = sorted(t for t, kind in seen.items() if kind in TRACKER_TYPES)
    if not settled or not candidates:
        return None
    if len(candidates) > 1:
        raise UserError("several tracker topics: " + ", ".join(f"{t} ({seen[t]})" for t in candidates)
                        + "; choose one with --tracks-topic")
    return candidates[0], seen[candidates[0]]


def _listing(seen: dict[str, str]) -> str:
    return ", ".join(f"{t} ({kind})" for t, kind in sorted(seen.items())) or "no topics"


if __name__ == "__main__":
    probe(int(sys.argv[1]))
