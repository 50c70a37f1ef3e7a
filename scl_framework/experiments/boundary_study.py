"""The task-free evaluation: environments back to back with known boundaries, detected vs true vs fixed.

For each seed, ``scl simulate`` streams of ``duration`` seconds of every
environment are written once (``OUT/streams/s<seed>/<env>/tracks.csv`` + map);
for each task order of the reproduction (``experiments.grid.ORDERS``) they play
back to back (``scl stream --boundaries ...``'s driver,
:func:`scl_framework.drivers.task_free.run_task_free`) under three boundary
modes:

- ``detected``: the detector (default ``error-drift|input-shift``) ends the tasks;
- ``true``: an oracle ends them exactly where each environment begins;
- ``fixed``: a cut every ``--fixed-length`` seconds (default 200, the paper's T).

Each order plays under every ``--map-modes`` value: ``every`` (each file's own map),
``union`` (one map for the whole stream: the union of the environments' maps, as
a robot that maps the building as one) and ``none`` (no map: an empty grid).
``map-change`` can only help under ``every``.

Every mode learns with the same ``adapt_every`` interim adaptations and
reports the same environment-level matrix, so forgotten / seq-end ADE, bwt and
fwt compare across modes. Detection delay (s), missed boundaries and false
alarms per hour are scored for the ``detected`` mode. Each file's examples are
aggregated once and reused by every run (an in-memory cache).

``--false-alarms`` plays instead one long single-place stream per environment
(``--duration``, e.g. 1800 s), clean and with ``scl simulate``'s sensor noise and
track losses (``--position-noise 0.05 --loss-rate 0.05``): every detection there
is a false alarm (cuts forced by ``--max-task-length`` are counted apart); a
closed-loop stream's signal goes to ``OUT/signals/`` too, for ``--replay``.
``--inputs-only`` detects without learning: the detector sees the inputs and no
error, which is exact for ``input-shift`` alone (its inputs do not depend on the
model) and takes seconds instead of minutes per run.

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

import numpy as np
import torch

from scl_framework.core.atomic import write_atomic
from scl_framework.core import registry, schema
from scl_framework.core.config import RunConfig
from scl_framework.core.frame import DT
from scl_framework.core.maps import OccupancyMap, load_ros_map, save_ros_map
from scl_framework.detectors.input_shift import InputShift
from scl_framework.drivers.task_free import TaskFreeSpec, run_task_free
from scl_framework.experiments.boundary_plot import plot_boundaries
from scl_framework.experiments.bootstrap import cluster_bootstrap_ci
from scl_framework.experiments.grid import ORDERS
from scl_framework.learning.boundary import Observation
from scl_framework.features.input_summary import input_summary
from scl_framework.learning.boundary_factory import DEFAULT_MAX_TASK_S, DEFAULT_MIN_TASK_S, Bounded, build_detector
from scl_framework.learning.boundary_scores import boundary_scores
from scl_framework.pipeline.example_cache import ExampleCache
from scl_framework.pipeline.examples import aggregate_task
from scl_framework.sources.environment import build_environment
from scl_framework.sources.recorded import recorded_tasks
from scl_framework.sources.simulation.sensor import Sensor
from scl_framework.sources.track_csv import write_tracks_csv

MODES = ("detected", "true", "fixed")
MAP_MODES = ("every", "union", "none")
STRATEGIES = ("vanilla", "ewc", "coreset", "scl", "si+coreset")
DETECTOR = "error-drift|input-shift"
SENSORS = {"clean": Sensor(), "noisy": Sensor(position_noise=0.05, loss_rate=0.05)}
"""The false-alarm streams' sensors: perfect, and ``scl simulate --position-noise 0.05 --loss-rate 0.05``."""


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


