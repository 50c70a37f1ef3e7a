"""The live API: a predictor that keeps learning from a robot's tracker while it serves predictions.

The paper's Algorithm 1, run forever: frames go in at the tracker's rate, are
aggregated into the current task's examples, and every ``task_length``
seconds of stream time (or when :meth:`OnlineLearner.end_task` is called) the
task's examples are learned in a background worker thread.

Who ends a task is a boundary detector (``boundaries``, default ``fixed``: every
``task_length`` seconds): any name
``--boundaries`` takes (``error-drift``, ``map-change``, ``a|b``, an installed
third-party detector) or a detector object. Each frame gives it the live
prediction error (each pedestrian's prediction scored in hindsight, t_pred
later, against where it walked; :attr:`OnlineLearner.live_errors`), the change of
the map since the task began, and the task's age. Where the detector can tell where
the change began (``onset()``), the task ends there: the examples whose labels were
known from then on open the next task, which starts there. Task-length bounds
(``min_task_length``, ``max_task_length``) are off by default here. The
signals of a task are handed to ``scl_boundary_signal`` from the worker thread,
just before the task is learned, so that plugins are only ever called from one
thread.

Serving and learning never share a model. The worker trains its own
*learning* model (with the strategies' hooks, as :class:`~scl_framework.learning.trainer.Trainer`
does in ``scl run``); when an adaptation ends and every parameter is finite,
a frozen copy becomes the *serving* model in one reference assignment (atomic
under the GIL), and per-track recurrent states restart with it. If an
adaptation ends with a non-finite parameter, the learning model is rolled
back to the serving model, the event is counted (``stats["rollbacks"]``) and
learning goes on with the next task: the serving model is never a broken one.

Latency: :meth:`OnlineLearner.observe` runs the serving model with
``serving_threads`` torch intra-op threads in the calling thread (1 by
default: a batch of 20 pedestrians gains nothing from more, and on a loaded
machine more OpenMP threads make a step much slower) and the worker trains
with ``training_threads`` (1), so an adaptation does not take the core the
predictions need. Intra-op thread counts are per OS thread, so neither
setting changes the other's. The worker thread also runs ``training_nice``
(19) nice levels below the caller (Linux): an equal-priority worker makes the
serving thread wait for a core about as long as it computes. The serving
model shares the learning model's feature extractors, so each pedestrian's
occupancy patch is sampled and encoded once per frame, for the examples and
the prediction together. The measurements behind these choices, and the
latency :mod:`scl_framework.experiments.bench_latency` measures, are in
docs/performance.md.

Input defects never raise: rows with non-finite values or duplicate ids are
left out of predictions and examples, frames that go back in time or come
less than 0.75 dt after the previous one are skipped (a 20 Hz tracker is
thereby read at 5 Hz), and the aggregator's counts are in :attr:`stats`.
"""
from __future__ import annotations

import copy
import dataclasses
import logging
import os
import sys
import threading
import time as _time
from collections import Counter, deque
from concurrent.futures import Future, ThreadPoolExecutor
from queue import SimpleQueue
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase

from scl_framework.core import numerics
from scl_framework.pipeline.aggregation import TaskAggregator, clean_frame, label_known
from scl_framework.core.frame import DT, Frame
from scl_framework.core.maps import OccupancyMap
from scl_framework.core.types import TaskInfo
from scl_framework.core.config import RunConfig
from scl_framework.drivers.checkpoint import Part
from scl_framework.drivers.live_record import LiveRecord, cut_time, frames_from_state, frames_state
from scl_framework.drivers.model_choice import CANDIDATES, NEW_PLACE, ModelChoice
from scl_framework.drivers.session import Session
from scl_framework.drivers.serving import Hindsight, StreamingPredictor, frozen_copy, future_positions
from scl_framework.core.map_change import map_change
from scl_framework.features.extractor import extract
from scl_framework.features.input_summary import input_summary
from scl_framework.learning.boundary import BoundaryDetector, Observation
from scl_framework.learning.boundary_factory import build_detector, onset
from scl_framework.learning.trainer import all_finite
from scl_framework.sources.recorded import val_stride_steps

log = logging.getLogger(__name__)


