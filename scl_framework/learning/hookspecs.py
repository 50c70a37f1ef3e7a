"""The hooks through which strategies and plugins extend a run, as pluggy hookspecs, in one module.

Strategies (EWC, coreset, SI, A-GEM, ...) and plugins (MLflow tracking,
progress bars, ...) are plain objects whose ``scl_*`` methods implement these
hooks; the trainer and the drivers call the hooks and know no strategy or
plugin by name. (Predictors, environments and boundary detectors extend the framework
otherwise: as classes registered under entry points.) ``docs/hooks.md`` is generated from this module
(``python -m scl_framework.learning.hook_reference``).

Rules for implementations:

- An object implements only the hooks it needs, and each implementation takes
  only the arguments it needs: pluggy passes arguments by name, so
  ``def scl_after_task(self, model)`` implements ``scl_after_task(task, model, task_data, loss_fn)``.
- Every method whose name starts with ``scl_`` is a hook implementation,
  marked with ``@hookimpl`` or not, as ``pytest_`` methods are for pytest.
- A misspelled hook is an error, not dead code: a ``scl_*`` method that
  matches no hook, or that asks for an argument its hook does not have, is a
  one-line ``UserError`` naming the plugin and the hook (with the closest hook
  name as a hint), raised when the plugin manager is built, before anything runs.
- What a hook contributes, it returns, and it leaves its arguments as they are, with one
  exception: ``scl_loss_penalty`` may add its term's closed-form gradient to ``param.grad``
  of the ``model`` it is handed (instead of returning a term to backpropagate).
- The command's plugins, then a run's strategies (the parts of ``a+b``) and the
  run's own recorders are registered in one plugin manager, the command's (the
  strategies and recorders leave it when the run ends). Where a hook
  returns something, every implementation's result is collected (penalties
  are summed, rehearsal data joined, run info and result fields merged),
  except for a ``firstresult`` hook, where one answer is wanted: the first
  implementation that returns something other than None gives it, and the
  later ones are not called (pluggy calls the last registered first).

Order of calls in one run::

    scl_add_options                            (building the command line: plugins add their flags)
    scl_configure                              (each plugin's own options, before anything runs)
    scl_run_start                              (-> run info, e.g. {"mlflow_run_id": ...})
    for each task:
        scl_before_task
        scl_train_data                         (-> rehearsal data joined with the task's)
        for each epoch:
            scl_before_epoch
            for each batch:
                scl_before_batch
                loss = prediction loss (+ scl_batch_loss terms); loss.backward()
                scl_after_backward             (grads = task loss and batch-loss terms)
                scl_loss_penalty               (-> terms summed; their gradients are added)
                scl_before_step                (-> replacement gradients, e.g. A-GEM's projection)
                gradient clipping, optimiser step
                scl_after_step
                scl_after_batch
                scl_evaluation                 (on the evaluation schedule)
            scl_after_epoch
        scl_after_task                         (the task boundary: consolidation)
        scl_evaluation                         (after the task, on every validation set)
        scl_task_end                           (the task is over, with its results)
        scl_before_checkpoint                  (with a checkpoint path: trackers send, then it is written)
        scl_stream_frames                      (sequence driver: the task's frames and the adapted model)
        scl_log_metrics                        (any time: metrics for trackers)
    scl_run_end                                (-> fields for the run result), or scl_run_failed

The training loop runs only for a predictor with trainable parameters, a step
budget above 0 and a non-empty training set; the task-boundary hooks are
called for every task. A step whose task loss or clipped gradient is not
finite is skipped: no optimiser step, and no ``scl_after_step`` or
``scl_after_batch`` for it (docs/reliability.md).

Task-free (``scl stream --boundaries DETECTOR``, ``OnlineLearner(boundaries=...)``):
the stream is played window by window; each window's signal goes to the
boundary detector and then to ``scl_boundary_signal``. Within a task the
learner adapts on the task's examples so far without consolidating, every
``adapt_every`` seconds (``scl stream --adapt-every``, default 30 s;
``OnlineLearner(adapt_every=...)``, default off): such an adaptation runs the
training loop above (``scl_train_data`` ... ``scl_after_epoch``) and ends
with ``scl_interim_adaptation`` instead of ``scl_after_task``,
``scl_evaluation`` and ``scl_task_end``; ``scl_before_task`` comes once,
before the task's first adaptation. Only a boundary (the detector's, or the
stream's end) consolidates, so a strategy consolidates exactly once per task
whichever driver runs it. At a detected boundary the ``task_data`` of
``scl_after_task`` are the examples known before the change's onset, where the
detector gives one (docs/boundaries.md, "Where a detected task ends"); the
rest are the next task's first::

    for each window:
        scl_boundary_signal                    (the detector's signal and decision)
        scl_serving_switch                     (serve="best": the served model changed; first window too)
        every adapt_every s inside a task:     [scl_before_task], training loop, scl_interim_adaptation,
                                               scl_before_checkpoint
        at a boundary:                         [scl_before_task], training loop, scl_after_task, scl_task_end,
                                               scl_before_checkpoint

The live learner hands a task's ``scl_boundary_signal`` calls, and the
``scl_serving_switch`` calls so far, to its worker thread, just before learning,
so that plugins are called from one thread.

A reproduction groups its runs into a study: ``scl_study_start`` (-> study
info, handed to every run of the study as ``parent``), then the runs, then
``scl_study_end`` or ``scl_study_failed``. ``scl_report_lines`` gives the
lines a command prints about where a run or study was recorded.
``scl_stream_frames`` hands viewers the played frames and the model serving them.

Types of the arguments:

- ``task``: ``TaskInfo`` (``scl_framework/core/types.py``): ``index`` (position in
  the sequence), ``name``, ``n_tasks`` (0: not known, task-free), ``steps``
  (optimiser steps planned for this task; 0: no training, e.g. a fixed predictor).
- ``results``: ``Mapping[str, EvalResult]`` keyed by environment/task name; an
  ``EvalResult`` holds the per-example ``ade`` and ``fde`` tensors (metres), ``n``
  and ``summary()``.
- ``task_data``, ``batch``: TensorDicts of examples with batch size [N] / [B],
  keys as in docs/architecture.md.
- ``loss_fn``: ``loss_fn(model, batch) -> [B]``, the per-example prediction loss.
- ``step``: optimiser steps over the whole run (the x axis of the learning curves).

A boundary detector is not a hook implementation but a plugin of its own
entry-point group, ``scl_framework.detectors``, with the methods of
``scl_framework.learning.boundary.BoundaryDetector`` (docs/boundaries.md).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping, Sequence

import pluggy

if TYPE_CHECKING:  # names for the annotations only: importing this module must not import torch
    import argparse
    from pathlib import Path

    import torch
    from tensordict import TensorDictBase

    from scl_framework.core.frame import Frame
    from scl_framework.core.types import EvalResult, TaskInfo

PROJECT = "scl_framework"
PREFIX = "scl_"
"""Every hook's name starts with this; so must every method meant as a hook implementation."""
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)

