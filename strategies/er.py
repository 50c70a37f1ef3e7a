"""ER: experience replay with a reservoir memory (Chaudhry et al. 2019, "On Tiny Episodic
Memories in Continual Learning"; the form of Mammoth and Renate).

Every mini-batch the learner trains on is offered to a memory of ``size``
examples kept by reservoir sampling, so that the memory is at every moment a
uniform sample of the whole stream seen so far, whatever the task boundaries
(it needs none: it works alike in task-free streams). At every step a
mini-batch of ``batch`` examples drawn at random from the memory is replayed:
its loss is added to the task loss of the current batch,

    L = L_pred(current batch) + L_pred(replayed batch),

one backward pass for both (``scl_batch_loss``). The current batch is offered
to the memory after the replayed one is drawn, so it is never replayed in its
own step. An example trained on in several epochs is offered once per epoch,
as in Mammoth.

Defaults: ``size=200`` (the smallest memory of the DER paper's benchmarks, which
compare ER, DER and DER++ at equal memory), ``batch=20`` (the trainer's batch,
as Mammoth's minibatch_size defaults to the batch size). Every random choice
comes from one generator seeded by ``seed``; the memory and that generator are
the state. The loss is the trainer's ``loss_fn`` once one was seen
(``scl_after_task``), L_pred before.
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from scl_framework.core import schema
from scl_framework.core.errors import UserError
from scl_framework.learning.hookspecs import LossFn, hookimpl
from scl_framework.learning.metrics import prediction_loss
from scl_framework.learning.replay_memory import ReplayMemory


class ER:
    """Replay a mini-batch of a reservoir memory of the whole stream at every step."""

    def __init__(self, size: int = 200, batch: int = 20, seed: int = 0) -> None:
        if size < 1 or batch < 1:
            raise UserError(f"er needs size >= 1 and batch >= 1, got {size}, {batch}")
        self.size, self.batch = int(size), int(batch)
        self.memory = ReplayMemory(self.size, "reservoir", seed=seed)
        self.loss_fn: LossFn = prediction_loss

    @hookimpl
    def scl_batch_loss(self, model: torch.nn.Module, batch: TensorDictBase,
                       predictions: torch.Tensor) -> torch.Tensor | None:
        replayed = self.memory.sample(self.batch, predictions.device) if len(self.memory) else None
        self.memory.add(batch.exclude(schema.PRED))
        return None if replayed is None else self.loss_fn(model, replayed).mean()

    @hookimpl
    def scl_after_task(self, loss_fn: LossFn) -> None:
        self.loss_fn = loss_fn

    def state_dict(self) -> dict[str, Any]:
        return {"memory": self.memory.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.memory.load_state_dict(state["memory"])
