"""SI: Synaptic Intelligence (Zenke, Poole and Ganguli 2017).

While a task is learned, every parameter accumulates its contribution to the
decrease of the task loss along the training trajectory, the path integral

    w += -g * delta_theta        (each optimiser step)

where g is the gradient of the task loss alone (not of the penalty: the
trainer calls ``scl_after_backward`` before penalties are added) and
delta_theta the update the optimiser made. At the task boundary the path
integral becomes an importance, normalised by how far the parameter moved,

    omega += w / ((theta_end - theta_start)^2 + xi)

and later tasks pay c * sum omega * (theta - theta*)^2 towards the weights
theta* at the end of the last task. Everything lives on the parameters'
device and is updated in place: no copy to the CPU per step (Avalanche's SI
keeps ``.cpu()`` views of the live CPU parameters and is silently a no-op). The per-step work
is four fused ``torch._foreach_*`` passes over the parameters (copy the gradient, copy theta;
then -delta_theta and the product into w), and the penalty a
:class:`~scl_framework.learning.quadratic_penalty.QuadraticPenalty` with its gradient added in
closed form.
"""
from __future__ import annotations

from typing import Any

import torch

from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.per_example import trainable_parameters
from scl_framework.learning.quadratic_penalty import QuadraticPenalty


class SI:
    """Online importances from the path integral of the task-loss gradient."""

    def __init__(self, c: float = 1.0, xi: float = 1e-3) -> None:
        self.c, self.xi = float(c), float(xi)
        self.omega: dict[str, torch.Tensor] = {}
        """Importances accumulated over finished tasks."""
        self.anchor: dict[str, torch.Tensor] = {}
        """theta* at the end of the last finished task."""
        self.path: dict[str, torch.Tensor] = {}
        """w: the path integral of the task being learned."""
        self.start: dict[str, torch.Tensor] = {}
        """theta at the start of the task being learned."""
        self._grad: dict[str, torch.Tensor] = {}
        self._before: dict[str, torch.Tensor] = {}
        self._penalty = QuadraticPenalty()

    @hookimpl
    def scl_before_task(self, model: torch.nn.Module) -> None:
        params = trainable_parameters(model)
        self.start = {name: p.detach().clone() for name, p in params.items()}
        self.path = {name: torch.zeros_like(p) for name, p in params.items()}
        self._grad = {name: torch.zeros_like(p) for name, p in params.items()}
        self._before = {name: torch.zeros_like(p) for name, p in params.items()}

    @hookimpl
    def scl_after_backward(self, model: torch.nn.Module) -> None:
        params = trainable_parameters(model)
        with torch.no_grad():
            grads = [(self._grad[n], p.grad) for n, p in params.items() if p.grad is not None]
            if grads:
                torch._foreach_copy_([g for g, _ in grads], [src for _, src in grads])
            for name, p in params.items():
                if p.grad is None:
                    self._grad[name].zero_()
            torch._foreach_copy_([self._before[n] for n in params], [p.detach() for p in params.values()])

    @hookimpl
    def scl_after_step(self, model: torch.nn.Module) -> None:
        params = trainable_parameters(model)
        with torch.no_grad():
            before = [self._before[n] for n in params]
            torch._foreach_sub_(before, [p.detach() for p in params.values()])  # now -delta_theta
            torch._foreach_addcmul_([self.path[n] for n in params], [self._grad[n] for n in params], before)

    @hookimpl
    def scl_after_task(self, model: torch.nn.Module) -> None:
        for name, p in trainable_parameters(model).items():
            moved = (p.detach() - self.start[name]).pow(2)
            importance = self.path[name] / (moved + self.xi)
            self.omega[name] = self.omega[name] + importance if name in self.omega else importance
            self.anchor[name] = p.detach().clone()
            self.path[name].zero_()

    @hookimpl
    def scl_loss_penalty(self, model: torch.nn.Module) -> torch.Tensor | None:
        if not self.omega:
            return None
        params = trainable_parameters(model)
        return self._penalty.add_gradient(list(params.values()), [self.omega[n] for n in params],
                                          [self.anchor[n] for n in params], scale=self.c)

    def state_dict(self) -> dict[str, Any]:
        return {"omega": self.omega, "anchor": self.anchor, "path": self.path, "start": self.start}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.omega, self.anchor = dict(state["omega"]), dict(state["anchor"])
        self.path, self.start = dict(state["path"]), dict(state["start"])
        self._grad = {name: torch.zeros_like(p) for name, p in self.path.items()}
        self._before = {name: torch.zeros_like(p) for name, p in self.path.items()}