def simulate_streams(out: Path, envs: Sequence[str], seed: int, duration: float, agents: int | None,
                     sensor: str = "clean") -> dict[str, Path]:
    """``scl simulate``'s files for each environment (written once; reused when present); ``sensor``:
    a key of :data:`SENSORS` (the noisy files go to their own folders)."""
    paths = {}
    for env in envs:
        folder = out / "streams" / f"s{seed}" / (env if sensor == "clean" else f"{env}-{sensor}")
        if duration != 120.0:
            folder = folder.with_name(f"{folder.name}-{duration:g}s")
        if not (folder / "tracks.csv").is_file():
            environment = build_environment(env, seed=seed, **({"agents": agents} if agents else {}))
            frames = environment.frames(duration)
            if not SENSORS[sensor].perfect:
                frames = SENSORS[sensor].observe(frames, seed)
            write_tracks_csv(frames, folder / "tracks.csv")
            save_ros_map(environment.occupancy, folder / "map.yaml")
        paths[env] = folder
    return paths


def union_map(paths: Sequence[Path], out: Path) -> Path:
    """One map for the whole stream: the occupied cells of every map, in world coordinates, at the
    finest resolution (written once to ``out``)."""
    if out.is_file():
        return out
    maps = [load_ros_map(path) for path in paths]
    resolution = min(m.resolution for m in maps)
    x0, y0 = min(m.extent[0] for m in maps), min(m.extent[2] for m in maps)
    x1, y1 = max(m.extent[1] for m in maps), max(m.extent[3] for m in maps)
    xs = x0 + (np.arange(max(1, round((x1 - x0) / resolution))) + 0.5) * resolution
    ys = y0 + (np.arange(max(1, round((y1 - y0) / resolution))) + 0.5) * resolution
    gx, gy = np.meshgrid(xs, ys)
    occupied = np.zeros(gx.shape, bool)
    for m in maps:
        occupied |= m.is_occupied_xy(gx, gy, outside=False)
    return save_ros_map(OccupancyMap(occupied, resolution, (x0, y0)), out)


def _maps(files: dict[str, Path], order: Sequence[str], map_mode: str, union: Path) -> list[Path] | None:
    if map_mode == "every":
        return [files[env] / "map.yaml" for env in order]
    if map_mode == "union":
        return [union_map([files[env] / "map.yaml" for env in sorted(files)], union)]
    if map_mode == "none":
        return None
    raise ValueError(f"map mode must be one of {', '.join(MAP_MODES)}, got '{map_mode}'")


def inputs_only(segments, predictor: str, detector, cache: dict[str, Any]) -> tuple[list[float], list[float], Any]:
    """Detect on the inputs alone, no learning: the environments' training examples back to back as
    in ``scl stream``, each window's input rows handed to ``detector`` (error NaN). Exact for
    ``input-shift`` alone. Returns (detected times, true boundaries, the signal's statistics)."""
    model = registry.construct("predictor", predictor, registry.get("predictors", predictor), {})
    config = RunConfig.resolve(predictor=predictor, plugins=[])
    window = dict(t_tbptt=config.t_tbptt, t_pred=config.t_pred, stride=config.stride)
    times, rows, starts, offset = [], [], [], 0
    for index, task in enumerate(segments):
        frames = list(task.train_frames())
        first, last = round(frames[0].time / DT), round(frames[-1].time / DT)
        key = f"{task.key}|{predictor}"
        if key not in cache:
            data, _ = aggregate_task(frames, model.feature_extractors(), index, **window)
            cache[key] = (np.round(data.get(schema.META_TIME).double().numpy() / DT).astype(np.int64) - first,
                          input_summary(data))
        steps, summary = cache[key]
        times.append(steps + offset + config.t_tbptt - 1)  # the window in which the input window ends
        rows.append(summary)
        starts.append(offset)
        offset += last - first + 1
    known, summary = np.concatenate(times), np.concatenate(rows)
    order = np.argsort(known, kind="stable")
    known, summary = known[order], summary[order]
    bounds = np.searchsorted(known, np.arange(offset + 1))
    start, found, statistics = 0, [], []
    for k in range(offset):
        t = round(k * DT, 6)
        said = detector.observe(Observation(time=t, task_time=round((k - start) * DT, 6),
                                            inputs=summary[bounds[k]:bounds[k + 1]]))
        statistics.append(detector.statistics().get("input_shift", float("nan"))
                          if hasattr(detector, "statistics") else float("nan"))
        if said:
            found.append(t)
            start = k
            detector.reset()
    return found, [round(s * DT, 6) for s in starts[1:]], {"time": [round(k * DT, 6) for k in range(offset)],
                                                           "input_shift": statistics, "stream_s": offset * DT}


