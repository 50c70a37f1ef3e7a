"""One continual-learning sequence, end to end (the paper's Algorithm 1 over a list of tasks).

stream of frames -> task aggregation -> buffers -> trainer (+ strategy hooks)
-> predictor -> evaluation on every task's validation set -> run result and
tracking (plugins). The runner wires these pieces; it knows no strategy or
plugin by name.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from tensordict import TensorDict

from scl_framework.core import checkpoint_io, numerics
from scl_framework.core.config import RunConfig
from scl_framework.pipeline.example_cache import ExampleCache
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.metrics import sequence_summary
from scl_framework.learning.transfer import transfer
from scl_framework.core.types import EvalResult, TaskInfo
from scl_framework.drivers.session import Session, fingerprint
from scl_framework.sources.tasks import TaskSpec, simulated_tasks, stream_seed, task_labels
from scl_framework.pipeline.examples import aggregate_task, validation_set, validation_size


@dataclass
class RunOutcome:
    """What a run produced: the JSON result and the per-example errors behind it."""

    result: dict[str, Any]
    after_task: list[list[EvalResult]]
    """``after_task[i][j]``: errors on task j's validation set after learning task i."""
    before: list[EvalResult]
    curve: dict[str, Any] = field(default_factory=dict)
    predictor: torch.nn.Module | None = None
    """The model after the last task."""
    validation: dict[str, Any] = field(default_factory=dict)
    """The validation examples (TensorDict) of every task, by label."""
    report: list[str] = field(default_factory=list)
    """What the plugins say about the run (e.g. where it was recorded), a line each."""


class _CurveRecorder:
    """Records every evaluation along the run: the learning curves of the result."""

    def __init__(self, labels: Sequence[str]) -> None:
        self.curve: dict[str, Any] = {"step": [], "task": [], "ade": {k: [] for k in labels},
                                      "fde": {k: [] for k in labels}}

    def record(self, step: int, task: int, results: Mapping[str, EvalResult]) -> None:
        """One point of every curve; NaN for a set this evaluation left out (``eval_sets``)."""
        self.curve["step"].append(step)
        self.curve["task"].append(task)
        for metric in ("ade", "fde"):
            for label, values in self.curve[metric].items():
                res = results.get(label)
                values.append(float(getattr(res, metric).mean()) if res is not None else float("nan"))

    @hookimpl
    def scl_evaluation(self, task: TaskInfo, step: int, results: dict[str, EvalResult]) -> None:
        self.record(step, task.index, results)


def matrix_result(config: RunConfig, labels: Sequence[str], rows: Sequence[Sequence[EvalResult]],
                  before: Sequence[EvalResult], n_train: Sequence[int], sizes: Sequence[tuple]) -> dict[str, Any]:
    """The run-result keys both drivers share (docs/run-result.md): the run, the error matrix
    ``rows`` [after task i][on task j] and its summaries, transfer, and the data sizes."""
    return {
        "predictor": config.predictor,
        "strategy": config.strategy,
        "tasks": list(labels),
        "seed": config.seed,
        **sequence_summary(rows),
        "before_ade": [float(r.ade.mean()) for r in before],
        "before_fde": [float(r.fde.mean()) for r in before],
        **transfer([[float(r.ade.mean()) for r in row] for row in rows], [float(r.ade.mean()) for r in before]),
        "n_train": n_train,
        "n_val": [n for n, _, _ in sizes],
        "n_val_tracks": [tracks for _, tracks, _ in sizes],
        "small_validation": [small for _, _, small in sizes],
    }


def environments_record(labels: Sequence[str], tasks: Sequence[TaskSpec]) -> dict[str, Any]:
    """The run result's ``environments``: per task label, where its frames came from (the
    registered environment, its class and options, or the recorded files; None if the source
    does not say)."""
    return {label: task.environment for label, task in zip(labels, tasks)}


