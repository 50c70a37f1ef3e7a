"""``input-shift``: a boundary when what the predictor sees changes, whatever its error does.

A model adapted to one place can predict the next one just as well, so its
error need not rise at a move (``error-drift`` then sees nothing), and without
per-place maps ``map-change`` sees nothing either. What changes at every move
is the input: speeds, turning, spacing, the occupancy patches. The driver hands
the detector, at each window, a few numbers per example whose input window
ended there (:func:`scl_framework.features.input_summary.input_summary`: mean
speed, its spread, turn rate, nearest and mean neighbour distance, the grid
embedding's norm and first values), computed from tensors the predictor's
feature extractors already wrote.

Every ``check_s`` seconds the rows of the last ``recent_s`` seconds are compared
with the current task's rows before them (at most ``reference_s`` seconds of
them), column by column, with the two-sample Kolmogorov-Smirnov statistic ``D``
(``scipy.stats.ks_2samp``'s, computed for all columns in one sort): the largest
gap between the two empirical distribution functions, 0 for the same
distribution, 1 for disjoint ones. The
score is the mean of the ``top`` largest ``D`` among the columns that vary (a
column constant in both samples, such as the grid with no map, tells nothing and
is left out): a move shifts several columns at once, while a chance stretch
(three pedestrians meeting in a corner) shifts one or two. A boundary is
reported when the score has exceeded ``threshold`` at ``persist`` consecutive
checks. At a boundary, :meth:`InputShift.onset` says where the shift began: the split of the
task's rows (before it: the earlier rows; from it on: the later ones) with the largest score
weighted by ``sqrt(n m / (n + m))``, the Kolmogorov-Smirnov change-point estimate (unweighted, a
split that leaves a few seconds of unusual rows on the later side scored highest: onsets up to
22 s late on the tuning seeds, docs/boundaries.md), so that the driver ends the old task there and not at the
detection.

The KS p-values are not used: consecutive examples of one pedestrian overlap in
all but one step and move together, so the rows are far from independent and
the p-values would be tiny for any stretch of one place; ``D`` is an effect size
that does not grow with the sample. The defaults were chosen by measurement on
streams not used for the reported figures (docs/boundaries.md).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from scl_framework.learning.boundary import Observation


def ks_statistics(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[d] two-sample Kolmogorov-Smirnov statistics of the columns of ``a`` [n, d] and ``b`` [m, d]:
    ``scipy.stats.ks_2samp(a, b, axis=0).statistic``, all columns in one sort (scipy's axis form
    loops over the columns in Python: docs/performance.md)."""
    n, m = len(a), len(b)
    pooled = np.concatenate([a, b])
    order = np.argsort(pooled, axis=0, kind="stable")
    values = np.take_along_axis(pooled, order, axis=0)
    gap = np.abs(np.cumsum(np.where(order < n, 1.0 / n, -1.0 / m), axis=0))
    last_of_tie = np.ones_like(values, dtype=bool)
    last_of_tie[:-1] = values[1:] != values[:-1]  # the distribution functions are compared after each value
    return np.where(last_of_tie, gap, 0.0).max(axis=0)


