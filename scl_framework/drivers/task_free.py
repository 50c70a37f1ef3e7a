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
   (``scl_after_task``): those known before the change's onset, where the detector
   can tell it (``onset()``: a change is seen seconds after it began), the rest
   open the next task, which starts there; every ``adapt_every`` seconds inside a task they are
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
detected boundary times (when the learner knew), ``boundary_onsets`` where each
task then ended, and ``true_boundaries`` the times each environment
after the first began (stream seconds); ``boundary_scores`` matches them
(:mod:`scl_framework.learning.boundary_scores`).

With ``serve="best"`` each window's examples are also scored with the model the run started
from and with constant velocity, and :class:`~scl_framework.drivers.model_choice.ModelChoice`
picks the model that would serve a robot (entering an environment whose map differs counts as a
new place: the pre-trained model serves until the evidence says otherwise); the run result adds
``serving``, every switch. The
matrices and the detector's signal stay the adapted model's (the paper's protocol), the same to
the last digit as with the default ``serve="adapted"``.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import torch

from scl_framework.core.config import RunConfig
from scl_framework.core.errors import UserError
from scl_framework.core.frame import DT
from scl_framework.core.map_change import map_change
from scl_framework.core.types import EvalResult, TaskInfo
from scl_framework.drivers.model_choice import NEW_PLACE, ModelChoice
from scl_framework.drivers.outcome import CurveRecorder, RunOutcome, environments_record, matrix_result
from scl_framework.drivers.run_data import example_source, play_back_to_back, validation_sets
from scl_framework.drivers.session import Session, SessionSpec, fingerprint
from scl_framework.features.input_summary import input_summary
from scl_framework.learning.boundary import BoundaryDetector, Observation
from scl_framework.learning.boundary_factory import onset
from scl_framework.learning.boundary_scores import boundary_scores
from scl_framework.learning.metrics import constant_velocity_errors, evaluate
from scl_framework.pipeline.example_cache import ExampleCache
from scl_framework.pipeline.examples import validation_size
from scl_framework.sources.tasks import TaskSpec, task_labels

SCORE_CHUNK_S = 10.0
"""Stream seconds of examples scored at once with the serving model (rescored after it changes)."""


@dataclass
class Signal:
    """What the detector saw, window by window: the figure's data (``plot_boundaries``)."""

    time: list[float] = field(default_factory=list)
    error: list[float] = field(default_factory=list)
    map_change: list[float] = field(default_factory=list)
    errors: list[list[float]] = field(default_factory=list)
    """Each window's per-prediction errors (``error`` is their mean; ``error-drift`` takes their median)."""
    baseline_errors: list[list[float]] = field(default_factory=list)
    """Each window's constant-velocity errors on the same predictions (``error-drift``'s ``baseline``)."""
    boundary: list[bool] = field(default_factory=list)
    adaptations: list[float] = field(default_factory=list)
    """Times of the adaptations without consolidation."""
    statistics: dict[str, list[float]] = field(default_factory=dict)
    """The detector's own statistics per window (``statistics()``, e.g. ``input_shift``), if it has any."""


@dataclass
class TaskFreeOutcome(RunOutcome):
    """A task-free run's outcome: :class:`RunOutcome` and what the detector saw."""

    signal: Signal = field(default_factory=Signal)


@dataclass(frozen=True)
class TaskFreeSpec:
    """How the stream is played, beside what learns (its :class:`RunConfig`) and how the run is kept
    (its :class:`SessionSpec`). ``detector_name``: the ``--boundaries`` spec the detector was built
    from, as the run result names it; ``adapt_every``: seconds between adaptations without
    consolidation inside a task (None or 0: only at boundaries); ``tolerance_s``: how late a detection
    may come and still count as finding a true boundary; ``serve``: ``"adapted"`` or ``"best"`` (see
    module docstring)."""

    detector_name: str = ""
    adapt_every: float | None = 30.0
    tolerance_s: float = 30.0
    serve: str = "adapted"


def run_task_free(config: RunConfig, segments: Sequence[TaskSpec], detector: BoundaryDetector,
                  stream: TaskFreeSpec = TaskFreeSpec(), cache: ExampleCache | None = None,
                  spec: SessionSpec | None = None) -> TaskFreeOutcome:
    """Learn the environments ``segments`` (one :class:`TaskSpec` each) as one stream whose tasks
    ``detector`` ends, played as ``stream`` says (see module docstring). ``spec``: how the run is
    recorded and kept; with its ``checkpoint`` path the session (detector included) and the stream
    position are saved after every window that adapted; with ``resume`` the stream continues after
    the last saved window, to the uninterrupted result. The outcome's ``signal`` holds what the
    detector saw."""
    if stream.adapt_every is not None and stream.adapt_every < 0:
        raise UserError(f"--adapt-every must be >= 0 seconds, got {stream.adapt_every}")
    spec, name, adapt_every = spec or SessionSpec(), stream.detector_name, stream.adapt_every or 0.0
    labels = task_labels(segments)
    recorder = CurveRecorder(labels)
    session = Session(config, spec.plugin_options, [*spec.extra_plugins, recorder], plugins=spec.plugins)
    session.parts.register("detector", detector)
    config = session.config  # with the weight decay the session resolved
    flat = {**config.flat(), "boundaries": name, "adapt_every": adapt_every}
    bounds = [getattr(detector, "min_task_s", None), getattr(detector, "max_task_s", None)]
    spec = dataclasses.replace(spec, run_name=spec.run_name or f"{session.default_run_name()} [{name}]",
                               tags={**dict(spec.tags or {}), "boundaries": name})
    with session.running("task-free", fingerprint(flat, [labels, bounds, stream.tolerance_s]), flat, spec):
        player = _Player(session, config, segments, detector, adapt_every, cache, recorder,
                         ModelChoice(stream.serve))
        player.play()
        true_boundaries = [round(s * DT, 6) for s in player.stream.starts[1:]]
        stream_s = round(player.stream.n_windows * DT, 6)
        at = player.at
        result, report = session.end({
            **matrix_result(config, labels, player.rows, player.before, player.stream.n_train, player.sizes),
            "environments": environments_record(labels, segments),
            "boundaries": at["boundaries"],
            "boundary_onsets": at["onsets"],
            "true_boundaries": true_boundaries,
            "boundary_detector": name,
            "boundary_scores": boundary_scores(at["boundaries"], true_boundaries, stream_s, stream.tolerance_s),
            "learned_tasks": at["learned"],
            "adapt_every": adapt_every,
            "stream_s": stream_s,
            "timing": {"adapt_s": at["adapt_s"], "task_s": config.task_length, "eval_s": session.trainer.eval_s,
                       "train_s": at["train_s"], "score_s": at["score_s"]},
            "data_stats": player.data_stats,
            "curve": recorder.curve,
            **({"serving": player.choice.switches} if stream.serve == "best" else {}),
        })
    return TaskFreeOutcome(result, player.rows, player.before, recorder.curve, session.predictor,
                           player.validation, report, Signal(**at["signal"]))


class _Player:
    """Plays the stream window by window (see module docstring); :attr:`at` is its whole position,
    plain data that a checkpoint holds."""

    def __init__(self, session: Session, config: RunConfig, segments: Sequence[TaskSpec], detector: BoundaryDetector,
                 adapt_every: float, cache: ExampleCache | None, recorder: CurveRecorder, choice: ModelChoice) -> None:
        labels = task_labels(segments)
        self.session, self.config, self.labels, self.detector, self.recorder = (session, config, labels, detector,
                                                                                recorder)
        self.choice = choice
        trainer = session.trainer
        extractors = session.predictor.feature_extractors()
        examples, window = example_source(config, cache)
        self.validation, self.data_stats = validation_sets(config, segments, labels, extractors, examples, window)
        self.sizes = [validation_size(self.validation[label]) for label in labels]
        self.validation = {k: v.to(session.device) for k, v in self.validation.items()}
        self.stream = play_back_to_back(segments, labels, examples, extractors, config, self.data_stats)
        self.inputs = input_summary(self.stream.examples)  # what input-shift compares; known t_pred before the label
        self.inputs_known = self.stream.known - config.t_pred
        # error-drift's baseline, for a predictor that learns (one that does not is judged on its error alone)
        cv = (constant_velocity_errors(self.stream.examples).double().numpy()
              if session.predictor.trainable or choice.serve == "best" else None)
        self.baseline_errors, self.cv_errors = (cv if session.predictor.trainable else None), cv
        self.stream.examples = self.stream.examples.to(session.device)
        # the model the run starts from (before a checkpoint is restored): a candidate with serve="best"
        self.pretrained_errors = (evaluate(session.predictor, self.stream.examples, precision=session.precision,
                                           batch_size=config.train.eval_batch_size).ade.double().numpy()
                                  if choice.serve == "best" else None)
        before_results = trainer.evaluate(self.validation)
        self.before = [before_results[label] for label in labels]
        recorder.record(0, -1, before_results)
        self.steps = config.train.steps if session.predictor.trainable else 0
        self.window_adapt = round(adapt_every / DT) if adapt_every else 0
        self._changed: tuple[Any, Any, float] = (None, None, 0.0)
        n = len(self.stream.known)
        self.at: dict[str, Any] = {
            "k": 0, "first": 0, "start": 0, "started": False, "last_adapt": 0, "task": 0, "segment": 0,
            "task_map": 0, "version": 0, "rows": [], "adapt_s": [], "learned": [], "boundaries": [], "onsets": [],
            "train_s": 0.0, "score_s": 0.0, "eval_s": 0.0, "curve": recorder.curve, "serving": None,
            "errors": np.full(n, np.nan), "scored": np.full(n, -1),
            "signal": {"time": [], "error": [], "map_change": [], "errors": [], "baseline_errors": [], "boundary": [],
                       "adaptations": [], "statistics": {}}}
        saved = session.restore()
        if saved is not None:
            self.at = {k: saved.get(k, v) for k, v in self.at.items()}  # a key the checkpoint lacks keeps its start
            self.at["errors"], self.at["scored"] = saved["errors"].numpy(), saved["scored"].numpy()
            trainer.eval_s += self.at["eval_s"]
            recorder.curve = self.at["curve"]
            if self.at["serving"] is not None:
                choice.load_state_dict(self.at["serving"])

    @property
    def rows(self) -> list[list[EvalResult]]:
        return [[EvalResult(r["ade"], r["fde"]) for r in row] for row in self.at["rows"]]

    def info(self) -> TaskInfo:
        return TaskInfo(index=self.at["task"], name=f"task-{self.at['task']}", n_tasks=0, steps=self.steps)

    def adapt(self, stop: int, consolidate: bool) -> None:
        at, trainer = self.at, self.session.trainer
        started, eval_started = time.perf_counter(), trainer.eval_s
        trainer.adapt(self.info(), self.stream.examples[at["first"]:stop], None, starts_task=not at["started"],
                      consolidate=consolidate)
        at["adapt_s"].append(time.perf_counter() - started)
        at["train_s"] += at["adapt_s"][-1] - (trainer.eval_s - eval_started)
        at["started"] = True
        at["version"] += 1  # the serving model changed

    def onset(self, k: int, hi: int) -> tuple[int, int]:
        """The next task's first window and first example for a boundary said at window ``k`` (examples
        known so far: ``[:hi]``): where the detector places the change's onset, if it can tell (the old
        task keeps the examples whose labels were known before it), else ``k`` and ``hi``."""
        found = onset(self.detector)
        if found is None:
            return k, hi
        start = min(k, max(self.at["start"] + 1, round(found / DT)))
        cut = int(np.searchsorted(self.stream.known, start, side="left"))
        return (start, cut) if cut > self.at["first"] else (k, hi)

    def snapshot(self) -> None:
        """The errors on every validation set now: one row of the run result's matrices."""
        results = self.session.trainer.evaluate(self.validation)
        self.session.hooks.scl_evaluation(task=self.info(), step=self.session.trainer.step, results=results)
        self.at["rows"].append([{"ade": results[label].ade, "fde": results[label].fde} for label in self.labels])

    def choose(self, t: float, lo: int, hi: int, entering: bool) -> None:
        """With serve="best": the candidates' errors on window ``t``'s examples ``[lo:hi]`` to the choice,
        after telling it of a new place (``entering`` an environment with another map)."""
        if self.choice.serve != "best":
            return
        maps, segment, errors = self.stream.maps, self.at["segment"], self.at["errors"]
        moved = entering and map_change(maps[segment - 1], maps[segment]) > NEW_PLACE
        for switch in (self.choice.new_place(t) if moved else None,
                       self.choice.update(t, {"adapted": errors[lo:hi], "pretrained": self.pretrained_errors[lo:hi],
                                              "cv": self.cv_errors[lo:hi]})):
            if switch is not None:
                self.session.hooks.scl_serving_switch(time=t, model=switch["model"], errors=dict(self.choice.means))

    def save(self) -> None:
        self.at["eval_s"] = self.session.trainer.eval_s
        self.at["serving"] = self.choice.state_dict() if self.choice.serve == "best" else None
        self.session.checkpoint(self.at["task"], {**self.at, "errors": torch.from_numpy(self.at["errors"].copy()),
                                                  "scored": torch.from_numpy(self.at["scored"].copy())})

    def play(self) -> None:
        at, stream, session, signal = self.at, self.stream, self.session, self.at["signal"]
        chunk = round(SCORE_CHUNK_S / DT)
        errors, scored = at["errors"], at["scored"]
        for k in range(at["k"], stream.n_windows):
            at["k"] = k + 1
            t = round(k * DT, 6)
            entering = at["segment"] + 1 < len(stream.starts) and k >= stream.starts[at["segment"] + 1]
            if entering:  # this window is the next environment's first
                at["segment"] += 1
            lo, hi = (int(i) for i in np.searchsorted(stream.known, [k, k + 1], side="left"))
            if hi > lo and (scored[lo:hi] != at["version"]).any():
                stop = int(np.searchsorted(stream.known, k + chunk, side="left"))
                began = time.perf_counter()
                errors[lo:stop] = evaluate(session.predictor, stream.examples[lo:stop],
                                           batch_size=self.config.train.eval_batch_size,
                                           precision=session.precision).ade.double().numpy()
                at["score_s"] += time.perf_counter() - began
                scored[lo:stop] = at["version"]
            error = float(errors[lo:hi].mean()) if hi > lo else math.nan
            pair = (stream.maps[at["task_map"]], stream.maps[at["segment"]])
            if self._changed[0] is not pair[0] or self._changed[1] is not pair[1]:  # maps change only at a move
                self._changed = (*pair, map_change(*pair))
            change = self._changed[2]
            task_time = round((k - at["start"]) * DT, 6)
            ilo, ihi = np.searchsorted(self.inputs_known, [k, k + 1], side="left")
            observation = Observation(time=t, task_time=task_time, error=error, map_change=change, n_errors=hi - lo,
                                      inputs=self.inputs[ilo:ihi], errors=errors[lo:hi],
                                      baseline_errors=None if self.baseline_errors is None else self.baseline_errors[lo:hi])
            boundary = bool(self.detector.observe(observation)) and hi > at["first"]
            self.choose(t, lo, hi, entering)
            statistics = self.detector.statistics() if hasattr(self.detector, "statistics") else {}
            for name, value in statistics.items():
                signal["statistics"].setdefault(name, []).append(value)
            session.hooks.scl_boundary_signal(time=t, signal={"error": error, "map_change": change,
                                                              "task_time": task_time, **statistics}, boundary=boundary)
            signal["time"].append(t), signal["error"].append(error), signal["map_change"].append(change)
            signal["boundary"].append(boundary), signal["errors"].append(np.round(errors[lo:hi], 4).tolist())
            if self.baseline_errors is not None:
                signal.setdefault("baseline_errors", []).append(np.round(self.baseline_errors[lo:hi], 4).tolist())
            adapted = boundary or bool(self.window_adapt and k - at["last_adapt"] >= self.window_adapt
                                       and hi > at["first"])
            if boundary:
                start, cut = self.onset(k, hi)
                self.adapt(cut, consolidate=True)
                at["learned"].append({"start": round(at["start"] * DT, 6), "end": round(start * DT, 6),
                                      "examples": cut - at["first"]})
                at["boundaries"].append(t)
                at["onsets"].append(round(start * DT, 6))
                self.detector.reset()
                at.update(first=cut, start=start, started=False, last_adapt=k, task=at["task"] + 1,
                          task_map=at["segment"])
            elif adapted:
                self.adapt(hi, consolidate=False)
                at["last_adapt"] = k
                signal["adaptations"].append(t)
            if entering:
                self.snapshot()  # the stream has left the previous environment (after this window's decision)
            if adapted:
                self.save()
        n = len(stream.known)
        if at["k"] == stream.n_windows and len(at["rows"]) < len(stream.starts):
            if n > at["first"]:
                self.adapt(n, consolidate=True)
                at["learned"].append({"start": round(at["start"] * DT, 6), "end": round(stream.n_windows * DT, 6),
                                      "examples": n - at["first"]})
            self.snapshot()
