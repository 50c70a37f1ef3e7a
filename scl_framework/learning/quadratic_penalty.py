"""A quadratic penalty ``sum_i w_i (theta_i - a_i)^2`` in few passes over the parameters.

EWC's, SI's and MAS's penalty runs once per optimiser step over every trainable parameter
(2.46 M values for ``lstm_grid``): a step's fixed cost is memory traffic, one pass a read or
write of a parameter-sized tensor, so the penalty is written to need as few as the
``torch._foreach_*`` / ``out=`` operations allow.

The weights and anchors change at task boundaries only, so :class:`QuadraticPenalty` derives
``s = sqrt(w)`` and ``c = -s a`` from them once (again whenever a tensor is replaced or changed in
place) and keeps one buffer ``e`` of the parameters' shapes:

- forward: ``e = s theta + c`` (``torch.addcmul(c, s, theta, out=e)``: 3 reads, 1 write), the value
  ``sum ||e||^2`` (``torch._foreach_norm``: 1 read);
- backward: ``grad += 2 g s e`` (one fused ``torch._foreach_addcmul_``: 3 reads, 1 write).

A weight may be negative (SI's path integral can be): there ``s = sqrt(|w|)``, the gradient's
multiplier is ``sign(w) s`` and the value of that parameter ``e . sign(w) e`` (two passes more,
for those tensors only).

Nine passes, against eleven and a Python loop of three operations per parameter before
(:func:`~scl_framework.learning.per_example.weighted_squared_distance` allocates three
parameter-sized tensors a step besides). ``s theta + c`` is ``s (theta - a)`` up to the rounding of
``s a`` (a fused multiply-add): at the anchor the penalty's gradient is that of moving the
parameter by less than its own float32 resolution. Where a parameter has no gradient yet, the
backward hands ``2 g s e`` to autograd instead.
"""
from __future__ import annotations

from typing import Sequence

import torch


class QuadraticPenalty:
    """``penalty(params, weights, anchors)`` -> the scalar ``sum_i w_i (theta_i - a_i)^2``, differentiable
    in ``params``; one instance per call site (its buffer serves one penalty per backward pass)."""

    def __init__(self) -> None:
        self._source: list[tuple[torch.Tensor, int, torch.Tensor, int]] = []
        self._scale: list[torch.Tensor] = []
        self._offset: list[torch.Tensor] = []
        self._scaled: list[torch.Tensor] = []
        self._signs: list[torch.Tensor | None] = []
        self._grad_scale: list[torch.Tensor] = []

    def _derived(self, params: Sequence[torch.Tensor], weights: Sequence[torch.Tensor],
                 anchors: Sequence[torch.Tensor]) -> None:
        """``s``, ``c`` and the buffer ``e``, recomputed only when a weight or anchor is another tensor
        or was modified in place (its version counter moved) since the last call."""
        same = len(self._source) == len(params) and all(
            w is w0 and w._version == v0 and a is a0 and a._version == u0
            for (w0, v0, a0, u0), w, a in zip(self._source, weights, anchors))
        if same and all(e.shape == p.shape and e.dtype == p.dtype and e.device == p.device
                        for e, p in zip(self._scaled, params)):
            return
        self._source = [(w, w._version, a, a._version) for w, a in zip(weights, anchors)]
        with torch.no_grad():
            values = [w.detach().to(p.dtype) for w, p in zip(weights, params)]
            self._signs = [w.sign() if bool((w < 0).any()) else None for w in values]
            self._scale = [w.abs().sqrt() for w in values]
            self._offset = [-(s * a.detach().to(s.dtype)) for s, a in zip(self._scale, anchors)]
            self._grad_scale = [s if sign is None else sign * s for s, sign in zip(self._scale, self._signs)]
        self._scaled = [torch.empty_like(p, memory_format=torch.contiguous_format) for p in params]

    def __call__(self, params: Sequence[torch.Tensor], weights: Sequence[torch.Tensor],
                 anchors: Sequence[torch.Tensor]) -> torch.Tensor:
        self._derived(params, weights, anchors)
        return _ScaledQuadratic.apply(self._scaled, self._scale, self._offset, self._signs, self._grad_scale, *params)


class _ScaledQuadratic(torch.autograd.Function):
    """Forward: e = s theta + c into the buffer, the value sum ||e||^2; backward: 2 g s e added to the
    parameters' gradients in one fused pass."""

    @staticmethod
    def forward(ctx, scaled: list[torch.Tensor], scale: list[torch.Tensor], offset: list[torch.Tensor],
                signs: list[torch.Tensor | None], grad_scale: list[torch.Tensor], *params: torch.Tensor) -> torch.Tensor:
        for e, s, c, p in zip(scaled, scale, offset, params):
            torch.addcmul(c, s, p.detach(), out=e)
        ctx.scaled, ctx.grad_scale, ctx.params = scaled, grad_scale, params  # the buffer is rewritten by the next forward only
        positive = [e for e, sign in zip(scaled, signs) if sign is None]
        parts = [n.square() for n in torch._foreach_norm(positive)] if positive else []
        parts += [torch.dot(e.reshape(-1), (sign * e).reshape(-1)) for e, sign in zip(scaled, signs) if sign is not None]
        return torch.stack(parts).sum()

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor):
        scaled, grad_scale, params = ctx.scaled, ctx.grad_scale, ctx.params
        if all(p.grad is not None for p in params):  # the usual case: the task loss's gradient is there
            torch._foreach_addcmul_([p.grad for p in params], grad_scale, scaled, value=2 * float(grad_output))
            return (None,) * 5 + tuple(None for _ in params)
        return (None,) * 5 + tuple(2 * grad_output * s * e for s, e in zip(grad_scale, scaled))
