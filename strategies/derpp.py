"""DER++ (Buzzega et al. 2020), regression form: DER plus the replayed examples' own loss.

DER pulls the predictions on replayed examples towards those stored with them;
DER++ also trains on a second, independently drawn replayed mini-batch with its
true targets, as ER does:

    L = L_pred(current) + alpha * || f(X') - z_X' ||² + beta * L_pred(X'')

over two mini-batches X', X'' of the reservoir memory (the paper draws them
separately). It costs two extra forward and backward passes of ``batch``
examples per step. The name has no ``+``, which joins strategies.

Defaults: ``alpha=0.1, beta=0.5`` (the paper's values for its 200-example memory
on Seq-CIFAR-10), ``size=200``, ``batch=20``; everything else as :class:`DER`.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from scl_framework.core import schema
from scl_framework.core.errors import UserError
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.model_tools import predict, velocity_mse
from scl_framework.strategies.der import DER


class DERPP(DER):
    """DER's match of stored predictions, and a replayed mini-batch's loss on its targets."""

    def __init__(self, alpha: float = 0.1, beta: float = 0.5, size: int = 200, batch: int = 20,
                 seed: int = 0) -> None:
        if beta < 0:
            raise UserError(f"derpp needs beta >= 0, got {beta}")
        super().__init__(alpha=alpha, size=size, batch=batch, seed=seed)
        self.beta = float(beta)

    @hookimpl
    def scl_batch_loss(self, model: torch.nn.Module, batch: TensorDictBase,
                       predictions: torch.Tensor) -> torch.Tensor | None:
        term = self.replay_terms(model, predictions.device)
        if term is not None:
            replayed = self.memory.sample(self.batch, predictions.device)
            term = term + self.beta * velocity_mse(predict(model, replayed), replayed.get(schema.TARGET_VEL)).mean()
        self.memory.add(batch.exclude(schema.PRED).set(schema.PRED_VEL, predictions.detach().float()))
        return term
