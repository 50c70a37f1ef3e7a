"""``scl play FILE --ros2``: a ROS bag, or a tracks CSV with its map, published onto DDS at the recorded
rate, so that ``scl live`` (or any ROS 2 node) can be tried without a robot (docs/robot.md)."""
from __future__ import annotations

from pathlib import Path

from scl_framework.core.errors import UserError


def register(subparsers) -> None:
    parser = subparsers.add_parser("play", help="publish a ROS bag, or a tracks CSV with its map, onto DDS as ROS 2 "
                                   "topics at the recorded rate")
    parser.add_argument("file", help="a ROS 1 .bag, a ROS 2 bag folder, a .db3 / .mcap file, or a tracks CSV "
                        "(time,id,x,y[,vx,vy], as scl simulate writes)")
    parser.add_argument("--ros2", action="store_true", help="publish onto DDS as ROS 2 topics (the output there is)")
    parser.add_argument("--map", help="with a CSV: its map_server YAML, published on /map (transient local)")
    parser.add_argument("--tracks-topic", help="with a bag: the tracker topic (default: the one of a supported type)")
    parser.add_argument("--map-topic", help="with a bag: the OccupancyGrid topic (default: the one, or /map)")
    parser.add_argument("--rate", type=float, default=1.0, help="times the recorded speed (default 1)")
    parser.add_argument("--loop", action="store_true", help="play again from the start when it ends, until Ctrl-C")
    parser.add_argument("--domain-id", type=int, help="DDS domain (default: ROS_DOMAIN_ID, else 0)")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.sources.ros2_play import bag_messages, csv_messages, play
    from scl_framework.sources.ros2_types import Participant

    if not args.ros2:
        raise UserError("say where to play: --ros2 (DDS, as ROS 2 topics)")
    path = Path(args.file)
    if path.suffix == ".csv":
        if args.tracks_topic or args.map_topic:
            raise UserError("--tracks-topic and --map-topic are for bags; a CSV is published on /tracked_persons")
        if not path.is_file():
            raise FileNotFoundError(f"{path}: tracks file not found")
        messages = csv_messages(path, args.map)
    else:
        if args.map:
            raise UserError("--map is for a tracks CSV; a bag carries its map")
        messages = bag_messages(path, args.tracks_topic, args.map_topic)
    participant = Participant(args.domain_id)
    topics = sorted({topic for _, topic, _, _ in messages})
    seconds = (messages[-1][0] - messages[0][0]) * 1e-9 if messages else 0.0
    print(f"scl play: {len(messages)} messages on {', '.join(topics)} ({seconds:.1f} s) to DDS domain "
          f"{participant.domain_id} at {args.rate:g}x{', looping' if args.loop else ''}", flush=True)
    written = play(messages, participant, args.rate, args.loop, restamp=path.suffix == ".csv")
    print(f"scl play: {written} messages written", flush=True)
    return 0
