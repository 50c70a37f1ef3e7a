"""What one paper-budget cell of ``scl reproduce`` spends its time on, in parts.

A cell (here SCL, EWC + coreset, on square -> obstacle -> hall, as the grid runs it through
:func:`~scl_framework.experiments.cell.run_cell` with the MLflow plugin on a fresh sqlite store) is
split into: **aggregation** (making the tasks' training and validation examples, or loading them
from the grid's example cache), **training steps** (the adaptations' training loops), **EWC
importances** (the task boundaries: EWC's Fisher, the coreset's update), **evaluation** (every
evaluation of the run), **writing** (the MLflow run's start and end, the cell's record in the store)
and the **rest** (building the model and session). In a grid each (environment, seed)'s examples
are made once and loaded by the other cells of that seed (``CELLS_SHARING``), so the grid's cell
pays its share of making them plus a load: ``aggregation_grid_s``. ``non_training_fraction`` is
everything but the training steps over the whole, as a grid's cell pays it.

``steps`` below the paper's 250 (the quick bench) keep the evaluations (``eval_every`` scaled, so
five per task) and the boundaries as they are and scale the measured training time to 250 steps.
The timed cell runs ``min_rounds`` times or more, until the rounds' fractions are within ±5 % of
their median (or ``max_rounds`` / ``budget_s`` are spent): the fraction is the median round's and
its spread is over the rounds, so that it measures the machine's noise, not the tasks' differences
(each task's own fraction is in ``non_training_fraction_per_task``).
"""
from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from scl_framework.core import registry
from scl_framework.experiments.cell import CellSpec, run_cell
from scl_framework.experiments.grid import Cell
from scl_framework.experiments.profiles import PROFILES
from scl_framework.experiments.store import CellStore
from scl_framework.learning.hookspecs import hookimpl

PAPER_STEPS, PAPER_EVAL_EVERY = 250, 50
CELLS_SHARING = 28
"""Learned cells of one seed that share an (environment, seed)'s examples: 7 learned methods x 4 orders."""


class _PartsTimer:
    """Seconds of the task boundaries (``scl_after_task``), per task, and of the run's start and end hooks."""

    def __init__(self) -> None:
        self.boundary_s: list[float] = []
        self.run_hooks_s = 0.0

    @hookimpl(wrapper=True, tryfirst=True)
    def scl_after_task(self):
        started = time.perf_counter()
        try:
            return (yield)
        finally:
            self.boundary_s.append(time.perf_counter() - started)

    @hookimpl(wrapper=True, tryfirst=True)
    def scl_run_start(self):
        started = time.perf_counter()
        try:
            return (yield)
        finally:
            self.run_hooks_s += time.perf_counter() - started

    @hookimpl(wrapper=True, tryfirst=True)
    def scl_run_end(self):
        started = time.perf_counter()
        try:
            return (yield)
        finally:
            self.run_hooks_s += time.perf_counter() - started


def paper_cell_parts(predictor: str = "lstm_grid", method: str = "scl", steps: int = PAPER_STEPS,
                     threads: int | None = None, min_rounds: int = 1, max_rounds: int = 1,
                     budget_s: float = float("inf"), tolerance: float = 0.05) -> dict[str, Any]:
    """One cell at the paper's budget (``steps`` per task; see module docstring), timed in parts (seconds).

    A vanilla cell of one step a task runs first, as the first cell of a seed does in a grid: it
    makes the examples (its aggregation is what the seed's cells share), creates the MLflow store
    and pays the process's first-use costs; the timed cell then loads the examples, as later cells do."""
    eval_every = max(1, round(steps * PAPER_EVAL_EVERY / PAPER_STEPS))
    order = ("square", "obstacle", "hall")
    rounds: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        profile = dict(PROFILES["paper"])

        def spec(train: dict[str, int]) -> CellSpec:
            return CellSpec(predictor=predictor, run_options={**profile, "train": {**profile.get("train", {}), **train}},
                            plugin_options={"tracking_uri": f"sqlite:///{Path(tmp) / 'mlflow.db'}"},
                            cache_dir=str(Path(tmp) / "cache"), threads=threads or torch.get_num_threads())

        first = run_cell(Cell(order=order, method="vanilla", seed=0), spec({"steps": 1, "eval_every": 0}))
        build_s = first.result["timing"]["aggregate_s"]
        started_all = time.perf_counter()
        for round_ in range(max(min_rounds, max_rounds)):
            rounds.append(_timed_cell(Path(tmp) / f"cells{round_}", order, method, steps, eval_every, build_s,
                                      lambda: spec({"steps": steps, "eval_every": eval_every})))
            fractions = [r["non_training_fraction"] for r in rounds]
            median = statistics.median(fractions)
            stable = all(abs(f - median) <= tolerance * median for f in fractions)
            if len(rounds) >= min_rounds and (stable or time.perf_counter() - started_all > budget_s):
                break
    fractions = [r["non_training_fraction"] for r in rounds]
    chosen = min(rounds, key=lambda r: abs(r["non_training_fraction"] - statistics.median(fractions)))
    return {**chosen, "aggregation_build_s": build_s, "non_training_fraction_rounds": fractions, "stable": stable}


def _timed_cell(store: Path, order: tuple[str, ...], method: str, steps: int, eval_every: int, build_s: float,
                spec) -> dict[str, Any]:
    """One timed run of the cell, in parts, and its fraction as a grid's cell pays it."""
    scale = PAPER_STEPS / steps
    timer = _PartsTimer()
    started = time.perf_counter()
    result = run_cell(Cell(order=order, method=method, seed=0), spec(), extra_plugins=(timer,))
    saved = time.perf_counter()
    CellStore(store, {"bench": True}).save(result)
    store_s = time.perf_counter() - saved
    wall = time.perf_counter() - started
    timing = result.result["timing"]
    boundary = sum(timer.boundary_s)
    training = timing["train_s"] - boundary
    parts = {"aggregation_s": timing["aggregate_s"], "training_steps_s": training, "ewc_importances_s": boundary,
             "evaluation_s": timing["eval_s"], "writing_s": timer.run_hooks_s + store_s}
    parts["rest_s"] = wall - sum(parts.values())
    grid = dict(parts, aggregation_s=build_s / CELLS_SHARING + timing["aggregate_s"], training_steps_s=training * scale)
    total = sum(grid.values())
    per_task_train = [a - b for a, b in zip(timing["adapt_s"], timer.boundary_s)]  # adaptations less boundaries
    per_task = []
    for task_train in per_task_train:  # each task's step time taken as the cell's
        trained = task_train / (sum(per_task_train) or 1.0) * len(per_task_train) * training * scale
        per_task.append(1.0 - trained / (total - grid["training_steps_s"] + trained))
    return {"cell": {**parts, "wall_s": wall, "steps_per_task": steps, "eval_every": eval_every},
            "grid_cell": {**grid, "total_s": total},
            "non_training_fraction": 1.0 - grid["training_steps_s"] / total,
            "non_training_fraction_per_task": per_task}
