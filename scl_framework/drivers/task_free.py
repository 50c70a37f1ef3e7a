"""Task-free continual learning: environments back to back as one stream, a detector ends the tasks.

``scl stream --boundaries DETECTOR`` (anything but ``files``) runs here. The
environments (one per tracker file) play back to back: each one's training part
is shifted to start where the previous one ended and keeps its own map; its
held-out validation part (the last ``val_fraction`` of the file, as in
``--boundaries files``) is never played. The stream is then replayed window by
window (0.2 s):

1. the examples whose hindsight label became known in this window (3 s after
   their prediction, exactly like the training targets) are scored with the
   serving model: their mean ADE is the window's live ``error``;
2. the map in force is compared with the one at the task's start (``map_change``);
3. the detector (:mod:`scl_framework.learning.boundary_factory`) says whether the
   task ends here; ``scl_boundary_signal`` tells the plugins;
4. at a boundary the task's examples are learned and consolidated
   (``scl_after_task``); every ``adapt_every`` seconds inside a task they are
   learned without consolidation (``scl_interim_adaptation``), so that the model
   follows the environment it is in and a new one shows as a rise of the error.

The stream's end closes the last task. Only the learner is blind: the
evaluation knows where each environment ended. The run result's ``ade[i][j]``
is the error on environment j's validation set when the stream has left
environment i (the model serving after the decision at environment i+1's first
window, so a boundary detected right there counts; the last row after the last
task), so
``forgotten_*``, ``seq_end_*``, ``bwt`` and ``fwt`` mean what they mean for
``--boundaries files`` and compare across detectors. ``boundaries`` are the
detected boundary times and ``true_boundaries`` the times each environment
after the first began (stream seconds); ``boundary_scores`` matches them
(:mod:`scl_framework.learning.boundary_scores`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from scl_framework.core import numerics, schema
from scl_framework.core.config import RunConfig
from scl_framework.core.errors import UserError
from scl_framework.core.frame import DT
from scl_framework.core.map_change import map_change
from scl_framework.core.types import EvalResult, TaskInfo
from scl_framework.drivers.sequence import (RunOutcome, _CurveRecorder, environments_record, example_source,
                                            matrix_result, validation_sets)
from scl_framework.features.input_summary import input_summary
from scl_framework.drivers.session import Session
from scl_framework.learning.boundary import BoundaryDetector, Observation
from scl_framework.learning.boundary_scores import boundary_scores
from scl_framework.learning.metrics import evaluate
from scl_framework.pipeline.example_cache import ExampleCache
from scl_framework.pipeline.examples import aggregate_task, validation_size
from scl_framework.sources.tasks import TaskSpec, task_labels

SCORE_CHUNK_S = 10.0
"""Stream seconds of examples scored at once with the serving model (rescored after it changes)."""


@dataclass
class Signal:
    """What the detector saw, window by window: the figure's data (``plot_boundaries``)."""

    time: list[float] = field(default_factory=list)
    error: list[float] = field(default_factory=list)
    map_change: list[float] = field(default_factory=list)
    boundary: list[bool] = field(default_factory=list)
    adaptations: list[float] = field(default_factory=list)
    """Times of the adaptations without consolidation."""
    statistics: dict[str, list[float]] = field(default_factory=dict)
    """The detector's own statistics per window (``statistics()``, e.g. ``input_shift``), if it has any."""


@dataclass
class TaskFreeOutcome(RunOutcome):
    """A task-free run's outcome: :class:`RunOutcome` and what the detector saw."""

    signal: Signal = field(default_factory=Signal)


@dataclass
class _Stream:
    """The environments' training examples in the order their labels become known."""

    examples: Any
    known: np.ndarray
    """[N] window index (time / DT) at which each example's label is known."""
    starts: list[int]
    """Window index at which each environment begins."""
    maps: list[Any]
    n_windows: int
    n_train: list[int]


def run_task_free(config: RunConfig, segments: Sequence[TaskSpec], detector: BoundaryDetector,
                  detector_name: str = "", adapt_every: float | None = 30.0, run_name: str | None = None,
                  extra_plugins: Sequence[Any] = (), cache: ExampleCache | None = None,
                  plugin_options: Mapping[str, Any] | None = None, tags: Mapping[str, str] | None = None,
                  tolerance_s: float = 30.0) -> TaskFreeOutcome:
    """Learn the environments ``segments`` (one :class:`TaskSpec` each) as one stream whose tasks
    ``detector`` ends (see module docstring). ``adapt_every``: seconds between adaptations without
    consolidation inside a task (None or 0: adapt only at boundaries). ``tolerance_s``: how late a
    detection may come and still count as finding a true boundary. The outcome's ``signal`` holds
    what the detector saw."""
    if adapt_every is not None and adapt_every < 0:
        raise UserError(f"--adapt-every must be >= 0 seconds, got {adapt_every}")
    with numerics.subnormals_flushed():
        return _run(config, segments, detector, detector_name, adapt_every or 0.0, run_name, extra_plugins, cache,
                    plugin_options, tags, tolerance_s)


