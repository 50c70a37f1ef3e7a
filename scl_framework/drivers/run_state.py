"""Resumable runs: the state of a continual-learning sequence at a task boundary.

After every task, :func:`~scl_framework.drivers.sequence.run_sequence` hands its state to
a :class:`RunCheckpoint`: the model's parameters, each strategy's
``state_dict()`` (importances, anchors, path integrals, coreset), the RNG
states (torch global, the run's generator, numpy, python), the stream
position (the next task to learn), the trainer's step counter and everything
the run result is built from. The optimiser is not kept: the trainer creates a
fresh one per task, so at a task boundary it holds no state.

A run killed at any moment (also mid-adaptation) and resumed from its last
checkpoint learns the remaining tasks exactly as the uninterrupted run would:
no task is lost or learned twice, and the run result is the same (up to the
wall-clock timings). A checkpoint from another configuration is refused.
"""
from __future__ import annotations

import hashlib
import json
import random
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from scl_framework.core import checkpoint_io as checkpoint
from scl_framework.core.errors import UserError
from scl_framework.core.types import EvalResult

_NOT_CONFIG = ("tracking_uri", "experiment", "device")


def fingerprint(config_flat: dict[str, Any], extra: Any = None) -> str:
    """What a checkpoint belongs to: the configuration (less where results are logged) and ``extra``."""
    content = {k: v for k, v in config_flat.items() if k not in _NOT_CONFIG}
    return hashlib.sha256(json.dumps([content, extra], sort_keys=True, default=str).encode()).hexdigest()[:16]


def rng_state(generator: torch.Generator) -> dict[str, Any]:
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return {"torch": torch.get_rng_state(), "generator": generator.get_state(),
            "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(cached)],
            "python": json.dumps(random.getstate())}


def set_rng_state(state: dict[str, Any], generator: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    generator.set_state(state["generator"])
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    version, internal, gauss = json.loads(state["python"])
    random.setstate((version, tuple(internal), gauss))


class RunCheckpoint:
    """One run's checkpoint file; ``resume`` decides whether an existing one is continued."""

    def __init__(self, path: str | Path, resume: bool = False) -> None:
        self.path = Path(path)
        self.resume = resume

    def restore(self, fingerprint_: str) -> dict[str, Any] | None:
        """The saved state to continue from (None: start from the beginning)."""
        if not self.resume or not self.path.is_file():
            return None
        state = checkpoint.load(self.path)
        if state.get("fingerprint") != fingerprint_:
            raise UserError(f"{self.path}: checkpoint of another configuration; "
                            "remove it or run without --resume")
        state["after_task"] = [[EvalResult(r["ade"], r["fde"]) for r in row] for row in state["after_task"]]
        return state

    def save(self, fingerprint_: str, next_task: int, model: torch.nn.Module, strategies: Sequence[Any],
             generator: torch.Generator, trainer_step: int, after_task: list[list[EvalResult]],
             progress: dict[str, Any]) -> None:
        """Write the state after ``next_task - 1`` was learned (atomically)."""
        checkpoint.save_atomic({
            "version": 1,
            "fingerprint": fingerprint_,
            "next_task": next_task,
            "model": model.state_dict(),
            "strategies": [s.state_dict() if hasattr(s, "state_dict") else {} for s in strategies],
            "rng": rng_state(generator),
            "trainer_step": trainer_step,
            "after_task": [[{"ade": r.ade, "fde": r.fde} for r in row] for row in after_task],
            "progress": progress,
        }, self.path)


def load_strategies(strategies: Sequence[Any], states: Sequence[dict[str, Any]]) -> None:
    if len(states) != len(strategies):
        raise UserError(f"checkpoint has {len(states)} strategy states, the run has {len(strategies)} strategies")
    for strategy, state in zip(strategies, states):
        if hasattr(strategy, "load_state_dict"):
            strategy.load_state_dict(state)
