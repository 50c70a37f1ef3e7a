"""A-GEM: averaged gradient episodic memory (Chaudhry, Ranzato, Rohrbach and Elhoseiny 2019,
"Efficient Lifelong Learning with A-GEM", ICLR), beyond the paper.

GEM (Lopez-Paz and Ranzato 2017) learns a new task under one constraint per
earlier task: the loss on that task's examples kept in an episodic memory must
not increase. A-GEM keeps a single constraint, on the *average* loss over the
memory. At every step of the second and later tasks, a reference batch is drawn
at random from the memory and its loss gradient g_ref is computed (the same
per-example loss the trainer uses, averaged). With g the gradient of the step
(task loss and any penalties), the step follows

    g~ = g - (g . g_ref / g_ref . g_ref) g_ref    if g . g_ref < 0,
    g~ = g                                        otherwise,

the dot products taken over all trainable parameters flattened into one
vector. A projected g~ is orthogonal to g_ref (to first order a gradient step
along it leaves the memory's loss unchanged) and is the gradient closest to g
that does not increase it; a step that already agrees with the memory is not
touched. (The trainer's optimiser is Adam, which rescales g~ per parameter:
the constraint holds exactly for the gradient, for Adam's update only
approximately.) The trainer then clips and applies g~ (``scl_before_step``), so the divergence
guard checks the projected gradient. A-GEM only constrains the step: it does
not rehearse the memory (``agem+coreset`` adds rehearsal of a coreset).

Memory: at each task boundary (``scl_after_task``) ``per_task`` examples drawn
at random from the task's data are written into a memory of ``size`` slots,
:func:`scl_framework.learning.buffers.coreset_buffer`: free slots first, then
random replacement of ``per_task`` distinct slots once it is full.

Defaults, and why:

- ``size=100, per_task=20``: the paper's coreset budget (N = 100, M = 20, the
  :class:`~scl_framework.strategies.coreset.Coreset` defaults), so that A-GEM and coreset
  rehearsal are compared with the same number of stored examples, updated at
  the same rate. For the first five tasks the memory holds 20 examples of
  each, a fixed per-task memory as in the A-GEM paper; after that it stays at
  100 examples (A-GEM's own memory grows with every task) and older tasks fade
  out as in the coreset (an example survives an update with probability 0.8).
- ``ref_batch=20``: the trainer's batch size (the paper's 20), so g_ref is an
  estimate as noisy as g itself and costs one extra forward and backward of
  the size of a training batch per step; at the second task the memory holds
  exactly 20 examples, so the constraint is then on the whole memory.

Every random choice (memory selection, replaced slots, reference batches)
comes from one ``torch.Generator`` seeded by ``seed``; :meth:`AGEM.state_dict`
keeps the memory and that generator's state. The loss is the ``loss_fn`` the
trainer hands to ``scl_after_task`` (the prediction loss, L_pred, until one
was seen, e.g. right after a restore).
"""
from __future__ import annotations

from typing import Any, Sequence

import torch
from tensordict import TensorDict, TensorDictBase

from scl_framework.core.errors import UserError
from scl_framework.learning.buffers import contents, coreset_buffer
from scl_framework.learning.hookspecs import LossFn, hookimpl
from scl_framework.learning.metrics import prediction_loss


class AGEM:
    """Project each step's gradient so that the loss on an episodic memory does not increase."""

    def __init__(self, size: int = 100, per_task: int = 20, ref_batch: int = 20, seed: int = 0) -> None:
        if size < 1 or not 1 <= per_task <= size or ref_batch < 1:
            raise UserError(f"agem needs size >= 1, 1 <= per_task <= size and ref_batch >= 1, "
                            f"got {size}, {per_task}, {ref_batch}")
        self.size, self.per_task, self.ref_batch = int(size), int(per_task), int(ref_batch)
        self.generator = torch.Generator().manual_seed(seed)
        self.buffer = coreset_buffer(self.size, self.generator)
        self.memory: TensorDict = contents(self.buffer)
        """The episodic memory's examples [<= size] (on the CPU)."""
        self.loss_fn: LossFn = prediction_loss
        self.projected_steps = 0
        """Steps whose gradient disagreed with the memory's and was projected."""
        self._on_device: dict[torch.device, TensorDictBase] = {}

    # --- the episodic memory ---------------------------------------------------------------------

    @hookimpl
    def scl_after_task(self, task_data: TensorDictBase, loss_fn: LossFn) -> None:
        self.loss_fn = loss_fn
        count = min(len(task_data), self.per_task)
        if count == 0:
            return
        chosen = torch.randperm(len(task_data), generator=self.generator)[:count]
        self.buffer.extend(task_data[chosen.to(task_data.device)].to("cpu"))
        self._remembered()

    def _remembered(self) -> None:
        self.memory = contents(self.buffer)
        self._on_device = {}

    def reference_batch(self, device: torch.device) -> TensorDictBase:
        """``ref_batch`` examples drawn at random (without replacement) from the memory."""
        if device not in self._on_device:
            self._on_device[device] = self.memory.to(device)
        memory = self._on_device[device]
        chosen = torch.randperm(len(memory), generator=self.generator)[:self.ref_batch]
        return memory[chosen.to(device)]

    # --- the projected step ----------------------------------------------------------------------

    @hookimpl
    def scl_before_step(self, model: torch.nn.Module, gradients: Sequence[torch.Tensor | None]
                        ) -> list[torch.Tensor] | None:
        if not len(self.memory):  # the first task: nothing to protect yet
            return None
        parameters = [p for p in model.parameters() if p.requires_grad]
        reference_loss = self.loss_fn(model, self.reference_batch(parameters[0].device)).mean()
        reference = torch.autograd.grad(reference_loss, parameters, allow_unused=True)
        projected = project(gradients, reference, parameters)
        if projected is not None:
            self.projected_steps += 1
        return projected

    # --- checkpoints -----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {"examples": self.memory.to_dict(), "generator": self.generator.get_state(),
                "projected_steps": self.projected_steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.buffer = coreset_buffer(self.size, self.generator)
        if state["examples"]:  # extending an empty buffer fills slots in order: the saved layout
            self.buffer.extend(TensorDict.from_dict(state["examples"], batch_dims=1))
        self._remembered()
        self.generator.set_state(state["generator"])
        self.projected_steps = int(state.get("projected_steps", 0))


def project(gradients: Sequence[torch.Tensor | None], reference: Sequence[torch.Tensor | None],
            parameters: Sequence[torch.nn.Parameter]) -> list[torch.Tensor] | None:
    """A-GEM's g~ for the per-parameter gradients g and g_ref (None: zero), or None if g . g_ref >= 0."""
    g, g_ref = flatten(gradients, parameters), flatten(reference, parameters)
    agreement = g @ g_ref
    if not agreement < 0:  # agree (or orthogonal, or no reference gradient): g unchanged
        return None
    g_tilde = g - (agreement / (g_ref @ g_ref)) * g_ref
    return [piece.view_as(p) for piece, p in zip(g_tilde.split([p.numel() for p in parameters]), parameters)]


def flatten(gradients: Sequence[torch.Tensor | None], parameters: Sequence[torch.nn.Parameter]) -> torch.Tensor:
    """One vector of every parameter's gradient, in order (zeros where a gradient is None)."""
    return torch.cat([(torch.zeros_like(p) if g is None else g).reshape(-1) for g, p in zip(gradients, parameters)])
