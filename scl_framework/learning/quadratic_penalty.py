"""A quadratic penalty ``sum_i w_i (theta_i - a_i)^2`` that allocates nothing per step.

EWC's, SI's and MAS's penalty runs once per optimiser step over every trainable parameter
(2.46 M values for ``lstm_grid``).
:func:`~scl_framework.learning.per_example.weighted_squared_distance`
allocates three parameter-sized tensors a step (the difference, the weighted difference and the
gradient); the fresh memory, not the arithmetic, made most of its cost (docs/performance.md).
:class:`QuadraticPenalty` keeps two buffers of the parameters' shapes and fills them in place with
one pass each (the difference, then the weighted difference), and the backward pass adds
``2 g w d`` to the parameters' gradients in one fused ``torch._foreach_add_`` (where a parameter has
no gradient yet, it hands the scaled buffers to autograd instead, which copies them). The value is
the allocating version's bit for bit; the gradient agrees to rounding (a fused multiply-add).
"""
from __future__ import annotations

from typing import Sequence

import torch


class QuadraticPenalty:
    """``penalty(params, weights, anchors)`` -> the scalar ``sum_i w_i (theta_i - a_i)^2``, differentiable
    in ``params``; one instance per call site (its buffers serve one penalty per backward pass)."""

    def __init__(self) -> None:
        self._difference: list[torch.Tensor] = []
        self._weighted: list[torch.Tensor] = []

    def _buffers(self, params: Sequence[torch.Tensor]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        fits = len(self._difference) == len(params) and all(
            b.shape == p.shape and b.dtype == p.dtype and b.device == p.device for b, p in zip(self._difference, params))
        if not fits:
            self._difference = [torch.empty_like(p, memory_format=torch.contiguous_format) for p in params]
            self._weighted = [torch.empty_like(p, memory_format=torch.contiguous_format) for p in params]
        return self._difference, self._weighted

    def __call__(self, params: Sequence[torch.Tensor], weights: Sequence[torch.Tensor],
                 anchors: Sequence[torch.Tensor]) -> torch.Tensor:
        difference, weighted = self._buffers(params)
        return _InPlaceQuadratic.apply(difference, weighted, list(weights), list(anchors), *params)


class _InPlaceQuadratic(torch.autograd.Function):
    """Forward: d = theta - a and w d into the buffers (one pass each), the value sum(w d . d);
    backward: 2 g w d added to the parameters' gradients in one pass."""

    @staticmethod
    def forward(ctx, difference: list[torch.Tensor], weighted: list[torch.Tensor], weights: list[torch.Tensor],
                anchors: list[torch.Tensor], *params: torch.Tensor) -> torch.Tensor:
        for d, wd, w, a, p in zip(difference, weighted, weights, anchors, params):
            torch.sub(p.detach(), a, out=d)
            torch.mul(d, w, out=wd)
        ctx.weighted = weighted  # not saved_tensors: the buffers are rewritten by the next step's forward only
        ctx.params = params
        return torch.stack([torch.dot(w.reshape(-1), d.reshape(-1)) for w, d in zip(weighted, difference)]).sum()

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor):
        weighted, params = ctx.weighted, ctx.params
        if all(p.grad is not None for p in params):  # the usual case: the task loss's gradient is there
            torch._foreach_add_([p.grad for p in params], weighted, alpha=2 * float(grad_output))
            return (None, None, None, None, *(None for _ in params))
        torch._foreach_mul_(weighted, 2 * grad_output)  # let autograd store them (it copies: the buffers stay ours)
        return (None, None, None, None, *weighted)
