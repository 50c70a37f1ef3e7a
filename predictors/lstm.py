"""A small LSTM on the pedestrian's own velocity: no map, no neighbours.

An ablation of ``lstm_grid`` (the dynamics stream alone) and a fast trainable
predictor for tests, soak runs and quick experiments. Starts from random
weights unless a checkpoint is given.
"""
from __future__ import annotations

import copy

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from scl_framework.core import schema
from scl_framework.learning.loop_lstm import LoopLSTM
from scl_framework.learning.predictor import Predictor


class VelocityLSTM(Predictor):
    """``("obs", "vel")`` [B, T, 2] -> LSTM(hidden) -> Linear -> ``("pred", "vel")`` [B, T, H, 2]."""

    in_keys = [schema.OBS_VEL]
    out_keys = [schema.PRED_VEL]

    def __init__(self, hidden: int = 64, horizon: int = 15, checkpoint: str | None = None) -> None:
        super().__init__()
        self.hidden, self.horizon = int(hidden), int(horizon)
        self.lstm: nn.Module = nn.LSTM(2, self.hidden, batch_first=True)
        self.head = nn.Linear(self.hidden, 2 * self.horizon)
        if checkpoint is not None:
            self.load_state_dict(torch.load(checkpoint, weights_only=True, map_location="cpu"))

    def _predict(self, vel: torch.Tensor, state=None):
        out, state = self.lstm(vel, state)
        pred = self.head(out).unflatten(-1, (self.horizon, 2)) + vel.unsqueeze(-2)  # residual on CV
        return pred, state

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        pred, _ = self._predict(td.get(schema.OBS_VEL))
        td.set(schema.PRED_VEL, pred)
        return td

    def initial_state(self, obs: TensorDictBase) -> TensorDictBase:
        """Zero LSTM states for new tracks [n] (without it, streaming would restart every frame)."""
        n = obs.batch_size[0]
        return TensorDict({"h": torch.zeros(n, self.hidden), "c": torch.zeros(n, self.hidden)}, batch_size=[n])

    def step(self, obs: TensorDictBase, state: TensorDictBase | None):
        vel = obs.get(schema.OBS_VEL).unsqueeze(1)  # [n, 1, 2]
        hc = None if state is None else (state["h"].unsqueeze(0), state["c"].unsqueeze(0))
        pred, (h, c) = self._predict(vel, hc)
        return pred[:, -1], TensorDict({"h": h[0], "c": c[0]}, batch_size=[len(vel)])

    def vmappable(self) -> "VelocityLSTM":
        """A twin sharing this model's parameter tensors, with the LSTM written in matmuls."""
        twin = copy.copy(self)  # shallow: same head, same parameters
        twin._modules = dict(self._modules, lstm=LoopLSTM(self.lstm))
        return twin
