"""Checkpoints that survive ``kill -9``: atomic writes, loads that execute no code.

A checkpoint is a plain nested structure of tensors, numbers, strings, lists
and dicts (TensorDicts are stored as their plain dict and batch size, numpy
arrays as tensors, numpy scalars as Python numbers), written
with ``torch.save`` through :func:`scl_framework.core.atomic.write_atomic`: a
reader sees the old checkpoint or the new one, never half of one. Loading uses
``torch.load(weights_only=True)``, which refuses to unpickle arbitrary objects.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from scl_framework.core.atomic import save_torch
from scl_framework.core.errors import UserError

_TD = "__tensordict__"
_ND = "__ndarray__"


def to_plain(value: Any) -> Any:
    """Turn TensorDicts (at any depth) into plain dicts that ``weights_only`` loading accepts."""
    if isinstance(value, TensorDictBase):
        return {_TD: to_plain(value.to_dict()), "batch_size": list(value.batch_size)}
    if isinstance(value, np.ndarray):
        return {_ND: torch.from_numpy(np.ascontiguousarray(value).copy())}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(to_plain(v) for v in value)
    return value


def from_plain(value: Any) -> Any:
    """The inverse of :func:`to_plain`."""
    if isinstance(value, dict):
        if _TD in value:
            return TensorDict(from_plain(value[_TD]), batch_size=value["batch_size"])
        if _ND in value:
            return value[_ND].numpy()
        return {k: from_plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [from_plain(v) for v in value]
    if isinstance(value, tuple):
        return tuple(from_plain(v) for v in value)
    return value


def save_atomic(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` to ``path`` atomically (:func:`scl_framework.core.atomic.save_torch`)."""
    return save_torch(to_plain(state), path)


def load(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_atomic` (``weights_only=True``: no code runs)."""
    path = Path(path)
    try:
        return from_plain(torch.load(path, weights_only=True, map_location="cpu"))
    except FileNotFoundError:
        raise
    except Exception as exc:  # a foreign or damaged file
        raise UserError(f"{path}: not a readable checkpoint ({str(exc).splitlines()[0]})") from None


DEAD_LIMIT = 0.5
"""A checkpoint whose floating-point parameters are more than this share zero or subnormal is
dead: ``scl pretrain`` refuses to write it and loading warns."""


DEAD_WARN = 0.01
"""A run whose adapted model ends with more than this share of zero or subnormal parameters says
so (a pre-trained model here has none: its weights are decaying away under the online optimiser)."""


SHRUNK_FACTOR = 0.1
"""A parameter has *shrunk* when its magnitude ends a run below this fraction of its magnitude at the start."""


def dead_share_warning(share: float) -> str | None:
    """The one-line warning for a model that ends a run with ``share`` dead parameters (None: healthy)."""
    if share <= DEAD_WARN:
        return None
    return (f"warning: {share:.1%} of the model's parameters are zero or subnormal after adaptation (above "
            f"{DEAD_WARN:.0%}): they decayed away; use decoupled weight decay (train.decoupled_weight_decay = true)")


def float_weights(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A copy of the floating-point tensors of ``state_dict`` (the start of a run, for :func:`shrunk_share`)."""
    return {k: v.detach().clone() for k, v in state_dict.items() if torch.is_tensor(v) and v.is_floating_point()}


def shrunk_share(start: dict[str, torch.Tensor], end: dict[str, torch.Tensor]) -> float:
    """The share of the weight matrices' values (tensors of 2 or more dimensions) that ended below
    :data:`SHRUNK_FACTOR` of their starting magnitude: what a coupled L2 under Adam does to weights
    whose loss gradient is weak (they oscillate around zero at the step size, so :func:`dead_share`
    does not count them)."""
    shrunk = total = 0
    for key, before in start.items():
        after = end.get(key)
        if before.dim() < 2 or after is None or after.shape != before.shape:
            continue
        alive = before.abs() > 0
        shrunk += int((after.abs()[alive] < SHRUNK_FACTOR * before.abs()[alive]).sum())
        total += int(alive.sum())
    return shrunk / total if total else 0.0


def dead_share(state_dict: dict[str, torch.Tensor]) -> float:
    """The share of floating-point values in ``state_dict`` that are zero or subnormal (|x| below
    the smallest normal float): a network that learned nothing, or decayed to nothing."""
    dead = total = 0
    for tensor in state_dict.values():
        if torch.is_tensor(tensor) and tensor.is_floating_point():
            tiny = torch.finfo(tensor.dtype).tiny
            dead += int((tensor.abs() < tiny).sum())
            total += tensor.numel()
    return dead / total if total else 0.0


def warn_if_dead(path: str | Path, state_dict: dict[str, torch.Tensor]) -> None:
    """Warn (one line) when a loaded model is mostly zero or subnormal: it predicts whatever its
    architecture does with no weights (for a residual predictor: constant velocity)."""
    share = dead_share(state_dict)
    if share > DEAD_LIMIT:
        warnings.warn(f"{path}: {share:.0%} of the model's parameters are zero or subnormal: a dead network "
                      "(retrain it with `scl pretrain`)", stacklevel=3)