@dataclasses.dataclass
class StudySpec:
    """What a study (:func:`run_study`, :func:`run_false_alarms`) plays and learns: the output folder,
    the seeds, each environment's simulated seconds and pedestrians, the learner, the detector of the
    ``detected`` mode (its options per name, kept between ``min_task_s`` and ``max_task_s``) and the
    interim adaptations. ``only_inputs``: the detected mode only, on the inputs alone (:func:`inputs_only`)."""

    out: Path
    seeds: Sequence[int] = (0, 1, 2)
    duration: float = 120.0
    agents: int | None = None
    predictor: str = "lstm_grid"
    strategies: Sequence[str] = STRATEGIES
    budget: str = "quick"
    detector: str = DETECTOR
    detector_options: dict[str, dict[str, Any]] | None = None
    min_task_s: float = DEFAULT_MIN_TASK_S
    max_task_s: float | None = DEFAULT_MAX_TASK_S
    adapt_every: float = 30.0
    only_inputs: bool = False

    def detector_of(self, task_length: float | None = None) -> Any:
        return build_detector(self.detector, {} if task_length is None else {"task_length": task_length},
                              self.detector_options, self.min_task_s, self.max_task_s)


def run_study(spec: StudySpec, orders: Sequence[Sequence[str]], fixed_length: float, modes: Sequence[str] = MODES,
              map_modes: Sequence[str] = ("every",)) -> list[dict[str, Any]]:
    """Every seed x order x map mode x strategy x mode; returns one summary row per run (module docstring)."""
    out, predictor, detector, strategies = spec.out, spec.predictor, spec.detector, spec.strategies
    out.mkdir(parents=True, exist_ok=True)
    envs = sorted({env for order in orders for env in order})
    cache, input_cache = ExampleCache(), {}
    rows: list[dict[str, Any]] = []
    figure_done = False
    for seed in spec.seeds:
        files = simulate_streams(out, envs, seed, spec.duration, spec.agents)
        for order, map_mode in ((order, m) for order in orders for m in map_modes):
            tracks = [files[env] / "tracks.csv" for env in order]
            union = out / "streams" / f"s{seed}" / f"union-{'-'.join(envs)}" / "map.yaml"
            segments, _ = recorded_tasks(tracks, _maps(files, order, map_mode, union))
            segments = [dataclasses.replace(task, key=f"{path.resolve()}|{path.stat().st_mtime_ns}|{map_mode}")
                        for task, path in zip(segments, tracks)]
            base = {"seed": seed, "order": ",".join(order), "maps": map_mode}
            if spec.only_inputs:
                boundary = spec.detector_of(fixed_length)
                started = time.perf_counter()
                found, true, statistics = inputs_only(segments, predictor, boundary, input_cache)
                rows.append({**base, "strategy": "(inputs only)", "mode": "detected", "boundaries": found,
                             "true_boundaries": true, **boundary_scores(found, true, statistics["stream_s"]),
                             "stream_s": statistics["stream_s"], "wall_s": round(time.perf_counter() - started, 1)})
                print(json.dumps({k: rows[-1][k] for k in ("seed", "order", "maps", "boundaries", "delays_s")}),
                      flush=True)
                continue
            for strategy in strategies:
                for mode in modes:
                    config = RunConfig.resolve(predictor=predictor, strategy=strategy, tasks=list(order), seed=seed,
                                               budget=spec.budget, task_length=fixed_length, plugins=[])
                    if mode == "detected":
                        boundary, name = spec.detector_of(fixed_length), detector
                    elif mode == "true":
                        spans = [_train_span(task) for task in segments]
                        boundary = Bounded(TrueBoundaries([sum(spans[:i]) for i in range(1, len(spans))]), 0.0, None)
                        name = "true"
                    else:
                        boundary = build_detector("fixed", {"task_length": fixed_length}, None, 0.0, None)
                        name = f"fixed {fixed_length:g} s"
                    started = time.perf_counter()
                    outcome = run_task_free(config, segments, boundary, TaskFreeSpec(name, spec.adapt_every), cache)
                    result = outcome.result
                    rows.append({**base, "strategy": strategy, "mode": mode,
                                 "boundaries": result["boundaries"], "boundary_onsets": result["boundary_onsets"],
                                 "true_boundaries": result["true_boundaries"],
                                 **result["boundary_scores"],
                                 **{k: result[k] for k in ("forgotten_ade", "seq_end_ade", "bwt", "fwt", "stream_s")},
                                 "wall_s": round(time.perf_counter() - started, 1)})
                    signal = out / "signals" / f"s{seed}-{'-'.join(order)}-{map_mode}-{strategy}-{mode}.json"
                    signal.parent.mkdir(parents=True, exist_ok=True)
                    write_atomic(signal, json.dumps(dataclasses.asdict(outcome.signal)))  # to replay detector settings
                    print(json.dumps({k: rows[-1][k] for k in ("seed", "order", "maps", "strategy", "mode", "boundaries",
                                                                 "forgotten_ade", "seq_end_ade", "wall_s")}),
                          flush=True)
                    if mode == "detected" and not figure_done and strategy == strategies[-1]:
                        plot_boundaries(outcome.signal, result["true_boundaries"], out / "boundary_signal.png",
                                        title=f"{detector}: {strategy}, {predictor}, seed {seed}, maps: {map_mode}",
                                        labels=order, threshold=_input_shift_threshold(boundary),
                                        onsets=result["boundary_onsets"])
                        figure_done = True
    write_atomic(out / "boundary_study.json", json.dumps(rows, indent=1))
    write_atomic(out / "boundary_table.md", table(rows))
    return rows


