"""The adaptation loop: train a predictor on one task, calling the hooks.

The trainer owns nothing but the loop. What the training set is made of
(rehearsal), what is added to the loss (penalties) and what happens at the
task boundary (consolidation) is decided by the strategies registered in the
plugin manager; tracking and progress bars are plugins too. See
:mod:`scl_framework.learning.hookspecs` for the order of the calls.

Defaults follow the authors' experiment driver: Adam, lr 1e-3, no weight
decay, gradient-norm clipping 0.5, batches of 20. A fresh optimiser is created
for every task (torch's fused Adam: the same update in one kernel;
docs/performance.md), unless the caller owns one (pre-training: one AdamW over
all epochs, saved in its state file).

Divergence guard: a step whose loss or gradient is not finite is skipped (the
parameters and the optimiser stay as they were; ``skipped_steps``). A
non-finite parameter is found without checking every parameter after every
step (a measurable share of a step: docs/performance.md): it makes the next step's loss
non-finite, and the parameters are checked then, at every epoch's end and at
the task's end. It is undone by restoring the last good state (taken at the
task's start and after every epoch) with a reset optimiser (``rollbacks``).
Both are logged as ``guard/*`` metrics and learning goes on.

Terms that need the batch and its predictions (``scl_batch_loss``: distillation,
replay) get the predictions of the task loss's forward pass, taken with a forward
hook on the model while ``loss_fn`` runs, and are added to the task loss before
its one backward pass; without an implementation of that hook the step is the
plain one.

Replacement gradients (``scl_before_step``, e.g. A-GEM's projection) are
assigned before clipping, so the guard sees them: a non-finite projected
gradient skips the step like any other. Whether any plugin implements that
hook is looked up once per task: without one, a step does no extra work.
At the task's end, after its final evaluation, ``scl_task_end`` gets the
results (empty without validation).

Evaluation schedule (``TrainConfig``): during a task every ``eval_every``
steps (0: never), on the validation sets ``eval_sets`` names (``all``,
``seen``: the tasks up to the current one, ``current``); after the task on
every set. All the sets of one evaluation are joined into big batches and run
under ``torch.inference_mode``; :attr:`Trainer.eval_s` counts the seconds.

Adaptation and evaluation flush subnormal floats to zero in the thread they run
in, and put the thread's flag back afterwards (x86 computes subnormals on a slow path:
:mod:`scl_framework.core.numerics`).

Precision: with ``precision="bf16"`` the forward passes (the loss function in
training, the model in evaluation) run under ``torch.autocast`` with bf16;
backward passes, penalties, clipping and the optimiser stay as they are (fp32
parameters and gradients). Hooks that run the model themselves (a strategy's
importances) do so in the precision they choose.
"""
from __future__ import annotations

import logging
import time
from typing import Mapping

import torch
from tensordict import TensorDictBase

from scl_framework.core import numerics, schema
from scl_framework.core.config import TrainConfig
from scl_framework.core.errors import UserError
from scl_framework.learning.buffers import task_buffer
from scl_framework.learning.factories import plugin_label
from scl_framework.learning.hookspecs import LossFn
from scl_framework.learning.metrics import evaluate_sets, model_device, prediction_loss
from scl_framework.core.types import EvalResult, TaskInfo

log = logging.getLogger(__name__)


