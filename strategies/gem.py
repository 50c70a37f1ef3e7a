"""GEM: gradient episodic memory (Lopez-Paz and Ranzato 2017, "Gradient Episodic Memory for
Continual Learning", NeurIPS).

GEM keeps an episodic memory of ``per_task`` examples of every finished task
and learns under one constraint per earlier task k: the step must not increase
the loss on task k's memory, <g, g_k> >= 0, with g the step's gradient (task
loss and penalties) and g_k the gradient of the loss on memory k. When a
constraint is violated the gradient is replaced by the closest one that meets
them all, min ||g~ - g||² subject to G g~ >= 0 (G: the rows g_k). GEM solves the
dual, a quadratic program in as many variables as there are earlier tasks,

    min over v >= margin of 1/2 v' G G' v + g' G' v,    g~ = G' v + g,

with the paper's margin (its "memory strength") raising v to bias the step
towards the memories. Here the dual is a non-negative least-squares problem:
with v = u + margin it is min over u >= 0 of ||G' u + (g + margin G' 1)||², which
the Cholesky factor R of G G' reduces to a t x t problem min ||R u - d||, solved
exactly by ``scipy.optimize.nnls`` (Lawson-Hanson active set; scipy is already a
dependency: no QP package is added). A solve costs tens of microseconds; a
step's cost is the t extra forward and backward passes of the memories
(docs/strategies.md). The projected gradient is returned in ``scl_before_step``,
before clipping and the optimiser step, as A-GEM's.

Memory: at each task boundary ``per_task`` examples drawn at random from the
task's data. Defaults: ``per_task=20`` (the coreset's M and A-GEM's, so that the
replay strategies are compared on the same memory per task; the paper kept 256
per task, thirteen times a step's cost per earlier task here), ``margin=0.5``
(the paper's memory strength). Random choices come from one generator seeded
by ``seed``; the memories and that generator are the state.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
from scipy.optimize import nnls
from tensordict import TensorDict, TensorDictBase

from scl_framework.core.errors import UserError
from scl_framework.learning.hookspecs import LossFn, hookimpl
from scl_framework.learning.metrics import prediction_loss
from scl_framework.strategies.agem import flatten


class GEM:
    """Project each step's gradient so that no earlier task's memory loss increases."""

    def __init__(self, per_task: int = 20, margin: float = 0.5, seed: int = 0) -> None:
        if per_task < 1 or margin < 0:
            raise UserError(f"gem needs per_task >= 1 and margin >= 0, got {per_task}, {margin}")
        self.per_task, self.margin = int(per_task), float(margin)
        self.generator = torch.Generator().manual_seed(seed)
        self.memories: list[TensorDict] = []
        """One memory [<= per_task] per finished task (on the CPU)."""
        self.loss_fn: LossFn = prediction_loss
        self.projected_steps = 0
        self._on_device: dict[torch.device, list[TensorDictBase]] = {}

    @hookimpl
    def scl_after_task(self, task_data: TensorDictBase, loss_fn: LossFn) -> None:
        self.loss_fn = loss_fn
        if len(task_data):
            chosen = torch.randperm(len(task_data), generator=self.generator)[:self.per_task]
            self.memories.append(task_data[chosen.to(task_data.device)].to("cpu").clone())
            self._on_device = {}

    @hookimpl
    def scl_before_step(self, model: torch.nn.Module, gradients: Sequence[torch.Tensor | None]
                        ) -> list[torch.Tensor] | None:
        if not self.memories:
            return None
        parameters = [p for p in model.parameters() if p.requires_grad]
        device = parameters[0].device
        if device not in self._on_device:
            self._on_device[device] = [m.to(device) for m in self.memories]
        rows = []
        for memory in self._on_device[device]:
            loss = self.loss_fn(model, memory).mean()
            rows.append(flatten(torch.autograd.grad(loss, parameters, allow_unused=True), parameters))
        g, memory_gradients = flatten(gradients, parameters), torch.stack(rows)
        if not bool((memory_gradients @ g < 0).any()):
            return None
        g_tilde = project(g, memory_gradients, self.margin)
        self.projected_steps += 1
        return [piece.view_as(p) for piece, p in zip(g_tilde.split([p.numel() for p in parameters]), parameters)]

    def state_dict(self) -> dict[str, Any]:
        return {"memories": [m.to_dict() for m in self.memories], "generator": self.generator.get_state(),
                "projected_steps": self.projected_steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.memories = [TensorDict.from_dict(m, batch_dims=1) for m in state["memories"]]
        self.generator.set_state(state["generator"])
        self.projected_steps = int(state.get("projected_steps", 0))
        self._on_device = {}


RIDGE = 1e-6
"""Added to G G''s diagonal, relative to its mean, so that its Cholesky factor exists where memory gradients
are (nearly) linearly dependent; GEM's code adds an absolute 1e-3, which on small gradients moves the
solution visibly off the constraints."""


def project(g: torch.Tensor, memory_gradients: torch.Tensor, margin: float = 0.5) -> torch.Tensor:
    """GEM's g~ = G' v + g for the flat gradient g [P] and the memory gradients G [t, P], v the
    solution of the dual QP (module docstring), solved as non-negative least squares in float64."""
    gram = (memory_gradients @ memory_gradients.T).double().cpu().numpy()
    gram = 0.5 * (gram + gram.T) + RIDGE * max(float(np.trace(gram)) / len(gram), 1e-30) * np.eye(len(gram))
    linear = (memory_gradients @ g).double().cpu().numpy() + margin * gram.sum(1)  # G (g + margin G' 1)
    factor = np.linalg.cholesky(gram).T  # R with R'R = G G'
    target = -np.linalg.solve(factor.T, linear)  # d with R'd = -G(g + margin G' 1)
    u, _ = nnls(factor, target)
    v = torch.as_tensor(u + margin, dtype=g.dtype, device=g.device)
    return memory_gradients.T @ v + g
