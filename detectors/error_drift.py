"""``error-drift``: a boundary when the live prediction error of the current model drifts upwards.

The error of each prediction is known t_pred (3 s) after it was made, in
hindsight, exactly like the training targets; the driver hands the detector the
errors that became known in each window (0.2 s) and their mean. A new environment
shows as a *rise* of that error: the model was adapted to the old one. A fall
(the model just adapted, or an easier stretch) is never a boundary.

Each block's value is the **median** of the errors of the predictions that ended in it
(where the driver hands them over, ``Observation.errors``; else their mean): a move
raises the error of most pedestrians, while an encounter of two pedestrians in a
crowd, their sharp swerves, raises the mean for seconds but not the median.

Each prediction's error counts **over constant velocity's** on the same example
(``baseline="cv"``, where the driver hands those over: ``Observation.baseline_errors``,
for a predictor that learns): what raises both (a crowd's encounter, a congestion,
everyone turning at once) is the scene, not a move, while a model adapted to the old
place loses its edge over a baseline that knows no place. A model that does not learn
(constant velocity itself) is judged on its error alone.

The change detector is river's (``river==0.26.1``): ``PageHinkley`` with
``mode="up"`` (default) or ``ADWIN``, fed with block values of ``block_s``
seconds (consecutive windows share pedestrians and overlap in time, so single
windows are far from independent, as both tests assume). Page-Hinkley sums
each block's excess over the task's running mean less ``delta`` (metres) and
raises an alarm when the sum exceeds ``threshold`` (metres): a sustained rise
of r metres is found after about ``threshold / (r - delta)`` blocks. Each block
is first clipped to at most ``cap`` metres above the task's running mean (a
Huber-type robust CUSUM): a burst of the error lasting a few seconds, common in
a crowd, cannot pass the threshold on its own, a sustained rise still does (with
the defaults, ``threshold / (cap - delta)``: 4 blocks at least). An ADWIN
change counts as a boundary only when the mean of the window it keeps is at
least ``min_rise`` (relative) above the mean of the part it drops. ADWIN's
bound assumes values in [0, 1] and is conservative: on the measured error
signals it found boundaries tens of seconds late or not at all, hence the
default (docs/boundaries.md). At a boundary, :meth:`ErrorDrift.onset` says where the rise began:
Page-Hinkley's estimate of the change point, the first block after the one where the
cumulative sum was lowest (ADWIN: the least-squares split into a lower and a higher mean), so that the
driver ends the old task there and not at the detection, seconds later. River is imported when the detector is built, not
when the plugin is discovered (``import river.drift`` pulls scikit-learn, which
is slow to import: docs/performance.md). The defaults were chosen by measurement (docs/boundaries.md).
"""
from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from typing import Any

import numpy as np

from scl_framework.learning.boundary import Observation

METHODS = ("adwin", "page-hinkley")
LOCATIONS = ("median", "mean")
BASELINES = ("cv",)
PAGE_HINKLEY_DELTA = 0.2
"""Page-Hinkley's default tolerated rise per 1 s block (metres)."""
DEFAULT_CAP = 0.8
"""How far above the task's running mean one block may count (metres): docs/boundaries.md."""


@dataclass(frozen=True)
class DriftOptions:
    """What ``error-drift`` can be told (``--detector-options '{"error-drift": {...}}'``). ``delta``:
    PageHinkley's tolerated rise per block (metres; default 0.2), or ADWIN's confidence (default 0.1;
    smaller: fewer false alarms, later detections; river's default is 0.002); ``threshold``:
    PageHinkley's alarm level (metres, summed over blocks); ``min_rise``: how much higher (relative) the
    recent mean must be for an ADWIN change to count; ``grace_blocks``: blocks of a task before any
    alarm; ``cap``: the most a block may lie above the running mean when it is fed (metres; ``None``: no
    clipping); ``location``: a block's value, the ``median`` of its predictions' errors or their
    ``mean``; ``baseline``: ``"cv"`` takes each prediction's error less the constant-velocity
    prediction's on the same example, where the driver hands them over (``Observation.baseline_errors``;
    for a predictor that learns), ``None`` the error itself."""

    method: str = "page-hinkley"
    delta: float | None = None
    block_s: float = 1.0
    min_rise: float = 0.2
    threshold: float = 2.0
    grace_blocks: int = 5
    cap: float | None = DEFAULT_CAP
    location: str = "median"
    baseline: str | None = "cv"


