"""Pre-training a predictor on recorded ETH/UCY scenes, through the framework's own path.

Scenes -> frames (:mod:`scl_framework.sources.eth_ucy`) -> :class:`TaskAggregator`
with the predictor's feature extractors -> one task of examples -> the
:class:`Trainer` with the plugin manager's hooks (MLflow tracking, progress
bars), exactly as online adaptation runs; only the budget differs (epochs
over the whole set instead of a fixed number of steps).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Sequence

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from scl_framework.pipeline.aggregation import TaskAggregator
from scl_framework.sources.eth_ucy import load_scene, scene_path
from scl_framework.features.extractor import FeatureExtractor
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.metrics import evaluate, model_device
from scl_framework.core.types import EvalResult, TaskInfo
from scl_framework.learning.trainer import Trainer, TrainConfig

PRETRAIN = TrainConfig(steps=0, batch_size=20, lr=2e-3, weight_decay=5e-4, grad_clip=0.5, eval_every=0)
"""The authors' pre-training optimiser: Adam lr 2e-3, weight decay 5e-4, clipping 0.5, batch 20."""


def scene_examples(data_dir: str | Path, scenes: Sequence[str], extractors: Sequence[FeatureExtractor],
                   stride: int, t_tbptt: int = 15, t_pred: int = 15) -> tuple[TensorDict, dict[str, int]]:
    """Examples of every scene (each scene its own stream: ids are unique per file only)."""
    paths = [scene_path(data_dir, s) for s in scenes]  # fail on a missing scene before any work
    parts, counts = [], {}
    for index, (scene, path) in enumerate(zip(scenes, paths)):
        aggregator = TaskAggregator(extractors, t_tbptt=t_tbptt, t_pred=t_pred, stride=stride, task_index=index)
        examples = aggregator.extend(load_scene(path)).examples()
        counts[scene] = len(examples)
        if len(examples):
            parts.append(examples)
    if not parts:
        raise ValueError(f"no examples in scenes {', '.join(scenes)}")
    return torch.cat(parts, 0), counts


def evaluate_scenes(model: torch.nn.Module, data_dir: str | Path, scenes: Sequence[str],
                    stride: int, precision: str = "fp32") -> tuple[EvalResult, dict[str, int]]:
    """ADE/FDE at 3 s of ``model`` on every window (every ``stride`` steps) of ``scenes``, on the
    model's device."""
    examples, counts = scene_examples(data_dir, scenes, model.feature_extractors(), stride)
    return evaluate(model, examples, precision=precision), counts


def pretrain(model: torch.nn.Module, examples: TensorDict, epochs: int, hooks, seed: int,
             config: TrainConfig = PRETRAIN, precision: str = "fp32") -> Trainer:
    """``epochs`` passes over ``examples`` (shuffled batches, seeded) with the framework's trainer,
    on the model's device (``examples`` are moved there)."""
    steps = epochs * math.ceil(len(examples) / config.batch_size)
    examples = examples.to(model_device(model))
    trainer = Trainer(model, hooks, config, generator=torch.Generator().manual_seed(seed), precision=precision)
    trainer.adapt(TaskInfo(index=0, name="eth_ucy", n_tasks=1, steps=steps), examples)
    return trainer


class EpochProgress:
    """One tqdm bar over the epochs of pre-training, with the last epoch's mean loss."""

    def __init__(self, epochs: int) -> None:
        self.bar = tqdm(total=epochs, desc="pretrain", unit="epoch", file=sys.stderr, mininterval=0)
        self._losses: list[float] = []

    @hookimpl
    def scl_after_batch(self, losses: dict[str, float]) -> None:
        self._losses.append(losses["task"])

    @hookimpl
    def scl_after_epoch(self, epoch: int) -> None:
        self.bar.set_postfix(loss=f"{sum(self._losses) / max(1, len(self._losses)):.4f}")
        self.bar.update(1)
        self._losses.clear()

    @hookimpl
    def scl_after_task(self) -> None:
        self.bar.close()
