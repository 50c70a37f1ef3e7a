"""One continual-learning sequence, end to end (the paper's Algorithm 1 over a list of tasks).

stream of frames -> task aggregation -> buffers -> trainer (+ strategy hooks)
-> predictor -> evaluation on every task's validation set -> run result and
tracking (plugins). The runner wires these pieces; it knows no strategy or
plugin by name.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import torch

from scl_framework.learning import factories as build
from scl_framework.core.config import RunConfig
from scl_framework.pipeline.example_cache import ExampleCache
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.metrics import evaluate, sequence_summary
from scl_framework.core.types import EvalResult, TaskInfo
from scl_framework.drivers.run_state import RunCheckpoint, fingerprint, load_strategies, set_rng_state
from scl_framework.sources.tasks import TaskSpec, simulated_tasks, stream_seed, task_labels
from scl_framework.pipeline.examples import aggregate_task, validation_set
from scl_framework.learning.trainer import Trainer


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


class _CurveRecorder:
    """Records every evaluation along the run: the learning curves of the result."""

    def __init__(self, labels: Sequence[str]) -> None:
        self.curve: dict[str, Any] = {"step": [], "task": [], "ade": {k: [] for k in labels},
                                      "fde": {k: [] for k in labels}}

    def record(self, step: int, task: int, results: dict[str, EvalResult]) -> None:
        self.curve["step"].append(step)
        self.curve["task"].append(task)
        for label, res in results.items():
            self.curve["ade"][label].append(float(res.ade.mean()))
            self.curve["fde"][label].append(float(res.fde.mean()))

    @hookimpl
    def scl_evaluation(self, task: TaskInfo, step: int, results: dict[str, EvalResult]) -> None:
        self.record(step, task.index, results)


def run_sequence(config: RunConfig, tasks: Sequence[TaskSpec] | None = None, run_name: str | None = None,
                 extra_plugins: Sequence[Any] = (), cache: ExampleCache | None = None,
                 checkpoint: RunCheckpoint | None = None) -> RunOutcome:
    """Learn ``tasks`` (default: the simulated environments of ``config.tasks``) one after another.

    With a ``cache``, the aggregated examples of tasks with a ``key`` are reused across runs.
    With a ``checkpoint``, the state is saved after every task and a resumed run continues
    after the last saved task (see :mod:`scl_framework.drivers.run_state`).
    """
    if tasks is None:
        tasks = simulated_tasks(config.tasks, config.seed, config.task_length, config.agents,
                                **config.environment_options)
    labels = task_labels(tasks)
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)

    predictor = build.build_predictor(config.predictor, config.predictor_options).to(config.device)
    strategies = build.build_strategies(config.strategy, config.strategy_options, config.seed)
    recorder = _CurveRecorder(labels)
    manager = build.plugin_manager([*strategies, *build.build_plugins(config.plugins), *extra_plugins, recorder])
    hooks = manager.hook

    stamp = fingerprint(config.flat(), labels) if checkpoint else ""
    saved = checkpoint.restore(stamp) if checkpoint else None
    # a resumed run tells the trackers which run it continues ({"mlflow_run_id": ...})
    resume = {"resume_run_info": saved["progress"].get("run_info", {})} if saved else {}
    with build.tracked_run(hooks, config.flat() | resume, run_name or _default_run_name(config)) as run_info:
        extractors = predictor.feature_extractors()
        window = dict(t_tbptt=config.t_tbptt, t_pred=config.t_pred)
        features = f"{config.predictor}|{sorted(config.predictor_options.items())}|{sorted(window.items())}"

        def examples(task: TaskSpec, split: str, index: int, make):
            if cache is None or task.key is None:
                return make()
            return cache.get(f"{task.key}|{split}|{features}", index, make)

        validation, data_stats = {}, {}
        for index, (label, task) in enumerate(zip(labels, tasks)):
            validation[label], data_stats[f"{label}/val"] = examples(task, f"val|size={config.val_size}", index, (
                lambda task=task, label=label, index=index: validation_set(
                    task.val_frames(), extractors, index, size=config.val_size,
                    seed=stream_seed(label, config.seed, "val-draw"), **window)))
        validation = {k: v.to(config.device) for k, v in validation.items()}
        before = [evaluate(predictor, validation[label]) for label in labels]
        recorder.record(0, -1, dict(zip(labels, before)))

        trainer = Trainer(predictor, hooks, config.train, generator=generator)
        steps = config.train.steps if predictor.trainable else 0
        after_task: list[list[EvalResult]] = []
        adapt_s, n_train = [], []
        if saved is not None:
            predictor.load_state_dict(saved["model"])
            load_strategies(strategies, saved["strategies"])
            set_rng_state(saved["rng"], generator)
            trainer.step, after_task = saved["trainer_step"], saved["after_task"]
            adapt_s, n_train = saved["progress"]["adapt_s"], saved["progress"]["n_train"]
            data_stats.update(saved["progress"]["data_stats"])
            recorder.curve = saved["progress"]["curve"]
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
            started = time.perf_counter()
            results = trainer.adapt(info, task_data.to(config.device), validation)
            adapt_s.append(time.perf_counter() - started)
            after_task.append([results[label_j] for label_j in labels])
            if checkpoint:
                checkpoint.save(stamp, index + 1, predictor, strategies, generator, trainer.step, after_task, {
                    "adapt_s": adapt_s, "n_train": n_train, "curve": recorder.curve, "run_info": run_info,
                    "data_stats": {k: v for k, v in data_stats.items() if k.endswith("/train")}})

        result: dict[str, Any] = {
            "predictor": config.predictor,
            "strategy": config.strategy,
            "tasks": labels,
            "seed": config.seed,
            **sequence_summary(after_task),
            "before_ade": [float(r.ade.mean()) for r in before],
            "before_fde": [float(r.fde.mean()) for r in before],
            "n_train": n_train,
            "n_val": [len(validation[label]) for label in labels],
            "timing": {"adapt_s": adapt_s, "task_s": config.task_length},
            "data_stats": data_stats,
            "curve": recorder.curve,
            "mlflow_run_id": None,
            **run_info,
        }
        hooks.scl_run_end(result=result)
    return RunOutcome(result, after_task, before, recorder.curve, predictor, validation)


def _default_run_name(config: RunConfig) -> str:
    return f"{config.predictor}-{config.strategy}-{'-'.join(config.tasks)}-s{config.seed}"