LossFn = Callable[["torch.nn.Module", "TensorDictBase"], "torch.Tensor"]
"""``loss_fn(model, batch) -> [B]`` per-example prediction loss (the paper's L_pred)."""


# --- options --------------------------------------------------------------------------------

@hookspec
def scl_add_options(parser: argparse.ArgumentParser, command: str) -> None:
    """Add this plugin's command-line flags to ``scl COMMAND`` (every command that trains or
    evaluates; they appear under "plugin options" in ``--help``). Flags a plugin adds are its own:
    the core never reads them, and :func:`scl_configure` hands this plugin their values. The
    ``mlflow`` plugin adds ``--tracking-uri`` and ``--experiment`` this way."""


@hookspec
def scl_configure(options: Mapping[str, Any]) -> None:
    """The options of this command, once, before anything runs; keep what you need. From the command
    line: the values of the flags this plugin added (:func:`scl_add_options`), by ``argparse``
    destination, and the framework's common options
    (:data:`scl_framework.learning.plugin_set.COMMON`: ``own_progress``, the caller draws its own
    progress). From the Python API: the ``plugin_options`` the caller passed, to every plugin."""


# --- run ----------------------------------------------------------------------------------

@hookspec
def scl_run_start(config: dict[str, Any], run_name: str, tags: Mapping[str, str],
                  parent: Mapping[str, Any], resumed: Mapping[str, Any], plays_frames: bool) -> dict[str, Any] | None:
    """A run begins. ``config``: the fully resolved configuration (flat dict); ``tags``: labels of
    the run (method, strategy, predictor, seed, tasks, and a study's cell tags); ``parent``: the
    study info of the study this run belongs to (empty outside one); ``resumed``: what the plugins
    returned at the start of the run this one continues (empty for a fresh run); ``plays_frames``:
    whether the driver plays the stream's frames to the plugins (:func:`scl_stream_frames`) during
    the run (the task-free driver, pre-training and evaluation do not).

    Return a dict of run info (e.g. ``{"mlflow_run_id": ...}``): it goes into checkpoints, so that
    a resumed run continues the same record."""


