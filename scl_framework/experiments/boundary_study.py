"""The task-free evaluation: environments back to back with known boundaries, detected vs true vs fixed.

For each seed, ``scl simulate`` streams of ``duration`` seconds of every
environment are written once (``OUT/streams/s<seed>/<env>/tracks.csv`` + map);
for each task order of the reproduction (``experiments.grid.ORDERS``) they play
back to back (``scl stream --boundaries ...``'s driver,
:func:`scl_framework.drivers.task_free.run_task_free`) under three boundary
modes:

- ``detected``: the detector (default ``error-drift``) ends the tasks;
- ``true``: an oracle ends them exactly where each environment begins;
- ``fixed``: a cut every ``--fixed-length`` seconds (default 200, the paper's T).

Every mode learns with the same ``adapt_every`` interim adaptations and
reports the same environment-level matrix, so forgotten / seq-end ADE, bwt and
fwt compare across modes. Detection delay (s), missed boundaries and false
alarms per hour are scored for the ``detected`` mode. Each file's examples are
aggregated once and reused by every run (an in-memory cache).

Writes ``OUT/boundary_study.json`` (every run's summary), ``OUT/boundary_table.md``,
``OUT/boundary_signal.png`` (the first ``detected`` run of the last strategy) and
``OUT/signals/*.json`` (every run's window-by-window signal, to replay other detector
settings open loop).
Run ``python -m scl_framework.experiments.boundary_study --help``; docs/boundaries.md.
Studies run side by side (one process per core, each with some orders) are joined
with ``--merge A/boundary_study.json,B/boundary_study.json``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from pathlib import Path
from typing import Any, Sequence

import torch

from scl_framework.core.config import RunConfig
from scl_framework.core.maps import save_ros_map
from scl_framework.drivers.task_free import run_task_free
from scl_framework.experiments.boundary_plot import plot_boundaries
from scl_framework.experiments.grid import ORDERS
from scl_framework.learning.boundary import Observation
from scl_framework.learning.boundary_factory import DEFAULT_MAX_TASK_S, DEFAULT_MIN_TASK_S, Bounded, build_detector
from scl_framework.pipeline.example_cache import ExampleCache
from scl_framework.sources.environment import build_environment
from scl_framework.sources.recorded import recorded_tasks
from scl_framework.sources.track_csv import write_tracks_csv

MODES = ("detected", "true", "fixed")


class TrueBoundaries:
    """The oracle of the ``true`` mode: a boundary at the first window of each environment after the first."""

    def __init__(self, times: Sequence[float]) -> None:
        self.times = sorted(times)
        self.next = 0

    def observe(self, observation: Observation) -> bool:
        if self.next < len(self.times) and observation.time >= self.times[self.next] - 1e-6:
            self.next += 1
            return True
        return False

    def reset(self) -> None:
        """The oracle keeps its place in the stream."""

    def state_dict(self) -> dict[str, Any]:
        return {"next": self.next}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.next = state["next"]


def simulate_streams(out: Path, envs: Sequence[str], seed: int, duration: float, agents: int | None) -> dict[str, Path]:
    """``scl simulate``'s files for each environment (written once; reused when present)."""
    paths = {}
    for env in envs:
        folder = out / "streams" / f"s{seed}" / env
        if not (folder / "tracks.csv").is_file():
            environment = build_environment(env, seed=seed, **({"agents": agents} if agents else {}))
            write_tracks_csv(environment.frames(duration), folder / "tracks.csv")
            save_ros_map(environment.occupancy, folder / "map.yaml")
        paths[env] = folder
    return paths


