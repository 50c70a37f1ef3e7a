"""Per-frame feature extraction: a frame of n pedestrians -> a TensorDict [n] of model inputs.

Feature extractors are small callables that declare the ``obs`` keys they
write; a predictor names the extractors it needs and the task aggregator
buffers their output per pedestrian. Features are computed once per frame for
all pedestrians at once (vectorised), never once per pedestrian.

The aggregator always stores the kinematic features ``("obs", "pos")`` and
``("obs", "vel")`` itself; extractors add the rest (occupancy-grid encodings,
social vectors, ...).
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