@hookspec
def scl_run_end(result: Mapping[str, Any]) -> dict[str, Any] | None:
    """A run ended with ``result`` (the run result of docs/cli-contract.md). Return a dict of fields
    to add to the result (e.g. ``{"mlflow_run_id": ...}``)."""


@hookspec
def scl_run_failed(error: BaseException) -> None:
    """The run raised ``error`` after :func:`scl_run_start` (it propagates after this hook);
    trackers close their record as failed rather than leaving it running (MLflow: FAILED, or KILLED
    on Ctrl-C, with an ``error`` tag)."""


@hookspec
def scl_log_metrics(metrics: Mapping[str, float], step: int) -> None:
    """Scalar metrics at a step; trackers record them (batched, not one call each). The trainer
    logs ``loss/task``, ``loss/penalty``, ``guard/skipped_steps``, ``guard/rollbacks``; the sequence
    driver ``data/<task>/<reason>`` and ``data/<task>/examples``."""


@hookspec
def scl_before_checkpoint(path: Path) -> None:
    """A checkpoint of the run is about to be written to ``path`` (only where the run has a
    checkpoint path): after every task, after a task-free stream's interim adaptations, after every
    pre-training epoch. Send everything tracked so far: a run resumed from this checkpoint replays
    nothing before it, so what is sent here is logged once, and what is held back is lost."""


@hookspec
def scl_report_lines(result: Mapping[str, Any]) -> list[str] | None:
    """Lines for the person at the terminal about ``result`` (a run result or a reproduction's
    data), e.g. where it was recorded and how to browse it."""


# --- study (a group of runs: a reproduction) -------------------------------------------------

@hookspec
def scl_study_start(name: str, params: Mapping[str, Any], tags: Mapping[str, str],
                    resumed: Mapping[str, Any]) -> dict[str, Any] | None:
    """A study of many runs begins (``resumed``: what the plugins returned when the study this
    one continues started). Return study info: it is passed to each of its runs as ``parent``."""


@hookspec
def scl_study_end(summary: Mapping[str, float], artifacts: Sequence[Path]) -> dict[str, Any] | None:
    """The study finished: ``summary`` holds its headline metrics, ``artifacts`` its output files.
    Return fields to add to the study's result."""


