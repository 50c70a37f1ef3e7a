"""L2 to previous weights: the simplest regulariser against forgetting.

After each task the weights are remembered; later tasks pay
(strength / 2) * ||theta - theta_previous||^2, every parameter equally
important (EWC with the Fisher replaced by ones).

A strategy is any object with ``state_dict`` / ``load_state_dict`` (what a
checkpoint keeps: :class:`scl_framework.learning.strategy.Strategy`) and the
``scl_*`` hook methods it needs; ``@hookimpl`` is optional for them, and a
method whose name is no hook is an error when the run starts.
"""
from __future__ import annotations

from typing import Any

import torch

from scl_framework.learning.hookspecs import hookimpl


class L2ToPrevious:
    """Quadratic pull towards the weights at the end of the last task."""

    def __init__(self, strength: float = 1.0) -> None:
        self.strength = float(strength)
        self.anchor: dict[str, torch.Tensor] = {}

    @hookimpl
    def scl_after_task(self, model: torch.nn.Module) -> None:
        self.anchor = {name: p.detach().clone() for name, p in model.named_parameters() if p.requires_grad}

    @hookimpl
    def scl_loss_penalty(self, model: torch.nn.Module) -> torch.Tensor | None:
        if not self.anchor:
            return None
        squares = [(p - self.anchor[name]).pow(2).sum() for name, p in model.named_parameters() if name in self.anchor]
        return 0.5 * self.strength * torch.stack(squares).sum()

    def state_dict(self) -> dict[str, Any]:
        return {"anchor": self.anchor}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.anchor = dict(state["anchor"])
