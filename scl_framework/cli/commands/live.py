"""``scl live``: the framework as a ROS 2 node over DDS (no ROS install): a tracker's topic in,
predictions, markers and status out, learning all along (docs/robot.md)."""
from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path

from scl_framework.cli.commands._common import write_json
from scl_framework.cli.commands.stream import add_learner_flags
from scl_framework.cli.options import plugin_options
from scl_framework.core.errors import UserError


def register(subparsers) -> None:
    parser = subparsers.add_parser("live", help="a ROS 2 node on DDS: learn from a tracker topic, publish predictions")
    parser.add_argument("--tracks-topic", help="the tracker topic (default: the one topic of a supported tracker type "
                        "on the domain)")
    parser.add_argument("--map-topic", default="/map", help="the nav_msgs/OccupancyGrid topic, transient local as "
                        "map_server publishes it (default /map)")
    parser.add_argument("--domain-id", type=int, help="DDS domain (default: ROS_DOMAIN_ID, else 0)")
    parser.add_argument("--predictions-topic", default="/scl/predictions",
                        help="trajectory_msgs/MultiDOFJointTrajectory: each person's 3 s path (default /scl/predictions)")
    parser.add_argument("--markers-topic", default="/scl/markers",
                        help="visualization_msgs/MarkerArray for RViz 2 (default /scl/markers)")
    parser.add_argument("--status-topic", default="/scl/status",
                        help="std_msgs/String, JSON: the model that serves, live errors, task, last boundary "
                             "(default /scl/status)")
    parser.add_argument("--serve", choices=["best", "adapted"], default="best",
                        help="best (default): serve whichever of the adapted model, the pre-trained one and constant "
                             "velocity has the lowest live error; adapted: always the adapted model (docs/serving.md)")
    add_learner_flags(parser, "live")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.core import numerics
    from scl_framework.drivers.live_node import LiveNode, LiveTopics
    from scl_framework.sources.ros2_discovery import tracker_topic
    from scl_framework.sources.ros2_tracker import TrackerInput
    from scl_framework.sources.ros2_types import Participant

    numerics.prepare(args.device, args.precision)
    if not 0 < args.val_fraction < 1:
        raise UserError(f"--val-fraction must be in (0, 1), got {args.val_fraction}")
    participant = Participant(args.domain_id)
    stop = threading.Event()
    _stop_on_signals(stop)  # from here a Ctrl-C ends the run cleanly, also while it starts
    learner, checkpoint = _learner(args)
    try:
        print(f"scl live: {learner.config.predictor} / {learner.config.strategy} on DDS domain "
              f"{participant.domain_id}, looking for the tracker topic", flush=True)
        topic, msgtype = tracker_topic(participant.domain_id, args.tracks_topic, stopped=stop.is_set)
        node = LiveNode(learner, participant, TrackerInput(participant, topic, msgtype, args.map_topic),
                        LiveTopics(args.predictions_topic, args.markers_topic, args.status_topic))
        print(f"scl live: {topic} ({msgtype}) in, {args.predictions_topic}, {args.markers_topic}, "
              f"{args.status_topic} out; serving {args.serve}, checkpoint {checkpoint} (Ctrl-C ends)", flush=True)
        node.run(stop)
        result = node.finish(args.boundaries)
    except BaseException as exc:
        learner.close(exc)
        raise
    write_json(args.json_out, result)
    live = result["live"]
    print(f"scl live: {result.get('tasks_learned', 0)} tasks learned from {live['frames']} tracker messages, "
          f"{live['predictions_published']} predictions published (latency p50 {_ms(live['latency_ms']['p50'])}, "
          f"p99 {_ms(live['latency_ms']['p99'])})" + (f"; MLflow run {result['mlflow_run_id']}"
                                                       if result.get("mlflow_run_id") else ""))
    return 0


def _ms(value) -> str:
    return "-" if value is None else f"{value:.1f} ms"


def _learner(args):
    """The live learner of the flags, and its checkpoint file (named by what the run is, so that
    ``--resume`` finds it; without ``--resume`` an old one of the same run is replaced)."""
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.online_learner import OnlineLearner
    from scl_framework.drivers.session import fingerprint
    from scl_framework.learning.boundary_factory import DEFAULT_MAX_TASK_S, DEFAULT_MIN_TASK_S

    config = RunConfig.resolve(args.config, predictor=args.predictor, strategy=args.strategy, tasks=["live"],
                               seed=args.seed, budget=args.budget, device=args.device, precision=args.precision,
                               train={"eval_every": args.eval_every, "eval_sets": args.eval_sets},
                               task_length=args.task_length)
    bounds = (DEFAULT_MIN_TASK_S if args.min_task_length is None else args.min_task_length,
              DEFAULT_MAX_TASK_S if args.max_task_length is None else args.max_task_length)
    adapt_every = 30.0 if args.adapt_every is None else args.adapt_every
    identity = [args.tracks_topic, args.boundaries, adapt_every, *bounds, args.val_fraction, args.val_stride]
    checkpoint = Path(args.checkpoint_dir) / f"live-{fingerprint(config.flat(), identity)}.pt"
    if not args.resume and checkpoint.exists():
        print(f"scl live: starting afresh (no --resume): {checkpoint} is replaced", file=sys.stderr)
        checkpoint.unlink()
    learner = OnlineLearner(config, checkpoint=checkpoint, boundaries=args.boundaries, min_task_length=bounds[0],
                            max_task_length=bounds[1], adapt_every=adapt_every, serve=args.serve,
                            val_fraction=args.val_fraction, val_stride=args.val_stride,
                            plugin_options=plugin_options(args))
    return learner, checkpoint


def _stop_on_signals(stop: threading.Event) -> None:
    """SIGINT and SIGTERM end the stream (the task in progress is learned, the checkpoint and the
    result written); a second one stops at once."""
    def handler(signum, frame) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        print("scl live: stopping: learning the task in progress, then the checkpoint and the result "
              "(again to stop at once)", file=sys.stderr, flush=True)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
