"""Streaming inference: one prediction per frame, recurrent state kept per tracked pedestrian.

:class:`StreamingPredictor` wraps a predictor for live use. For each frame it
computes the predictor's features for all pedestrians at once, gathers the
recurrent states of the ids seen before (new ids start from the predictor's
``initial_state``, zeros for an LSTM), runs one ``step`` and stores the new
states under the frame's ids. States of ids absent from the frame are
dropped: a track that ends and comes back starts afresh, as in aggregation.
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase

from scl_framework.features.extractor import extract
from scl_framework.core.frame import Frame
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
    def __call__(self, frame: Frame) -> torch.Tensor:
        obs = extract(frame, self.predictor.feature_extractors())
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
