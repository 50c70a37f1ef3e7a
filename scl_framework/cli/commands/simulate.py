"""``scl simulate``: run one environment and write its tracks and map, the files ``scl stream`` reads."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from scl_framework.core import registry
from scl_framework.core.errors import UserError
from scl_framework.core.frame import DT
from scl_framework.core.maps import save_ros_map
from scl_framework.sources.simulation.sensor import Sensor
from scl_framework.sources.track_csv import write_tracks_csv

def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "simulate", help="simulate an environment; write DIR/tracks.csv and DIR/map.yaml + map.png",
        description="Simulate one environment and write DIR/tracks.csv (time,id,x,y,vx,vy every 0.2 s) "
                    "and its occupancy map as DIR/map.yaml + DIR/map.png (ROS map_server).")
    parser.add_argument("--env", required=True, help="environment name (see `scl list`)")
    parser.add_argument("--agents", type=int, default=None, help="number of pedestrians (default: the environment's)")
    parser.add_argument("--duration", type=float, default=200.0, help="simulated seconds (default: 200)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--plot", action="store_true", help="also draw the map with the trajectories to DIR/trajectories.png")
    sensor = parser.add_argument_group("sensor realism (off by default)")
    sensor.add_argument("--position-noise", type=float, default=0.0, help="position noise std in m")
    sensor.add_argument("--velocity-noise", type=float, default=0.0, help="velocity noise std in m/s")
    sensor.add_argument("--loss-rate", type=float, default=0.0,
                        help="track losses per track per second (re-acquired under a new id)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.agents is not None and args.agents < 1:
        raise UserError(f"--agents must be at least 1, got {args.agents}")
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise UserError(f"--duration must be a positive number of seconds, got {args.duration}")
    from tqdm import tqdm

    sensor = Sensor(args.position_noise, args.velocity_noise, args.loss_rate)
    environment = registry.get("environments", args.env)(agents=args.agents, seed=args.seed)
    # the sensor wraps the stream here (not an environment option), so plugin environments get it too
    frames = environment.frames(args.duration)
    if not sensor.perfect:
        frames = sensor.observe(frames, args.seed)
    frames = tqdm(frames, total=round(args.duration / DT), unit="frame", desc=f"simulate {args.env}",
                  disable=None, leave=False)
    if args.plot:
        frames = list(frames)
    rows = write_tracks_csv(frames, args.out / "tracks.csv")
    save_ros_map(environment.occupancy, args.out / "map.yaml")
    written = [args.out / "tracks.csv", args.out / "map.yaml", args.out / "map.png"]
    if args.plot:
        from scl_framework.sources.simulation.plot import plot_trajectories

        written.append(plot_trajectories(frames, environment.occupancy, args.out / "trajectories.png",
                                         title=f"{args.env}: {args.duration:g} s, seed {args.seed}"))
    print(f"{args.env}: {rows} rows over {args.duration:g} s; wrote {', '.join(str(p) for p in written)}")
    return 0
