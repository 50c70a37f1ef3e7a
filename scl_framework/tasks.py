"""Tasks: a named training stream and a held-out validation stream of frames.

For simulated environments the validation stream is a separate simulation
(another seed), so validation examples are never trained on; the seeds depend
only on the environment name, the run seed and how often the environment
already appeared in the sequence, so every method (and every task order) sees
the same data for the same seed: comparisons are paired.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import torch
from tensordict import TensorDict

from scl_framework.aggregation import TaskAggregator
from scl_framework.features import FeatureExtractor
from scl_framework.frames import Frame
from scl_framework.plugin_manager import build_environment


@dataclass(frozen=True)
class TaskSpec:
    """One task: where its training and validation frames come from."""

    name: str
    train_frames: Callable[[], Iterable[Frame]]
    val_frames: Callable[[], Iterable[Frame]]
    key: str | None = None
    """What the frames depend on (environment, options, seed, occurrence, durations): the key of
    :class:`~scl_framework.example_cache.ExampleCache`; None: not cacheable."""


def stream_seed(*parts: Any) -> int:
    """A stable 31-bit seed from any parts (``zlib.crc32``: the same in every process)."""
    return zlib.crc32(":".join(map(str, parts)).encode()) & 0x7FFFFFFF


def simulated_tasks(names: Sequence[str], seed: int, duration: float, agents: int | None = None,
                    val_duration: float | None = None, **env_options: Any) -> list[TaskSpec]:
    """Tasks streamed from registered environments (``--tasks square,obstacle,hall``)."""
    val_duration = duration if val_duration is None else val_duration
    tasks = []
    for index, name in enumerate(names):
        occurrence = list(names[:index]).count(name)
        kwargs = dict(env_options, agents=agents) if agents is not None else dict(env_options)
        build_environment(name, seed=0, **kwargs)  # fail early on an unknown name or bad option

        def frames(split: str, length: float, name=name, occurrence=occurrence, kwargs=kwargs):
            env = build_environment(name, seed=stream_seed(name, seed, occurrence, split), **kwargs)
            return env.frames(length)

        tasks.append(TaskSpec(
            name=name,
            train_frames=lambda f=frames: f("train", duration),
            val_frames=lambda f=frames: f("val", val_duration),
            key=f"{name}|{sorted(kwargs.items())}|seed={seed}|occurrence={occurrence}|T={duration}|Tv={val_duration}",
        ))
    return tasks


def task_labels(tasks: Sequence[TaskSpec]) -> list[str]:
    """Unique labels of the tasks of a sequence (``hall``, ``hall-2`` for a repeated one)."""
    labels = []
    for index, task in enumerate(tasks):
        seen = [t.name for t in tasks[:index]].count(task.name)
        labels.append(task.name if seen == 0 else f"{task.name}-{seen + 1}")
    return labels


def aggregate_task(frames: Iterable[Frame], extractors: Sequence[FeatureExtractor], task_index: int,
                   t_tbptt: int, t_pred: int, stride: int) -> tuple[TensorDict, dict[str, int]]:
    aggregator = TaskAggregator(extractors, t_tbptt=t_tbptt, t_pred=t_pred, stride=stride, task_index=task_index)
    aggregator.extend(frames)
    return aggregator.examples(), dict(aggregator.stats)


def validation_set(frames: Iterable[Frame], extractors: Sequence[FeatureExtractor], task_index: int,
                   t_tbptt: int, t_pred: int, size: int, seed: int) -> tuple[TensorDict, dict[str, int]]:
    """``size`` examples drawn at random (fixed by ``seed``) from non-overlapping windows."""
    examples, stats = aggregate_task(frames, extractors, task_index, t_tbptt, t_pred, stride=t_tbptt + t_pred)
    if len(examples) > size:
        generator = torch.Generator().manual_seed(seed)
        examples = examples[torch.randperm(len(examples), generator=generator)[:size].sort().values]
    return examples, stats


