"""EWC: elastic weight consolidation (Kirkpatrick et al. 2017), as the paper uses it.

After learning task k, the importance of every parameter is the diagonal of
the empirical Fisher information at the learned weights theta_k*:

    F_k = 1/|D_k| * sum over examples X of D_k of (d L_pred(X) / d theta)^2

-- the mean of *per-example* squared gradients (the paper's equation). The
authors' code squared the gradient of the task's mean loss instead,
F_k = (d/d theta of 1/|D_k| * sum over X of L_pred(X))^2: ``fisher="task-gradient"``
computes that (a far smaller importance wherever the per-example gradients
disagree in sign, so a weaker penalty at the same lambda). The pair
(F_k, theta_k*) is kept, and learning later tasks adds the penalty

    L_reg(theta) = sum over kept pairs l of (lambda / 2) * F_l * (theta - theta_l*)^2

Scale: the paper writes the Fisher of log f. With L_pred the squared velocity
error, log f of a Gaussian of variance 1/2 per output is -L_pred + const, so the
empirical Fisher of the L_pred gradient *is* that Fisher (another variance only
rescales lambda). The per-example gradients come from one batched forward and
backward per chunk of examples, as products of the recorded inputs and output
gradients of the predictor's linear maps (its vmappable twin; other models use
``torch.func.vmap``, see :mod:`scl_framework.learning.per_example`). They cost about 1.4
training epochs of the task (``scl bench``'s ``fisher_vs_epoch``);
``fisher_examples`` estimates the mean on that many examples drawn at random
(seeded) instead of all of them. ``last_task=False`` skips the importances after
the last task of a sequence (``TaskInfo.n_tasks``), which no later task of it
uses (the reproduction's cells: the model and state end with the sequence).

Modes:

- ``"per_task"`` (the paper): one (F, theta*) pair per task; memory grows with
  the number of tasks;
- ``"online"`` (Schwarz et al. 2018): one running importance
  F <- decay * F + F_k and the latest weights as the only anchor; constant memory.

The per-task penalty's kept pairs are folded into one quadratic once per task,
sum_l F_l (theta - theta_l*)^2 = F (theta - theta_bar)^2 + C with F = sum_l F_l and
theta_bar = sum_l F_l theta_l* / F, so a step costs the same after any number of tasks; the
penalty itself is a :class:`~scl_framework.learning.quadratic_penalty.QuadraticPenalty`: its
gradient is added in closed form in one pass with its value (``scl_loss_penalty`` returns the value,
without a graph).
"""
from __future__ import annotations

from typing import Any, Literal

import torch
from tensordict import TensorDictBase

from scl_framework.core.errors import UserError
from scl_framework.core.types import TaskInfo
from scl_framework.learning.hookspecs import LossFn, hookimpl
from scl_framework.learning.per_example import Method, mean_gradient_statistic, trainable_parameters
from scl_framework.learning.quadratic_penalty import QuadraticPenalty


class EWC:
    """Quadratic penalty towards earlier tasks' weights, weighted by their empirical Fisher."""

    def __init__(self, lam: float = 1e6, mode: Literal["per_task", "online"] = "per_task",
                 decay: float = 1.0, per_example: Method = "auto", fisher_examples: int | None = None,
                 seed: int = 0, last_task: bool = True,
                 fisher: Literal["empirical", "task-gradient"] = "empirical") -> None:
        if mode not in ("per_task", "online"):
            raise UserError(f"EWC mode must be 'per_task' or 'online', got {mode!r}")
        if fisher not in ("empirical", "task-gradient"):
            raise UserError(f"EWC fisher must be 'empirical' or 'task-gradient', got {fisher!r}")
        self.fisher = fisher
        self.lam, self.mode, self.decay, self.per_example = float(lam), mode, float(decay), per_example
        self.fisher_examples = fisher_examples
        self.last_task = bool(last_task)
        self._task: TaskInfo | None = None
        self.generator = torch.Generator().manual_seed(seed)
        self.entries: list[dict[str, dict[str, torch.Tensor]]] = []
        """Kept pairs: ``[{"importance": {name: F}, "anchor": {name: theta*}}, ...]``."""
        self._penalty = QuadraticPenalty()
        self._folded: tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], float] | None = None

    @hookimpl
    def scl_before_task(self, task: TaskInfo) -> None:
        self._task = task

    @hookimpl
    def scl_after_task(self, model: torch.nn.Module, task_data: TensorDictBase, loss_fn: LossFn) -> None:
        task = self._task
        if not self.last_task and task is not None and task.n_tasks >= 1 and task.index == task.n_tasks - 1:
            return  # the sequence ends here: no later task would pay this penalty
        if self.fisher_examples is not None and len(task_data) > self.fisher_examples:
            chosen = torch.randperm(len(task_data), generator=self.generator)[:self.fisher_examples]
            task_data = task_data[chosen.to(task_data.device)]
        if self.fisher == "empirical":
            fisher = mean_gradient_statistic(model, task_data, loss_fn, torch.square, self.per_example)
        else:  # the authors' code: the square of the task's mean gradient
            mean = mean_gradient_statistic(model, task_data, loss_fn, lambda g: g, self.per_example)
            fisher = {name: torch.square(g) for name, g in mean.items()}
        anchor = {name: p.detach().clone() for name, p in trainable_parameters(model).items()}
        if self.mode == "online" and self.entries:
            previous = self.entries[0]["importance"]
            fisher = {name: self.decay * previous[name] + f for name, f in fisher.items()}
            self.entries = []
        self.entries.append({"importance": fisher, "anchor": anchor})
        self._folded = None

    def folded(self) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], float]:
        """(F, theta_bar, C) of the kept pairs (module docstring); one pair: itself, C = 0."""
        if self._folded is None:
            if len(self.entries) == 1:
                self._folded = (self.entries[0]["importance"], self.entries[0]["anchor"], 0.0)
            else:
                importance, anchor, constant = {}, {}, 0.0
                for name in self.entries[0]["importance"]:
                    weights = [e["importance"][name] for e in self.entries]
                    anchors = [e["anchor"][name] for e in self.entries]
                    total = torch.stack(weights).sum(0)
                    moment = torch.stack([w * a for w, a in zip(weights, anchors)]).sum(0)
                    importance[name] = total
                    anchor[name] = torch.where(total > 0, moment / total.clamp_min(torch.finfo(total.dtype).tiny),
                                               anchors[-1])
                    constant += float(sum((w.double() * a.double() ** 2).sum() for w, a in zip(weights, anchors))
                                      - (total.double() * anchor[name].double() ** 2).sum())
                self._folded = (importance, anchor, constant)
        return self._folded

    @hookimpl
    def scl_loss_penalty(self, model: torch.nn.Module) -> torch.Tensor | None:
        if not self.entries:
            return None
        importance, anchor, constant = self.folded()
        params = trainable_parameters(model)
        value = self._penalty.add_gradient(list(params.values()), [importance[n] for n in params],
                                           [anchor[n] for n in params], scale=0.5 * self.lam)
        return value + 0.5 * self.lam * constant if constant else value

    def state_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "entries": self.entries, "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["mode"] != self.mode:
            raise ValueError(f"state of EWC mode {state['mode']!r} loaded into mode {self.mode!r}")
        self.entries = [{kind: dict(values) for kind, values in entry.items()} for entry in state["entries"]]
        self._folded = None
        self.generator.set_state(state["generator"])