def _run(config: RunConfig, segments: Sequence[TaskSpec], detector: BoundaryDetector, detector_name: str,
         adapt_every: float, run_name: str | None, extra_plugins: Sequence[Any], cache: ExampleCache | None,
         plugin_options: Mapping[str, Any] | None, tags: Mapping[str, str] | None, tolerance_s: float
         ) -> TaskFreeOutcome:
    labels = task_labels(segments)
    recorder = _CurveRecorder(labels)
    session = Session(config, plugin_options, [*extra_plugins, recorder])
    predictor, hooks, trainer = session.predictor, session.hooks, session.trainer
    flat = {**config.flat(), "boundaries": detector_name, "adapt_every": adapt_every}
    session.run.start(flat, run_name or f"{session.default_run_name()} [{detector_name}]",
                      session.run_tags({**dict(tags or {}), "boundaries": detector_name}))
    with session.run.failing():
        extractors = predictor.feature_extractors()
        examples, window = example_source(config, cache)
        validation, data_stats = validation_sets(config, segments, labels, extractors, examples, window)
        sizes = [validation_size(validation[label]) for label in labels]
        validation = {k: v.to(session.device) for k, v in validation.items()}
        stream = _play_back_to_back(segments, labels, examples, extractors, config, data_stats)
        inputs = input_summary(stream.examples)  # what input-shift compares; known t_pred before the label
        inputs_known = stream.known - config.t_pred
        stream.examples = stream.examples.to(session.device)

        before_results = trainer.evaluate(validation)
        before = [before_results[label] for label in labels]
        recorder.record(0, -1, before_results)
        steps = config.train.steps if predictor.trainable else 0
        signal = Signal()
        rows: list[list[EvalResult]] = []
        adapt_s: list[float] = []
        learned: list[dict[str, Any]] = []
        boundaries: list[float] = []
        train_s, score_s = 0.0, 0.0
        errors = np.full(len(stream.known), np.nan)
        scored = np.full(len(stream.known), -1)
        version = 0  # bumped whenever the serving model changes
        state = {"first": 0, "start": 0, "started": False, "last_adapt": 0, "task": 0}
        segment = 0
        task_map = stream.maps[0]
        changed: tuple[Any, Any, float] = (None, None, 0.0)
        window_adapt = round(adapt_every / DT) if adapt_every else 0
        chunk = round(SCORE_CHUNK_S / DT)

        def info() -> TaskInfo:
            return TaskInfo(index=state["task"], name=f"task-{state['task']}", n_tasks=0, steps=steps)

        def adapt(stop: int, consolidate: bool) -> None:
            nonlocal train_s, version
            data = stream.examples[state["first"]:stop]
            started, eval_started = time.perf_counter(), trainer.eval_s
            trainer.adapt(info(), data, None, starts_task=not state["started"], consolidate=consolidate)
            adapt_s.append(time.perf_counter() - started)
            train_s += adapt_s[-1] - (trainer.eval_s - eval_started)
            state["started"] = True
            version += 1

        def snapshot() -> None:
            results = trainer.evaluate(validation)
            hooks.scl_evaluation(task=info(), step=trainer.step, results=results)
            rows.append([results[label] for label in labels])

        for k in range(stream.n_windows):
            t = round(k * DT, 6)
            entering = segment + 1 < len(stream.starts) and k >= stream.starts[segment + 1]
            if entering:  # this window is the next environment's first
                segment += 1
            lo, hi = np.searchsorted(stream.known, [k, k + 1], side="left")
            if hi > lo and (scored[lo:hi] != version).any():
                stop = int(np.searchsorted(stream.known, k + chunk, side="left"))
                began = time.perf_counter()
                errors[lo:stop] = evaluate(predictor, stream.examples[lo:stop], batch_size=config.train.eval_batch_size,
                                           precision=session.precision).ade.double().numpy()
                score_s += time.perf_counter() - began
                scored[lo:stop] = version
            error = float(errors[lo:hi].mean()) if hi > lo else math.nan
            if changed[0] is not task_map or changed[1] is not stream.maps[segment]:  # maps change only at a move
                changed = (task_map, stream.maps[segment], map_change(task_map, stream.maps[segment]))
            change = changed[2]
            task_time = round((k - state["start"]) * DT, 6)
            ilo, ihi = np.searchsorted(inputs_known, [k, k + 1], side="left")
            observation = Observation(time=t, task_time=task_time, error=error, map_change=change, n_errors=int(hi - lo),
                                      inputs=inputs[ilo:ihi])
            boundary = bool(detector.observe(observation)) and bool(hi > state["first"])
            statistics = detector.statistics() if hasattr(detector, "statistics") else {}
            for name, value in statistics.items():
                signal.statistics.setdefault(name, []).append(value)
            hooks.scl_boundary_signal(time=t, signal={"error": error, "map_change": change, "task_time": task_time,
                                                      **statistics}, boundary=boundary)
            signal.time.append(t), signal.error.append(error), signal.map_change.append(change)
            signal.boundary.append(boundary)
            if boundary:
                adapt(int(hi), consolidate=True)
                learned.append({"start": round(state["start"] * DT, 6), "end": t, "examples": int(hi - state["first"])})
                boundaries.append(t)
                detector.reset()
                state.update(first=int(hi), start=k, started=False, last_adapt=k, task=state["task"] + 1)
                task_map = stream.maps[segment]
            elif window_adapt and k - state["last_adapt"] >= window_adapt and hi > state["first"]:
                adapt(int(hi), consolidate=False)
                state["last_adapt"] = k
                signal.adaptations.append(t)
            if entering:
                snapshot()  # the stream has left the previous environment (after this window's decision)
        if len(stream.known) > state["first"]:
            adapt(len(stream.known), consolidate=True)
            learned.append({"start": round(state["start"] * DT, 6), "end": round(stream.n_windows * DT, 6),
                            "examples": int(len(stream.known) - state["first"])})
        snapshot()

        true_boundaries = [round(s * DT, 6) for s in stream.starts[1:]]
        stream_s = round(stream.n_windows * DT, 6)
        result: dict[str, Any] = {
            **matrix_result(config, labels, rows, before, stream.n_train, sizes),
            "environments": environments_record(labels, segments),
            "boundaries": boundaries,
            "true_boundaries": true_boundaries,
            "boundary_detector": detector_name,
            "boundary_scores": boundary_scores(boundaries, true_boundaries, stream_s, tolerance_s),
            "learned_tasks": learned,
            "adapt_every": adapt_every,
            "stream_s": stream_s,
            "timing": {"adapt_s": adapt_s, "task_s": config.task_length, "eval_s": trainer.eval_s,
                       "train_s": train_s, "score_s": score_s},
            "data_stats": data_stats,
            "curve": recorder.curve,
        }
        result = session.run.end(result)
    return TaskFreeOutcome(result, rows, before, recorder.curve, predictor, validation,
                           session.run.report_lines(result), signal)