def run_false_alarms(spec: StudySpec, envs: Sequence[str], sensors: Sequence[str], map_mode: str = "every"
                     ) -> list[dict[str, Any]]:
    """One long stream of each environment alone per seed and sensor, learned with the first of
    ``spec.strategies``: every detection is a false alarm. Cuts forced by ``max_task_s`` are counted
    apart (``forced``), not as alarms."""
    out, predictor, strategy, only_inputs = spec.out, spec.predictor, spec.strategies[0], spec.only_inputs
    out.mkdir(parents=True, exist_ok=True)
    rows, cache, input_cache = [], ExampleCache(), {}
    for seed, sensor in ((seed, sensor) for seed in spec.seeds for sensor in sensors):
        files = simulate_streams(out, envs, seed, spec.duration, spec.agents, sensor)
        for env in envs:
            segments, _ = recorded_tasks([files[env] / "tracks.csv"],
                                         [files[env] / "map.yaml"] if map_mode != "none" else None)
            segments = [dataclasses.replace(segments[0], key=f"{files[env].resolve()}|{map_mode}")]
            boundary = spec.detector_of()
            started = time.perf_counter()
            if only_inputs:
                found, _, statistics = inputs_only(segments, predictor, boundary, input_cache)
                stream_s, onsets = statistics["stream_s"], None
            else:
                config = RunConfig.resolve(predictor=predictor, strategy=strategy, tasks=[env], seed=seed,
                                           budget=spec.budget, plugins=[])
                stream = TaskFreeSpec(spec.detector, spec.adapt_every)
                outcome = run_task_free(config, segments, boundary, stream, cache)
                found, stream_s = outcome.result["boundaries"], outcome.result["stream_s"]
                onsets = outcome.result["boundary_onsets"]
                signal = out / "signals" / f"s{seed}-{env}-{sensor}-{map_mode}-{strategy}.json"
                signal.parent.mkdir(parents=True, exist_ok=True)
                write_atomic(signal, json.dumps(dataclasses.asdict(outcome.signal)))  # --replay other settings on it
            alarms = len(found) - boundary.forced
            rows.append({"seed": seed, "env": env, "sensor": sensor, "maps": map_mode,
                         "strategy": "(inputs only)" if only_inputs else strategy, "boundaries": found,
                         "boundary_onsets": onsets,
                         "alarms": alarms, "forced": boundary.forced, "stream_s": stream_s,
                         "alarms_per_hour": alarms / (stream_s / 3600.0), "wall_s": round(time.perf_counter() - started, 1)})
            print(json.dumps(rows[-1]), flush=True)
    write_atomic(out / "false_alarms.json", json.dumps(rows, indent=1))
    write_atomic(out / "false_alarm_table.md", false_alarm_table(rows))
    return rows


