"""A live learner's record: each task's span, its held-out validation set, and the run result's error matrix.

A robot's stream comes with no held-out recording, so with ``val_fraction`` the live learner holds
out the last ``val_fraction`` of each task's time span, as ``scl stream --task-length`` does with a
recorded file (:func:`~scl_framework.sources.recorded.split_recording`): the examples whose window
lies wholly before the cut are learned, the validation set is made from the frames after it (a
window starting every ``val_stride`` steps of each track, all kept, exactly as ``scl stream`` makes a
recorded task's), and windows across the cut are left out. An adaptation inside a task
(``adapt_every``) learns only the examples before ``(1 - val_fraction)`` of the task so far, which
the held-out part at the task's end never contains.

After each task is learned the model is evaluated on the validation sets of every task so far (the
last :data:`KEEP_SETS`): row i of ``ade``/``fde``; the errors on tasks not seen yet are null (a live learner cannot evaluate
on data it has not heard), so ``fwt`` is null and ``forgotten_*``, ``seq_end_*`` and ``bwt`` mean
what they mean for ``scl stream``. ``before_*``: the model the run started from on each set.

Threads: :meth:`LiveRecord.add` and :meth:`LiveRecord.take_frames` run in the caller's (serving)
thread and only keep frames; everything that computes (the validation windows' features, the
evaluations) runs in the adaptation worker, so that no prediction waits for it.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase

from scl_framework.core.config import RunConfig
from scl_framework.core.frame import DT, Frame
from scl_framework.core.maps import OccupancyMap
from scl_framework.core.types import EvalResult
from scl_framework.drivers.outcome import matrix_result
from scl_framework.learning.metrics import evaluate_sets
from scl_framework.pipeline.aggregation import label_known
from scl_framework.pipeline.examples import validation_set, validation_size

_EPS = 1e-6
_NONE = EvalResult(torch.empty(0), torch.empty(0))
KEEP_SETS = 50
"""Tasks whose validation sets are kept and evaluated after each task (older ones' errors are null
from then on): the record of a node that runs for weeks stays bounded."""


def cut_time(start: float, end: float, val_fraction: float) -> float:
    """Where a task spanning ``[start, end)`` is cut: its last ``val_fraction`` is held out."""
    return start + (1.0 - val_fraction) * (end - start)


class LiveRecord:
    """The tasks, validation sets and errors of a live run (module docstring). ``pretrained``: the
    model the run started from; ``extractors``: the predictor's feature extractors."""

    def __init__(self, config: RunConfig, val_fraction: float, val_stride: int, extractors: Sequence[Any],
                 pretrained: torch.nn.Module, precision: str = "fp32") -> None:
        if not 0 < val_fraction < 1:
            raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
        self.config, self.val_fraction, self.val_stride = config, val_fraction, val_stride
        self.extractors, self.pretrained, self.precision = extractors, pretrained, precision
        self.frames: list[Frame] = []
        """The frames of the task in progress (serving thread)."""
        self.labels: list[str] = []
        self.sets: dict[str, TensorDictBase] = {}
        self.rows: list[list[EvalResult]] = []
        self.before: list[EvalResult] = []
        self.tasks: list[dict[str, Any]] = []
        """Per learned task: ``start``, ``end`` (stream seconds), ``examples`` learned, ``boundary``
        (the detector's time, or None for a task the caller or the stream's end closed)."""

    # --- serving thread -----------------------------------------------------------------------

    def add(self, frame: Frame) -> None:
        self.frames.append(frame)

    def take_frames(self, at: float | None) -> list[Frame]:
        """The frames of the task that closes (those before ``at``, or all); the rest stay."""
        if at is None:
            taken, self.frames = self.frames, []
        else:
            taken = [f for f in self.frames if f.time < at - _EPS]
            self.frames = [f for f in self.frames if f.time >= at - _EPS]
        return taken

    def end_of(self, frames: Sequence[Frame], at: float | None, start: float) -> float:
        """Where the closing task ends: ``at``, or one step after its last frame."""
        if at is not None:
            return float(at)
        return (frames[-1].time + DT) if frames else start

    # --- adaptation worker --------------------------------------------------------------------

    def learned_part(self, examples: TensorDictBase, cut: float) -> TensorDictBase:
        """The examples whose window ends before ``cut`` (the rest are, or may become, held out)."""
        if len(examples) == 0:
            return examples
        keep = label_known(examples, self.config.t_tbptt, self.config.t_pred) < cut - _EPS
        return examples if bool(keep.all()) else examples[keep]

    def close(self, index: int, frames: Sequence[Frame], start: float, end: float) -> tuple[str, TensorDictBase]:
        """Task ``index``'s label and its validation set, from its frames after the cut."""
        cut = cut_time(start, end, self.val_fraction)
        held = [f for f in frames if cut - _EPS <= f.time < end - _EPS]
        config = self.config
        validation, _ = validation_set(held, self.extractors, index, config.t_tbptt, config.t_pred,
                                       config.val_size, config.seed, stride=self.val_stride)
        return f"task-{index}", validation

    def validation(self, label: str, validation: TensorDictBase) -> dict[str, TensorDictBase]:
        """The validation sets of the last :data:`KEEP_SETS` tasks, this task's (``label``) last: what
        its adaptation evaluates (empty ones left out: a task that ended within a window of its cut
        has none)."""
        sets = {**{k: v for k, v in self.sets.items() if k != label}, label: validation}
        return {k: v for k, v in list(sets.items())[-KEEP_SETS:] if len(v)}

    def record(self, label: str, validation: TensorDictBase, results: Mapping[str, EvalResult],
               task: Mapping[str, Any]) -> None:
        """One learned task: its validation set, the errors after it on every set so far
        (``results``), the starting model's on its own set, and its span (``task``)."""
        if label not in self.sets:
            self.labels.append(label)
            before = evaluate_sets(self.pretrained, {label: validation}, batch_size=self.config.train.eval_batch_size,
                                   precision=self.precision) if len(validation) else {}
            self.before.append(before.get(label, _NONE))
        self.sets[label] = validation
        for old in self.labels[:-KEEP_SETS]:  # a node runs for weeks: the oldest sets go
            self.sets[old] = validation[:0]
        self.rows.append([results.get(k, _NONE) for k in self.labels])
        self.tasks.append(dict(task))

    def result(self) -> dict[str, Any]:
        """The run-result keys the record makes (docs/run-result.md): the error matrix and its
        summaries, the data sizes, each learned task's span, the detector's boundaries (when it
        knew) and onsets (where the tasks then ended), and the errors after each task (``curve``)."""
        detected = [t for t in self.tasks if t["boundary"] is not None]
        spans = {"learned_tasks": [{k: t[k] for k in ("start", "end", "examples")} for t in self.tasks],
                 "boundaries": [t["boundary"] for t in detected], "boundary_onsets": [t["end"] for t in detected],
                 "environments": dict.fromkeys(self.labels)}
        if not self.rows:
            return {"tasks": [], **spans}
        n = len(self.labels)
        rows = [row + [_NONE] * (n - len(row)) for row in self.rows]
        sizes = [validation_size(self.sets[label]) for label in self.labels]
        out = matrix_result(self.config, self.labels, rows, self.before, [t["examples"] for t in self.tasks], sizes)
        curve = {"step": [t.get("step") for t in self.tasks], "task": list(range(len(rows))),
                 **{m: {label: [matrix[i][j] for i in range(len(rows))] for j, label in enumerate(self.labels)}
                    for m, matrix in (("ade", out["ade"]), ("fde", out["fde"]))}}
        return {**out, **spans, "curve": curve}

    # --- checkpoints ---------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {"labels": list(self.labels), "sets": dict(self.sets), "tasks": [dict(t) for t in self.tasks],
                "rows": [[[r.ade, r.fde] for r in row] for row in self.rows],
                "before": [[r.ade, r.fde] for r in self.before]}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.labels, self.sets, self.tasks = list(state["labels"]), dict(state["sets"]), list(state["tasks"])
        self.rows = [[EvalResult(a, f) for a, f in row] for row in state["rows"]]
        self.before = [EvalResult(a, f) for a, f in state["before"]]


