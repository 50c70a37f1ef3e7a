"""Constant velocity with sampled headings: the stochastic baseline of Schöller et al. (2020), OUR-S.

Each sample rotates the whole constant-velocity prediction by one angle drawn from
a normal distribution (standard deviation ``angle_std`` degrees, 25 in the paper),
speed unchanged: a cheap multimodal baseline for best-of-K metrics. ``forward``
(used by every loss) is the unrotated, most likely future: plain constant velocity.
Nothing to learn.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from scl_framework.core import schema
from scl_framework.predictors.cv import ConstantVelocity


class SampledHeadingCV(ConstantVelocity):
    """``sample`` -> [k, B, T, H, 2]: the current velocity rotated by k angles ~ N(0, angle_std deg)."""

    stochastic = True

    def __init__(self, horizon: int = 15, angle_std: float = 25.0, **_options) -> None:
        super().__init__(horizon)
        if not 0 <= float(angle_std) <= 180:
            from scl_framework.core.errors import UserError

            raise UserError(f"cvm-s option angle_std must be in [0, 180] degrees, got {angle_std}")
        self.angle_std = float(angle_std)

    def sample(self, td: TensorDictBase, k: int, generator: torch.Generator | None = None) -> torch.Tensor:
        vel = td.get(schema.OBS_VEL)  # [B, T, 2]
        angle = torch.randn((k, *vel.shape[:-1]), generator=generator, dtype=vel.dtype).to(vel.device)
        angle = angle * math.radians(self.angle_std)
        cos, sin = angle.cos(), angle.sin()
        x, y = vel[..., 0], vel[..., 1]
        rotated = torch.stack([cos * x - sin * y, sin * x + cos * y], -1)  # [k, B, T, 2]
        return rotated.unsqueeze(-2).expand(*rotated.shape[:-1], self.horizon, 2)