def example_source(config: RunConfig, cache: ExampleCache | None):
    """``(examples, window)``: ``examples(task, split, index, make)`` returns ``make()``'s examples
    through ``cache`` (keyed by task, split, predictor and window; uncached tasks and no cache: made
    anew), and the window sizes ``make`` takes. Both drivers build their examples through it;
    ``examples.seconds`` adds up the wall time spent in it (making or loading: the run result's
    ``timing.aggregate_s``)."""
    window = dict(t_tbptt=config.t_tbptt, t_pred=config.t_pred)
    features = f"{config.predictor}|{sorted(config.predictor_options.items())}|{sorted(window.items())}"

    def examples(task: TaskSpec, split: str, index: int, make):
        started = time.perf_counter()
        try:
            if cache is None or task.key is None:
                return make()
            return cache.get(f"{task.key}|{split}|{features}", index, make)
        finally:
            examples.seconds += time.perf_counter() - started

    examples.seconds = 0.0

    return examples, window


def validation_sets(config: RunConfig, tasks: Sequence[TaskSpec], labels: Sequence[str], extractors, examples,
                    window: dict) -> tuple[dict[str, TensorDict], dict[str, dict]]:
    """Every task's held-out validation examples and their data statistics, through the drivers'
    example cache ``examples(task, split, index, make)``: ``config.val_size`` windows drawn from a
    simulated task, every ``task.val_stride``-th window of a recorded one (both drivers use it)."""
    validation, data_stats = {}, {}
    for index, (label, task) in enumerate(zip(labels, tasks)):
        split = f"val|size={config.val_size}" if task.val_stride is None else f"val|stride={task.val_stride}"
        validation[label], data_stats[f"{label}/val"] = examples(task, split, index, (
            lambda task=task, label=label, index=index: validation_set(
                task.val_frames(), extractors, index, size=config.val_size,
                seed=stream_seed(label, config.seed, "val-draw"), stride=task.val_stride, **window)))
    return validation, data_stats


def _played(task: TaskSpec):
    """A task's frames, training part then held-out part, read only when iterated (a viewer's)."""
    yield from task.train_frames()
    yield from task.val_frames()


def run_sequence(config: RunConfig, tasks: Sequence[TaskSpec] | None = None, run_name: str | None = None,
                 extra_plugins: Sequence[Any] = (), cache: ExampleCache | None = None,
                 checkpoint: str | Path | None = None, resume: bool = False,
                 plugin_options: Mapping[str, Any] | None = None, tags: Mapping[str, str] | None = None,
                 parent: Mapping[str, Any] | None = None) -> RunOutcome:
    """Learn ``tasks`` (default: the simulated environments of ``config.tasks``) one after another.

    With a ``cache``, the aggregated examples of tasks with a ``key`` are reused across runs.
    With a ``checkpoint`` path, the session is saved after every task; with ``resume`` a run
    continues after the last saved task (see :mod:`scl_framework.drivers.session`).
    ``plugin_options`` configure the plugins (e.g. ``{"tracking_uri": ...}``); ``tags`` and
    ``parent`` (a study's info) label the run for trackers. Subnormal floats are flushed to zero
    while it runs (aggregation too), in the calling thread
    (:func:`scl_framework.core.numerics.subnormals_flushed`).
    """
    with numerics.subnormals_flushed():
        return _run_sequence(config, tasks, run_name, extra_plugins, cache, checkpoint, resume, plugin_options,
                             tags, parent)