class ErrorDrift:
    """Upward drift of the live prediction error (see module docstring)."""

    def __init__(self, options: DriftOptions = DriftOptions()) -> None:
        method, delta, block_s, cap = options.method, options.delta, options.block_s, options.cap
        location, baseline = options.location, options.baseline
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got '{method}'")
        if not block_s > 0:
            raise ValueError(f"block_s must be positive, got {block_s}")
        if location not in LOCATIONS:
            raise ValueError(f"location must be one of {', '.join(LOCATIONS)}, got '{location}'")
        if baseline is not None and baseline not in BASELINES:
            raise ValueError(f"baseline must be one of {', '.join(BASELINES)} or None, got '{baseline}'")
        if cap is not None and not cap > 0:
            raise ValueError(f"cap must be positive (metres) or None, got {cap}")
        if delta is None:  # PageHinkley's 0.2 m: on 30-min single-place streams 0.1 m alarmed in hall (docs/boundaries.md)
            delta = 0.1 if method == "adwin" else PAGE_HINKLEY_DELTA
        self.method, self.delta, self.block_s = method, float(delta), float(block_s)
        self.min_rise, self.threshold = float(options.min_rise), float(options.threshold)
        self.grace_blocks = int(options.grace_blocks)
        self.cap, self.location, self.baseline = (None if cap is None else float(cap)), location, baseline
        self.reset()

    def _new(self) -> Any:
        from river import drift  # lazily: see module docstring

        if self.method == "adwin":
            return drift.ADWIN(delta=self.delta, grace_period=self.grace_blocks, min_window_length=2, clock=1)
        return drift.PageHinkley(min_instances=self.grace_blocks, delta=self.delta, threshold=self.threshold,
                                 mode="up")

    def observe(self, observation: Observation) -> bool:
        if self._block_start is None:
            self._block_start = observation.time
        if self._first_time is None:
            self._first_time = observation.time
        if observation.n_errors and math.isfinite(observation.error):
            errors, error = observation.errors, observation.error
            if self.baseline is not None and errors is not None and observation.baseline_errors is not None:
                errors = np.asarray(errors, dtype=float) - np.asarray(observation.baseline_errors, dtype=float)
                error = float(errors.mean())
            self._sum += error * observation.n_errors
            self._count += observation.n_errors
            if self.location == "median" and errors is not None:
                self._values.extend(float(e) for e in errors if math.isfinite(e))
        if observation.time - self._block_start < self.block_s - 1e-9:
            return False
        mean = statistics.median(self._values) if self._values else (
            self._sum / self._count if self._count else math.nan)
        first_time, self._first_time = self._first_time, None
        self._sum, self._count, self._block_start, self._values = 0.0, 0, observation.time + 1e-9, []
        if not math.isfinite(mean):
            return False
        adwin = self.method == "adwin"
        before = (self._detector.estimation, self._detector.width) if adwin else None
        mean = self._feed(mean, first_time)
        self._blocks += 1
        if not self._detector.drift_detected or self._blocks <= self.grace_blocks:
            return False
        if adwin:  # the mean of the part ADWIN dropped, from the window's sums before and after
            (mean_before, width_before), mean_after = before, self._detector.estimation
            dropped = width_before + 1 - self._detector.width
            old = (mean_before * width_before + mean - mean_after * self._detector.width) / max(dropped, 1)
            return mean_after >= (1 + self.min_rise) * old
        return True

    def _feed(self, block: float, first_time: float) -> float:
        """Clip one block value to ``cap`` above the running mean, feed it to river's detector and
        return what was fed. ``first_time``: the time of the block's first window."""
        if self._detector.drift_detected:  # river restarts its statistics on this update
            self._mean, self._n, self._since = 0.0, 0, len(self._fed)
        fed = min(block, self._mean + self.cap) if self.cap is not None and self._n else block
        self._n += 1
        self._mean += (fed - self._mean) / self._n
        self._detector.update(fed)
        self._fed.append(block)
        self._fed_times.append(first_time)
        return fed

    def onset(self) -> float | None:
        """Where the drift just detected began: the first window of the first block after the one where
        Page-Hinkley's cumulative sum was lowest (river's ``sum_increase``, recomputed from the blocks fed
        since its statistics restarted); with ADWIN, the least-squares split of those blocks into a lower
        and a higher mean; None before any drift."""
        if not self._detector.drift_detected:
            return None
        if self.method == "adwin":  # its kept window is no estimate (it drops the oldest blocks only): least squares
            values = np.asarray(self._fed[self._since:], dtype=float)
            n, k = len(values), np.arange(1, len(values))
            before = np.cumsum(values)[:-1] / k
            after = (values.sum() - before * k) / (n - k)
            score = np.where(after > before, k * (n - k) * (after - before) ** 2, -1.0)
            return self._fed_times[self._since + int(np.argmax(score)) + 1] if n > 1 else None
        mean, n, cusum, lowest, at = 0.0, 0, 0.0, math.inf, self._since
        for i in range(self._since, len(self._fed)):
            fed = min(self._fed[i], mean + self.cap) if self.cap is not None and n else self._fed[i]
            n += 1
            mean += (fed - mean) / n
            cusum = self._detector.alpha * cusum + fed - mean - self.delta
            if cusum < lowest:
                lowest, at = cusum, i
        return self._fed_times[min(at + 1, len(self._fed_times) - 1)]

    def reset(self) -> None:
        self._sum, self._count, self._block_start, self._blocks = 0.0, 0, None, 0
        self._values: list[float] = []
        """The block's per-prediction errors so far (for its median)."""
        self._first_time: float | None = None
        """The time of the current block's first window."""
        self._fed: list[float] = []
        """The block values (before clipping) fed since the reset: the state, replayed on a load."""
        self._fed_times: list[float] = []
        """The time of each fed block's first window (where :meth:`onset` places a change)."""
        self._since = 0
        """The first fed block since river's statistics last restarted."""
        self._detector = self._new()
        self._mean, self._n = 0.0, 0
        """The running mean of the clipped blocks, the cap's reference: restarted with river's statistics after
        each drift (Page-Hinkley's; ADWIN keeps part of its window, the cap's reference restarts all the same)."""

    def state_dict(self) -> dict[str, Any]:
        """Plain numbers (a checkpoint loads no pickled objects): river's detector is rebuilt by
        feeding it the same block values again."""
        return {"fed": list(self._fed), "fed_times": list(self._fed_times), "sum": self._sum, "count": self._count,
                "values": list(self._values), "block_start": self._block_start, "first_time": self._first_time,
                "blocks": self._blocks}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        fed = state["fed"]
        times = state.get("fed_times", [math.nan] * len(fed))  # a state without the blocks' times
        self.reset()
        for block, first_time in zip(fed, times):
            self._feed(float(block), float(first_time))
        self._sum, self._count, self._values = state["sum"], state["count"], list(state.get("values", []))
        self._block_start, self._blocks = state["block_start"], state["blocks"]
        self._first_time = state.get("first_time")
