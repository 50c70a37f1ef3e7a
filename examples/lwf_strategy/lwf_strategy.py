"""Learning without Forgetting (Li and Hoiem 2016) for regression, written with the strategy kit.

At each task boundary the model is frozen into a teacher; while the next task is
learned, the predictions on each batch are pulled towards the teacher's:
L = L_pred + lam * ||f(X) - f_teacher(X)||² (on L_pred's scale). As in the paper,
the teacher's responses on the task's examples are recorded once, at its first step,
where the task trains on all of them (else each batch is predicted when met).
"""
from __future__ import annotations

from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.model_tools import RecordedPredictions, frozen_copy, velocity_mse


class LwF:
    """Distil towards the model frozen at the last task boundary (third-party example)."""

    def __init__(self, lam: float = 1.0) -> None:
        self.lam = float(lam)
        self.teacher = None
        self.saved = None  # the teacher's weights, after a restore, until the model is seen
        self.examples = self.targets = None  # the task's examples; the teacher's predictions on them

    @hookimpl
    def scl_before_task(self, task_data):
        self.examples, self.targets = task_data, None

    @hookimpl
    def scl_after_task(self, model):
        self.teacher, self.saved, self.examples, self.targets = frozen_copy(model), None, None, None

    @hookimpl
    def scl_batch_loss(self, task, model, batch, predictions):
        if self.teacher is None and self.saved:
            self.teacher, self.saved = frozen_copy(model, self.saved), None
        if self.teacher is None:
            return None
        if self.targets is None:  # at the task's first step; a row not recorded is predicted when met
            self.targets = RecordedPredictions(self.teacher, self.examples, visits=task.steps * len(batch))
        return self.lam * velocity_mse(predictions, self.targets(batch)).mean()

    def state_dict(self):
        weights = self.teacher.state_dict() if self.teacher is not None else self.saved
        return {"teacher": dict(weights or {})}

    def load_state_dict(self, state):
        self.teacher, self.saved, self.targets = None, dict(state["teacher"]) or None, None
