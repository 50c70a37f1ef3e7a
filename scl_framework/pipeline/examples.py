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

from scl_framework.core import schema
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
                   t_tbptt: int, t_pred: int, size: int, seed: int, stride: int | None = None
                   ) -> tuple[TensorDict, dict[str, int]]:
    """``size`` examples drawn at random (fixed by ``seed``) from non-overlapping windows; with a
    ``stride``, every window starting each ``stride`` steps of a track instead (none drawn)."""
    examples, stats = aggregate_task(frames, extractors, task_index, t_tbptt, t_pred,
                                     stride=t_tbptt + t_pred if stride is None else stride)
    if stride is None and len(examples) > size:
        generator = torch.Generator().manual_seed(seed)
        examples = examples[torch.randperm(len(examples), generator=generator)[:size].sort().values]
    return examples, stats


SMALL_TRACKS, SMALL_WINDOWS = 30, 100
"""A validation set with fewer distinct tracks or windows than these is flagged ``small_validation``."""


def validation_size(examples: TensorDict) -> tuple[int, int, bool]:
    """(windows, distinct tracks, small) of a validation set: what its mean error can be trusted for."""
    windows = len(examples)
    tracks = int(torch.unique(examples.get(schema.META_AGENT)).numel()) if windows else 0
    return windows, tracks, tracks < SMALL_TRACKS or windows < SMALL_WINDOWS