def _run_sequence(config: RunConfig, tasks: Sequence[TaskSpec] | None, run_name: str | None,
                  extra_plugins: Sequence[Any], cache: ExampleCache | None, checkpoint: str | Path | None,
                  resume: bool, plugin_options: Mapping[str, Any] | None, tags: Mapping[str, str] | None,
                  parent: Mapping[str, Any] | None) -> RunOutcome:
    if tasks is None:
        tasks = simulated_tasks(config.tasks, config.seed, config.task_length, config.agents,
                                **config.environment_options)
    labels = task_labels(tasks)
    recorder = _CurveRecorder(labels)
    session = Session(config, plugin_options, [*extra_plugins, recorder])
    predictor, hooks, trainer = session.predictor, session.hooks, session.trainer
    start_weights = checkpoint_io.float_weights(predictor.state_dict())

    environments = [task.environment for task in tasks]
    stamp = fingerprint(config.flat(), [labels, environments] if any(environments) else labels)
    saved = session.read_checkpoint(checkpoint, "sequence", stamp) if checkpoint is not None and resume else None
    session.run.start(config.flat(), run_name or session.default_run_name(), session.run_tags(tags), parent,
                      resumed=saved["run_info"] if saved else None)
    with session.run.failing():
        extractors = predictor.feature_extractors()
        examples, window = example_source(config, cache)
        validation, data_stats = validation_sets(config, tasks, labels, extractors, examples, window)
        sizes = [validation_size(validation[label]) for label in labels]
        validation = {k: v.to(session.device) for k, v in validation.items()}
        before_results = trainer.evaluate(validation)
        before = [before_results[label] for label in labels]
        recorder.record(0, -1, before_results)

        steps = config.train.steps if predictor.trainable else 0
        after_task: list[list[EvalResult]] = []
        adapt_s, n_train = [], []
        train_s = 0.0  # the adaptations' seconds less their evaluations
        if saved is not None:
            session.load(saved)
            progress = saved["progress"]
            after_task = [[EvalResult(r["ade"], r["fde"]) for r in row] for row in progress["after_task"]]
            adapt_s, n_train = progress["adapt_s"], progress["n_train"]
            trainer.eval_s += progress.get("eval_s", 0.0)
            train_s = progress.get("train_s", 0.0)
            data_stats.update(progress["data_stats"])
            recorder.curve = progress["curve"]
        for index, (label, task) in enumerate(zip(labels, tasks)):
            if index < len(after_task):
                continue  # learned before the run was interrupted
            task_data, data_stats[f"{label}/train"] = examples(task, f"train|stride={config.stride}", index, (
                lambda task=task, index=index: aggregate_task(
                    task.train_frames(), extractors, index, stride=config.stride, **window)))
            n_train.append(len(task_data))
            stats = data_stats[f"{label}/train"]
            hooks.scl_log_metrics(metrics={f"data/{label}/{k}": float(v) for k, v in stats.items()}
                                  | {f"data/{label}/examples": float(len(task_data))}, step=trainer.step)
            info = TaskInfo(index=index, name=label, n_tasks=len(tasks), steps=steps)
            started, eval_started = time.perf_counter(), trainer.eval_s
            results = trainer.adapt(info, task_data.to(session.device), validation)
            adapt_s.append(time.perf_counter() - started)
            hooks.scl_stream_frames(task=info, frames=_played(task), model=predictor)
            train_s += adapt_s[-1] - (trainer.eval_s - eval_started)
            after_task.append([results[label_j] for label_j in labels])
            if checkpoint is not None:
                session.save(checkpoint, "sequence", stamp, index + 1, {
                    "after_task": [[{"ade": r.ade, "fde": r.fde} for r in row] for row in after_task],
                    "adapt_s": adapt_s, "n_train": n_train, "curve": recorder.curve,
                    "eval_s": trainer.eval_s, "train_s": train_s,
                    "data_stats": {k: v for k, v in data_stats.items() if k.endswith("/train")}})

        result: dict[str, Any] = {
            **matrix_result(config, labels, after_task, before, n_train, sizes),
            "environments": environments_record(labels, tasks),
            "timing": {"adapt_s": adapt_s, "task_s": config.task_length, "eval_s": trainer.eval_s,
                       "train_s": train_s, "aggregate_s": examples.seconds},
            "data_stats": data_stats,
            "curve": recorder.curve,
            "dead_share": checkpoint_io.dead_share(predictor.state_dict()),
            "shrunk_share": checkpoint_io.shrunk_share(start_weights, predictor.state_dict()),
        }
        result = session.run.end(result)
    return RunOutcome(result, after_task, before, recorder.curve, predictor, validation,
                      session.run.report_lines(result))


