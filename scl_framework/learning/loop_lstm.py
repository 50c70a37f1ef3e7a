"""An LSTM written with matrix products, a drop-in twin of a one-layer ``nn.LSTM``.

``torch.func.vmap`` over ``nn.LSTM`` runs but is not vectorised in torch 2.13
(no batching rule for its fused kernel), so per-example gradients through it
cost a Python loop. :class:`LoopLSTM` shares the *same* parameter tensors
(``weight_ih_l0``, ``weight_hh_l0``, ``bias_ih_l0``, ``bias_hh_l0``, gate order
i, f, g, o) and the same call convention (``batch_first``, batched or
unbatched input, states ``(h, c)`` of shape [1, B, H] or [1, H]) and computes
the same function with ops that vmap batches.

Per-example gradients, two ways (:mod:`scl_framework.learning.per_example`):

- under vmap: written naively, every step's ``h @ weight_hh.T`` makes vmap's
  backward materialise and accumulate a per-example [4H, H] gradient per step
  (memory-bound: slower than a per-example loop over ``nn.LSTM``, see
  docs/performance.md). So the recurrence runs with ``weight_hh`` detached, and the
  gradient reaches ``weight_hh`` through one zero-valued product
  ``h_prev @ (weight_hh - weight_hh.detach()).T`` over all steps at once, with
  ``h_prev`` the previous states from a first, gradient-free pass: the same
  values and gradients, one [4H, H] per example instead of one per step;
- from activations: while ``tape`` is a list, the forward runs the recurrence
  once and records the LSTM as one linear map, gate pre-activations =
  ``[x_t, h_{t-1}] @ [weight_ih, weight_hh].T + bias_ih + bias_hh`` for every
  step (a :class:`~scl_framework.learning.per_example.LinearMap`), from which the
  per-example weight gradients are ``sum_t dgates_t^T [x_t, h_{t-1}]``.
"""
from __future__ import annotations

import torch
from torch import nn

from scl_framework.learning.per_example import LinearMap, RecordsLinearMaps


class LoopLSTM(nn.Module, RecordsLinearMaps):
    """``LoopLSTM(lstm)``: the twin of ``lstm`` (one layer, batch_first), sharing its parameters."""

    def __init__(self, lstm: nn.LSTM) -> None:
        super().__init__()
        if lstm.num_layers != 1 or not lstm.batch_first or lstm.bidirectional or lstm.proj_size:
            raise ValueError("LoopLSTM mirrors one-layer, unidirectional, batch_first LSTMs only")
        self.hidden_size = lstm.hidden_size
        self.weight_ih_l0 = lstm.weight_ih_l0
        self.weight_hh_l0 = lstm.weight_hh_l0
        self.bias_ih_l0 = lstm.bias_ih_l0
        self.bias_hh_l0 = lstm.bias_hh_l0

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None
                ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        lead = x.shape[:-2]  # () unbatched or (B,)
        if state is None:
            h = x.new_zeros(*lead, self.hidden_size)
            c = x.new_zeros(*lead, self.hidden_size)
        else:
            h, c = state[0][0], state[1][0]
        projected = x @ self.weight_ih_l0.T + (self.bias_ih_l0 + self.bias_hh_l0)  # [..., T, 4H]
        if self.tape is not None:
            outputs, previous, (h, c) = self._run(projected, self.weight_hh_l0, h, c)
            self._record(x, previous, projected)
        else:
            recurrent = self.weight_hh_l0.detach()
            with torch.no_grad():
                previous = self._run(projected, recurrent, h, c)[1]  # [..., T, H]: h_{t-1} of every step
            projected = projected + previous @ (self.weight_hh_l0 - recurrent).T  # + 0, gradient for weight_hh
            outputs, _, (h, c) = self._run(projected, recurrent, h, c)
        return outputs, (h.unsqueeze(0), c.unsqueeze(0))

    def _record(self, x: torch.Tensor, previous: torch.Tensor, projected: torch.Tensor) -> None:
        """Append the LSTM's gates as one linear map of ``[x_t, h_{t-1}]`` to the tape.

        The gradient of the objective with respect to ``projected`` is that with
        respect to the gate pre-activations (they differ by ``h_{t-1} @ weight_hh.T``).
        """
        inputs = torch.cat([x, previous], dim=-1).detach()
        split = x.shape[-1]
        self.tape.append(LinearMap(inputs, projected,
                                   weights=((self.weight_ih_l0, slice(0, split)),
                                            (self.weight_hh_l0, slice(split, None))),
                                   biases=(self.bias_ih_l0, self.bias_hh_l0)))

    @staticmethod
    def _run(projected: torch.Tensor, recurrent: torch.Tensor, h: torch.Tensor, c: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """The recurrence over T steps: (outputs, previous states, final (h, c)).

        The steps are read with ``unbind`` (its backward stacks the steps'
        gradients once; indexing would build a zero-filled [..., T, 4H] per step).
        """
        outputs, previous = [], []
        for step in projected.unbind(-2):
            previous.append(h)
            gates = step + h @ recurrent.T
            i, f, g, o = gates.chunk(4, dim=-1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            outputs.append(h)
        return torch.stack(outputs, dim=-2), torch.stack(previous, dim=-2), (h, c)
