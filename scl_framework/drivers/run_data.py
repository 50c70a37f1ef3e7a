"""The examples a run learns and is evaluated on, through the example cache, for every driver.

:func:`example_source` makes (or reuses, through an
:class:`~scl_framework.pipeline.example_cache.ExampleCache`) a task's
examples; :func:`validation_sets` every task's held-out validation examples;
:func:`play_back_to_back` the training examples of several environments on one
clock, as a task-free stream plays them.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from scl_framework.core import schema
from scl_framework.core.config import RunConfig
from scl_framework.core.errors import UserError
from scl_framework.core.frame import DT
from scl_framework.pipeline.aggregation import label_known
from scl_framework.pipeline.example_cache import ExampleCache
from scl_framework.pipeline.examples import aggregate_task, validation_set
from scl_framework.sources.tasks import TaskSpec, stream_seed


def example_source(config: RunConfig, cache: ExampleCache | None):
    """``(examples, window)``: ``examples(task, split, index, make)`` returns ``make()``'s examples
    through ``cache`` (keyed by task, split, predictor and window; uncached tasks and no cache: made
    anew), and the window sizes ``make`` takes. Both drivers build their examples through it;
    ``examples.seconds`` adds up the wall time spent in it (making or loading: the run result's
    ``timing.aggregate_s``)."""
    window = dict(t_tbptt=config.t_tbptt, t_pred=config.t_pred)
    features = f"{config.predictor}|{sorted(config.predictor_options.items())}|{sorted(window.items())}"

    def examples(task: TaskSpec, split: str, index: int, make):
        started = time.perf_counter()
        try:
            if cache is None or task.key is None:
                return make()
            return cache.get(f"{task.key}|{split}|{features}", index, make)
        finally:
            examples.seconds += time.perf_counter() - started

    examples.seconds = 0.0

    return examples, window


def played_frames(task: TaskSpec):
    """A task's frames, training part then held-out part, read only when iterated (a viewer's)."""
    yield from task.train_frames()
    yield from task.val_frames()


def validation_sets(config: RunConfig, tasks: Sequence[TaskSpec], labels: Sequence[str], extractors, examples,
                    window: dict) -> tuple[dict[str, TensorDict], dict[str, dict]]:
    """Every task's held-out validation examples and their data statistics, through the drivers'
    example cache ``examples(task, split, index, make)``: ``config.val_size`` windows drawn from a
    simulated task, every ``task.val_stride``-th window of a recorded one (both drivers use it)."""
    validation, data_stats = {}, {}
    for index, (label, task) in enumerate(zip(labels, tasks)):
        split = f"val|size={config.val_size}" if task.val_stride is None else f"val|stride={task.val_stride}"
        validation[label], data_stats[f"{label}/val"] = examples(task, split, index, (
            lambda task=task, label=label, index=index: validation_set(
                task.val_frames(), extractors, index, size=config.val_size,
                seed=stream_seed(label, config.seed, "val-draw"), stride=task.val_stride, **window)))
    return validation, data_stats


@dataclass
class BackToBack:
    """The environments' training examples in the order their labels become known."""

    examples: Any
    known: np.ndarray
    """[N] window index (time / DT) at which each example's label is known."""
    starts: list[int]
    """Window index at which each environment begins."""
    maps: list[Any]
    n_windows: int
    n_train: list[int]


def play_back_to_back(segments: Sequence[TaskSpec], labels: Sequence[str], examples, extractors,
                       config: RunConfig, data_stats: dict[str, Any]) -> BackToBack:
    """Every environment's training examples on one clock, sorted by when their labels are known."""
    window = dict(t_tbptt=config.t_tbptt, t_pred=config.t_pred)
    parts, known, starts, maps, n_train = [], [], [], [], []
    offset = 0
    for index, (label, task) in enumerate(zip(labels, segments)):
        frames = list(task.train_frames())
        if not frames:
            raise UserError(f"{label}: no frames to play")
        first, last = round(frames[0].time / DT), round(frames[-1].time / DT)
        data, data_stats[f"{label}/train"] = examples(task, f"train|stride={config.stride}", index, (
            lambda frames=frames, index=index: aggregate_task(frames, extractors, index, stride=config.stride,
                                                              **window)))
        shift = offset - first
        if len(data):
            data = data.clone()
            data.set(schema.META_TIME, data.get(schema.META_TIME) + shift * DT)
            parts.append(data)
            known.append(np.round(label_known(data, config.t_tbptt, config.t_pred).numpy() / DT).astype(np.int64))
        n_train.append(len(data))
        starts.append(offset)
        maps.append(frames[0].occupancy)
        offset += last - first + 1
    if not parts:
        raise UserError("the streams hold no complete example window")
    joined = torch.cat(parts, 0)
    order = np.argsort(np.concatenate(known), kind="stable")
    return BackToBack(joined[torch.as_tensor(order)], np.concatenate(known)[order], starts, maps, offset, n_train)
