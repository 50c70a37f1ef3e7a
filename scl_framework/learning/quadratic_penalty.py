"""The quadratic penalty ``sum_i w_i (theta_i - a_i)^2`` of EWC, SI and MAS, its gradient added in closed form.

The penalty runs once per optimiser step over every trainable parameter (2.46 M values for
``lstm_grid``). Its gradient ``2 w (theta - a)`` is known, so :meth:`QuadraticPenalty.add_gradient`
adds it to the parameters' ``.grad`` itself (the trainer asks for penalties after the task loss's
backward, ``scl_loss_penalty``) and returns the value without a graph: no autograd forward and
backward, and no parameter-sized buffer.

A step's cost here is memory traffic, so the parameters are walked in pieces of :data:`PIECE`
values: a piece's ``d = theta - a`` and ``t = w d`` are made, dotted into the value and added to
the gradient while they are in the caches, and memory sees theta, a, w and the gradient read and
the gradient written once (five passes; the autograd version before, 2026-12-21, made nine).
Weights may be negative (SI's path integral can be); at the anchor the gradient is exactly zero.
For a differentiable penalty, use :func:`~scl_framework.learning.per_example.weighted_squared_distance`.
"""
from __future__ import annotations

from typing import Sequence

import torch

PIECE = 1 << 18
"""Values per piece: its two buffers (1 MiB each in float32) stay in L2/L3 between the piece's four
operations, and 2.46 M parameters take ~26 pieces (smaller ones cost more in per-operation overhead
than they save)."""


class QuadraticPenalty:
    """``add_gradient(params, weights, anchors, scale)``; one instance per caller (it keeps the
    pieces' buffers, so two threads must not share one)."""

    def __init__(self) -> None:
        self._buffers: tuple[torch.Tensor, torch.Tensor] | None = None

    def _pieces(self, like: torch.Tensor, size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Two buffers of at least ``size`` values of ``like``'s dtype and device."""
        d = self._buffers[0] if self._buffers is not None else None
        if d is None or len(d) < size or d.dtype != like.dtype or d.device != like.device:
            self._buffers = (torch.empty(size, dtype=like.dtype, device=like.device),
                             torch.empty(size, dtype=like.dtype, device=like.device))
        return self._buffers

    def add_gradient(self, params: Sequence[torch.Tensor], weights: Sequence[torch.Tensor],
                     anchors: Sequence[torch.Tensor], scale: float = 1.0) -> torch.Tensor:
        """Add ``scale`` times the gradient of ``sum w (theta - a)^2`` to every parameter's ``.grad``
        (created where there is none) and return ``scale`` times its value, without a graph."""
        parts: list[torch.Tensor] = []
        with torch.no_grad():
            for p, w, a in zip(params, weights, anchors):
                if p.grad is None:
                    p.grad = torch.zeros_like(p, memory_format=torch.contiguous_format)
                theta, grad = p.detach(), p.grad
                if not (theta.is_contiguous() and grad.is_contiguous()):
                    t = w * (theta - a)
                    parts.append((t * (theta - a)).sum())
                    grad.add_(t, alpha=2 * scale)
                    continue
                theta, grad = theta.view(-1), grad.view(-1)
                w, a = w.detach().reshape(-1), a.detach().reshape(-1)
                d_piece, t_piece = self._pieces(theta, min(PIECE, len(theta)))
                for start in range(0, len(theta), PIECE):
                    stop = min(start + PIECE, len(theta))
                    d = torch.sub(theta[start:stop], a[start:stop], out=d_piece[:stop - start])
                    t = torch.mul(w[start:stop], d, out=t_piece[:stop - start])
                    parts.append(torch.dot(d, t))
                    grad[start:stop].add_(t, alpha=2 * scale)
        return scale * torch.stack(parts).sum() if parts else torch.zeros(())
