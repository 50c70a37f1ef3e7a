"""MAS: memory aware synapses (Aljundi et al. 2018), beyond the paper.

A parameter is important if the *output* of the model is sensitive to it,
whatever the targets: after each task, for every example X of the task,

    Omega += 1/|D_k| * sum over X of | d ||f(X)||^2 / d theta |

with ||f(X)||^2 the squared norm of the predicted velocities (averaged over the
window's steps and the horizon, like L_pred), and later tasks pay
lambda * sum Omega * (theta - theta*)^2 towards the weights theta* at the end
of the last task. Unlike EWC's Fisher it needs no loss and no labels, which
suits self-supervised adaptation; per-example gradients are computed as for
EWC (:mod:`scl_framework.learning.per_example`). Importances accumulate over tasks. The
penalty is a :class:`~scl_framework.learning.quadratic_penalty.QuadraticPenalty`, as EWC's and SI's
(its gradient added in closed form).
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from scl_framework.core import schema
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.per_example import Method, mean_gradient_statistic, trainable_parameters
from scl_framework.learning.quadratic_penalty import QuadraticPenalty


def output_sq_norm(model: torch.nn.Module, batch: TensorDictBase) -> torch.Tensor:
    """Per-example squared norm of the predicted velocities [B], averaged over steps and horizon."""
    return model(batch.exclude(schema.PRED)).get(schema.PRED_VEL).pow(2).sum(-1).mean(dim=(-1, -2))


class MAS:
    """Quadratic penalty weighted by the sensitivity of the predictions to each parameter."""

    def __init__(self, lam: float = 1.0, per_example: Method = "auto") -> None:
        self.lam, self.per_example = float(lam), per_example
        self.omega: dict[str, torch.Tensor] = {}
        self.anchor: dict[str, torch.Tensor] = {}
        self._penalty = QuadraticPenalty()

    @hookimpl
    def scl_after_task(self, model: torch.nn.Module, task_data: TensorDictBase) -> None:
        sensitivity = mean_gradient_statistic(model, task_data, output_sq_norm, torch.abs, self.per_example)
        self.omega = {name: self.omega[name] + s if name in self.omega else s for name, s in sensitivity.items()}
        self.anchor = {name: p.detach().clone() for name, p in trainable_parameters(model).items()}

    @hookimpl
    def scl_loss_penalty(self, model: torch.nn.Module) -> torch.Tensor | None:
        if not self.omega:
            return None
        params = trainable_parameters(model)
        return self._penalty.add_gradient(list(params.values()), [self.omega[n] for n in params],
                                          [self.anchor[n] for n in params], scale=self.lam)

    def state_dict(self) -> dict[str, Any]:
        return {"omega": self.omega, "anchor": self.anchor}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.omega, self.anchor = dict(state["omega"]), dict(state["anchor"])
