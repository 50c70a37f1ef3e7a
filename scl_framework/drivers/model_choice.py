"""Which model serves: the adapted one, the pre-trained one or constant velocity, by their live errors.

A learner scores each candidate's predictions in hindsight on the same pedestrians
(:class:`~scl_framework.drivers.serving.Hindsight` live, the stream's examples in
``scl stream``) and hands the errors to :meth:`ModelChoice.update` window by window.
With ``serve="best"`` the candidate with the lowest mean error over the last ``window_s``
seconds serves, with hysteresis: a challenger replaces the incumbent only once its windowed
error has stayed more than ``margin`` (relative) below the incumbent's for ``hold_s`` seconds,
so that noise between near-equal candidates does not make the served model flap. A prediction is
scored 3 s after it is made, so in a new place the model serving at the move serves the first
3 s of predictions blind; where the learner can tell that the place changed (its occupancy map
changed by more than :data:`NEW_PLACE` since the last frame), :meth:`ModelChoice.new_place` drops
the old place's evidence and the pre-trained model serves until the new place's evidence picks
another: the adapted model learned the place left behind. With ``serve="adapted"`` (the paper's
protocol: the adapted model is what is scored) the adapted model always serves and the errors are
only kept (:attr:`ModelChoice.means`). docs/serving.md.
"""
from __future__ import annotations

from collections import deque
from typing import Any, Mapping

import numpy as np

CANDIDATES = ("adapted", "pretrained", "cv")
"""The models a learner can serve, in the order of the ``serving/model`` metric's codes."""
SERVE_MODES = ("adapted", "best")
WINDOW_S = 6.0
"""Seconds of scored predictions each candidate's error is averaged over."""
MARGIN = 0.1
"""How much lower (relative) a challenger's windowed error must be than the incumbent's."""
HOLD_S = 2.0
"""Seconds a challenger must stay that much better before it serves."""
NEW_PLACE = 0.5
"""A map change (Jaccard distance of occupied cells, :func:`~scl_framework.core.map_change.map_change`)
from one frame to the next above which the learner is in a new place."""


class ModelChoice:
    """``update(time, errors)`` per window; :attr:`served` is the model that serves now, :attr:`means`
    each candidate's windowed error (None: none scored in the window) and :attr:`switches` every
    change as ``{"time": s, "model": name}``, the first entry the initial model."""

    def __init__(self, serve: str = "best", window_s: float = WINDOW_S, margin: float = MARGIN,
                 hold_s: float = HOLD_S) -> None:
        if serve not in SERVE_MODES:
            raise ValueError(f"serve must be one of {', '.join(SERVE_MODES)}, got {serve!r}")
        self.serve, self.window_s, self.margin, self.hold_s = serve, window_s, margin, hold_s
        self.served = "adapted"
        self.means: dict[str, float | None] = dict.fromkeys(CANDIDATES)
        self.switches: list[dict[str, float | str]] = []
        self._window: deque[tuple[float, dict[str, tuple[float, int]]]] = deque()
        self._since: float | None = None  # since when some challenger has been better by the margin

    def update(self, time: float, errors: Mapping[str, np.ndarray]) -> dict[str, float | str] | None:
        """Add one window's per-prediction errors by candidate (the same predictions scored for
        each); returns the new entry of :attr:`switches` if the served model changed (or this is
        the first window), else None."""
        self._window.append((time, {name: (float(np.sum(e)), len(e)) for name, e in errors.items() if len(e)}))
        while self._window[0][0] <= time - self.window_s:
            self._window.popleft()
        self.means = self._means()  # a new dict: a reader in another thread sees one window's whole
        if not self.switches:
            return self._switch(time, self.served)
        if self.serve != "best":
            return None
        means = {name: value for name, value in self.means.items() if value is not None}
        best = min(means, key=means.get, default=None)
        incumbent = means.get(self.served)
        if best is None or incumbent is None or means[best] >= (1 - self.margin) * incumbent:
            self._since = None
            return None
        self._since = time if self._since is None else self._since  # two near-equal challengers share the hold
        return self._switch(time, best) if time - self._since >= self.hold_s - 1e-9 else None

    def new_place(self, time: float) -> dict[str, float | str] | None:
        """The learner entered another place: forget the evidence of the last one and, with
        ``serve="best"``, serve the pre-trained model (the new entry of :attr:`switches`, if it changed)."""
        self._window.clear()
        self.means, self._since = self._means(), None
        if self.serve != "best" or self.served == "pretrained" or not self.switches:
            return None
        return self._switch(time, "pretrained")

    def _means(self) -> dict[str, float | None]:
        sums = {name: [0.0, 0] for name in CANDIDATES}
        for _, scores in self._window:
            for name, (total, n) in scores.items():
                sums[name][0] += total
                sums[name][1] += n
        return {name: (total / n if n else None) for name, (total, n) in sums.items()}

    def state_dict(self) -> dict[str, Any]:
        return {"served": self.served, "switches": [dict(s) for s in self.switches],
                "window": [[t, {k: list(v) for k, v in scores.items()}] for t, scores in self._window],
                "since": self._since}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Continue a saved choice (``window`` and ``since`` optional: a live learner restarts with the
        served model and its switches, and fresh evidence)."""
        self.served, self.switches = state["served"], [dict(s) for s in state["switches"]]
        self._window = deque((t, {k: tuple(v) for k, v in scores.items()}) for t, scores in state.get("window", []))
        self._since = state.get("since")
        self.means = self._means()

    def _switch(self, time: float, name: str) -> dict[str, float | str]:
        self.served, self._since = name, None
        self.switches.append({"time": round(float(time), 6), "model": name})
        return self.switches[-1]
