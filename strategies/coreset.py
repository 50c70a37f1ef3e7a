"""Coreset rehearsal, the paper's Coreset Rehearsal strategy.

A memory of constant size N holds examples of earlier tasks. Each task is
learned on its own data joined with the whole coreset (the trainer shuffles
the union uniformly: D_hat = D_k U D_coreset). After the task, M random
examples of it overwrite M random slots of the coreset (the first task, or any
task while the coreset is not full, fills free slots first), so every stored
example survives an update with probability 1 - M / N and older tasks fade
out geometrically. The memory is a
:class:`~scl_framework.learning.replay_memory.ReplayMemory` with the ``random`` policy
(torchrl ``TensorDictReplayBuffer`` with a random-replacement writer); all random
choices (the task's examples, the replaced slots) come from one generator seeded by ``seed``.
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from scl_framework.core.errors import UserError
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.replay_memory import ReplayMemory


class Coreset:
    """Rehearse a constant-size random memory of earlier tasks' examples."""

    def __init__(self, size: int = 100, update: int = 20, seed: int = 0) -> None:
        if size < 1 or not 0 <= update <= size:
            raise UserError(f"coreset needs size >= 1 and 0 <= update <= size, got {size}, {update}")
        self.size, self.update = int(size), int(update)
        self.generator = torch.Generator().manual_seed(seed)
        self.memory = ReplayMemory(self.size, "random", self.generator)

    def examples(self) -> TensorDict:
        """The coreset's current contents [<= N]."""
        return self.memory.examples()

    @hookimpl
    def scl_train_data(self, task_data: TensorDictBase) -> TensorDictBase | None:
        memory = self.examples()
        return memory.to(task_data.device) if len(memory) else None

    @hookimpl
    def scl_after_task(self, task_data: TensorDictBase) -> None:
        free = self.size - len(self.memory)
        count = min(len(task_data), max(self.update, free))
        if count == 0:
            return
        chosen = torch.randperm(len(task_data), generator=self.generator)[:count]
        self.memory.add(task_data[chosen.to(task_data.device)])

    def state_dict(self) -> dict[str, Any]:
        return self.memory.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.memory.load_state_dict(state)
