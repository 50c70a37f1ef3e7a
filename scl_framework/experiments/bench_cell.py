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
The spread is over the three tasks, each task's step time taken as the cell's.
"""
from __future__ import annotations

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
                     threads: int | None = None) -> dict[str, Any]:
    """One cell at the paper's budget (``steps`` per task; see module docstring), timed in parts (seconds).

    A vanilla cell of one step a task runs first, as the first cell of a seed does in a grid: it
    makes the examples (its aggregation is what the seed's cells share), creates the MLflow store
    and pays the process's first-use costs; the timed cell then loads the examples, as later cells do."""
    eval_every = max(1, round(steps * PAPER_EVAL_EVERY / PAPER_STEPS))
    scale = PAPER_STEPS / steps
    order = ("square", "obstacle", "hall")
    with tempfile.TemporaryDirectory() as tmp:
        profile = dict(PROFILES["paper"])

        def spec(train: dict[str, int]) -> CellSpec:
            return CellSpec(predictor=predictor, run_options={**profile, "train": {**profile.get("train", {}), **train}},
                            plugin_options={"tracking_uri": f"sqlite:///{Path(tmp) / 'mlflow.db'}"},
                            cache_dir=str(Path(tmp) / "cache"), threads=threads or torch.get_num_threads())

        first = run_cell(Cell(order=order, method="vanilla", seed=0), spec({"steps": 1, "eval_every": 0}))
        build_s = first.result["timing"]["aggregate_s"]
        timer = _PartsTimer()
        started = time.perf_counter()
        result = run_cell(Cell(order=order, method=method, seed=0), spec({"steps": steps, "eval_every": eval_every}),
                          extra_plugins=(timer,))
        saved = time.perf_counter()
        CellStore(Path(tmp) / "cells", {"bench": True}).save(result)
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
    fractions = []
    for task_train in per_task_train:  # the spread: each task's step time taken as the cell's
        trained = task_train / (sum(per_task_train) or 1.0) * len(per_task_train) * training * scale
        fractions.append(1.0 - trained / (total - grid["training_steps_s"] + trained))
    return {"cell": {**parts, "wall_s": wall, "steps_per_task": steps, "eval_every": eval_every},
            "grid_cell": {**grid, "total_s": total}, "aggregation_build_s": build_s,
            "non_training_fraction": 1.0 - grid["training_steps_s"] / total,
            "non_training_fraction_per_task": fractions}
