"""The base class of every predictor: TensorDict in, TensorDict out, declared keys.

A predictor is a ``tensordict.nn.TensorDictModuleBase`` (so an ``nn.Module``)
that reads ``in_keys`` of a batch of examples with batch size [B] and time
dimension T and writes ``("pred", "vel")`` [B, T, H, 2]: for every step of
the window, the next H velocities. Recurrent predictors start each window from
a zero state and carry their state along the T steps (truncated BPTT).

Besides ``forward`` a predictor provides:

- ``feature_extractors()``: the per-frame extractors whose keys it reads
  (beyond position and velocity), used by the task aggregator;
- ``vmappable()``: a module with the *same parameters* whose forward works
  under ``torch.func.vmap`` (for per-example gradients; ``nn.LSTM`` does not
  vectorise in torch 2.13, an LSTM written with Linear layers does); a twin
  made of ``nn.Linear`` and ``LoopLSTM`` modules also gets the faster
  activations path of :mod:`scl_framework.learning.per_example`;
- ``step(obs, state)``: one step of streaming inference for n tracked
  pedestrians (obs [n]), returning ([n, H, 2] velocities, new state [n] or None);
  the per-track bookkeeping of states lives in :mod:`scl_framework.drivers.serving`;
- ``sample(td, k, generator)``: k samples of the predicted futures [k, B, T, H, 2] for
  best-of-K metrics (minADE/minFDE). A deterministic predictor (``stochastic`` False, the
  default) returns its one prediction (k = 1), whatever k is asked for. Losses (training, EWC's
  Fisher, the coreset's scores) always use ``forward``: for a stochastic predictor that is its
  most likely future.

Predictors are registered under the ``scl_framework.predictors`` entry-point
group and constructed by name with keyword options.
"""
from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from scl_framework.core import schema
from scl_framework.features.extractor import FeatureExtractor


class Predictor(TensorDictModuleBase):
    """Base class of predictors (see the module docstring)."""

    in_keys: list = [schema.OBS_VEL]
    out_keys: list = [schema.PRED_VEL]
    horizon: int = 15
    decoupled_weight_decay: bool = False
    """The default of ``TrainConfig.decoupled_weight_decay`` for adapting this predictor online
    (False: the paper's coupled L2)."""
    stochastic: bool = False
    """Whether :meth:`sample` draws several different futures (False: it returns one)."""

    def feature_extractors(self) -> Sequence[FeatureExtractor]:
        return ()

    @property
    def trainable(self) -> bool:
        """Whether there is anything to adapt (a constant-velocity model has nothing)."""
        return any(p.requires_grad for p in self.parameters())

    def vmappable(self) -> torch.nn.Module:
        """A module computing the same function with the same parameter names, fit for vmap."""
        return self

    def forward(self, td: TensorDictBase) -> TensorDictBase:  # pragma: no cover - abstract
        raise NotImplementedError

    def initial_state(self, obs: TensorDictBase) -> TensorDictBase | None:
        """The streaming state [n] of tracks first seen in ``obs`` [n] (None: stateless)."""
        return None

    def step(self, obs: TensorDictBase, state: TensorDictBase | None
             ) -> tuple[torch.Tensor, TensorDictBase | None]:
        """Streaming inference default: run ``forward`` on a window of one step."""
        window = obs.unsqueeze(1)  # [n, 1]
        return self.forward(window).get(schema.PRED_VEL)[:, -1], None

    def sample(self, td: TensorDictBase, k: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """[k, B, T, H, 2] sampled future velocities; a deterministic predictor's one prediction [1, ...]."""
        return self.forward(td.exclude(schema.PRED)).get(schema.PRED_VEL).unsqueeze(0)
