"""What a run produced: its outcome, the learning curves recorded along it, the run result's matrices.

Every driver of a task sequence (:mod:`scl_framework.drivers.sequence`,
:mod:`scl_framework.drivers.task_free`) returns a :class:`RunOutcome` and
builds its run result's shared keys with :func:`matrix_result`
(docs/run-result.md).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import torch

from scl_framework.core.config import RunConfig
from scl_framework.core.types import EvalResult, TaskInfo
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.metrics import sequence_summary
from scl_framework.learning.transfer import transfer
from scl_framework.sources.tasks import TaskSpec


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


class CurveRecorder:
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
