"""DER: dark experience replay (Buzzega, Boschini, Porrello, Abati and Calderara 2020, "Dark
Experience for General Continual Learning: a Strong, Simple Baseline", NeurIPS), regression form.

ER keeps examples with their targets; DER keeps examples with the model's own
outputs at the time they were seen (the "dark knowledge" of the network's
function, there logits, here predicted velocities), and at every step pulls the
current outputs on a replayed mini-batch towards the stored ones:

    L = L_pred(current batch) + alpha * mean over replayed X of || f(X) - z_X ||²

with z_X the predictions [T, H, 2] stored with X, the distance on L_pred's
scale (squared norm over the two velocity components, averaged over the T steps
and H horizon steps: :func:`~scl_framework.learning.model_tools.velocity_mse`).
The stored outputs are those of the step's own forward pass (``scl_batch_loss``
gets them: no extra forward), written with the example into a reservoir memory
of the whole stream (:class:`~scl_framework.learning.replay_memory.ReplayMemory`),
as in ER. One replayed mini-batch costs one extra forward and backward of
``batch`` examples per step.

Defaults: ``alpha=0.3`` (the paper's value for its 200-example memory on
Seq-CIFAR-10 and Seq-TinyImageNet, best hyperparameters of its appendix),
``size=200``, ``batch=20`` (the trainer's batch). Every random choice comes
from one generator seeded by ``seed``; memory and generator are the state.
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from scl_framework.core import schema
from scl_framework.core.errors import UserError
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.model_tools import predict, velocity_mse
from scl_framework.learning.replay_memory import ReplayMemory


class DER:
    """Match the stored predictions of a reservoir memory of the whole stream."""

    def __init__(self, alpha: float = 0.3, size: int = 200, batch: int = 20, seed: int = 0) -> None:
        if size < 1 or batch < 1 or alpha < 0:
            raise UserError(f"der needs alpha >= 0, size >= 1 and batch >= 1, got {alpha}, {size}, {batch}")
        self.alpha, self.size, self.batch = float(alpha), int(size), int(batch)
        self.memory = ReplayMemory(self.size, "reservoir", seed=seed)

    def replay_terms(self, model: torch.nn.Module, device: torch.device) -> torch.Tensor | None:
        """alpha * the distance of the model's predictions to the stored ones on a replayed mini-batch."""
        if not len(self.memory):
            return None
        replayed = self.memory.sample(self.batch, device)
        return self.alpha * velocity_mse(predict(model, replayed), replayed.get(schema.PRED_VEL)).mean()

    @hookimpl
    def scl_batch_loss(self, model: torch.nn.Module, batch: TensorDictBase,
                       predictions: torch.Tensor) -> torch.Tensor | None:
        term = self.replay_terms(model, predictions.device)
        self.memory.add(batch.exclude(schema.PRED).set(schema.PRED_VEL, predictions.detach().float()))
        return term

    def state_dict(self) -> dict[str, Any]:
        return {"memory": self.memory.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.memory.load_state_dict(state["memory"])
