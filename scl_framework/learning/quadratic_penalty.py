"""The quadratic penalty ``sum_i w_i (theta_i - a_i)^2`` of EWC, SI and MAS, its gradient added in closed form.

The penalty runs once per optimiser step over every trainable parameter (2.46 M values for
``lstm_grid``). Its gradient is known, so :meth:`QuadraticPenalty.add_gradient` adds it to the
parameters' ``.grad`` itself (the trainer asks for penalties after the task loss's backward,
``scl_loss_penalty``) and returns the value without a graph: no autograd forward and backward, and
no parameter-sized buffer.

The weights and anchors change at task boundaries only, so it derives ``s = sqrt(|w|)`` and
``c = -s a`` from them once (again whenever a tensor is replaced or changed in place). A step's
cost is memory traffic, so the parameters are walked in pieces of :data:`PIECE` values: a piece's
``e = s theta + c`` is made (``torch.addcmul``), squared into the value and used for the gradient
``grad += 2 sign(w) s e`` while it is in the caches, and memory sees theta, s, c and the gradient
read and the gradient written once (five passes; autograd's chain of elementwise operations makes nine).
The gradient is the same, bit for bit, as autograd's of the same form on ``s`` and ``c``: the same
operations on every value, so runs give the same results. A weight may be negative (SI's path integral can be): there the value
of a piece is ``e . sign(w) e``. ``s theta + c`` is ``s (theta - a)`` up to the rounding of ``s a``:
at the anchor the gradient is that of moving the parameter by less than its float32 resolution.
For a differentiable penalty, use :func:`~scl_framework.learning.per_example.weighted_squared_distance`.
"""
from __future__ import annotations

from typing import Sequence

import torch

PIECE = 1 << 18
"""Values per piece: its ``e`` (1 MiB in float32) stays in L2/L3 between the piece's three
operations, and 2.46 M parameters take ~26 pieces (smaller ones cost more in per-operation overhead
than they save)."""


class QuadraticPenalty:
    """``add_gradient(params, weights, anchors, scale)``; one instance per caller (it keeps the
    derived tensors and a piece's buffer, so two threads must not share one)."""

    def __init__(self) -> None:
        self._source: list[tuple[torch.Tensor, int, torch.Tensor, int]] = []
        self._scale: list[torch.Tensor] = []
        self._offset: list[torch.Tensor] = []
        self._signs: list[torch.Tensor | None] = []
        self._grad_scale: list[torch.Tensor] = []
        self._piece: torch.Tensor | None = None

    def _derived(self, params: Sequence[torch.Tensor], weights: Sequence[torch.Tensor],
                 anchors: Sequence[torch.Tensor]) -> None:
        """``s``, ``c``, the signs and ``sign(w) s``, recomputed only when a weight or anchor is another
        tensor or was modified in place (its version counter moved) since the last call."""
        same = len(self._source) == len(params) and all(
            w is w0 and w._version == v0 and a is a0 and a._version == u0
            for (w0, v0, a0, u0), w, a in zip(self._source, weights, anchors))
        if same and all(s.shape == p.shape and s.dtype == p.dtype and s.device == p.device
                        for s, p in zip(self._scale, params)):
            return
        self._source = [(w, w._version, a, a._version) for w, a in zip(weights, anchors)]
        with torch.no_grad():
            values = [w.detach().to(p.device, p.dtype) for w, p in zip(weights, params)]
            self._signs = [w.sign() if bool((w < 0).any()) else None for w in values]
            self._scale = [w.abs().sqrt().contiguous() for w in values]
            self._offset = [-(s * a.detach().to(s.device, s.dtype)) for s, a in zip(self._scale, anchors)]
            self._grad_scale = [s if sign is None else sign * s for s, sign in zip(self._scale, self._signs)]

    def add_gradient(self, params: Sequence[torch.Tensor], weights: Sequence[torch.Tensor],
                     anchors: Sequence[torch.Tensor], scale: float = 1.0) -> torch.Tensor:
        """Add ``scale`` times the gradient of ``sum w (theta - a)^2`` to every parameter's ``.grad``
        (created where there is none) and return ``scale`` times its value, without a graph."""
        self._derived(params, weights, anchors)
        parts: list[torch.Tensor] = []
        with torch.no_grad():
            for p, s, c, sign, grad_scale in zip(params, self._scale, self._offset, self._signs, self._grad_scale):
                if p.grad is None:
                    p.grad = torch.zeros_like(p, memory_format=torch.contiguous_format)
                theta, grad = p.detach(), p.grad
                if not (theta.is_contiguous() and grad.is_contiguous() and c.is_contiguous()):
                    e = torch.addcmul(c, s, theta)
                    parts.append(torch.dot(e.reshape(-1), (e if sign is None else sign * e).reshape(-1)))
                    grad.addcmul_(grad_scale, e, value=2 * scale)
                    continue
                theta, grad, s, c, grad_scale = (t.view(-1) for t in (theta, grad, s, c, grad_scale))
                sign = None if sign is None else sign.reshape(-1)
                piece = self._buffer(theta)
                for start in range(0, len(theta), PIECE):
                    stop = min(start + PIECE, len(theta))
                    e = torch.addcmul(c[start:stop], s[start:stop], theta[start:stop], out=piece[:stop - start])
                    parts.append(torch.dot(e, e) if sign is None else torch.dot(e, sign[start:stop] * e))
                    grad[start:stop].addcmul_(grad_scale[start:stop], e, value=2 * scale)
        return scale * torch.stack(parts).sum() if parts else torch.zeros(())

    def _buffer(self, like: torch.Tensor) -> torch.Tensor:
        """A piece's buffer of ``like``'s dtype and device, at least ``min(PIECE, len(like))`` long."""
        size = min(PIECE, len(like))
        piece = self._piece
        if piece is None or len(piece) < size or piece.dtype != like.dtype or piece.device != like.device:
            self._piece = piece = torch.empty(size, dtype=like.dtype, device=like.device)
        return piece
