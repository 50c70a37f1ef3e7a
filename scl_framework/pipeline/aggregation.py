"""Task aggregation: turn a stream of frames into training examples, in hindsight.

Per pedestrian the aggregator keeps a rolling buffer of the last
``t_buff = t_tbptt + t_pred`` steps of model inputs. Once a pedestrian's buffer
is complete, one example is extracted: the inputs of its first ``t_tbptt``
steps and, for each of these steps, the next ``t_pred`` true velocities as the
target (the future of a pedestrian is the label of its past). A new example is
extracted every ``stride`` steps of a track.

Streams are imperfect; each defect has a defined outcome, counted in
:attr:`TaskAggregator.stats` (never a crash, never a wrong example):

==================  ======================================================================
``non_finite``      a row with NaN/inf position or velocity is dropped (its track restarts)
``duplicate_id``    every row of an id that appears twice in one frame is dropped
``implausible``     a row whose speed, or jump from the last position, exceeds
                    ``max_speed`` is dropped (its track restarts)
``time_backwards``  a frame not later than the previous one is dropped
``early_frame``     a frame less than 0.75 dt after the previous one is dropped
``time_gap``        a frame more than 1.25 dt after the previous one restarts every track
``track_breaks``    a track that disappears (or is dropped) restarts when it comes back
==================  ======================================================================

Features are computed frame by frame as frames arrive (the live learner, whose
serving needs each frame's features at once), or, with ``defer_features=True``,
when :meth:`TaskAggregator.examples` is called, for all frames observed so far
in batches over frames (:func:`~scl_framework.features.extractor.extract_many`):
the offline aggregation of a whole task. Then the tracks buffer row numbers
instead of features, and each example gathers its rows from the features of all
rows. The examples (which, in which order, and their values within float
rounding) are the same either way.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from scl_framework.core import schema
from scl_framework.features.extractor import FeatureExtractor, extract, extract_many
from scl_framework.core.frame import DT, Frame


def clean_frame(frame: Frame, stats: Counter) -> Frame:
    """Drop the rows of ``frame`` that cannot be trusted (non-finite values, duplicate ids)."""
    finite = np.isfinite(frame.positions).all(1) & np.isfinite(frame.velocities).all(1)
    stats["non_finite"] += int((~finite).sum())
    ids, counts = np.unique(frame.ids, return_counts=True)
    duplicated = np.isin(frame.ids, ids[counts > 1])
    stats["duplicate_id"] += int(duplicated.sum())
    keep = finite & ~duplicated
    if keep.all():
        return frame
    return Frame(frame.time, frame.ids[keep], frame.positions[keep], frame.velocities[keep], frame.occupancy)


@dataclass
class _Track:
    """One pedestrian's rolling buffer of its last ``t_buff`` steps of inputs.

    Each input is a ring of ``2 t_buff`` rows in which every step is written twice
    (at ``i`` and ``i + t_buff``), so the last ``t_buff`` steps are always one
    contiguous slice: an example is a few slice copies, not a stack of step rows.
    """

    t_buff: int
    last_position: np.ndarray
    length: int = 0
    rings: dict[str, np.ndarray] = field(default_factory=dict)

    def append(self, step: dict[str, np.ndarray]) -> None:
        """Add one step's inputs (the same keys, shapes and dtypes at every step)."""
        if not self.rings:
            self.rings = {key: np.empty((2 * self.t_buff, *np.shape(value)), np.asarray(value).dtype)
                          for key, value in step.items()}
        slot = self.length % self.t_buff
        for key, value in step.items():
            ring = self.rings[key]
            ring[slot] = ring[slot + self.t_buff] = value
        self.length += 1

    def window(self) -> dict[str, np.ndarray]:
        """The last ``min(length, t_buff)`` steps of each input, oldest first (views into the rings)."""
        end = (self.length - 1) % self.t_buff + 1 + self.t_buff
        start = end - min(self.length, self.t_buff)
        return {key: ring[start:end] for key, ring in self.rings.items()}