def false_alarm_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown: alarms per environment x sensor over the seeds, and in all."""
    lines = ["| environment | sensor | maps | streams | hours | false alarms | per hour | forced cuts |",
             "|---|---|---|---|---|---|---|---|"]
    groups = dict.fromkeys((r["env"], r["sensor"], r["maps"]) for r in rows)
    for env, sensor, maps in [*groups, ("all", "all", "all")]:
        chosen = [r for r in rows if env == "all" or (r["env"], r["sensor"], r["maps"]) == (env, sensor, maps)]
        hours = sum(r["stream_s"] for r in chosen) / 3600.0
        alarms = sum(r["alarms"] for r in chosen)
        lines.append(f"| {env} | {sensor} | {maps} | {len(chosen)} | {hours:.2f} | {alarms} | {alarms / hours:.2f} | "
                     f"{sum(r['forced'] for r in chosen)} |")
    return "\n".join(lines) + "\n"


def replay(signal: dict[str, Any], spec: str, options: dict[str, dict[str, Any]] | None = None,
           min_task_s: float = DEFAULT_MIN_TASK_S, max_task_s: float | None = DEFAULT_MAX_TASK_S) -> list[float]:
    """Open loop: the boundaries ``spec`` would report on a saved signal (``signals/*.json``).

    Open loop means the signal stays the one recorded: a real run would consolidate at each
    detection and see another error afterwards; for a first detection the two agree."""
    detector = build_detector(spec, {}, options, min_task_s, max_task_s)
    start, found = 0.0, []
    errors = signal.get("errors") or [None] * len(signal["time"])  # a signal may hold means only
    baselines = signal.get("baseline_errors") or [None] * len(signal["time"])  # and no baseline
    for t, error, change, each, baseline in zip(signal["time"], signal["error"], signal["map_change"], errors, baselines):
        finite = error is not None and error == error
        if detector.observe(Observation(t, round(t - start, 6), error if finite else float("nan"), change,
                                        (len(each) if each is not None else 3) if finite else 0,
                                        errors=None if each is None else np.asarray(each, dtype=float),
                                        baseline_errors=None if baseline is None else np.asarray(baseline, dtype=float))):
            found.append(t)
            start = t
            detector.reset()
    return found


def _input_shift_threshold(detector: Any) -> float | None:
    """The alarm level of the ``input-shift`` inside a built detector (for the figure), if there is one."""
    inner = getattr(detector, "detector", detector)
    for part in getattr(inner, "parts", [inner]):
        if isinstance(part, InputShift):
            return part.threshold
    return None


def _train_span(task) -> float:
    frames = list(task.train_frames())
    return round(frames[-1].time - frames[0].time + 0.2, 6)


def _mean(values: Sequence[float]) -> str:
    values = [v for v in values if v is not None]
    return f"{statistics.fmean(values):.3f}" if values else "-"


def _interval(chosen: Sequence[dict[str, Any]], key: str) -> str:
    """Mean and 95 % interval over runs, resampling seeds and the runs within each (cluster bootstrap)."""
    chosen = [r for r in chosen if r.get(key) is not None]
    if not chosen:
        return "-"
    mean = statistics.fmean(r[key] for r in chosen)
    seeds = sorted({r["seed"] for r in chosen})
    groups = [(np.array([r[key] for r in chosen if r["seed"] == seed]),
               np.array([i for i, r in enumerate(chosen) if r["seed"] == seed])) for seed in seeds]
    low, high = cluster_bootstrap_ci(groups)
    return f"{mean:.3f} [{low:.3f}, {high:.3f}]"


def _delays(delays: Sequence[float | None]) -> str:
    return ", ".join("missed" if d is None else f"{d:.1f}" for d in delays)


def table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown: every detected run; detection per order and map mode (over seeds); errors per strategy x
    boundary mode x map mode (mean over orders and seeds, with its 95 % interval)."""
    detected = [r for r in rows if r["mode"] == "detected"]
    lines = ["| seed | order | maps | strategy | detected (s) | delays (s) | false alarms | forgotten ADE (m) | "
             "seq-end ADE (m) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in detected:
        lines.append(f"| {r['seed']} | {r['order']} | {r.get('maps', 'every')} | {r['strategy']} | "
                     f"{', '.join(f'{b:.1f}' for b in r['boundaries']) or '-'} | {_delays(r['delays_s'])} | "
                     f"{r['false_alarms']} | {_mean([r.get('forgotten_ade')])} | {_mean([r.get('seq_end_ade')])} |")
    lines += ["", "| order | maps | runs | mean delay (s) | found within tolerance | missed | false alarms | "
              "false alarms / h |", "|---|---|---|---|---|---|---|---|"]
    for order, maps in dict.fromkeys((r["order"], r.get("maps", "every")) for r in detected):
        chosen = [r for r in detected if r["order"] == order and r.get("maps", "every") == maps]
        delays = [d for r in chosen for d in r["delays_s"] if d is not None]
        found = sum(len(r["delays_s"]) - r["missed"] for r in chosen)
        total = sum(len(r["delays_s"]) for r in chosen)
        lines.append(f"| {order} | {maps} | {len(chosen)} | {_mean(delays) if delays else '-'} | "
                     f"{found}/{total} | {sum(r['missed'] for r in chosen)} | {sum(r['false_alarms'] for r in chosen)} | "
                     f"{_mean([r['false_alarms_per_hour'] for r in chosen])} |")
    learned = [r for r in rows if r.get("forgotten_ade") is not None]
    if learned:
        lines += ["", "| strategy | boundaries | maps | runs | forgotten ADE (m) [95 %] | seq-end ADE (m) [95 %] | "
                  "bwt (m) | fwt (m) |", "|---|---|---|---|---|---|---|---|"]
    for strategy in dict.fromkeys(r["strategy"] for r in learned):
        for maps in dict.fromkeys(r.get("maps", "every") for r in learned):
            for mode in MODES:
                chosen = [r for r in learned if r["strategy"] == strategy and r["mode"] == mode
                          and r.get("maps", "every") == maps]
                if chosen:
                    lines.append(f"| {strategy} | {mode} | {maps} | {len(chosen)} | {_interval(chosen, 'forgotten_ade')} | "
                                 f"{_interval(chosen, 'seq_end_ade')} | {_mean([r['bwt'] for r in chosen])} | "
                                 f"{_mean([r['fwt'] for r in chosen])} |")
    paired = _paired_differences(learned)
    if paired:
        lines += ["", "| strategy | boundaries - true | maps | pairs | forgotten ADE (m) [95 %] | seq-end ADE (m) [95 %] |",
                  "|---|---|---|---|---|---|"]
        for (strategy, mode, maps), chosen in paired.items():
            lines.append(f"| {strategy} | {mode} - true | {maps} | {len(chosen)} | {_interval(chosen, 'forgotten_ade')} | "
                         f"{_interval(chosen, 'seq_end_ade')} |")
    return "\n".join(lines) + "\n"


def _paired_differences(learned: Sequence[dict[str, Any]]) -> dict[tuple[str, str, str], list[dict[str, Any]]]:
    """Per strategy, boundary mode (not ``true``) and map mode: each run's ADE minus the ``true`` run's of
    the same seed, order and maps (same streams, same learner: the pairing removes their spread)."""
    key = lambda r: (r["strategy"], r["seed"], r["order"], r.get("maps", "every"))  # noqa: E731
    true = {key(r): r for r in learned if r["mode"] == "true"}
    out: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in learned:
        other = true.get(key(r))
        if r["mode"] != "true" and other is not None:
            out.setdefault((r["strategy"], r["mode"], r.get("maps", "every")), []).append(
                {"seed": r["seed"], **{k: r[k] - other[k] for k in ("forgotten_ade", "seq_end_ade")
                                       if r.get(k) is not None and other.get(k) is not None}})
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scl_framework.experiments.boundary_study",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="boundary-study", type=Path, help="output folder (default boundary-study)")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    parser.add_argument("--orders", help="semicolon-separated orders, e.g. 'square,obstacle,hall;hall,obstacle,square' "
                        "(default: the reproduction's)")
    parser.add_argument("--strategies", default=",".join(STRATEGIES),
                        help=f"comma-separated strategies (default {','.join(STRATEGIES)})")
    parser.add_argument("--modes", default=",".join(MODES), help=f"comma-separated of {', '.join(MODES)}")
    parser.add_argument("--predictor", default="lstm_grid")
    parser.add_argument("--detector", default=DETECTOR,
                        help=f"the detected mode's --boundaries value (default {DETECTOR})")
    parser.add_argument("--detector-options", default="{}",
                        help='JSON per detector, e.g. \'{"error-drift": {"threshold": 2.0}}\'')
    parser.add_argument("--duration", type=float, default=120.0, help="simulated seconds per environment (default 120)")
    parser.add_argument("--agents", type=int, help="pedestrians per environment (default: the environment's)")
    parser.add_argument("--adapt-every", type=float, default=30.0, help="interim adaptations, s (default 30)")
    parser.add_argument("--fixed-length", type=float, default=200.0, help="the fixed mode's task length, s (default 200)")
    parser.add_argument("--min-task-length", type=float, default=DEFAULT_MIN_TASK_S)
    parser.add_argument("--budget", default="quick")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    parser.add_argument("--max-task-length", type=float, default=DEFAULT_MAX_TASK_S)
    parser.add_argument("--map-modes", default=",".join(MAP_MODES),
                        help=f"comma-separated of {', '.join(MAP_MODES)} (default all)")
    parser.add_argument("--inputs-only", action="store_true", help="detect on the inputs alone, no learning (exact for "
                        "input-shift alone; seconds per run)")
    parser.add_argument("--false-alarms", action="store_true", help="play each environment alone for --duration s "
                        "(e.g. 1800), clean and noisy (--sensors), with the first strategy: every detection is a false alarm")
    parser.add_argument("--sensors", default="clean,noisy", help="the false-alarm streams' sensors (default clean,noisy; "
                        "noisy = --position-noise 0.05 --loss-rate 0.05)")
    parser.add_argument("--envs", default="square,obstacle,hall", help="the false-alarm streams' environments")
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
        write_atomic(args.out / "boundary_study.json", json.dumps(rows, indent=1))
        write_atomic(args.out / "boundary_table.md", table(rows))
        print(table(rows))
        return 0
    torch.set_num_threads(args.threads)
    orders = [tuple(o.split(",")) for o in args.orders.split(";")] if args.orders else list(ORDERS)
    spec = StudySpec(args.out, [int(s) for s in args.seeds.split(",")], args.duration, args.agents, args.predictor,
                     args.strategies.split(","), args.budget, args.detector, json.loads(args.detector_options),
                     args.min_task_length, args.max_task_length, args.adapt_every, args.inputs_only)
    started = time.perf_counter()
    if args.false_alarms:
        run_false_alarms(spec, args.envs.split(","), args.sensors.split(","), args.map_modes.split(",")[0])
        print((args.out / "false_alarm_table.md").read_text())
        print(f"wrote {args.out}/false_alarms.json, false_alarm_table.md in {time.perf_counter() - started:.0f} s")
        return 0
    run_study(spec, orders, args.fixed_length, args.modes.split(","), args.map_modes.split(","))
    print((args.out / "boundary_table.md").read_text())
    print(f"wrote {args.out}/boundary_study.json, boundary_table.md, boundary_signal.png "
          f"in {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
