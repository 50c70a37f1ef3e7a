"""The served model after a move: its live error against the adapted, pre-trained and CV models'.

For each move ``FIRST->THEN`` (default ``square->hall``, ``square->obstacle``, ``hall->square``): the streams
``scl simulate --env E --seed S --duration D`` writes, played back to back
(:func:`~scl_framework.sources.recorded.back_to_back`) into a live learner
(:class:`~scl_framework.drivers.online_learner.OnlineLearner`, ``serve="best"``, one torch thread).
It learns FIRST's first ``--learn`` seconds (60) as one task (``end_task()``, waited for), walks on
there with that model until ``--before`` (90 s), where the adapted model is the best candidate,
then moves into THEN and walks on with the same model (no boundary; its next task would begin
there). Every frame's
live errors (each model's predictions scored 3 s later on the same pedestrians) are recorded.

The JSON (``OUT/serving_study.json``) gives per move: the errors frame by frame, the switches,
and the means over the ``--after`` seconds (30) after the move, with the served model's excess
over the best candidate's (the done-when: at most 10 %). Because every candidate's errors on the
same predictions are known, the choice is replayed exactly for other windows and hold times
(``sweep``: the excess after the move and the switches before it, i.e. flapping in a place the
learner knows). ``frame_ms``: one ``observe`` + ``predict`` with ``serve="adapted"`` and
``"best"``, median over the stream's frames, no adaptation running. ``OUT/serving.png``: the
errors over time, smoothed over 1 s. ``python -m scl_framework.experiments.serving_study --help``.
"""
from __future__ import annotations

import argparse
import bisect
import dataclasses
import itertools
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from scl_framework.core.config import RunConfig
from scl_framework.core.frame import DT
from scl_framework.core.json_io import write_json
from scl_framework.core.map_change import map_change
from scl_framework.drivers.model_choice import CANDIDATES, HOLD_S, NEW_PLACE, WINDOW_S, ModelChoice
from scl_framework.drivers.online_learner import OnlineLearner
from scl_framework.sources.environment import build_environment
from scl_framework.sources.recorded import back_to_back

NAMES = (*CANDIDATES, "served")
WINDOWS_S, HOLDS_S = (2.0, 3.0, 4.0, 6.0, 10.0), (0.5, 1.0, 2.0)


def play_move(config: RunConfig, move: str, learn_s: float, before_s: float, span_s: float) -> dict[str, Any]:
    """One move ``FIRST->THEN``, live (see module docstring): the frames' errors, the switches, when it began."""
    envs = [build_environment(name, seed=config.seed, agents=config.agents) for name in move.split("->")]
    frames = list(back_to_back([envs[0].frames(before_s), envs[1].frames(span_s)]))
    moved = next(f.time for f in frames if f.time >= before_s - 1e-9)
    with OnlineLearner(dataclasses.replace(config, task_length=math.inf), serve="best") as learner:
        for frame in frames:
            if abs(frame.time - learn_s) < DT / 2:
                learner.end_task()
                learner.wait()
            learner.observe(frame)
        scores = list(learner.live_scores)
        serving = list(learner.serving)
    return {"move": move, "learned_s": learn_s, "move_s": moved, "serving": serving,
            "new_place": map_change(envs[0].occupancy, envs[1].occupancy) > NEW_PLACE,
            "time": [t for t, _, _ in scores], "n": [n for _, n, _ in scores],
            **{name: [round(e.get(name, math.nan), 5) for _, _, e in scores] for name in NAMES}}


def frame_ms(config: RunConfig, env: str, serve: str, seconds: float = 60.0) -> dict[str, float]:
    """Median milliseconds of one ``observe`` + ``predict`` on ``env``'s stream, no adaptation running:
    wall and the calling thread's CPU time (the serving model runs on it, one torch thread; less
    sensitive than wall time to a shared machine's load)."""
    wall, cpu = [], []
    with OnlineLearner(dataclasses.replace(config, task_length=math.inf), serve=serve) as learner:
        for frame in build_environment(env, seed=config.seed, agents=config.agents).frames(seconds):
            started, started_cpu = time.perf_counter(), time.thread_time()
            learner.observe(frame)
            learner.predict()
            wall.append(time.perf_counter() - started)
            cpu.append(time.thread_time() - started_cpu)
    return {"wall": round(statistics.median(wall[25:]) * 1e3, 3), "cpu": round(statistics.median(cpu[25:]) * 1e3, 3)}


