"""Neural-network layers shared by predictors.

:class:`MatmulLSTM` computes exactly what a single-layer, batch-first
``nn.LSTM`` computes, with the same parameter names (``weight_ih_l0``,
``weight_hh_l0``, ``bias_ih_l0``, ``bias_hh_l0``), but from plain matrix
products, so that ``torch.func.vmap`` vectorises it (``nn.LSTM``'s fused kernel
has no batching rule in torch 2.13). Predictors train with the fast
``nn.LSTM`` and load the same state dict into a twin built from these layers
when per-example gradients are needed (EWC importances).
"""
from __future__ import annotations

import torch
from torch import nn


class MatmulLSTM(nn.Module):
    """Single-layer batch-first LSTM from matmuls; state-dict compatible with ``nn.LSTM``."""

    def __init__(self, input_size: int, hidden_size: int) -> None:
        super().__init__()
        self.input_size, self.hidden_size = input_size, hidden_size
        self.weight_ih_l0 = nn.Parameter(torch.empty(4 * hidden_size, input_size))
        self.weight_hh_l0 = nn.Parameter(torch.empty(4 * hidden_size, hidden_size))
        self.bias_ih_l0 = nn.Parameter(torch.empty(4 * hidden_size))
        self.bias_hh_l0 = nn.Parameter(torch.empty(4 * hidden_size))
        bound = hidden_size ** -0.5
        for p in self.parameters():
            nn.init.uniform_(p, -bound, bound)

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None
                ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """x [B, T, I] -> (outputs [B, T, Hd], (h [1, B, Hd], c [1, B, Hd])), like ``nn.LSTM``."""
        batch = x.shape[:-2]
        if state is None:
            h = x.new_zeros(*batch, self.hidden_size)
            c = x.new_zeros(*batch, self.hidden_size)
        else:
            h, c = state[0][0], state[1][0]
        gates_x = x @ self.weight_ih_l0.T + self.bias_ih_l0 + self.bias_hh_l0  # all steps at once
        outputs = []
        for t in range(x.shape[-2]):
            gates = gates_x[..., t, :] + h @ self.weight_hh_l0.T
            i, f, g, o = gates.chunk(4, dim=-1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            outputs.append(h)
        return torch.stack(outputs, dim=-2), (h.unsqueeze(0), c.unsqueeze(0))