def frames_state(frames: Sequence[Frame]) -> dict[str, Any]:
    """Frames as plain arrays, their maps once each: what a checkpoint keeps of a task in progress."""
    maps: list[OccupancyMap] = []
    index = []
    for f in frames:
        found = next((i for i, m in enumerate(maps) if m is f.occupancy), None)
        if found is None and f.occupancy is not None:
            maps.append(f.occupancy)
            found = len(maps) - 1
        index.append(-1 if found is None else found)
    cat = (lambda parts, width: np.concatenate(parts) if parts else np.zeros((0, width)))
    return {"time": np.array([f.time for f in frames], np.float64), "count": np.array([len(f) for f in frames]),
            "ids": np.concatenate([f.ids for f in frames]) if frames else np.zeros(0, np.int64),
            "positions": cat([f.positions for f in frames], 2), "velocities": cat([f.velocities for f in frames], 2),
            "map": np.array(index, np.int64),
            "maps": [{"occupied": m.occupied, "resolution": m.resolution, "origin": list(m.origin)} for m in maps]}


def frames_from_state(state: Mapping[str, Any]) -> list[Frame]:
    """The inverse of :func:`frames_state`."""
    maps = [OccupancyMap(m["occupied"], m["resolution"], tuple(m["origin"])) for m in state["maps"]]
    bounds = np.concatenate([[0], np.cumsum(state["count"])]).astype(int)
    return [Frame(float(t), state["ids"][a:b], state["positions"][a:b], state["velocities"][a:b],
                  maps[m] if m >= 0 else None)
            for t, a, b, m in zip(state["time"], bounds[:-1], bounds[1:], state["map"])]
