"""Running one cell of the grid, in whichever process a backend puts it.

:func:`run_cell` is the unit of work of every backend: it builds the cell's
:class:`~scl_framework.core.config.RunConfig`, runs the sequence with the shared
example cache as a run of the reproduction's study (tracking plugins nest it
under the study's record and tag it with the cell) and returns a small picklable :class:`CellResult` (the run result, the
per-example errors and, for the cells of the qualitative plot, a few
predicted trajectories). Everything it depends on is in the cell and the
:class:`CellSpec`, so a cell gives the same result in any process.
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch


from scl_framework.core import schema
from scl_framework.core.config import RunConfig
from scl_framework.pipeline.example_cache import ExampleCache
from scl_framework.experiments.grid import Cell
from scl_framework.core.frame import DT
from scl_framework.learning.hookspecs import hookimpl


@dataclass(frozen=True)
class CellSpec:
    """What every cell of one reproduction shares."""

    predictor: str
    run_options: dict[str, Any]
    """RunConfig fields of the profile (budget, task length, validation size, stride, train)."""
    plugin_options: dict[str, Any] = field(default_factory=dict)
    """The plugins' options (e.g. the tracking store), as every cell's plugins are configured."""
    study: dict[str, Any] = field(default_factory=dict)
    """What the plugins returned when the reproduction's study started (e.g. its parent run)."""
    cache_dir: str | None = None
    threads: int = 1
    """torch threads per cell: the same in every backend, so results are identical."""
    device: str = "cpu"
    """Every cell's ``RunConfig.device``."""
    precision: str = "fp32"
    """Every cell's ``RunConfig.precision``."""
    qualitative_order: tuple[str, ...] | None = None
    qualitative_examples: int = 4
    reproduction: str = ""
    """The reproduction's name, a tag of every cell run (``scl compare`` filters by it)."""
    environments: dict[str, Any] = field(default_factory=dict)
    """A study's environments by name (:class:`~scl_framework.experiments.study.StudyEnvironment`);
    empty: the orders name registered environments, simulated as ``scl run`` does."""


@dataclass
class CellResult:
    """What a cell returns to the reproduction."""

    cell: Cell
    result: dict[str, Any]
    after_ade: list[list[np.ndarray]]
    """``after_ade[i][j]``: per-example ADE on task j's validation set after learning task i."""
    after_fde: list[list[np.ndarray]]
    wall_s: float
    trajectories: dict[str, np.ndarray] = field(default_factory=dict)
    """For qualitative cells: ``past`` [K, T, 2], ``truth``/``pred``/``start`` [K, H, 2] on the first task."""
    before_ade: list[np.ndarray] = field(default_factory=list)
    """``before_ade[j]``: per-example ADE of the starting model on task j's validation set (the story's
    pre-trained figure); empty for a stored cell without it."""
    shared_tasks: list[bool] = field(default_factory=list)
    """``shared_tasks[j]``: task j's data is the same for every seed (a study's recorded environment),
    so its tracks are the same pedestrians in every seed's cell; empty: none is."""
    val_tracks: list[np.ndarray] = field(default_factory=list)
    """``val_tracks[j]``: the track id of each window of task j's validation set (the clusters of the
    bootstrap and of the paired test); empty for a stored cell without them."""


class _StepReporter:
    """Sends the cell's optimiser steps to the reproduction's progress bars (every few steps)."""

    def __init__(self, queue: Any, index: int, every: int = 5) -> None:
        self.queue, self.index, self.every, self._pending = queue, index, every, 0

    @hookimpl
    def scl_after_batch(self) -> None:
        self._pending += 1
        if self._pending >= self.every:
            self.queue.put((self.index, self._pending))
            self._pending = 0

    @hookimpl
    def scl_after_task(self) -> None:
        if self._pending:
            self.queue.put((self.index, self._pending))
            self._pending = 0


