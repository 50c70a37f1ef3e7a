"""One continual-learning sequence, end to end (the paper's Algorithm 1 over a list of tasks).

stream of frames -> task aggregation -> buffers -> trainer (+ strategy hooks)
-> predictor -> evaluation on every task's validation set -> run result and
tracking (plugins). The loop below learns one task after another; the session
(:mod:`scl_framework.drivers.session`) owns the run's lifecycle and its
checkpoints. It knows no strategy or plugin by name.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from scl_framework.core import checkpoint_io
from scl_framework.core.config import RunConfig
from scl_framework.core.types import EvalResult, TaskInfo
from scl_framework.drivers.outcome import CurveRecorder, RunOutcome, environments_record, matrix_result
from scl_framework.drivers.run_data import example_source, played_frames, validation_sets
from scl_framework.drivers.session import Session, SessionSpec, fingerprint
from scl_framework.pipeline.example_cache import ExampleCache
from scl_framework.pipeline.examples import aggregate_task, validation_size
from scl_framework.sources.tasks import TaskSpec, simulated_tasks, task_labels

__all__ = ["SessionSpec", "run_sequence"]


def run_sequence(config: RunConfig, tasks: Sequence[TaskSpec] | None = None, cache: ExampleCache | None = None,
                 spec: SessionSpec | None = None, **fields: Any) -> RunOutcome:
    """Learn ``tasks`` (default: the simulated environments of ``config.tasks``) one after another.

    With a ``cache``, the aggregated examples of tasks with a ``key`` are reused across runs.
    ``spec``: how the run is recorded and kept (:class:`SessionSpec`; or its ``fields`` as
    keywords: ``checkpoint=path, resume=True``). With a checkpoint path, the session is saved after
    every task; with ``resume`` a run continues after the last saved task
    (:mod:`scl_framework.drivers.checkpoint`). The session flushes subnormal floats to zero while it runs.
    """
    spec = dataclasses.replace(spec or SessionSpec(), **fields)
    if tasks is None:
        tasks = simulated_tasks(config.tasks, config.seed, config.task_length, config.agents,
                                **config.environment_options)
    labels = task_labels(tasks)
    recorder = CurveRecorder(labels)
    session = Session(config, spec.plugin_options, [*spec.extra_plugins, recorder], plugins=spec.plugins)
    config = session.config  # with the weight decay the session resolved
    environments = [task.environment for task in tasks]
    flat = config.flat()
    stamp = fingerprint(flat, [labels, environments] if any(environments) else labels)
    predictor, hooks, trainer = session.predictor, session.hooks, session.trainer
    start_weights = checkpoint_io.float_weights(predictor.state_dict())
    with session.running("sequence", stamp, flat, spec):
        extractors = predictor.feature_extractors()
        examples, window = example_source(config, cache)
        validation, data_stats = validation_sets(config, tasks, labels, extractors, examples, window)
        sizes = [validation_size(validation[label]) for label in labels]
        validation = {k: v.to(session.device) for k, v in validation.items()}
        before_results = trainer.evaluate(validation)
        before = [before_results[label] for label in labels]
        recorder.record(0, -1, before_results)

        steps = config.train.steps if predictor.trainable else 0
        at = _Position.restored(session.restore(), recorder.curve)
        trainer.eval_s += at.eval_s
        recorder.curve = at.curve
        for index, (label, task) in enumerate(zip(labels, tasks)):
            if index < len(at.after_task):
                continue  # learned before the run was interrupted
            task_data, stats = examples(task, f"train|stride={config.stride}", index, (
                lambda task=task, index=index: aggregate_task(
                    task.train_frames(), extractors, index, stride=config.stride, **window)))
            at.n_train.append(len(task_data))
            at.data_stats[f"{label}/train"] = stats
            hooks.scl_log_metrics(metrics={f"data/{label}/{k}": float(v) for k, v in stats.items()}
                                  | {f"data/{label}/examples": float(len(task_data))}, step=trainer.step)
            info = TaskInfo(index=index, name=label, n_tasks=len(tasks), steps=steps)
            started, eval_started = time.perf_counter(), trainer.eval_s
            results = trainer.adapt(info, task_data.to(session.device), validation)
            at.adapt_s.append(time.perf_counter() - started)
            hooks.scl_stream_frames(task=info, frames=played_frames(task), model=predictor)
            at.train_s += at.adapt_s[-1] - (trainer.eval_s - eval_started)  # the adaptation less its evaluations
            at.after_task.append([results[label_j] for label_j in labels])
            at.eval_s = trainer.eval_s
            session.checkpoint(index + 1, dataclasses.asdict(at))

        result, report = session.end({
            **matrix_result(config, labels, at.after_task, before, at.n_train, sizes),
            "environments": environments_record(labels, tasks),
            "timing": {"adapt_s": at.adapt_s, "task_s": config.task_length, "eval_s": trainer.eval_s,
                       "train_s": at.train_s, "aggregate_s": examples.seconds},
            "data_stats": {**data_stats, **at.data_stats},
            "curve": recorder.curve,
            "dead_share": checkpoint_io.dead_share(predictor.state_dict()),
            "shrunk_share": checkpoint_io.shrunk_share(start_weights, predictor.state_dict()),
        })
    return RunOutcome(result, at.after_task, before, recorder.curve, predictor, validation, report)


@dataclass
class _Position:
    """How far a run is and what it measured of the tasks learned so far: what a checkpoint holds
    beside the stateful parts (``progress``)."""

    curve: dict[str, Any]
    after_task: list[list[EvalResult]] = field(default_factory=list)
    adapt_s: list[float] = field(default_factory=list)
    n_train: list[int] = field(default_factory=list)
    eval_s: float = 0.0
    train_s: float = 0.0
    data_stats: dict[str, Any] = field(default_factory=dict)
    """The learned tasks' training data statistics (``LABEL/train``)."""

    @classmethod
    def restored(cls, saved: Mapping[str, Any] | None, curve: dict[str, Any]) -> _Position:
        """The position :meth:`Session.restore` gave, or a fresh run's (None)."""
        if saved is None:
            return cls(curve)
        at = cls(**{f.name: saved[f.name] for f in dataclasses.fields(cls)})
        at.after_task = [[EvalResult(r["ade"], r["fde"]) for r in row] for row in at.after_task]
        return at