def replay(run: dict[str, Any], window_s: float, hold_s: float, horizon: int, new_place: bool = True
           ) -> tuple[list[float], list[dict]]:
    """The served model's errors frame by frame, and its switches, under another choice: the choice
    sees each frame's candidate errors (and, with ``new_place``, the move where the map changes);
    what it serves at a frame is scored ``horizon`` frames later."""
    choice, frames, chosen, served = ModelChoice("best", window_s=window_s, hold_s=hold_s), [], [], []
    for t, n, *errors in zip(run["time"], run["n"], *(run[name] for name in CANDIDATES)):
        if new_place and run["new_place"] and frames and frames[-1] < round(run["move_s"] / DT) <= round(t / DT):
            choice.new_place(run["move_s"])
            frames.append(round(run["move_s"] / DT))
            chosen.append(choice.served)
        made = bisect.bisect_right(frames, round(t / DT) - horizon) - 1  # the choice then: the last one made by then
        served.append(errors[CANDIDATES.index(chosen[made] if made >= 0 else "adapted")])
        choice.update(t, {name: np.full(n, e) for name, e in zip(CANDIDATES, errors)})
        frames.append(round(t / DT))
        chosen.append(choice.served)
    return served, choice.switches


def first_evidence_bound(run: dict[str, Any], after_s: float, horizon: int) -> float:
    """What the blind start alone costs: the model serving before the move serves every prediction made
    before the first one scored after it (no choice on 3 s hindsight can see the new place sooner), the
    best candidate over the ``after_s`` seconds serves the rest. Not a strict bound: switching between
    candidates can beat the best single one."""
    t, move = np.asarray(run["time"]), run["move_s"]
    first = t[t >= move].min()
    best = summary(run, after_s)["best"]
    incumbent = [s["model"] for s in run["serving"] if s["time"] < move][-1]
    served = [run[incumbent if move <= when and when - horizon * DT < first - DT / 2 else best][i]
              for i, when in enumerate(t)]
    return summary(run, after_s, served)["excess"]


def summary(run: dict[str, Any], after_s: float, served: Sequence[float] | None = None) -> dict[str, Any]:
    """Means over the ``after_s`` seconds after the move (each frame's mean, weighted by its count)."""
    t, n = np.asarray(run["time"]), np.asarray(run["n"], float)
    keep = (t >= run["move_s"]) & (t < run["move_s"] + after_s)
    columns = {name: np.asarray(run[name] if name != "served" or served is None else served) for name in NAMES}
    means = {name: float(np.average(values[keep], weights=n[keep])) for name, values in columns.items()}
    best = min(CANDIDATES, key=means.get)
    return {"means": means, "best": best, "excess": means["served"] / means[best] - 1}


def study(config: RunConfig, moves: Sequence[str], times_s: Sequence[float], after_s: float) -> dict[str, Any]:
    """Every move played (``times_s``: learn, before, span), summarised and swept (see module docstring)."""
    runs = []
    for move in moves:
        run = play_move(config, move, *times_s)
        run["after"] = summary(run, after_s)
        replayed, switches = replay(run, WINDOW_S, HOLD_S, config.t_pred)
        run["after"]["first_evidence_bound"] = round(first_evidence_bound(run, after_s, config.t_pred), 4)
        run["replay_matches_live"] = (bool(np.allclose(replayed, run["served"], atol=1e-4))
                                      and switches[1:] == run["serving"][1:])
        run["sweep"] = []
        for window_s, hold_s, new_place in itertools.product(WINDOWS_S, HOLDS_S, (True, False)):
            served, switches = replay(run, window_s, hold_s, config.t_pred, new_place)
            run["sweep"].append({"window_s": window_s, "hold_s": hold_s, "new_place": new_place,
                                 "excess": round(summary(run, after_s, served)["excess"], 4),
                                 "switches_before_move": sum(s["time"] < run["move_s"] for s in switches[1:])})
        runs.append(run)
    return {"window_s": WINDOW_S, "hold_s": HOLD_S, "after_s": after_s, "runs": runs}