class Trainer:
    """Adapts ``model`` task after task; ``hooks`` is a pluggy ``HookRelay``."""

    def __init__(self, model: torch.nn.Module, hooks, config: TrainConfig = TrainConfig(),
                 loss_fn: LossFn = prediction_loss, generator: torch.Generator | None = None,
                 precision: str = "fp32", optimizer: torch.optim.Optimizer | None = None) -> None:
        self.model = model
        self.hooks = hooks
        self.config = config
        self.loss_fn = loss_fn
        self.generator = generator
        self.step = 0
        """Optimiser steps taken over the whole run (the x axis of learning curves)."""
        self.skipped_steps = 0
        self.rollbacks = 0
        self.precision = precision
        """``fp32`` or ``bf16`` (autocast around forward passes; checked by the caller,
        :func:`scl_framework.core.numerics.check_precision`)."""
        self.optimizer = optimizer
        """A caller-owned optimiser used for every task (pre-training: one over all epochs, saved in
        its checkpoints); None: a fresh :func:`adam` per task, the paper's protocol."""
        self.eval_s = 0.0
        """Wall seconds spent computing evaluations (:meth:`evaluate`), over the whole run."""
        self._good: list[torch.Tensor] = []
        self._replaces_gradients = False
        self._batch_losses = False
        self._device = model_device(model)

    def training_set(self, task: TaskInfo, task_data: TensorDictBase) -> TensorDictBase:
        """The task's examples joined with whatever the strategies rehearse."""
        extra = [d for d in self.hooks.scl_train_data(task=task, task_data=task_data) if d is not None and len(d)]
        if not extra:
            return task_data
        keys = set(task_data.keys(True, True))
        return torch.cat([task_data] + [d.select(*keys) for d in extra], 0)

    def adapt(self, task: TaskInfo, task_data: TensorDictBase,
              validation: Mapping[str, TensorDictBase] | None = None, *,
              starts_task: bool = True, consolidate: bool = True) -> dict[str, EvalResult]:
        """Learn one task for ``task.steps`` optimiser steps over its training set.

        Returns the errors on every validation set after the task (empty without validation).
        Subnormal floats are flushed to zero meanwhile, in the calling thread
        (:func:`scl_framework.core.numerics.subnormals_flushed`).

        A task-free driver may adapt several times within one task, on the task's examples so
        far: ``starts_task=False`` for every adaptation but the task's first (no
        ``scl_before_task``), and ``consolidate=False`` for every one but the one at the task's
        boundary, which then ends with ``scl_interim_adaptation`` instead of ``scl_after_task``,
        the evaluation and ``scl_task_end`` (nothing is consolidated, the task goes on).
        """
        with numerics.subnormals_flushed():
            return self._adapt(task, task_data, validation, starts_task, consolidate)

    def _adapt(self, task: TaskInfo, task_data: TensorDictBase,
               validation: Mapping[str, TensorDictBase] | None, starts_task: bool = True,
               consolidate: bool = True) -> dict[str, EvalResult]:
        hooks, model, cfg = self.hooks, self.model, self.config
        if starts_task:
            hooks.scl_before_task(task=task, model=model, task_data=task_data)
        trainable = [p for p in model.parameters() if p.requires_grad]
        data = self.training_set(task, task_data)
        self._replaces_gradients = bool(hooks.scl_before_step.get_hookimpls())
        self._batch_losses = bool(hooks.scl_batch_loss.get_hookimpls())
        self._device = model_device(model)
        if trainable and task.steps > 0 and len(data) > 0:
            optimizer = self.optimizer or adam(trainable, cfg)
            buffer = task_buffer(data, cfg.batch_size, self.generator)
            model.train()
            task_step, epoch = 0, 0
            self._keep_good(trainable, optimizer, task)
            while task_step < task.steps:
                hooks.scl_before_epoch(task=task, epoch=epoch)
                for batch in buffer:
                    self._train_step(task, batch, optimizer, trainable)
                    task_step += 1
                    if validation and self.evaluates_at(task, task_step):
                        self._evaluate(task, self.eval_sets(task, validation))
                    if task_step >= task.steps:
                        break
                hooks.scl_after_epoch(task=task, epoch=epoch)
                self._keep_good(trainable, optimizer, task)
                epoch += 1
        if not consolidate:
            hooks.scl_interim_adaptation(task=task, model=model, task_data=task_data)
            return {}
        hooks.scl_after_task(task=task, model=model, task_data=task_data, loss_fn=self.loss_fn)
        results = self._evaluate(task, validation) if validation else {}
        hooks.scl_task_end(task=task, results=results)
        return results

    def _train_step(self, task: TaskInfo, batch: TensorDictBase, optimizer: torch.optim.Optimizer,
                    trainable: list[torch.nn.Parameter]) -> None:
        hooks, model = self.hooks, self.model
        hooks.scl_before_batch(task=task, step=self.step, batch=batch)
        optimizer.zero_grad(set_to_none=True)
        batch_term = None
        with numerics.autocast(self._device, self.precision):
            if self._batch_losses:
                task_loss, batch_term = self._with_batch_terms(task, batch)
            else:
                task_loss = self.loss_fn(model, batch).mean()
        loss = task_loss if batch_term is None else task_loss + batch_term
        if not torch.isfinite(loss):
            return self._skip(task, "loss", optimizer, trainable)
        loss.backward()
        hooks.scl_after_backward(task=task, model=model)
        penalties = [p for p in hooks.scl_loss_penalty(task=task, model=model) if p is not None]
        penalty = torch.stack(penalties).sum() if penalties else None
        if penalty is not None and penalty.requires_grad:
            penalty.backward()
        if self._replaces_gradients:
            self._replace_gradients(task, trainable)
        norm = torch.nn.utils.clip_grad_norm_(trainable, self.config.grad_clip or float("inf"))
        if not torch.isfinite(norm):
            return self._skip(task, "gradient", optimizer, trainable)
        optimizer.step()
        self.step += 1
        hooks.scl_after_step(task=task, model=model, step=self.step)
        extra = (penalty.item() if penalty is not None else 0.0) + (batch_term.item() if batch_term is not None else 0.0)
        losses = {"task": task_loss.item(), "penalty": extra}
        hooks.scl_after_batch(task=task, step=self.step, losses=losses)
        hooks.scl_log_metrics(metrics={"loss/task": losses["task"], "loss/penalty": losses["penalty"]},
                              step=self.step)

    def _with_batch_terms(self, task: TaskInfo, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The mean task loss and the sum of the ``scl_batch_loss`` terms, which get the predictions of
        the task loss's own forward pass (the model's first output while ``loss_fn`` runs)."""
        outputs: list = []

        def keep_first(module, args, output) -> None:
            if not outputs:
                outputs.append(output)

        handle = self.model.register_forward_hook(keep_first)
        try:
            task_loss = self.loss_fn(self.model, batch).mean()
        finally:
            handle.remove()
        if not outputs:
            raise UserError("scl_batch_loss needs the predictions of the task loss's forward pass, but the loss "
                            "function did not call the model")
        predictions = outputs[0].get(schema.PRED_VEL) if isinstance(outputs[0], TensorDictBase) else outputs[0]
        terms = [t for t in self.hooks.scl_batch_loss(task=task, model=self.model, batch=batch,
                                                      predictions=predictions) if t is not None]
        return task_loss, (torch.stack(terms).sum() if terms else None)

    def _replace_gradients(self, task: TaskInfo, trainable: list[torch.nn.Parameter]) -> None:
        """``scl_before_step`` (``firstresult``): the first implementation that returns gradients sets them."""
        hook = self.hooks.scl_before_step
        returned = hook(task=task, model=self.model, gradients=[p.grad for p in trainable])
        if returned is None:
            return
        gradients = list(returned)
        if len(gradients) != len(trainable):
            raise UserError(f"scl_before_step ({_implementers(hook)}) returned {len(gradients)} gradients for "
                            f"{len(trainable)} trainable parameters")
        for parameter, gradient in zip(trainable, gradients):
            if gradient is not None and gradient.shape != parameter.shape:
                name = next(n for n, p in self.model.named_parameters() if p is parameter)
                raise UserError(f"scl_before_step ({_implementers(hook)}) returned a gradient of shape "
                                f"{tuple(gradient.shape)} for parameter '{name}' of shape {tuple(parameter.shape)}")
        for parameter, gradient in zip(trainable, gradients):
            parameter.grad = None if gradient is None else gradient.detach().to(parameter.device, parameter.dtype)

    def _keep_good(self, trainable: list[torch.nn.Parameter], optimizer: torch.optim.Optimizer,
                   task: TaskInfo) -> None:
        """Remember the parameters if they are finite, else go back to the last remembered ones."""
        if all_finite(trainable):
            self._good = [p.detach().clone() for p in trainable]
        elif self._good:
            self._roll_back(task, optimizer, trainable)

    def _skip(self, task: TaskInfo, what: str, optimizer: torch.optim.Optimizer,
              trainable: list[torch.nn.Parameter]) -> None:
        self.skipped_steps += 1
        self.step += 1
        log.warning("task %s, step %d: non-finite %s, step skipped", task.name, self.step, what)
        self.hooks.scl_log_metrics(metrics={"guard/skipped_steps": float(self.skipped_steps)}, step=self.step)
        if not all_finite(trainable):  # the cause: a broken parameter
            self._roll_back(task, optimizer, trainable)

    def _roll_back(self, task: TaskInfo, optimizer: torch.optim.Optimizer,
                   trainable: list[torch.nn.Parameter]) -> None:
        self.rollbacks += 1
        with torch.no_grad():
            for parameter, good in zip(trainable, self._good):
                parameter.copy_(good)
        optimizer.state.clear()
        log.warning("task %s, step %d: non-finite parameter, rolled back to the last good state",
                    task.name, self.step)
        self.hooks.scl_log_metrics(metrics={"guard/rollbacks": float(self.rollbacks)}, step=self.step)

    def evaluates_at(self, task: TaskInfo, task_step: int) -> bool:
        """Whether the schedule evaluates after ``task_step`` steps of ``task`` (not its last step:
        the evaluation after the task follows it)."""
        every = self.config.eval_every
        return bool(every) and task_step % every == 0 and task_step < task.steps

    def eval_sets(self, task: TaskInfo, validation: Mapping[str, TensorDictBase]
                  ) -> Mapping[str, TensorDictBase]:
        """The validation sets an evaluation during ``task`` covers (``TrainConfig.eval_sets``).

        Sets are matched to tasks by name (``task.name``) and otherwise by position (the i-th set
        is task i's); where neither finds the current task, every set is evaluated."""
        which = self.config.eval_sets
        if which == "all":
            return validation
        names = list(validation)
        current = names.index(task.name) if task.name in validation else task.index
        if not 0 <= current < len(names):
            return validation
        chosen = names[current:current + 1] if which == "current" else names[:current + 1]
        return {name: validation[name] for name in chosen}

    def evaluate(self, validation: Mapping[str, TensorDictBase]) -> dict[str, EvalResult]:
        """The model's errors on ``validation`` (no hooks): batched, in inference mode, timed."""
        started = time.perf_counter()
        with numerics.subnormals_flushed():
            results = evaluate_sets(self.model, validation, batch_size=self.config.eval_batch_size,
                                    precision=self.precision)
        self.eval_s += time.perf_counter() - started
        return results

    def _evaluate(self, task: TaskInfo, validation: Mapping[str, TensorDictBase]) -> dict[str, EvalResult]:
        results = self.evaluate(validation)
        self.hooks.scl_evaluation(task=task, step=self.step, results=results)
        return results


def _implementers(hook) -> str:
    return ", ".join(plugin_label(impl.plugin) for impl in hook.get_hookimpls())


def all_finite(parameters) -> bool:
    return all(bool(torch.isfinite(p).all()) for p in parameters)


def adam(parameters: list[torch.nn.Parameter], config: TrainConfig) -> torch.optim.Adam:
    """The paper's optimiser (AdamW with ``config.decoupled_weight_decay``; None counts as False, the
    paper's coupled L2), fused where torch has the kernel (float CPU/CUDA parameters)."""
    fused = all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in parameters)
    kind = torch.optim.AdamW if config.decoupled_weight_decay else torch.optim.Adam
    return kind(parameters, lr=config.lr, weight_decay=config.weight_decay, fused=fused or None)