@dataclasses.dataclass
class LiveSpec:
    """How an :class:`OnlineLearner` runs beside its robot (the fields are described there)."""

    occupancy: OccupancyMap | None = None
    checkpoint: str | Path | None = None
    serving_threads: int = 1
    training_threads: int = 1
    training_nice: int = 19
    boundaries: str | BoundaryDetector = "fixed"
    min_task_length: float = 0.0
    max_task_length: float | None = None
    adapt_every: float | None = None
    mcap: str | Path | None = None
    val_fraction: float = 0.0
    val_stride: float = 1.0
    serve: str = "adapted"


class OnlineLearner:
    """Feed frames with :meth:`observe`, read :meth:`predict`; adaptation runs in the background.

    ``OnlineLearner(config, spec, predictor=..., plugins=..., plugin_options=...)``; ``spec``: a
    :class:`LiveSpec`, whose fields may also be given as keywords (they replace the spec's).
    ``config``: what learns and how (predictor, strategy, task length, training budget, windows,
    seed; default: :class:`RunConfig`'s). ``predictor``: a model to serve and adapt instead of
    building ``config.predictor``. ``plugins``: objects registered after the configured plugins
    (``config.plugins``; None = every installed one), with ``plugin_options``. ``checkpoint``: a
    file the state is saved to after every task, and continued from if it exists (also a
    ``scl stream`` checkpoint of the same predictor and strategy). ``boundaries``: the detector that
    ends tasks (a name as ``scl stream --boundaries`` takes, or an object with the
    :class:`~scl_framework.learning.boundary.BoundaryDetector` methods), kept between
    ``min_task_length`` and ``max_task_length`` seconds (None: unbounded). ``adapt_every``: seconds
    of stream time between adaptations without consolidation inside a task (``scl_interim_adaptation``,
    as ``scl stream --adapt-every``), so that the serving model follows the environment it is in
    (None or 0: adapt only at boundaries). The checkpoint carries the detector's state as it was
    at the last task boundary. ``mcap``: write what is served as a Foxglove scene to this file
    (the ``foxglove`` plugin's ``mcap`` option). ``serve``: ``"adapted"`` (default) serves the
    adapted model; ``"best"`` serves whichever of the adapted model, the pre-trained one and
    constant velocity has the lowest live error, with hysteresis (:mod:`~scl_framework.drivers.model_choice`;
    every switch in :attr:`serving` and to ``scl_serving_switch``). ``val_fraction``: hold out the
    last fraction of each task's span for validation and record the run result's error matrix
    (:mod:`~scl_framework.drivers.live_record`; ``val_stride`` seconds between a track's validation
    windows); 0: learn everything, no matrix. A checkpoint is written after every adaptation (also
    those inside a task) and carries the task in progress: its examples, frames, start, detector
    state and signals, so that a restarted learner goes on with it."""

    def __init__(self, config: RunConfig | None = None, spec: LiveSpec | None = None, *,
                 predictor: torch.nn.Module | None = None, plugins: Sequence[Any] = (),
                 plugin_options: Mapping[str, Any] | None = None, **options: Any) -> None:
        spec = dataclasses.replace(spec or LiveSpec(), **options)  # an unknown option: TypeError
        if spec.adapt_every is not None and spec.adapt_every < 0:
            raise ValueError(f"adapt_every must be >= 0 seconds, got {spec.adapt_every}")
        config = config if config is not None else RunConfig()
        if spec.mcap is not None:
            plugin_options = {**(plugin_options or {}), "mcap": str(spec.mcap)}
        self.config = config
        self.session = Session(config, plugin_options, plugins, predictor)
        model = self.session.predictor
        self.task_length = float(config.task_length)
        if isinstance(spec.boundaries, str):
            self.detector = build_detector(spec.boundaries, {"task_length": self.task_length}, None,
                                           spec.min_task_length, spec.max_task_length)
        else:
            from scl_framework.learning.boundary_factory import Bounded

            self.detector = Bounded(spec.boundaries, spec.min_task_length, spec.max_task_length)
        self.boundaries: deque[float] = deque(maxlen=10000)
        """Stream times at which the detector ended a task (bounded: the learner runs forever)."""
        self.live_errors: deque[tuple[float, float]] = deque(maxlen=10000)
        """(time, mean ADE) of the predictions whose horizon ended at that frame (the detector's signal)."""
        self.live_scores: deque[tuple[float, int, dict[str, float]]] = deque(maxlen=10000)
        """(time, n, {candidate or "served": mean ADE}): the same n predictions scored at that frame,
        by each model that made them (``served``: those served, with serve="best")."""
        self.choice = ModelChoice(spec.serve)
        self._switched: SimpleQueue = SimpleQueue()  # switches for the plugins, called from the worker
        self._signals: list[tuple[float, dict[str, float], bool]] = []
        self._hindsight = Hindsight(config.t_pred)
        """Each candidate's predicted futures and the served ones (``cv``: ``error-drift``'s baseline), scored."""
        self._task_map: OccupancyMap | None = None
        self._place_map: OccupancyMap | None = None  # the last frame's map: a new place where it changes
        self._inputs: np.ndarray | None = None
        """The input summaries of the examples the last frame completed: ``input-shift``'s rows."""
        self.stats: Counter = Counter()
        self.adapt_s: deque[float] = deque(maxlen=1000)
        """Wall seconds of the latest adaptations (bounded: the learner runs forever)."""
        self._trainer = self.session.trainer
        self._with_baseline = self._trainer.model.trainable
        self._window = dict(t_tbptt=config.t_tbptt, t_pred=config.t_pred, stride=config.stride)
        self._occupancy = spec.occupancy
        self._serving_threads, self._training_threads = spec.serving_threads, spec.training_threads
        self._training_nice = spec.training_nice
        self._checkpoint = Path(spec.checkpoint) if spec.checkpoint is not None else None
        self._adapt_every = float(spec.adapt_every or 0.0)
        self._last_interim: float | None = None
        self._started_task: int | None = None  # the task whose scl_before_task was called (worker thread)
        self.tasks_learned = 0
        """Tasks whose adaptation ended (successfully or rolled back): the stream position."""
        self._detector_state = self.detector.state_dict()
        """The detector's state with the task in progress of the last checkpoint: what it keeps of it."""
        # the model the run started from (not the checkpoint's): a candidate with serve="best"
        self._pretrained = StreamingPredictor(frozen_copy(model)) if spec.serve == "best" else None
        self._record = None if not spec.val_fraction else LiveRecord(
            config, spec.val_fraction, val_stride_steps(spec.val_stride), model.feature_extractors(),
            self._pretrained.predictor if self._pretrained is not None else frozen_copy(model), self.session.precision)
        self._begin(config.predictor if predictor is None else type(predictor).__name__)
        self._serving = self._serving_now = StreamingPredictor(frozen_copy(model))
        self._tasks_closed = self.tasks_learned
        self._aggregator = self._new_aggregator()
        self._task_start: float | None = None
        self._carried: TensorDictBase | None = None
        """Examples of the next task aggregated before its start was detected (known after the onset)."""
        self._began: float | None = None
        """Where the next task began (the onset the last task ended at, with ``_carried``)."""
        self._last_time: float | None = None
        self._last_seen: dict[int, np.ndarray] = {}
        self._predictions: dict[int, np.ndarray] = {}
        self._candidates: dict[str, dict[int, np.ndarray]] = {}
        self._lock = threading.Lock()  # guards the serving model's replacement
        self._pending: list[Future] = []
        self._queued: tuple[Future, int, Any] | None = None  # the latest task handed to the worker
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="scl-adapt",
                                          initializer=self._lower_worker_priority)
        self._closed = False
        self._interim: Future | None = None  # the latest adaptation without consolidation handed to the worker
        self._continue_task(self._position.get("task") if self._position else None)

    @property
    def run_info(self) -> dict[str, Any]:
        """What tracking plugins returned at the start (e.g. ``{"mlflow_run_id": ...}``)."""
        return self.session.run.info

    # --- the live API -------------------------------------------------------------------------

    @numerics.subnormals_flushed()
    def observe(self, time: float | Frame, ids: Any = None, positions: Any = None, velocities: Any = None,
                served: Callable[[dict[int, np.ndarray]], Any] | None = None) -> None:
        """One tracker frame: a :class:`Frame`, or its parts (velocities derived when None).

        ``served``: called with :meth:`predict`'s predictions as soon as the served model has made
        them, before the frame's examples are aggregated and the other candidates predict (what a
        planner waits for: ``scl live`` publishes from it); not called for a skipped frame."""
        try:
            frame = time if isinstance(time, Frame) else self._frame(time, ids, positions, velocities)
        except (TypeError, ValueError) as exc:
            self.stats["malformed_frames"] += 1
            log.warning("frame dropped: %s", exc)
            return
        if frame.occupancy is None and self._occupancy is not None:
            frame = Frame(frame.time, frame.ids, frame.positions, frame.velocities, self._occupancy)
        if not np.isfinite(frame.time) or (self._last_time is not None and frame.time - self._last_time < 0.75 * DT):
            self.stats["skipped_frames"] += 1
            return
        self._last_time = frame.time
        cleaned = clean_frame(frame, Counter())
        if frame.occupancy is not self._place_map:  # a new map object: a new place if it differs enough
            if map_change(self._place_map, frame.occupancy) > NEW_PLACE:
                self._switched_to(self.choice.new_place(frame.time))
            self._place_map = frame.occupancy
        seen = dict(zip(cleaned.ids.tolist(), cleaned.positions))
        scores = self._hindsight.score(frame.time, seen) or {}
        self._choose(frame.time, scores)
        if self._task_start is not None and self._boundary(frame, scores):
            self.end_task(onset(self.detector))  # the detector's boundary (fixed: start + task_length)
        if self._task_start is None:  # this frame opens the next task, which began at the onset, if one was given
            self._task_start = frame.time if self._carried is None else min(self._began, frame.time)
            self._last_interim = frame.time
            self._task_map = frame.occupancy
        if self._record is not None:
            self._record.add(frame)
        obs = self._serve(cleaned)
        if served is not None:
            served(self.predict())
        completed = self._aggregator.observe(frame)
        if completed:
            self._inputs = input_summary(self._aggregator.latest(completed))
        if self._adapt_every and frame.time - self._last_interim >= self._adapt_every - 1e-9 and self._adapt_so_far():
            self._last_interim = frame.time
        self._other_candidates(cleaned, obs)
        self.session.hooks.scl_stream_frames(task=TaskInfo(index=self.tasks_learned, name=f"task-{self.tasks_learned}",
                                                           n_tasks=0, steps=0), frames=(cleaned,), model=self.model)
        as_served = {"served": self._predictions} if self._pretrained is not None else {}
        self._hindsight.add(frame.time, seen, {**self._candidates, **as_served})

    def _boundary(self, frame: Frame, scores: Mapping[str, np.ndarray]) -> bool:
        """Ask the detector about this frame: live error (the adapted model's, scored in hindsight),
        map change, task age, and the inputs of the examples completed since the last frame (an example
        is complete when its future is seen, so its inputs arrive ``t_pred`` later than ``scl stream``
        gives them)."""
        errors, baseline = scores.get("adapted", np.empty(0)), scores.get("cv")
        error, n = (float(errors.mean()) if len(errors) else float("nan")), len(errors)
        if n:
            self.live_errors.append((frame.time, error))
        change = map_change(self._task_map, frame.occupancy)
        task_time = frame.time - self._task_start
        inputs, self._inputs = self._inputs, None
        boundary = bool(self.detector.observe(Observation(time=frame.time, task_time=task_time, error=error,
                                                          map_change=change, n_errors=n, inputs=inputs,
                                                          errors=errors, baseline_errors=baseline)))
        statistics = self.detector.statistics() if hasattr(self.detector, "statistics") else {}
        self._signals.append((frame.time, {"error": error, "map_change": change, "task_time": task_time,
                                           **statistics}, boundary))
        if boundary:
            self.boundaries.append(frame.time)
        return boundary

    def predict(self) -> dict[int, np.ndarray]:
        """The served model's predicted future positions [H, 2] (at t + dt, ..., t + H dt) of each
        pedestrian of the last frame."""
        return dict(self._predictions)

    @property
    def serving(self) -> list[dict[str, Any]]:
        """Every change of the served model, ``{"time": s, "model": name}``; the first: the initial one."""
        return self.choice.switches

    def status(self) -> dict[str, Any]:
        """What serves now and why, for a status topic: ``serving`` (the model's name), ``errors``
        (each candidate's live error over the choice's window, None where none was scored), ``task``
        (the index of the task in progress) and ``last_boundary`` (stream time of the detector's
        last boundary, or None)."""
        return {"serving": self.choice.served, "errors": dict(self.choice.means), "task": self._tasks_closed,
                "last_boundary": self.boundaries[-1] if self.boundaries else None}

    def task_examples(self) -> TensorDictBase:
        """The examples aggregated so far in the current task (what its adaptation will learn), [N]:
        those the previous task handed on (known after its onset), then the aggregator's."""
        examples = self._aggregator.examples()
        if self._carried is None:
            return examples
        return torch.cat([self._carried, examples]) if len(examples) else self._carried

    def set_map(self, occupancy: OccupancyMap) -> None:
        """Give or replace the occupancy map (a robot builds its map as it drives)."""
        self._occupancy = occupancy

    def end_task(self, at: float | None = None) -> Future | None:
        """Close the current task now and learn it in the background (None if it has no examples).

        ``at``: where the task ended (stream seconds; a detector's onset, before now): the examples
        whose labels were known from then on open the next task instead, which starts there (unless
        that would leave this task none). If the previous task is still waiting for the worker
        (adaptation slower than the stream), both are learned as one task: the queue never holds
        more than one task.
        """
        start = self._task_start
        examples, self._carried = self._split(self.task_examples(), at)
        frames = self._record.take_frames(at) if self._record is not None else []
        closing = None if self._record is None or start is None else (
            frames, start, self._record.end_of(frames, at, start),
            self.boundaries[-1] if self.boundaries and self.boundaries[-1] == self._last_time else None)
        self._began = at
        self.stats.update(self._aggregator.stats)
        self._task_start = None
        self.detector.reset()
        detector_state = self.detector.state_dict()
        if self._interim is not None:
            self._interim.cancel()  # the boundary's adaptation learns the same examples and more
        signals, self._signals = self._signals, []
        if closing is not None and len(self._record.learned_part(
                examples, cut_time(closing[1], closing[2], self._record.val_fraction))) == 0:
            self.stats["short_tasks"] += 1  # shorter than an example and its held-out part: not learned
            examples = examples[:0]
        if len(examples) == 0:
            self._aggregator = self._new_aggregator()
            return None
        waiting = self._queued
        if waiting is not None and waiting[0].cancel():
            index, examples = waiting[1], torch.cat([waiting[2], examples])
            if closing is not None and waiting[3] is not None:  # one task: both spans and their frames
                closing = (waiting[3][0] + closing[0], waiting[3][1], *closing[2:])
            self.stats["merged_tasks"] += 1
        else:
            index, self._tasks_closed = self._tasks_closed, self._tasks_closed + 1
        self._pending = [f for f in self._pending if not f.done()]
        self._aggregator = self._new_aggregator()
        snapshot = self._snapshot(self._carried, self._began)
        future = self._worker.submit(self._adapt, index, examples, signals, detector_state, True, closing, snapshot)
        self._pending.append(future)
        self._queued = (future, index, examples, closing)
        return future

    def _split(self, examples: TensorDictBase, at: float | None) -> tuple[TensorDictBase, TensorDictBase | None]:
        """(the examples whose labels were known before ``at``, the rest or None); all and None without
        ``at`` or if none was known before it."""
        if at is None or len(examples) == 0:
            return examples, None
        later = label_known(examples, self._window["t_tbptt"], self._window["t_pred"]) >= at - DT / 2
        if later.all() or not later.any():
            return examples, None
        return examples[~later], examples[later]

    def _adapt_so_far(self) -> bool:
        """Learn the current task's examples so far without consolidating (``adapt_every``); a
        waiting one is replaced (the worker never queues more than one). False: no examples yet."""
        examples = self.task_examples()
        if len(examples) == 0:
            return False
        if self._interim is not None:
            self._interim.cancel()
        self._pending = [f for f in self._pending if not f.done()]
        snapshot = self._snapshot(examples, self._task_start)
        cut = None if self._record is None else cut_time(self._task_start, self._last_time + DT,
                                                         self._record.val_fraction)
        self._interim = self._worker.submit(self._adapt, self._tasks_closed, examples, (), None, False, cut, snapshot)
        self._pending.append(self._interim)
        return True

    def wait(self, timeout: float | None = None) -> bool:
        """Block until every submitted adaptation ended; False on timeout."""
        deadline = None if timeout is None else _time.monotonic() + timeout
        for future in list(self._pending):
            try:
                future.exception(None if deadline is None else max(0.0, deadline - _time.monotonic()))
            except TimeoutError:
                return False
        return True

    @property
    def adapting(self) -> bool:
        return any(not f.done() for f in self._pending)

    @property
    def model(self) -> torch.nn.Module:
        """The adapted model that serves (frozen; replaced after each successful adaptation), or with
        serve="best" competes for serving."""
        return self._serving.predictor

    def close(self, error: BaseException | None = None, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Finish the running adaptation, then end the tracking run, once: ``scl_run_end`` with the
        learner's summary (returned) and, with ``val_fraction``, its record's run-result keys
        (:meth:`~scl_framework.drivers.live_record.LiveRecord.result`) and ``extra`` (a caller's
        keys), or ``scl_run_failed`` if ``error`` stopped the caller."""
        if self._closed:
            return {}
        self._closed = True
        self._worker.shutdown(wait=True)
        self._log_switches()
        if error is not None:
            self.session.run.fail(error)
            return {}
        served = {"serving": list(self.serving)} if self.choice.serve == "best" else {}
        record = self._record.result() if self._record is not None else {}
        return self.session.end({"tasks_learned": self.tasks_learned, "stats": dict(self.stats),
                                 "adapt_s": list(self.adapt_s), **served, **record, **dict(extra or {})})[0]

    def __enter__(self) -> "OnlineLearner":
        return self

    def __exit__(self, kind: Any, error: BaseException | None, traceback: Any) -> None:
        self.close(error)

    # --- serving ------------------------------------------------------------------------------

    def _frame(self, time: float, ids: Any, positions: Any, velocities: Any) -> Frame:
        ids = np.asarray(ids, np.int64).reshape(-1)
        positions = np.asarray(positions, np.float64).reshape(-1, 2)
        if velocities is None:  # backward difference against the last accepted frame
            elapsed = None if self._last_time is None else float(time) - self._last_time
            velocities = np.full_like(positions, np.nan)
            if elapsed is not None and 0.75 * DT <= elapsed <= 1.25 * DT:
                for row, agent in enumerate(ids.tolist()):
                    if agent in self._last_seen:
                        velocities[row] = (positions[row] - self._last_seen[agent]) / elapsed
            if elapsed is None or elapsed >= 0.75 * DT:
                self._last_seen = dict(zip(ids.tolist(), positions))
        return Frame(float(time), ids, positions, velocities)

    def _serve(self, frame: Frame) -> Any:
        """The served model's predictions for ``frame`` (those of the model :attr:`choice` serves: the
        adapted one, the pre-trained one with serve="best", or constant velocity), before any other
        candidate's; returns the frame's model inputs, for :meth:`_other_candidates`."""
        with self._lock:
            self._serving_now = self._serving
        if torch.get_num_threads() != self._serving_threads:
            torch.set_num_threads(self._serving_threads)
        self._candidates, obs = {}, None
        if len(frame):
            obs = extract(frame, self._serving_now.predictor.feature_extractors())  # shared by both models
            self._predict_with(self.choice.served, frame, obs)
        self._predictions = self._candidates.get(self.choice.served, {})
        return obs

    def _other_candidates(self, frame: Frame, obs: Any) -> None:
        """The candidates that do not serve, scored in hindsight as the served one is: the adapted
        model; the pre-trained one with serve="best"; constant velocity, also ``error-drift``'s
        baseline for a model that learns."""
        if len(frame):
            for name in CANDIDATES:
                if name not in self._candidates:
                    self._predict_with(name, frame, obs)
            self._candidates = {name: self._candidates[name] for name in CANDIDATES if name in self._candidates}

    def _predict_with(self, name: str, frame: Frame, obs: Any) -> None:
        if name == "cv":
            if self._with_baseline or self._pretrained is not None:
                steps = np.arange(1, self.config.t_pred + 1)[None, :, None] * DT
                self._candidates["cv"] = dict(zip(frame.ids.tolist(),
                                                  frame.positions[:, None, :] + frame.velocities[:, None, :] * steps))
            return
        model = self._serving_now if name == "adapted" else self._pretrained
        if model is not None:
            velocity = model(frame, obs).double().numpy()
            self._candidates[name] = dict(zip(frame.ids.tolist(), future_positions(frame.positions, velocity)))

    def _choose(self, time: float, scores: Mapping[str, np.ndarray]) -> None:
        """Record the frame's scores, and let :attr:`choice` pick the model that serves from now on;
        a switch goes to the plugins from the worker thread (or at :meth:`close`)."""
        if scores:
            n = max(len(e) for e in scores.values())
            if n:
                self.live_scores.append((time, n, {name: float(e.mean()) for name, e in scores.items() if len(e)}))
        self._switched_to(self.choice.update(time, {name: e for name, e in scores.items() if name != "served"}))

    def _switched_to(self, switch: Mapping[str, Any] | None) -> None:
        if switch is not None:
            self._switched.put((switch, dict(self.choice.means)))

    def _log_switches(self) -> None:
        """Hand the served model's switches so far to the plugins (``scl_serving_switch``)."""
        while not self._switched.empty():
            switch, errors = self._switched.get()
            self.session.hooks.scl_serving_switch(time=switch["time"], model=switch["model"], errors=errors)

    # --- learning (worker thread) ---------------------------------------------------------------

    def _new_aggregator(self) -> TaskAggregator:
        extractors = self._trainer.model.feature_extractors()
        return TaskAggregator(extractors, task_index=self._tasks_closed, **self._window)

    def _begin(self, name: str) -> None:
        """Register the learner's own parts, start the tracked run and continue the checkpoint, if any."""
        session, config = self.session, self.config
        session.parts.register("detector", Part(lambda: self._detector_state, self.detector.load_state_dict), own=True)
        session.parts.register("learner", Part(lambda: {"stats": dict(self.stats), "adapt_s": list(self.adapt_s),
                                                        "serving": [dict(s) for s in self.serving]},
                                               self._load_learner), own=True)
        session.begin("online", None, {"mode": "online", **session.config.flat(), "predictor": name},
                      f"online {session.method} s{config.seed} {name}", {"mode": "online", "tasks": ""},
                      checkpoint=self._checkpoint, resume=self._checkpoint is not None)
        if self._record is not None:
            session.parts.register("record", Part(self._record.state_dict, self._record.load_state_dict), own=True)
        with session.run.failing():
            position = session.restore()
        self._position = position
        if position is not None:
            self.tasks_learned = position["tasks_learned"]
            self._detector_state = self.detector.state_dict()

    def _lower_worker_priority(self) -> None:
        """Raise the worker thread's niceness by ``training_nice`` (Linux; runs once in the worker).

        On a machine with more runnable threads than cores, an equal-priority worker takes
        half of the serving thread's core and doubles the prediction latency; niced, it
        gets the CPU the predictions leave. Linux nice values are per thread.
        """
        if self._training_nice > 0 and sys.platform.startswith("linux"):
            try:
                tid = threading.get_native_id()
                os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + self._training_nice)
            except OSError as exc:
                log.warning("could not lower the adaptation thread's priority: %s", exc)

    def _adapt(self, index: int, examples, signals: Sequence[tuple[float, dict[str, float], bool]] = (),
               detector_state: dict[str, Any] | None = None, consolidate: bool = True, held: Any = None,
               snapshot: dict[str, Any] | None = None) -> bool:
        """Learn one task on the learning model (``consolidate=False``: its examples so far, the task
        goes on); publish it if it is sound. Runs in the worker, which first hands the task's
        detector signals to the plugins (``scl_boundary_signal``). ``held``: what the record holds
        out (at a task's end its frames, start, end and detection time; inside a task the cut).
        Every adaptation then writes the checkpoint, with ``snapshot``: the task in progress when
        this one was handed over (``detector_state``: the detector's at the boundary)."""
        torch.set_num_threads(self._training_threads)
        self._log_switches()
        for when, values, boundary in signals:
            self.session.hooks.scl_boundary_signal(time=when, signal=values, boundary=boundary)
        model = self._trainer.model
        info = TaskInfo(index=index, name=f"task-{index}", n_tasks=0,
                        steps=self._trainer.config.steps if model.trainable else 0)
        examples, closed = self._held_out(index, examples, consolidate, held)
        sets = self._record.validation(closed[0], closed[1]) if closed else None
        started, results = _time.perf_counter(), {}
        try:
            results = self._trainer.adapt(info, examples, sets, starts_task=self._started_task != index,
                                          consolidate=consolidate)
            self._started_task = index
            sound = all_finite(model.parameters())
        except Exception:  # never let one task stop the learner
            log.exception("adaptation to %s failed", info.name)
            self.stats["failed_adaptations"] += 1
            sound = False
        self.adapt_s.append(_time.perf_counter() - started)
        self.stats["guard_skipped_steps"] = self._trainer.skipped_steps
        self.stats["guard_rollbacks"] = self._trainer.rollbacks
        if not sound:
            self.stats["rollbacks"] += 1
            log.warning("adaptation to %s left a non-finite model: rolled back", info.name)
            model.load_state_dict(self._serving.predictor.state_dict())
        else:
            fresh = StreamingPredictor(frozen_copy(model))
            with self._lock:
                self._serving = fresh
        if not consolidate:
            self.stats["interim_adaptations"] += 1
            self._save(snapshot)
            return sound
        self.tasks_learned += 1
        if detector_state is not None:
            self._detector_state = detector_state
        if closed:
            if not (sound and results) and sets:
                results = self._trainer.evaluate(sets)  # the served model's
            frames, start, end, detected = held
            self._record.record(closed[0], closed[1], results, {"start": round(start, 6), "end": round(end, 6),
                                                                "examples": len(examples), "boundary": detected,
                                                                "step": self._trainer.step})
        self._save(snapshot)
        return sound

    def _held_out(self, index: int, examples: TensorDictBase, consolidate: bool, held: Any
                  ) -> tuple[TensorDictBase, tuple[str, TensorDictBase] | None]:
        """(the examples to learn, the closing task's label and validation set or None): with a
        record, the examples before the cut; at a task's end its validation set, from its frames."""
        if self._record is None or held is None:
            return examples, None
        if not consolidate:
            return self._record.learned_part(examples, held), None
        frames, start, end, _ = held
        learned = self._record.learned_part(examples, cut_time(start, end, self._record.val_fraction))
        return learned, self._record.close(index, frames, start, end)

    def _snapshot(self, examples: TensorDictBase | None, start: float | None) -> dict[str, Any] | None:
        """The task in progress (caller's thread), as the checkpoint after the adaptation being handed
        over keeps it: its examples so far, start, signals, detector state and frames."""
        if self._checkpoint is None:
            return None
        return {"start": start, "examples": examples if examples is not None and len(examples) else None,
                "signals": [[t, dict(v), b] for t, v, b in self._signals],
                "detector": copy.deepcopy(self.detector.state_dict()), "closed": self._tasks_closed,
                "last_interim": self._last_interim,
                "frames": list(self._record.frames) if self._record is not None else None}

    def _save(self, snapshot: dict[str, Any] | None) -> None:
        """Write the checkpoint (worker): every part, and the task in progress of ``snapshot``."""
        if snapshot is None:
            self.session.checkpoint(self.tasks_learned, {})
            return
        self._detector_state = snapshot["detector"]
        frames = None if snapshot["frames"] is None else frames_state(snapshot["frames"])
        self.session.checkpoint(self.tasks_learned, {"task": {**snapshot, "frames": frames}})

    def _continue_task(self, state: Mapping[str, Any] | None) -> None:
        """Go on with the task in progress that the continued checkpoint kept, if any."""
        if not state:
            return
        self._tasks_closed = max(self._tasks_closed, int(state["closed"]))
        self._aggregator = self._new_aggregator()
        self._carried = state["examples"]
        self._signals = [(float(t), dict(v), bool(b)) for t, v, b in state["signals"]]
        if state["start"] is not None:
            self._task_start, self._task_map = float(state["start"]), self._occupancy
            self._last_interim = state["last_interim"] if state["last_interim"] is not None else self._task_start
        if self._record is not None and state["frames"] is not None:
            self._record.frames = frames_from_state(state["frames"])

    # --- checkpoints ------------------------------------------------------------------------------

    def _load_learner(self, state: Mapping[str, Any]) -> None:
        self.stats.update(state["stats"])
        self.adapt_s.extend(state["adapt_s"])
        if state.get("serving") and self.choice.serve == "best":  # serve on as before the restart
            self.choice.load_state_dict({"served": state["serving"][-1]["model"], "switches": state["serving"]})