@dataclass
class TaskAggregator:
    """Aggregates the examples of one task from a stream of frames (see module docstring)."""

    extractors: Sequence[FeatureExtractor] = ()
    t_tbptt: int = 15
    t_pred: int = 15
    stride: int = 1
    dt: float = DT
    task_index: int = 0
    max_speed: float = 3.0
    stats: Counter = field(default_factory=Counter)
    defer_features: bool = False
    """Compute the features in :meth:`examples`, batched over all frames so far (module docstring)."""

    def __post_init__(self) -> None:
        if self.t_tbptt < 1 or self.t_pred < 1 or self.stride < 1:
            raise ValueError("t_tbptt, t_pred and stride must be at least 1")
        self._tracks: dict[int, _Track] = {}
        self._examples: list[dict] = []
        self._last_time: float | None = None
        self._rows = 0
        """Deferred features: rows observed so far (the row numbers the tracks buffer)."""
        self._pending: list[Frame] = []
        """Deferred features: the (cleaned) frames whose features are not computed yet."""
        self._features: dict[str, np.ndarray] = {}
        """Deferred features: the flat features of the rows before the pending frames'."""
        self._future = np.arange(self.t_tbptt)[:, None] + np.arange(1, self.t_pred + 1)[None, :]
        """[t_tbptt, t_pred] window rows of the targets: step k's target is velocities k + 1 ... k + t_pred."""

    @property
    def t_buff(self) -> int:
        return self.t_tbptt + self.t_pred

    def __len__(self) -> int:
        return len(self._examples)

    def observe(self, frame: Frame) -> int:
        """Add one frame; returns the number of examples it completed."""
        if not self._accept_time(frame.time):
            return 0
        frame = self._drop_implausible(clean_frame(frame, self.stats))
        alive = set(frame.ids.tolist())
        for ended in [i for i in self._tracks if i not in alive]:
            del self._tracks[ended]
            self.stats["track_breaks"] += 1
        if len(frame) == 0:
            return 0
        if self.defer_features:
            flat = {_ROW: np.arange(self._rows, self._rows + len(frame))}
            self._rows += len(frame)
            self._pending.append(frame)
        else:
            flat = _flatten(extract(frame, self.extractors).to_dict())
        before = len(self._examples)
        for row, agent in enumerate(frame.ids.tolist()):
            track = self._tracks.get(agent)
            if track is None:
                track = self._tracks[agent] = _Track(self.t_buff, frame.positions[row])
            track.append({key: value[row] for key, value in flat.items()})
            track.last_position = frame.positions[row]
            if track.length >= self.t_buff and (track.length - self.t_buff) % self.stride == 0:
                self._examples.append(self._window(track, agent, frame.time))
        return len(self._examples) - before

    def extend(self, frames: Iterable[Frame]) -> "TaskAggregator":
        for frame in frames:
            self.observe(frame)
        return self

    def examples(self) -> TensorDict:
        """All examples so far as one TensorDict [N] (schema in :mod:`scl_framework.core.schema`)."""
        if not self._examples:
            return TensorDict({}, batch_size=[0])
        if self.defer_features:
            return self._gathered_examples()
        return _stacked(self._examples)

    def latest(self, n: int) -> TensorDict:
        """The last ``n`` examples [n], e.g. those :meth:`observe` just completed (what a live
        input-shift test compares); not with ``defer_features``, whose features wait for :meth:`examples`."""
        if self.defer_features:
            raise ValueError("latest() needs the features computed per frame (defer_features=False)")
        return _stacked(self._examples[len(self._examples) - n:]) if n > 0 else TensorDict({}, batch_size=[0])

    def _gathered_examples(self) -> TensorDict:
        """Deferred features: compute the pending frames' features, then gather every example's rows."""
        if self._pending:
            block = _flatten(extract_many(self._pending, self.extractors).to_dict())
            self._features = ({key: np.concatenate([self._features[key], block[key]]) for key in block}
                              if self._features else block)
            self._pending = []
        windows = np.stack([e[_ROW] for e in self._examples])  # [N, t_buff] row numbers
        inputs = windows[:, :self.t_tbptt]
        stacked = {key: torch.from_numpy(value[inputs]) for key, value in self._features.items()}
        stacked[_TARGET] = torch.from_numpy(self._features[_VEL][windows[:, self._future]].astype(np.float32))
        for key in (_TASK, _AGENT, _TIME):
            stacked[key] = torch.from_numpy(np.stack([e[key] for e in self._examples]))
        return TensorDict(_unflatten(stacked), batch_size=[len(self._examples)])

    def _accept_time(self, time: float) -> bool:
        last, self._last_time = self._last_time, time
        if last is None:
            return True
        delta = time - last
        if delta <= 0:
            self.stats["time_backwards"] += 1
        elif delta < 0.75 * self.dt:
            self.stats["early_frame"] += 1
        else:
            if delta > 1.25 * self.dt:
                self.stats["time_gap"] += 1
                self.stats["track_breaks"] += len(self._tracks)
                self._tracks.clear()
            return True
        self._last_time = last  # a rejected frame does not move the clock
        return False

    def _drop_implausible(self, frame: Frame) -> Frame:
        speed = np.linalg.norm(frame.velocities, axis=1)
        previous = np.array([self._tracks[i].last_position if i in self._tracks else p
                             for i, p in zip(frame.ids.tolist(), frame.positions)]).reshape(-1, 2)
        jump = np.linalg.norm(frame.positions - previous, axis=1) / self.dt
        bad = (speed > self.max_speed) | (jump > self.max_speed)
        if not bad.any():
            return frame
        self.stats["implausible"] += int(bad.sum())
        keep = ~bad
        return Frame(frame.time, frame.ids[keep], frame.positions[keep], frame.velocities[keep], frame.occupancy)

    def _window(self, track: _Track, agent: int, time: float) -> dict:
        steps = track.window()  # [t_buff, ...] per input
        T = self.t_tbptt
        if self.defer_features:  # the row numbers of all t_buff steps; gathered in examples()
            example = {_ROW: steps[_ROW].copy()}
        else:
            example = {key: value[:T].copy() for key, value in steps.items()}
            example[_TARGET] = steps[_VEL][self._future].astype(np.float32)  # [T, H, 2]
        example[_TASK] = np.int64(self.task_index)
        example[_AGENT] = np.int64(agent)
        example[_TIME] = np.float64(time - (self.t_buff - 1) * self.dt)
        return example


