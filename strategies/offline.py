"""Offline: joint training on all data seen so far, the paper's upper bound.

Every earlier task's full aggregated data set is kept and rehearsed together
with the current task's (the trainer shuffles the union uniformly), so nothing
needs to be remembered in the weights: forgetting is only limited by capacity
and by the fixed step budget spread over a growing data set. Memory grows with
every task, which is what continual learning strategies try to avoid.
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from scl_framework.learning.hookspecs import hookimpl


class Offline:
    """Rehearse every earlier task's complete data."""

    def __init__(self) -> None:
        self.seen: list[TensorDictBase] = []
        """The data sets of the finished tasks, in order."""

    @hookimpl
    def scl_train_data(self, task_data: TensorDictBase) -> TensorDictBase | None:
        return torch.cat([d.to(task_data.device) for d in self.seen], 0) if self.seen else None

    @hookimpl
    def scl_after_task(self, task_data: TensorDictBase) -> None:
        if len(task_data):
            self.seen.append(task_data.detach().clone())

    def state_dict(self) -> dict[str, Any]:
        return {"seen": [d.to_dict() for d in self.seen]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.seen = [TensorDict.from_dict(d, batch_dims=1) for d in state["seen"]]