class InputShift:
    """Shift of the input distribution between the task's windows and the recent ones (see module docstring)."""

    def __init__(self, recent_s: float = 25.0, reference_s: float = 120.0, min_reference_s: float = 40.0,
                 check_s: float = 1.0, threshold: float = 0.5, top: int = 3, persist: int = 3,
                 min_rows: int = 30) -> None:
        """``recent_s``: seconds of rows tested against the task's earlier rows (at most ``reference_s``
        seconds of them, at least ``min_reference_s``); ``threshold``: alarm level of the mean of the
        ``top`` largest per-column KS statistics; ``persist``: consecutive checks (every ``check_s``
        seconds) above it; ``min_rows``: fewest rows in either sample for a check."""
        for name, value in (("recent_s", recent_s), ("reference_s", reference_s), ("check_s", check_s)):
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value}")
        if not 0 < threshold <= 1:
            raise ValueError(f"threshold must be in (0, 1], got {threshold}")
        if top < 1 or persist < 1 or min_rows < 1 or min_reference_s < 0:
            raise ValueError("top, persist and min_rows must be >= 1 and min_reference_s >= 0")
        self.recent_s, self.reference_s = float(recent_s), float(reference_s)
        self.min_reference_s = float(min_reference_s)
        self.check_s, self.threshold, self.top = float(check_s), float(threshold), int(top)
        self.persist, self.min_rows = int(persist), int(min_rows)
        self.reset()

    def reset(self) -> None:
        self._times: list[np.ndarray] = []
        self._rows: list[np.ndarray] = []
        self._start: float | None = None
        self._last_check: float | None = None
        self._above = 0
        self.score = math.nan

    def observe(self, observation: Observation) -> bool:
        now = observation.time
        if self._start is None:
            self._start = self._last_check = now
        inputs = getattr(observation, "inputs", None)
        if inputs is not None and len(inputs):
            self._rows.append(np.asarray(inputs, dtype=np.float64))
            self._times.append(np.full(len(inputs), now))
        if now - self._last_check < self.check_s - 1e-9:
            return False
        self._last_check = now
        self._forget(now)
        self.score = self._score(now)
        self._above = self._above + 1 if self.score > self.threshold else 0
        return self._above >= self.persist

    def _forget(self, now: float) -> None:
        """Drop the rows older than the reference span (a long task keeps bounded state)."""
        keep_from = now - self.recent_s - self.reference_s
        while self._times and self._times[0][-1] <= keep_from:
            self._times.pop(0), self._rows.pop(0)

    def _score(self, now: float) -> float:
        if not self._rows or now - self._start < self.recent_s + self.min_reference_s - 1e-9:
            return math.nan
        times, rows = np.concatenate(self._times), np.concatenate(self._rows)
        recent = times > now - self.recent_s + 1e-9
        if recent.sum() < self.min_rows or (~recent).sum() < self.min_rows:
            return math.nan
        varying = rows.max(0) > rows.min(0)  # a column constant in both samples tells nothing
        if not varying.any():
            return 0.0
        statistic = ks_statistics(rows[~recent][:, varying], rows[recent][:, varying])
        return float(np.sort(statistic)[-self.top:].mean())

    def onset(self) -> float | None:
        """Where the shift just detected began: the time of the first row after the split of the kept rows
        that scores highest, the score times ``sqrt(n m / (n + m))`` for ``n`` rows before and ``m`` after
        (each side at least ``min_rows`` rows, the later side within the last ``recent_s`` seconds and
        the checks since the score first passed the threshold); None without a detection."""
        if self._above < self.persist:
            return None
        now = self._last_check
        times, rows = np.concatenate(self._times), np.concatenate(self._rows)
        varying = rows.max(0) > rows.min(0)
        if not varying.any():
            return None
        rows = rows[:, varying]
        earliest = now - self.recent_s - (self._above - 1) * self.check_s
        best, at = -1.0, None
        for split in np.unique(times[times > earliest + 1e-9]):
            later = times >= split - 1e-9
            n, m = int((~later).sum()), int(later.sum())
            if n < self.min_rows or m < self.min_rows:
                continue
            statistic = float(np.sort(ks_statistics(rows[~later], rows[later]))[-self.top:].mean())
            score = math.sqrt(n * m / (n + m)) * statistic  # the KS test's scaling: a few late rows cannot win
            if score > best:
                best, at = score, float(split)
        return at

    def statistics(self) -> dict[str, float]:
        """The last score, for the run's signal and the figure (NaN before the first full check)."""
        return {"input_shift": self.score}

    def state_dict(self) -> dict[str, Any]:
        return {"times": list(self._times), "rows": list(self._rows), "start": self._start,
                "last_check": self._last_check, "above": self._above, "score": self.score}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._times, self._rows = list(state["times"]), list(state["rows"])
        self._start, self._last_check = state["start"], state["last_check"]
        self._above, self.score = state["above"], state["score"]