def _stacked(examples: Sequence[dict]) -> TensorDict:
    stacked = {key: torch.from_numpy(np.stack([e[key] for e in examples])) for key in examples[0]}
    return TensorDict(_unflatten(stacked), batch_size=[len(examples)])


def label_known(examples: TensorDict, t_tbptt: int, t_pred: int, dt: float = DT) -> torch.Tensor:
    """[N] stream seconds at which each example's label is complete (its last target seen): its
    first step (``("meta", "time")``) plus ``t_tbptt + t_pred - 1`` steps."""
    return examples.get(schema.META_TIME).double() + (t_tbptt + t_pred - 1) * dt


def aggregate(frames: Iterable[Frame], extractors: Sequence[FeatureExtractor] = (), **options) -> TensorDict:
    """Convenience: all examples of a finite stream."""
    return TaskAggregator(extractors, **options).extend(frames).examples()


_SEP = "\x1f"
_VEL = _SEP.join(schema.OBS_VEL)
_TARGET = _SEP.join(schema.TARGET_VEL)
_TASK = _SEP.join(schema.META_TASK)
_AGENT = _SEP.join(schema.META_AGENT)
_TIME = _SEP.join(schema.META_TIME)
_ROW = "row"
"""Deferred features: the key of a step's row number (not an example key)."""


def _flatten(nested: dict, prefix: str = "") -> dict[str, np.ndarray]:
    flat = {}
    for key, value in nested.items():
        name = f"{prefix}{_SEP}{key}" if prefix else key
        if isinstance(value, dict):
            flat.update(_flatten(value, name))
        else:
            flat[name] = value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
    return flat


def _unflatten(flat: dict[str, torch.Tensor]) -> dict:
    nested: dict = {}
    for name, value in flat.items():
        *parents, leaf = name.split(_SEP)
        node = nested
        for parent in parents:
            node = node.setdefault(parent, {})
        node[leaf] = value
    return nested
