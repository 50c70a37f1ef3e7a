"""Constant velocity: the future velocity is the current one.

No learning. Schöller et al. (2020) showed this simple model to be a strong
baseline for pedestrian prediction; its limit is that it ignores obstacles
and other pedestrians.
"""
from __future__ import annotations

from tensordict import TensorDictBase

from scl_framework.core import schema
from scl_framework.learning.predictor import Predictor


class ConstantVelocity(Predictor):
    """``("obs", "vel")`` [B, T, 2] -> ``("pred", "vel")`` [B, T, H, 2], repeated H times."""

    in_keys = [schema.OBS_VEL]
    out_keys = [schema.PRED_VEL]

    def __init__(self, horizon: int = 15, **_options) -> None:
        super().__init__()
        self.horizon = int(horizon)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        vel = td.get(schema.OBS_VEL)
        td.set(schema.PRED_VEL, vel.unsqueeze(-2).expand(*vel.shape[:-1], self.horizon, 2))
        return td