def run_study(out: Path, seeds: Sequence[int], orders: Sequence[Sequence[str]], strategies: Sequence[str],
              predictor: str, detector: str, duration: float, agents: int | None, adapt_every: float,
              fixed_length: float, modes: Sequence[str] = MODES, budget: str = "quick",
              detector_options: dict[str, dict[str, Any]] | None = None,
              min_task_s: float = DEFAULT_MIN_TASK_S) -> list[dict[str, Any]]:
    """Every seed x order x strategy x mode; returns one summary row per run (see module docstring)."""
    out.mkdir(parents=True, exist_ok=True)
    envs = sorted({env for order in orders for env in order})
    cache = ExampleCache()
    rows: list[dict[str, Any]] = []
    figure_done = False
    for seed in seeds:
        files = simulate_streams(out, envs, seed, duration, agents)
        for order in orders:
            tracks = [files[env] / "tracks.csv" for env in order]
            maps = [files[env] / "map.yaml" for env in order]
            segments, _ = recorded_tasks(tracks, maps)
            segments = [dataclasses.replace(task, key=f"{path.resolve()}|{path.stat().st_mtime_ns}")
                        for task, path in zip(segments, tracks)]
            for strategy in strategies:
                for mode in modes:
                    config = RunConfig.resolve(predictor=predictor, strategy=strategy, tasks=list(order), seed=seed,
                                               budget=budget, task_length=fixed_length, plugins=[])
                    if mode == "detected":
                        boundary = build_detector(detector, {"task_length": fixed_length}, detector_options,
                                                  min_task_s, DEFAULT_MAX_TASK_S)
                        name = detector
                    elif mode == "true":
                        spans = [_train_span(task) for task in segments]
                        boundary = Bounded(TrueBoundaries([sum(spans[:i]) for i in range(1, len(spans))]), 0.0, None)
                        name = "true"
                    else:
                        boundary = build_detector("fixed", {"task_length": fixed_length}, None, 0.0, None)
                        name = f"fixed {fixed_length:g} s"
                    started = time.perf_counter()
                    outcome = run_task_free(config, segments, boundary, name, adapt_every, cache=cache)
                    result = outcome.result
                    rows.append({"seed": seed, "order": ",".join(order), "strategy": strategy, "mode": mode,
                                 "boundaries": result["boundaries"], "true_boundaries": result["true_boundaries"],
                                 **result["boundary_scores"],
                                 **{k: result[k] for k in ("forgotten_ade", "seq_end_ade", "bwt", "fwt", "stream_s")},
                                 "wall_s": round(time.perf_counter() - started, 1)})
                    signal = out / "signals" / f"s{seed}-{'-'.join(order)}-{strategy}-{mode}.json"
                    signal.parent.mkdir(parents=True, exist_ok=True)
                    signal.write_text(json.dumps(dataclasses.asdict(outcome.signal)))  # to replay detector settings
                    print(json.dumps({k: rows[-1][k] for k in ("seed", "order", "strategy", "mode", "boundaries",
                                                                 "forgotten_ade", "seq_end_ade", "wall_s")}),
                          flush=True)
                    if mode == "detected" and not figure_done and strategy == strategies[-1]:
                        plot_boundaries(outcome.signal, result["true_boundaries"], out / "boundary_signal.png",
                                        title=f"{detector}: {strategy}, {predictor}, seed {seed}", labels=order)
                        figure_done = True
    (out / "boundary_study.json").write_text(json.dumps(rows, indent=1))
    (out / "boundary_table.md").write_text(table(rows))
    return rows


def replay(signal: dict[str, Any], spec: str, options: dict[str, dict[str, Any]] | None = None,
           min_task_s: float = DEFAULT_MIN_TASK_S) -> list[float]:
    """Open loop: the boundaries ``spec`` would report on a saved signal (``signals/*.json``).

    Open loop means the signal stays the one recorded: a real run would consolidate at each
    detection and see another error afterwards; for a first detection the two agree."""
    detector = build_detector(spec, {}, options, min_task_s, DEFAULT_MAX_TASK_S)
    start, found = 0.0, []
    for t, error, change in zip(signal["time"], signal["error"], signal["map_change"]):
        finite = error is not None and error == error
        if detector.observe(Observation(t, round(t - start, 6), error if finite else float("nan"), change,
                                        3 if finite else 0)):
            found.append(t)
            start = t
            detector.reset()
    return found


def _train_span(task) -> float:
    frames = list(task.train_frames())
    return round(frames[-1].time - frames[0].time + 0.2, 6)


def _mean(values: Sequence[float]) -> str:
    values = [v for v in values if v is not None]
    return f"{statistics.fmean(values):.3f}" if values else "-"


