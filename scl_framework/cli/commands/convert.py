"""``scl convert``: a ROS bag's tracker topic and map -> ``tracks.csv`` and a map_server map."""
from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "convert", help="convert a ROS bag to DIR/tracks.csv and DIR/map.yaml + map.png",
        description="Read a ROS 1 .bag, a ROS 2 bag folder (db3 or MCAP) or a bare .db3/.mcap file and write "
                    "DIR/tracks.csv (time,id,x,y,vx,vy on the 0.2 s grid, in the map's frame) and, where the bag "
                    "has an OccupancyGrid, DIR/map.yaml + DIR/map.png (docs/recorded-streams.md).")
    parser.add_argument("bag", type=Path, help="the bag: a .bag file, a ROS 2 bag folder, or a .db3 / .mcap file")
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--tracks-topic", help="the tracker topic (default: the one topic of a supported type)")
    parser.add_argument("--map-topic", help="the nav_msgs/OccupancyGrid topic (default: the one such topic, or /map)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from scl_framework.core.maps import save_ros_map
    from scl_framework.sources.bag import read_bag
    from scl_framework.sources.track_csv import write_tracks_csv

    recording, rows = read_bag(args.bag, args.tracks_topic, args.map_topic)  # everything read before writing
    tracks = args.out / "tracks.csv"
    written = write_tracks_csv(recording.frames, tracks)
    files = [tracks]
    if rows.occupancy is not None:
        files.append(save_ros_map(rows.occupancy, args.out / "map.yaml"))
        files.append(files[-1].with_suffix(".png"))
    where = f"frame {rows.frame}" if rows.frame else "the tracker's frame"
    print(f"{args.bag}: {rows.topic} ({rows.msgtype}), {written} rows in {where}"
          + (f", map from {rows.map_topic}" if rows.map_topic else ", no map") + f"; wrote {', '.join(map(str, files))}")
    return 0
