"""A task's frames -> its training examples and its validation set (TensorDicts [N]).

A task is aggregated offline, all its frames at once, so its features are
computed in batches over frames (``TaskAggregator(defer_features=True)``), not
frame by frame as the live learner must: the same examples, within float
rounding, in a fraction of the time.
"""
from __future__ import annotations

from typing import Iterable, Sequence

import torch
from tensordict import TensorDict

from scl_framework.core.frame import Frame
from scl_framework.features.extractor import FeatureExtractor
from scl_framework.pipeline.aggregation import TaskAggregator


def aggregate_task(frames: Iterable[Frame], extractors: Sequence[FeatureExtractor], task_index: int,
                   t_tbptt: int, t_pred: int, stride: int) -> tuple[TensorDict, dict[str, int]]:
    """All examples of a task's ``frames`` [N] and the aggregator's counts of stream defects."""
    aggregator = TaskAggregator(extractors, t_tbptt=t_tbptt, t_pred=t_pred, stride=stride, task_index=task_index,
                                defer_features=True)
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