def table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown: detection per order (over seeds), then errors per strategy x mode (over orders and seeds)."""
    lines = ["| order | seeds | mean delay (s) | found within tolerance | missed | false alarms | false alarms / h |",
             "|---|---|---|---|---|---|---|"]
    detected = [r for r in rows if r["mode"] == "detected"]
    for order in dict.fromkeys(r["order"] for r in detected):
        chosen = [r for r in detected if r["order"] == order]
        delays = [d for r in chosen for d in r["delays_s"] if d is not None]
        found = sum(len(r["delays_s"]) - r["missed"] for r in chosen)
        total = sum(len(r["delays_s"]) for r in chosen)
        lines.append(f"| {order} | {len({r['seed'] for r in chosen})} | {_mean(delays) if delays else '-'} | "
                     f"{found}/{total} | {sum(r['missed'] for r in chosen)} | {sum(r['false_alarms'] for r in chosen)} | "
                     f"{_mean([r['false_alarms_per_hour'] for r in chosen])} |")
    lines += ["", "| strategy | boundaries | runs | forgotten ADE (m) | seq-end ADE (m) | bwt (m) | fwt (m) |",
              "|---|---|---|---|---|---|---|"]
    for strategy in dict.fromkeys(r["strategy"] for r in rows):
        for mode in MODES:
            chosen = [r for r in rows if r["strategy"] == strategy and r["mode"] == mode]
            if chosen:
                lines.append(f"| {strategy} | {mode} | {len(chosen)} | {_mean([r['forgotten_ade'] for r in chosen])} | "
                             f"{_mean([r['seq_end_ade'] for r in chosen])} | {_mean([r['bwt'] for r in chosen])} | "
                             f"{_mean([r['fwt'] for r in chosen])} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scl_framework.experiments.boundary_study",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="boundary-study", type=Path, help="output folder (default boundary-study)")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    parser.add_argument("--orders", help="semicolon-separated orders, e.g. 'square,obstacle,hall;hall,obstacle,square' "
                        "(default: the reproduction's)")
    parser.add_argument("--strategies", default="vanilla,scl", help="comma-separated strategies (default vanilla,scl)")
    parser.add_argument("--modes", default=",".join(MODES), help=f"comma-separated of {', '.join(MODES)}")
    parser.add_argument("--predictor", default="lstm_grid")
    parser.add_argument("--detector", default="error-drift", help="the detected mode's --boundaries value")
    parser.add_argument("--detector-options", default="{}",
                        help='JSON per detector, e.g. \'{"error-drift": {"threshold": 2.0}}\'')
    parser.add_argument("--duration", type=float, default=120.0, help="simulated seconds per environment (default 120)")
    parser.add_argument("--agents", type=int, help="pedestrians per environment (default: the environment's)")
    parser.add_argument("--adapt-every", type=float, default=30.0, help="interim adaptations, s (default 30)")
    parser.add_argument("--fixed-length", type=float, default=200.0, help="the fixed mode's task length, s (default 200)")
    parser.add_argument("--min-task-length", type=float, default=DEFAULT_MIN_TASK_S)
    parser.add_argument("--budget", default="quick")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    parser.add_argument("--merge", help="comma-separated boundary_study.json files of studies run side by side "
                        "(e.g. one per process): write their joint table to --out and run nothing")
    parser.add_argument("--replay", help="a saved signal (OUT/signals/*.json): print the boundaries --detector would "
                        "report on it open loop, for each option set of --detector-options (a JSON object or a list)")
    args = parser.parse_args(argv)
    if args.replay:
        signal = json.loads(Path(args.replay).read_text())
        option_sets = json.loads(args.detector_options)
        for options in option_sets if isinstance(option_sets, list) else [option_sets]:
            print(json.dumps(options), replay(signal, args.detector, options, args.min_task_length))
        return 0
    if args.merge:
        rows = [row for path in args.merge.split(",") for row in json.loads(Path(path).read_text())]
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "boundary_study.json").write_text(json.dumps(rows, indent=1))
        (args.out / "boundary_table.md").write_text(table(rows))
        print(table(rows))
        return 0
    torch.set_num_threads(args.threads)
    orders = [tuple(o.split(",")) for o in args.orders.split(";")] if args.orders else list(ORDERS)
    started = time.perf_counter()
    run_study(args.out, [int(s) for s in args.seeds.split(",")], orders, args.strategies.split(","), args.predictor,
              args.detector, args.duration, args.agents, args.adapt_every, args.fixed_length,
              args.modes.split(","), args.budget, json.loads(args.detector_options), args.min_task_length)
    print((args.out / "boundary_table.md").read_text())
    print(f"wrote {args.out}/boundary_study.json, boundary_table.md, boundary_signal.png "
          f"in {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
