"""Streaming inference: one prediction per frame, recurrent state kept per tracked pedestrian.

:class:`StreamingPredictor` wraps a predictor for live use. For each frame it
computes the predictor's features for all pedestrians at once, gathers the
recurrent states of the ids seen before (new ids start from the predictor's
``initial_state``, zeros for an LSTM), runs one ``step`` and stores the new
states under the frame's ids. States of ids absent from the frame are
dropped: a track that ends and comes back starts afresh, as in aggregation.

What is served is also scored, in hindsight: :class:`Hindsight` keeps the
predictions of the last frames and scores each against the positions seen
during its horizon (the live learner's detector signal, the Foxglove scene's
live error). :func:`frozen_copy` is the model that serves while another learns.
"""
from __future__ import annotations

import copy
from collections import deque
from typing import Mapping

import numpy as np
import torch
from tensordict import TensorDictBase

from scl_framework.features.extractor import extract
from scl_framework.core.frame import DT, Frame
from scl_framework.learning.predictor import Predictor


class StreamingPredictor:
    """``StreamingPredictor(predictor)(frame) -> [n, H, 2]`` predicted world velocities."""

    def __init__(self, predictor: Predictor) -> None:
        self.predictor = predictor
        self._ids = np.zeros(0, np.int64)
        self._state: TensorDictBase | None = None

    @property
    def tracked_ids(self) -> np.ndarray:
        """The ids whose states are kept (those of the last frame)."""
        return self._ids.copy()

    def reset(self) -> None:
        self._ids, self._state = np.zeros(0, np.int64), None

    @torch.no_grad()
    def __call__(self, frame: Frame, obs: TensorDictBase | None = None) -> torch.Tensor:
        """``obs``: the frame's features, if already extracted with the same feature extractors."""
        obs = extract(frame, self.predictor.feature_extractors()) if obs is None else obs
        state = self._states_for(frame.ids, obs)
        was_training = self.predictor.training
        if was_training:  # a recursive train()/eval() is not free (docs/performance.md): only when needed
            self.predictor.eval()
        pred, new_state = self.predictor.step(obs, state)
        if was_training:
            self.predictor.train()
        self._ids, self._state = frame.ids.copy(), new_state
        return pred

    def _states_for(self, ids: np.ndarray, obs: TensorDictBase) -> TensorDictBase | None:
        """The states of ``ids`` in their order: kept ones where known, ``initial_state`` elsewhere.

        The same ids in the same order as the last frame (a steady scene) take the kept
        states as they are instead of gathering them row by row (docs/performance.md).
        """
        state = self.predictor.initial_state(obs)
        if state is None or self._state is None or not len(self._ids):
            return state
        if np.array_equal(ids, self._ids) and set(state.keys()) == set(self._state.keys()):
            return self._state
        order = np.argsort(self._ids)
        slot = np.searchsorted(self._ids, ids, sorter=order).clip(max=len(self._ids) - 1)
        known = self._ids[order[slot]] == ids
        if known.any():
            state[torch.from_numpy(np.flatnonzero(known))] = self._state[torch.from_numpy(order[slot[known]])]
        return state


def future_positions(positions: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Positions [n, H, 2] at t + dt, ..., t + H dt from ``positions`` [n, 2] and velocities [n, H, 2]."""
    return positions[:, None, :] + np.cumsum(velocity, axis=1) * DT


def frozen_copy(model: torch.nn.Module) -> torch.nn.Module:
    """A frozen deep copy of ``model`` (eval mode, no gradients) that shares its feature extractors:
    they hold no trained parameters, and serving reuses the grid embeddings the aggregator computed
    for the same frame (:meth:`~scl_framework.features.grid.GridFeatures.embed`)."""
    shared = {id(e): e for e in model.feature_extractors()} if hasattr(model, "feature_extractors") else {}
    frozen = copy.deepcopy(model, shared).eval()
    for parameter in frozen.parameters():
        parameter.requires_grad_(False)
    return frozen


class Hindsight:
    """Predictions of the last ``horizon`` frames, scored once their future has been seen.

    Per frame, :meth:`score` first, then :meth:`add` of the frame's positions and named sets of
    predicted future positions by pedestrian id (e.g. the model's and constant velocity's)."""

    def __init__(self, horizon: int) -> None:
        self.horizon = horizon
        self._recent: deque[tuple[float, Mapping[int, np.ndarray], Mapping[str, Mapping]]] = deque()

    def clear(self) -> None:
        self._recent.clear()

    def score(self, now: float, positions: Mapping[int, np.ndarray]) -> dict[str, np.ndarray] | None:
        """Per set of predictions made ``horizon`` frames before ``now``: the ADE [n] of each pedestrian
        seen in every frame since (``positions``: now's); None before, or where the frames have a gap."""
        horizon = self.horizon
        if len(self._recent) < horizon:
            return None
        made_at, _, predicted = self._recent[-horizon]
        if abs(now - made_at - horizon * DT) > 0.5 * DT:
            return None
        seen = [entry[1] for entry in list(self._recent)[len(self._recent) - horizon + 1:]] + [positions]
        scores, paths, scored = {}, {}, {}  # each path built once; a set given twice (the served one) scored once
        for name, futures in predicted.items():
            if id(futures) not in scored:
                errors = []
                for agent, future in futures.items():
                    if agent not in paths:
                        path = [step.get(agent) for step in seen]
                        paths[agent] = np.stack(path) if all(p is not None for p in path) else None
                    if paths[agent] is not None:
                        error = np.linalg.norm(np.asarray(future[:horizon]) - paths[agent], axis=-1)
                        errors.append(float(error.mean()))
                scored[id(futures)] = np.asarray(errors, dtype=float)
            scores[name] = scored[id(futures)]
        return scores

    def add(self, time: float, positions: Mapping[int, np.ndarray], predictions: Mapping[str, Mapping]) -> None:
        self._recent.append((time, positions, predictions))
        while len(self._recent) > self.horizon + 1:
            self._recent.popleft()
