"""LwF: learning without forgetting (Li and Hoiem 2016, ECCV; TPAMI 2018), regression form.

At each task boundary the model is frozen into a teacher. While the next task
is learned, the predictions of the model on the current batch are pulled
towards the teacher's predictions on the same batch:

    L = L_pred(batch) + lam * mean over X of the batch of || f(X) - f_teacher(X) ||²

The distance is on L_pred's scale (squared norm of the velocity difference,
averaged over the T steps and H horizon steps:
:func:`~scl_framework.learning.model_tools.velocity_mse`); the paper's
distillation is a temperature-scaled cross-entropy of class outputs, whose
regression counterpart this is. The current batch's predictions are those of
the task loss's own forward pass (``scl_batch_loss``). As in the paper's
algorithm, where the task trains on every one of its examples (steps x batch
>= examples), the teacher's responses on them are recorded once, at the task's
first step, in large batches
(:class:`~scl_framework.learning.model_tools.RecordedPredictions`: a forward
pass without autograd on 1,024 examples runs closer to the machine's peak than
one on every step's batch, docs/performance.md); an example not recorded (a
rehearsed one, one that a task-free stream added since) is predicted by the
teacher when met. A task that trains on fewer examples than it has (``scl run
--budget quick``: 1,000 of 2,680-5,826) predicts each batch, one teacher
forward pass per step: recording all would cost more. No examples
are stored: the teacher is the memory.

Default ``lam=1``: the paper's loss balance weight lambda_o = 1. The state is the
teacher's weights; after a restore the teacher is rebuilt from the live model's
architecture and those weights at its first use
(:func:`~scl_framework.learning.model_tools.frozen_copy`).
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from scl_framework.core.types import TaskInfo
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.model_tools import RecordedPredictions, frozen_copy, velocity_mse


class LwF:
    """Distil towards the model frozen at the last task boundary."""

    def __init__(self, lam: float = 1.0) -> None:
        self.lam = float(lam)
        self.teacher: torch.nn.Module | None = None
        self._saved: dict[str, torch.Tensor] | None = None
        self._examples: TensorDictBase | None = None
        self._targets: RecordedPredictions | None = None

    @hookimpl
    def scl_before_task(self, task_data: TensorDictBase) -> None:
        self._examples, self._targets = task_data, None

    @hookimpl
    def scl_after_task(self, model: torch.nn.Module) -> None:
        self.teacher, self._saved, self._examples, self._targets = frozen_copy(model), None, None, None

    @hookimpl
    def scl_batch_loss(self, task: TaskInfo, model: torch.nn.Module, batch: TensorDictBase,
                       predictions: torch.Tensor) -> torch.Tensor | None:
        if self.teacher is None and self._saved is not None:
            self.teacher, self._saved = frozen_copy(model, self._saved), None
        if self.teacher is None:
            return None
        if self._targets is None:  # in the task's first step, so that it counts as training time
            self._targets = RecordedPredictions(self.teacher, self._examples, visits=task.steps * len(batch))
        return self.lam * velocity_mse(predictions, self._targets(batch)).mean()

    def state_dict(self) -> dict[str, Any]:
        weights = self.teacher.state_dict() if self.teacher is not None else self._saved
        return {"teacher": dict(weights) if weights is not None else {}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.teacher, self._saved, self._targets = None, (dict(state["teacher"]) or None), None
