"""Helpers for strategies that run the model themselves: predict without writing into the batch,
compare predictions on the loss's scale, and keep a frozen copy of the model.

A strategy that distils towards an earlier model (LwF) or replays stored outputs
(DER) calls the model on examples it holds; the model writes its outputs into the
TensorDict it is given, so :func:`predict` hands it a shallow copy without the
``pred`` keys. :func:`velocity_mse` is the per-example form of the prediction
loss L_pred (squared norm of the velocity difference, averaged over the T steps
and H horizon steps; m²/s²), so that a term built on it weighs like the task loss.
:func:`frozen_copy` is the teacher of distillation: a copy of the model that no
optimiser sees and no gradient reaches, rebuilt from saved weights after a restore.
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