@hookspec
def scl_study_failed(error: BaseException) -> None:
    """The study raised ``error`` (KeyboardInterrupt: it was interrupted)."""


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
    (EWC importances and anchors, SI importances, coreset and episodic-memory updates)."""


@hookspec
def scl_interim_adaptation(task: "TaskInfo", model: torch.nn.Module, task_data: TensorDictBase) -> None:
    """An adaptation inside ``task`` ended on its examples so far (``task_data``), and the task
    goes on: adapt without consolidating. Strategies keep their anchors, importances and memories
    as they were; they consolidate in :func:`scl_after_task`, at the boundary, once per task."""


@hookspec
def scl_boundary_signal(time: float, signal: Mapping[str, float], boundary: bool) -> None:
    """One window of a task-free stream: ``signal`` is what the boundary detector saw at stream
    second ``time`` (``error``: the live prediction error known then, NaN where none;
    ``map_change``; ``task_time``), ``boundary`` whether the current task ends here. Trackers log
    it as step metrics (step = the window's index, ``round(time / 0.2)``)."""


@hookspec
def scl_serving_switch(time: float, model: str, errors: Mapping[str, float | None]) -> None:
    """With ``serve="best"`` (``scl stream --serve best``, ``OnlineLearner(serve="best")``), the
    served model changed at stream second ``time``; the first call names the initial one. ``model``:
    ``adapted``, ``pretrained`` or ``cv``; ``errors``: each candidate's live error over the choice's
    window then (None: none scored; docs/serving.md). Trackers log it as step metrics (step = the
    window's index, ``round(time / 0.2)``)."""


@hookspec
def scl_task_end(task: "TaskInfo", results: Mapping[str, "EvalResult"]) -> None:
    """The task is over: consolidated and evaluated. ``results`` holds the errors on every
    validation set after it (empty where there is no validation, as in the live learner).
    A driver's checkpoint comes right after this hook (:func:`scl_before_checkpoint` first)."""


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
def scl_batch_loss(task: "TaskInfo", model: torch.nn.Module, batch: TensorDictBase,
                   predictions: torch.Tensor) -> torch.Tensor | None:
    """A term of this step's loss that needs the batch or its predictions (distillation, replay):
    the results of all implementations are added to the mean task loss *before* its one backward
    pass, so a term differentiable through ``predictions`` costs no second forward pass of the
    batch.

    ``batch``: the mini-batch [B] being trained on (read only). ``predictions``: the predicted
    velocities [B, T, H, 2] (m/s) of the task loss's forward pass, with their graph. The task loss
    is the mean over the batch of L_pred, itself the mean over the T steps and H horizon steps of
    the squared norm of the velocity error (m²/s²); a term on that scale
    (:func:`~scl_framework.learning.model_tools.velocity_mse`) weighs like the task loss.
    Return a scalar tensor or None. Without implementations the step is exactly as before."""


@hookspec
def scl_loss_penalty(task: "TaskInfo", model: torch.nn.Module) -> torch.Tensor | None:
    """A regularisation term; the results of all implementations are summed into the loss.

    The task loss's gradients are in ``param.grad``. A differentiable result is backpropagated
    with the others; a term whose gradient is known in closed form may add that gradient to
    ``param.grad`` itself and return its value without a graph (``requires_grad=False``), which
    the trainer adds to the logged loss only: EWC's, SI's and MAS's quadratic penalties do
    (:meth:`~scl_framework.learning.quadratic_penalty.QuadraticPenalty.add_gradient`, one pass
    over the parameters instead of a forward and a backward)."""


@hookspec
def scl_after_backward(task: "TaskInfo", model: torch.nn.Module) -> None:
    """Gradients of the task loss are in ``param.grad`` (with those of any
    :func:`scl_batch_loss` terms; penalties come after)."""


@hookspec(firstresult=True)
def scl_before_step(task: "TaskInfo", model: torch.nn.Module,
                    gradients: Sequence[torch.Tensor]) -> list[torch.Tensor] | None:
    """Every gradient of the step exists (task loss and penalties), before clipping and the
    optimiser step. ``gradients`` are those of the trainable parameters, in order (read only).
    Return replacement gradients (e.g. a projection, as A-GEM and GEM do) or None. One answer is
    wanted (``firstresult``): the first implementation that returns gradients sets them, and the
    later ones are not called."""


@hookspec
def scl_after_step(task: "TaskInfo", model: torch.nn.Module, step: int) -> None:
    """The optimiser updated the parameters."""


@hookspec
def scl_after_batch(task: "TaskInfo", step: int, losses: Mapping[str, float]) -> None:
    """A mini-batch was trained on; ``losses`` has ``task`` and ``penalty`` values (``penalty``: the
    :func:`scl_loss_penalty` and :func:`scl_batch_loss` terms together)."""


# --- evaluation -----------------------------------------------------------------------------

@hookspec
def scl_evaluation(task: "TaskInfo", step: int, results: Mapping[str, "EvalResult"]) -> None:
    """Errors on every validation set (keyed by environment/task name) at ``step``."""


# --- stream playback --------------------------------------------------------------------------

@hookspec
def scl_stream_frames(task: "TaskInfo", frames: Iterable["Frame"], model: torch.nn.Module) -> None:
    """Frames of the stream, in time order, with the ``model`` that serves them (read only: do not
    train it). For viewers that draw the scene (the ``foxglove`` plugin's predictions over the map).

    The sequence driver calls it once per task, right after ``scl_task_end``, with the task's frames
    (training part, then held-out part: a lazy iterable, read only if a plugin iterates it) and the
    model as adapted after the task. The live learner calls it for every frame it serves, with that
    frame and the serving model (``task.index``: the tasks learned so far). The model a plugin sees
    at its first ``scl_before_task`` or ``scl_stream_frames`` is the one the run started from."""
