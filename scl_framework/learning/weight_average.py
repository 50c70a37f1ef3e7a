"""An exponential moving average of a model's weights, kept up to date by a hook after every step."""
from __future__ import annotations

import contextlib

import torch

from scl_framework.learning.hookspecs import hookimpl


class WeightAverage:
    """An exponential moving average of a model's weights, brought up to date after every optimiser
    step (a hook: register it with the trainer's plugins). Pre-training evaluates and keeps the
    average instead of the last weights: the validation error of ``lstm_grid`` moves by ~1 % from
    epoch to epoch, and the average smooths that noise out (docs/pretraining.md). :meth:`attach`
    names the model (pre-training does, once it has built it)."""

    def __init__(self, decay: float) -> None:
        self.decay = decay
        self.model: torch.nn.Module | None = None
        self.shadow: dict[str, torch.Tensor] = {}

    def attach(self, model: torch.nn.Module) -> None:
        self.model = model
        live = {k: v for k, v in model.state_dict().items() if v.is_floating_point()}
        self.shadow = {k: v.detach().clone() for k, v in live.items()}
        # the state dict's tensors share storage with the model's (updated in place by the optimiser)
        self._pairs = (list(self.shadow.values()), list(live.values()))

    @hookimpl
    def scl_after_batch(self) -> None:
        if self.model is None:
            return
        with torch.no_grad():
            torch._foreach_lerp_(*self._pairs, 1 - self.decay)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self.shadow.items()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        for k, v in state.items():
            self.shadow[k].copy_(v)

    @contextlib.contextmanager
    def applied(self):
        """The model with the averaged weights inside the block, its own after it."""
        own = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        self.model.load_state_dict(self.shadow, strict=False)
        try:
            yield self.model
        finally:
            self.model.load_state_dict(own)
