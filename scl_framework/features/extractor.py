"""Per-frame feature extraction: a frame of n pedestrians -> a TensorDict [n] of model inputs.

Feature extractors are small callables that declare the ``obs`` keys they
write; a predictor names the extractors it needs and the task aggregator
buffers their output per pedestrian. Features are computed once per frame for
all pedestrians at once (vectorised), never once per pedestrian.

The aggregator always stores the kinematic features ``("obs", "pos")`` and
``("obs", "vel")`` itself; extractors add the rest (occupancy-grid encodings,
social vectors, ...).

:func:`extract_many` does the same for the rows of many frames at once (the
offline aggregation of a whole task, where nothing waits for a frame's
features): an extractor with a ``many(frames)`` method
(:class:`BatchedFeatureExtractor`) computes them in batches over frames, any
other is called frame by frame.
"""
from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

import numpy as np
import torch
from tensordict import TensorDict

from scl_framework.core import schema
from scl_framework.core.frame import Frame


@runtime_checkable
class FeatureExtractor(Protocol):
    """``extractor(frame) -> TensorDict`` with batch size [len(frame)] and keys ``out_keys``."""

    out_keys: Sequence[tuple[str, str]]

    def __call__(self, frame: Frame) -> TensorDict: ...


@runtime_checkable
class BatchedFeatureExtractor(FeatureExtractor, Protocol):
    """A :class:`FeatureExtractor` that also takes many frames at once.

    ``many(frames)`` returns the rows of all frames in order, batch size [sum of
    len(frame)]: ``torch.cat([extractor(f) for f in frames])`` within float rounding.
    """

    def many(self, frames: Sequence[Frame]) -> TensorDict: ...


def kinematics(frame: Frame) -> TensorDict:
    """The features every example carries: world position and velocity, [n, 2] each."""
    return TensorDict(
        {
            schema.OBS_POS: torch.from_numpy(frame.positions.astype(np.float32)),
            schema.OBS_VEL: torch.from_numpy(frame.velocities.astype(np.float32)),
        },
        batch_size=[len(frame)],
    )


def extract(frame: Frame, extractors: Sequence[FeatureExtractor]) -> TensorDict:
    """Kinematics plus every extractor's features for all pedestrians of ``frame``."""
    features = kinematics(frame)
    for extractor in extractors:
        features.update(extractor(frame))
    return features


def extract_many(frames: Sequence[Frame], extractors: Sequence[FeatureExtractor]) -> TensorDict:
    """:func:`extract` for the rows of all ``frames`` in order, [sum of len(frame)]: batched over
    frames by every :class:`BatchedFeatureExtractor`, frame by frame by any other extractor."""
    rows = sum(len(frame) for frame in frames)

    def stacked(parts: list[np.ndarray]) -> torch.Tensor:
        values = np.concatenate(parts).reshape(rows, 2) if parts else np.zeros((0, 2))
        return torch.from_numpy(values.astype(np.float32))

    features = TensorDict({schema.OBS_POS: stacked([f.positions for f in frames]),
                           schema.OBS_VEL: stacked([f.velocities for f in frames])}, batch_size=[rows])
    for extractor in extractors:
        if isinstance(extractor, BatchedFeatureExtractor):
            features.update(extractor.many(frames))
        elif frames:
            features.update(torch.cat([extractor(frame) for frame in frames]))
    return features
