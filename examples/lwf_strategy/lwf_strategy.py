"""Learning without Forgetting (Li and Hoiem 2016) for regression, written with the strategy kit.

At each task boundary the model is frozen into a teacher; while the next task is
learned, the predictions on each batch are pulled towards the teacher's:
L = L_pred + lam * ||f(X) - f_teacher(X)||² (on L_pred's scale).
"""
from __future__ import annotations

import torch

from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.model_tools import frozen_copy, predict, velocity_mse


class LwF:
    """Distil towards the model frozen at the last task boundary (third-party example)."""

    def __init__(self, lam: float = 1.0) -> None:
        self.lam = float(lam)
        self.teacher = None
        self.saved = None  # the teacher's weights, after a restore, until the model is seen

    @hookimpl
    def scl_after_task(self, model):
        self.teacher, self.saved = frozen_copy(model), None

    @hookimpl
    def scl_batch_loss(self, model, batch, predictions):
        if self.teacher is None and self.saved:
            self.teacher, self.saved = frozen_copy(model, self.saved), None
        if self.teacher is None:
            return None
        with torch.no_grad():
            target = predict(self.teacher, batch)
        return self.lam * velocity_mse(predictions, target).mean()

    def state_dict(self):
        weights = self.teacher.state_dict() if self.teacher is not None else self.saved
        return {"teacher": dict(weights or {})}

    def load_state_dict(self, state):
        self.teacher, self.saved = None, dict(state["teacher"]) or None
