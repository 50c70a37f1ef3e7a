"""Helpers for strategies that run the model themselves: predict without writing into the batch,
compare predictions on the loss's scale, keep a frozen copy of the model, and record its predictions.

A strategy that distils towards an earlier model (LwF) or replays stored outputs
(DER) calls the model on examples it holds; the model writes its outputs into the
TensorDict it is given, so :func:`predict` hands it a shallow copy without the
``pred`` keys. :func:`velocity_mse` is the per-example form of the prediction
loss L_pred (squared norm of the velocity difference, averaged over the T steps
and H horizon steps; m²/s²), so that a term built on it weighs like the task loss.
:func:`frozen_copy` is the teacher of distillation: a copy of the model that no
optimiser sees and no gradient reaches, rebuilt from saved weights after a restore.
:class:`RecordedPredictions` is what a frozen model predicts on a task's examples, computed once
in large batches and looked up for each training batch.
"""
from __future__ import annotations

import copy
from typing import Any, Mapping

import torch
from tensordict import TensorDictBase

from scl_framework.core import schema


def predict(model: torch.nn.Module, batch: TensorDictBase) -> torch.Tensor:
    """The predicted velocities [B, T, H, 2] of ``model`` on ``batch``, which is left as it was."""
    return model(batch.exclude(schema.PRED)).get(schema.PRED_VEL)


def velocity_mse(predictions: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-example squared velocity error [B] between [B, T, H, 2] tensors, on L_pred's scale."""
    return (predictions - target).pow(2).sum(-1).mean(dim=(-1, -2))


def frozen_copy(model: torch.nn.Module, state: Mapping[str, Any] | None = None) -> torch.nn.Module:
    """A copy of ``model`` (with the weights ``state`` where given) in eval mode, without gradients
    and without the model's forward hooks (whoever watches the model does not see the teacher).

    Built from the live model so that the copy has its architecture without knowing it; pass the
    weights a checkpoint kept (``teacher.state_dict()``) to rebuild a teacher after a restore."""
    teacher = copy.deepcopy(model)
    for module in teacher.modules():
        module._forward_hooks.clear()
        module._forward_pre_hooks.clear()
    if state is not None:
        teacher.load_state_dict(dict(state))
    teacher.eval()
    for parameter in teacher.parameters():
        parameter.requires_grad_(False)
        parameter.grad = None
    return teacher


class RecordedPredictions:
    """A frozen ``model``'s predictions on ``examples``, computed once in batches of ``batch_size`` and
    looked up for each training batch: LwF's "responses of the old network on the new task's data",
    which Li and Hoiem record before learning the task, instead of one forward pass of the old model
    per step (in large batches, without autograd, a forward pass runs closer to the machine's peak
    than on a step's batch: docs/performance.md).

    A forward pass costs the same FLOPs per example in any batch, so recording pays only where every
    example is trained on: with ``visits`` (the task's steps x batch size) below ``len(examples)``
    nothing is recorded, and every batch is predicted when met, as without a record.

    A batch's rows are found by their velocities and checked against every ``obs`` input recorded;
    a row that was not recorded or differs (a rehearsed example, one that a task-free stream added
    since) is predicted by ``model`` when met. ``model`` must not change after construction."""

    def __init__(self, model: torch.nn.Module, examples: TensorDictBase | None = None,
                 batch_size: int = 1024, visits: int | None = None) -> None:
        self.model = model
        self.rows: dict[bytes, int] = {}
        self.predictions: torch.Tensor | None = None
        self.inputs: dict[Any, torch.Tensor] = {}
        if examples is not None and len(examples) and (visits is None or visits >= len(examples)):
            with torch.no_grad():
                self.predictions = torch.cat([predict(model, examples[start:start + batch_size])
                                              for start in range(0, len(examples), batch_size)])
            self.inputs = {key: examples.get(key).to(self.predictions.device) for key in examples.keys(True, True)
                           if isinstance(key, tuple) and key[0] == schema.OBS}
            self.rows = {key: row for row, key in enumerate(_row_keys(examples))}

    def __call__(self, batch: TensorDictBase) -> torch.Tensor:
        """The predictions [B, T, H, 2] on ``batch`` (no gradient), recorded where they can be."""
        rows = torch.tensor([self.rows.get(key, -1) for key in _row_keys(batch)], dtype=torch.long)
        known = rows >= 0
        if self.predictions is not None and bool(known.any()):
            rows, known = rows.to(self.predictions.device), known.to(self.predictions.device)
            index = rows.clamp(min=0)
            for key, recorded in self.inputs.items():
                given = batch.get(key, None)
                known &= False if given is None else (recorded[index] == given).flatten(1).all(1)
        if bool(known.all()) and len(rows):
            return self.predictions[rows]
        with torch.no_grad():
            missing = predict(self.model, batch[~known] if bool(known.any()) else batch)
        if not bool(known.any()):
            return missing
        out = missing.new_empty((len(batch), *missing.shape[1:]))
        out[~known], out[known] = missing, self.predictions[rows[known]].to(missing.dtype)
        return out


def _row_keys(examples: TensorDictBase) -> list[bytes]:
    """One key per example: the bytes of its input velocities [T, 2]."""
    return [row.tobytes() for row in examples.get(schema.OBS_VEL).detach().cpu().numpy()]
