"""Recorded scenes as training examples, with augmented versions: mirrored, scaled, played backwards.

Pre-training (:mod:`scl_framework.drivers.pretraining`) learns from every
scene of ETH/UCY and, with its options, from versions of them that are as
valid as the recordings: the scene reflected (pedestrians who keep to the
other side), scaled (faster and slower walkers) and reversed in time.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from scl_framework.core.frame import DT, Frame
from scl_framework.features.extractor import FeatureExtractor
from scl_framework.pipeline.aggregation import TaskAggregator
from scl_framework.sources.eth_ucy import load_scene, scene_path


def mirrored(frames: Iterable[Frame]) -> list[Frame]:
    """The scene reflected across the x axis (y -> -y): pedestrians who keep to the other side."""
    flip = np.array([1.0, -1.0])
    return [dataclasses.replace(f, positions=f.positions * flip, velocities=f.velocities * flip) for f in frames]


def scaled(frames: Iterable[Frame], factor: float) -> list[Frame]:
    """The scene with every position and velocity times ``factor``: the same paths walked
    ``factor`` times as fast in a world ``factor`` times as large (the scenes have no map)."""
    return [dataclasses.replace(f, positions=f.positions * factor, velocities=f.velocities * factor) for f in frames]


def backwards(frames: Sequence[Frame]) -> list[Frame]:
    """The scene played backwards in time, velocities the backward differences of the reversed
    tracks (as the loader computes them; a track's first sample keeps its negated velocity)."""
    end, last, out = frames[-1].time + frames[0].time, {}, []
    for frame in reversed(frames):
        velocities = -frame.velocities.copy()
        for i, (track, position) in enumerate(zip(frame.ids.tolist(), frame.positions)):
            if track in last and abs(last[track][0] - frame.time - DT) < DT / 4:
                velocities[i] = (position - last[track][1]) / DT
            last[track] = (frame.time, position)
        out.append(dataclasses.replace(frame, time=end - frame.time, velocities=velocities))
    return out


def augmented(frames: list[Frame], mirror: bool = False, scales: Sequence[float] = (), reverse: bool = False
              ) -> list[list[Frame]]:
    """The scene and its augmented versions: x (1 + mirror) x (1 + len(scales)) x (1 + reverse)."""
    versions = [frames] + ([mirrored(frames)] if mirror else [])
    versions += [scaled(v, factor) for factor in scales for v in versions]
    return versions + ([backwards(v) for v in versions] if reverse else [])


def scene_examples(data_dir: str | Path, scenes: Sequence[str], extractors: Sequence[FeatureExtractor],
                   stride: int, window: tuple[int, int] = (15, 15), mirror: bool = False,
                   scales: Sequence[float] = (), reverse: bool = False) -> tuple[TensorDict, dict[str, int]]:
    """Examples of every scene (each scene its own stream: ids are unique per file only), with the
    augmented versions of :func:`augmented`; ``window``: (t_tbptt, t_pred) steps."""
    paths = [scene_path(data_dir, s) for s in scenes]  # fail on a missing scene before any work
    parts, counts = [], {}
    for index, (scene, path) in enumerate(zip(scenes, paths)):
        frames = load_scene(path)
        counts[scene] = 0
        for version in augmented(frames, mirror, scales, reverse):
            aggregator = TaskAggregator(extractors, t_tbptt=window[0], t_pred=window[1], stride=stride,
                                        task_index=index)
            examples = aggregator.extend(version).examples()
            counts[scene] += len(examples)
            if len(examples):
                parts.append(examples)
    if not parts:
        raise ValueError(f"no examples in scenes {', '.join(scenes)}")
    return torch.cat(parts, 0), counts
