"""The heading-aligned ego frame shared by the feature extractors and the predictors.

A pedestrian's heading is the direction of its current velocity. Below
``MIN_SPEED`` the direction of a velocity is noise, so a (nearly) standing
pedestrian gets heading 0, i.e. its ego frame is the world frame. The rule is
stateless on purpose: a feature extractor sees one frame, and the model must
use exactly the same rotation as the extractor did.

In the ego frame +x points along the heading and +y to the pedestrian's left.
"""
from __future__ import annotations

import numpy as np
import torch

MIN_SPEED = 0.1
"""m/s; slower pedestrians keep the world orientation."""


def heading(velocity: np.ndarray) -> np.ndarray:
    """[..., 2] world velocities -> [...] heading angles (rad) by the rule above."""
    speed = np.linalg.norm(velocity, axis=-1)
    angle = np.arctan2(velocity[..., 1], velocity[..., 0])
    return np.where(speed >= MIN_SPEED, angle, 0.0)


def heading_torch(velocity: torch.Tensor) -> torch.Tensor:
    """:func:`heading` for torch tensors (differentiable-free, vmap-safe)."""
    speed = velocity.norm(dim=-1)
    angle = torch.atan2(velocity[..., 1], velocity[..., 0])
    return torch.where(speed >= MIN_SPEED, angle, torch.zeros_like(angle))


def to_ego(vectors: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate world vectors [..., k, 2] into ego frames of angles [...] (rotation by -angle)."""
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y], axis=-1)


def rotate_torch(vectors: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate [..., 2] vectors by the angle whose cos/sin broadcast against ``vectors[..., 0]``."""
    x, y = vectors[..., 0], vectors[..., 1]
    return torch.stack([cos * x - sin * y, sin * x + cos * y], dim=-1)