class _StartModel:
    """Keeps a copy of the model as it was before the first task (the pre-trained one)."""

    def __init__(self) -> None:
        self.model: torch.nn.Module | None = None

    @hookimpl
    def scl_before_task(self, model: torch.nn.Module) -> None:
        if self.model is None:
            self.model = copy.deepcopy(model)


def cell_config(cell: Cell, spec: CellSpec) -> RunConfig:
    predictor, strategy = cell.predictor_strategy(spec.predictor)
    return RunConfig.resolve(None, **{"device": spec.device, "precision": spec.precision, **spec.run_options},
                             predictor=predictor, strategy=strategy, tasks=list(cell.order), seed=cell.seed,
                             agents=cell.agents)


def run_cell(cell: Cell, spec: CellSpec, index: int = 0, queue: Any = None, extra_plugins: tuple = ()) -> CellResult:
    """Run one cell (see module docstring); ``queue`` receives ``(index, steps)`` progress messages;
    ``extra_plugins`` join the run (``scl bench`` times a cell's parts with one)."""
    from scl_framework.drivers.sequence import SessionSpec, run_sequence

    torch.set_num_threads(spec.threads)
    started = time.perf_counter()
    start_model = _StartModel()
    plugins: list[Any] = [start_model, *extra_plugins]
    if queue is not None:
        plugins.append(_StepReporter(queue, index))
    tags = {"order": ",".join(cell.order), "method": cell.method, "agents": str(cell.agents or ""),
            "reproduction": spec.reproduction}
    config = cell_config(cell, spec)
    tasks = None
    if spec.environments:
        from scl_framework.experiments.study import study_tasks

        tasks = study_tasks(spec.environments, cell.order, config)
    outcome = run_sequence(config, tasks, ExampleCache(spec.cache_dir), SessionSpec(
        plugin_options={**spec.plugin_options, "own_progress": True},  # the grid draws its bars
        extra_plugins=plugins, run_name=cell.run_name, tags=tags, parent=spec.study))
    trajectories = {}
    if cell.seed == 0 and tuple(cell.order) == spec.qualitative_order:
        examples = outcome.validation[outcome.result["tasks"][0]]
        trajectories = predicted_trajectories(outcome.predictor, start_model.model, examples,
                                              spec.qualitative_examples)
    result = dict(outcome.result)
    return CellResult(
        cell=cell, result=result, wall_s=time.perf_counter() - started, trajectories=trajectories,
        after_ade=[[r.ade.numpy() for r in row] for row in outcome.after_task],
        after_fde=[[r.fde.numpy() for r in row] for row in outcome.after_task],
        before_ade=[r.ade.numpy() for r in outcome.before],
        shared_tasks=[spec.environments[name].recorded for name in cell.order] if spec.environments else [],
        val_tracks=[outcome.validation[label].get(schema.META_AGENT).cpu().numpy().astype(np.int64)
                    for label in outcome.result["tasks"]],
    )


@torch.no_grad()
def predicted_trajectories(model: torch.nn.Module, start: torch.nn.Module | None, examples, count: int
                           ) -> dict[str, np.ndarray]:
    """World-frame past, true and predicted future positions of ``count`` evenly spaced examples."""
    if len(examples) == 0:
        return {}
    picks = torch.linspace(0, len(examples) - 1, min(count, len(examples))).round().long()
    batch = examples[picks.to(examples.device)].exclude(schema.PRED)
    past = batch.get(schema.OBS_POS)  # [K, T, 2]
    here = past[:, -1:, :]

    def positions(vel: torch.Tensor) -> np.ndarray:
        return (here + torch.cumsum(vel.float(), dim=-2) * DT).cpu().numpy()

    out = {"past": past.cpu().numpy(), "truth": positions(batch.get(schema.TARGET_VEL)[:, -1])}
    for key, net in (("pred", model), ("start", start)):
        if net is not None:
            net.eval()
            out[key] = positions(net(batch.clone()).get(schema.PRED_VEL)[:, -1])
    return out