def plot(result: dict[str, Any], path: Path) -> Path:
    """The errors over time, one panel per move, smoothed over 1 s; the move and the switches marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scl_framework.core.atomic import save_figure

    runs = result["runs"]
    figure, axes = plt.subplots(len(runs), 1, figsize=(9, 3.2 * len(runs)), squeeze=False)
    styles = {"adapted": ("tab:orange", 1.2), "pretrained": ("tab:blue", 1.2), "cv": ("tab:green", 1.2),
              "served": ("black", 2.2)}
    for ax, run in zip(axes[:, 0], runs):
        t = np.asarray(run["time"])
        for name, (color, width) in styles.items():
            values = np.convolve(np.asarray(run[name], float), np.ones(5) / 5, mode="same")
            values[np.flatnonzero(np.diff(t) > 1.5 * DT) + 1] = np.nan  # no line across frames without scores
            ax.plot(t, values, color=color, lw=width, label=f"{name} ({run['after']['means'][name]:.3f} m)")
        ax.axvline(run["move_s"], color="grey", ls="--")
        ax.axvline(run["learned_s"], color="tab:orange", ls=":")
        ax.axvspan(run["move_s"], run["move_s"] + result["after_s"], color="grey", alpha=0.1)
        for i, switch in enumerate(run["serving"][1:]):  # staggered: switches seconds apart stay legible
            ax.annotate(switch["model"], (switch["time"], ax.get_ylim()[1] * (0.95 - 0.07 * (i % 3))), fontsize=8)
        ax.set(title=f"{run['move']}: served {run['after']['excess']:+.1%} against the best candidate over "
                     f"the {result['after_s']:.0f} s after the move", xlabel="stream time (s)", ylabel="live ADE (m)")
        ax.legend(fontsize=8, loc="upper left", title="mean after the move", title_fontsize=8)
    figure.tight_layout()
    return save_figure(figure, path, dpi=90)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scl_framework.experiments.serving_study",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="folder for serving_study.json and serving.png")
    parser.add_argument("--moves", default="square->hall,square->obstacle,hall->square",
                        help="FIRST->THEN,... environments")
    parser.add_argument("--learn", type=float, default=60.0, help="seconds of the first place learned")
    parser.add_argument("--before", type=float, default=90.0, help="seconds in the first place")
    parser.add_argument("--span", type=float, default=60.0, help="seconds played in the second place")
    parser.add_argument("--after", type=float, default=30.0, help="seconds after the move that are scored")
    parser.add_argument("--steps", type=int, default=100, help="optimiser steps learning the first place")
    parser.add_argument("--strategy", default="vanilla")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    config = RunConfig.resolve(None, strategy=args.strategy, seed=args.seed, plugins=[],
                               train={"steps": args.steps, "eval_every": 0})
    result = study(config, args.moves.split(","), (args.learn, args.before, args.span), args.after)
    result["frame_ms"] = {serve: frame_ms(config, args.moves.split("->")[0], serve) for serve in ("adapted", "best")}
    out = Path(args.out)
    for run in result["runs"]:
        print(f"{run['move']}: after the move " + ", ".join(f"{k} {v:.3f}" for k, v in run["after"]["means"].items())
              + f" m; served {run['after']['excess']:+.1%} against {run['after']['best']}; switches {run['serving']}")
    write_json(out / "serving_study.json", result)
    print(f"wrote {out / 'serving_study.json'} and {plot(result, out / 'serving.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
