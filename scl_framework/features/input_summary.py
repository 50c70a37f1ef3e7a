"""A few numbers per example that describe what the predictor sees: the inputs an input-shift test compares.

Computed from the example's input window only (``obs``: ``t_tbptt`` steps), never
from its targets, so they are known ``t_pred`` seconds before the example's error:

=====================  ===========================================================
column                 what
=====================  ===========================================================
``speed``              mean speed over the window (m/s)
``speed_std``          its standard deviation within the window (m/s)
``turn``               mean absolute heading change (rad/s) over steps faster than
                       0.2 m/s (0 if none)
``nearest``            distance to the nearest other pedestrian at the last step
                       (m; ``NEUTRAL_DISTANCE`` when alone), when ``("obs", "social")``
                       is there
``crowd``              mean distance to the n nearest at the last step (m), idem
``grid_norm``          norm of the occupancy-patch embedding at the last step, when
                       ``("obs", "grid")`` is there (constant with no map)
``grid_<i>``           the embedding's first ``grid_dims`` values at the last step
=====================  ===========================================================

Cheap: a handful of vectorised reductions over tensors the predictor's feature
extractors already wrote.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch

from scl_framework.core import schema
from scl_framework.core.frame import DT

GRID, SOCIAL = schema.OBS_GRID, schema.OBS_SOCIAL
MOVING = 0.2
"""Speed (m/s) below which a step's heading is noise and is left out of ``turn``."""


def input_columns(examples: Any, grid_dims: int = 8) -> list[str]:
    """The column names :func:`input_summary` gives for ``examples`` (depends on the keys present)."""
    keys = set(examples.keys(include_nested=True))
    names = ["speed", "speed_std", "turn"]
    if SOCIAL in keys:
        names += ["nearest", "crowd"]
    if GRID in keys:
        width = examples.get(GRID).shape[-1]
        names += ["grid_norm", *[f"grid_{i}" for i in range(min(grid_dims, width))]]
    return names


def input_summary(examples: Any, grid_dims: int = 8) -> np.ndarray:
    """[N, len(input_columns)] float64: the columns above, one row per example of ``examples`` [N]."""
    if not len(examples):
        return np.zeros((0, len(input_columns(examples, grid_dims))))
    keys = set(examples.keys(include_nested=True))
    vel = examples.get(schema.OBS_VEL).double()  # [N, T, 2]
    speed = torch.linalg.vector_norm(vel, dim=-1)
    angle = torch.atan2(vel[..., 1], vel[..., 0])
    turn = torch.remainder(angle[:, 1:] - angle[:, :-1] + torch.pi, 2 * torch.pi) - torch.pi
    moving = (speed[:, 1:] > MOVING) & (speed[:, :-1] > MOVING)
    count = moving.sum(1)
    turn_rate = torch.where(count > 0, (turn.abs() * moving).sum(1) / count.clamp(min=1), 0.0) / DT
    columns = [speed.mean(1), speed.std(1, correction=0), turn_rate]
    if SOCIAL in keys:
        last = examples.get(SOCIAL)[:, -1].double()  # [N, n, 4]
        distance = torch.linalg.vector_norm(last[..., :2], dim=-1)
        columns += [distance[:, 0], distance.mean(1)]
    if GRID in keys:
        grid = examples.get(GRID)[:, -1].double()
        columns += [torch.linalg.vector_norm(grid, dim=-1), *grid[:, :grid_dims].unbind(-1)]
    return torch.stack(columns, 1).numpy()
