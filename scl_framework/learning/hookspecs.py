"""Every extension point of the framework, as pluggy hookspecs, in one module.

Strategies (EWC, coreset, SI, ...) and plugins (MLflow tracking, progress bars,
...) are plain objects whose methods are marked with :data:`hookimpl`; the
trainer and the runner call these hooks and know no plugin by name. An object
implements only the hooks it needs, and only the arguments it needs (pluggy
passes arguments by name).

Order of calls in one run::

    scl_run_start
    for each task:
        scl_before_task
        scl_train_data                         (rehearsal data joined with the task's)
        for each epoch:
            scl_before_epoch
            for each batch:
                scl_before_batch
                loss = prediction loss
                loss.backward()
                scl_after_backward             (grads = task-loss gradient only)
                scl_loss_penalty -> summed, backward (penalty gradients added)
                optimiser step
                scl_after_step
                scl_after_batch
                scl_evaluation                 (every eval_every steps)
            scl_after_epoch
        scl_after_task                         (the task boundary: importances, memories)
        scl_evaluation                         (after the task, on every validation set)
        scl_log_metrics                        (any time: metrics for trackers)
    scl_run_end                                (or scl_run_failed, if the run raised)
"""
from __future__ import annotations

from typing import Any, Callable

import pluggy
import torch
from tensordict import TensorDictBase

PROJECT = "scl_framework"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)

LossFn = Callable[[torch.nn.Module, TensorDictBase], torch.Tensor]
"""``loss_fn(model, batch) -> [B]`` per-example prediction loss (the paper's L_pred)."""


# --- run ----------------------------------------------------------------------------------

@hookspec
def scl_run_start(config: dict[str, Any], run_name: str) -> dict[str, Any] | None:
    """A run begins; ``config`` is the fully resolved configuration (flat dict).

    Return a dict to merge into the run result (e.g. ``{"mlflow_run_id": ...}``).
    """


@hookspec
def scl_run_end(result: dict[str, Any]) -> None:
    """A run ended with ``result`` (the run result of CLI_CONTRACT.md)."""


@hookspec
def scl_run_failed(error: BaseException) -> None:
    """The run raised ``error`` after :func:`scl_run_start` (it propagates after this hook);
    trackers close their record as failed rather than leaving it running."""


@hookspec
def scl_log_metrics(metrics: dict[str, float], step: int) -> None:
    """Scalar metrics at a step; trackers record them (batched, not one call each)."""


# --- task boundary --------------------------------------------------------------------------

@hookspec
def scl_before_task(task: "TaskInfo", model: torch.nn.Module, task_data: TensorDictBase) -> None:
    """Adaptation to ``task`` starts; ``task_data`` holds its aggregated examples [N]."""


@hookspec
def scl_train_data(task: "TaskInfo", task_data: TensorDictBase) -> TensorDictBase | None:
    """Extra examples to train on together with the task's own (rehearsal).

    Every non-empty result is joined with ``task_data`` into one shuffled training set.
    """


@hookspec
def scl_after_task(task: "TaskInfo", model: torch.nn.Module, task_data: TensorDictBase,
                   loss_fn: LossFn) -> None:
    """Adaptation to ``task`` ended: the task boundary, where strategies consolidate
    (EWC importances and anchors, SI importances, coreset updates)."""


# --- training loop --------------------------------------------------------------------------

@hookspec
def scl_before_epoch(task: "TaskInfo", epoch: int) -> None:
    """An epoch (one pass over the training set) starts."""


@hookspec
def scl_after_epoch(task: "TaskInfo", epoch: int) -> None:
    """An epoch ended."""


@hookspec
def scl_before_batch(task: "TaskInfo", step: int, batch: TensorDictBase) -> None:
    """A mini-batch [B] is about to be trained on."""


@hookspec
def scl_loss_penalty(task: "TaskInfo", model: torch.nn.Module) -> torch.Tensor | None:
    """A regularisation term; the results of all implementations are summed into the loss."""


@hookspec
def scl_after_backward(task: "TaskInfo", model: torch.nn.Module) -> None:
    """Gradients of the task loss alone are in ``param.grad`` (penalties come after)."""


@hookspec
def scl_after_step(task: "TaskInfo", model: torch.nn.Module, step: int) -> None:
    """The optimiser updated the parameters."""


@hookspec
def scl_after_batch(task: "TaskInfo", step: int, losses: dict[str, float]) -> None:
    """A mini-batch was trained on; ``losses`` has ``task`` and ``penalty`` values."""


# --- evaluation -----------------------------------------------------------------------------

@hookspec
def scl_evaluation(task: "TaskInfo", step: int, results: dict[str, "EvalResult"]) -> None:
    """Errors on every validation set (keyed by environment/task name) at ``step``."""


from scl_framework.core.types import EvalResult, TaskInfo  # noqa: E402  (names for the annotations)