def _play_back_to_back(segments: Sequence[TaskSpec], labels: Sequence[str], examples, extractors,
                       config: RunConfig, data_stats: dict[str, Any]) -> _Stream:
    """Every environment's training examples on one clock, sorted by when their labels are known."""
    window = dict(t_tbptt=config.t_tbptt, t_pred=config.t_pred)
    label_delay = config.t_tbptt - 1 + config.t_pred  # windows from an example's first step to its last target
    parts, known, starts, maps, n_train = [], [], [], [], []
    offset = 0
    for index, (label, task) in enumerate(zip(labels, segments)):
        frames = list(task.train_frames())
        if not frames:
            raise UserError(f"{label}: no frames to play")
        first, last = round(frames[0].time / DT), round(frames[-1].time / DT)
        data, data_stats[f"{label}/train"] = examples(task, f"train|stride={config.stride}", index, (
            lambda frames=frames, index=index: aggregate_task(frames, extractors, index, stride=config.stride,
                                                              **window)))
        shift = offset - first
        if len(data):
            data = data.clone()
            data.set(schema.META_TIME, data.get(schema.META_TIME) + shift * DT)
            parts.append(data)
            known.append(np.round(data.get(schema.META_TIME).double().numpy() / DT).astype(np.int64) + label_delay)
        n_train.append(len(data))
        starts.append(offset)
        maps.append(frames[0].occupancy)
        offset += last - first + 1
    if not parts:
        raise UserError("the streams hold no complete example window")
    joined = torch.cat(parts, 0)
    order = np.argsort(np.concatenate(known), kind="stable")
    return _Stream(joined[torch.as_tensor(order)], np.concatenate(known)[order], starts, maps, offset, n_train)
