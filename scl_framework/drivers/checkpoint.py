"""The one checkpoint format: every registered stateful part of a run, and the driver's position.

As TorchRL's trainer folds its registered modules into one ``state_dict``, a
:class:`StatefulParts` folds named parts (anything with ``state_dict`` /
``load_state_dict``: the model, the optimiser, the strategies, a weight
average, a boundary detector, the RNGs) into one. Every driver writes it
with :func:`write` and reads it back with :func:`read` (a plain nested
structure, see :mod:`scl_framework.core.checkpoint_io`)::

    {"format": "scl-session", "version": 3,
     "driver": "sequence" | "task-free" | "online" | "pretrain",   # who wrote it
     "model_key": str,          # what the model and strategy states fit
     "fingerprint": str,        # what the driver's run is (config and data)
     "parts": {name: state},    # every registered part
     "tasks_learned": int,      # the stream position, in tasks (epochs for pre-training)
     "run_info": {...},         # what plugins returned at the run's start
     "progress": {...}}         # the driver's own position in its stream

A driver continues its own checkpoints of the same fingerprint; the live
learner also starts from a ``sequence`` or ``task-free`` checkpoint of the same
model key (a model adapted on recordings, then deployed).
"""
from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from scl_framework.core import checkpoint_io
from scl_framework.core.errors import UserError

FORMAT, VERSION = "scl-session", 3
DRIVERS = ("sequence", "task-free", "online", "pretrain")
CONTINUES = {"online": ("online", "sequence", "task-free")}
"""Which drivers' checkpoints a driver may start from (by default: only its own)."""


class StatefulParts:
    """Named stateful parts, saved and restored as one state (see module docstring)."""

    def __init__(self) -> None:
        self._parts: dict[str, Any] = {}
        self._own: set[str] = set()

    def register(self, name: str, part: Any, own: bool = False) -> Any:
        """Add ``part`` (with ``state_dict()`` and ``load_state_dict(state)``) under ``name``; returns it.
        ``own``: restored only from a checkpoint of the same driver (e.g. the live learner's detector
        is not a stream's)."""
        if not (callable(getattr(part, "state_dict", None)) and callable(getattr(part, "load_state_dict", None))):
            raise TypeError(f"stateful part '{name}' has no state_dict() / load_state_dict()")
        self._parts[name] = part
        if own:
            self._own.add(name)
        return part

    def __contains__(self, name: str) -> bool:
        return name in self._parts

    def state_dict(self) -> dict[str, Any]:
        return {name: part.state_dict() for name, part in self._parts.items()}

    def load_state_dict(self, state: Mapping[str, Any], path: str | Path = "checkpoint", same_driver: bool = True
                        ) -> None:
        """Restore every part (those registered ``own`` only from the same driver's checkpoint)."""
        wanted = [name for name in self._parts if same_driver or name not in self._own]
        missing = [name for name in wanted if name not in state]
        if missing:
            raise UserError(f"{path}: checkpoint has no state for '{missing[0]}'; start without it")
        for name in wanted:
            self._parts[name].load_state_dict(state[name])


class Part:
    """A stateful part made of two functions (for state that lives in plain attributes)."""

    def __init__(self, get: Callable[[], Any], set: Callable[[Any], None]) -> None:
        self.state_dict, self.load_state_dict = get, set


class PartList:
    """Several parts saved as a list (the strategies of a combination)."""

    def __init__(self, parts: list[Any]) -> None:
        self.parts = parts

    def state_dict(self) -> list[Any]:
        return [part.state_dict() for part in self.parts]

    def load_state_dict(self, state: list[Any]) -> None:
        if len(state) != len(self.parts):
            raise UserError(f"checkpoint has {len(state)} strategy states, the run has {len(self.parts)} strategies")
        for part, saved in zip(self.parts, state):
            part.load_state_dict(saved)


class RngState:
    """The random generators a run draws from: torch's global one, its own, numpy's and Python's."""

    def __init__(self, generator: torch.Generator) -> None:
        self.generator = generator

    def state_dict(self) -> dict[str, Any]:
        kind, keys, pos, has_gauss, cached = np.random.get_state()
        return {"torch": torch.get_rng_state(), "generator": self.generator.get_state(),
                "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(cached)],
                "python": json.dumps(random.getstate())}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        torch.set_rng_state(state["torch"])
        self.generator.set_state(state["generator"])
        kind, keys, pos, has_gauss, cached = state["numpy"]
        np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
        version, internal, gauss = json.loads(state["python"])
        random.setstate((version, tuple(internal), gauss))


def write(path: str | Path, driver: str, model_key: str, fingerprint: str, parts: StatefulParts,
          tasks_learned: int, progress: Mapping[str, Any], run_info: Mapping[str, Any] | None = None) -> Path:
    """Write every part and the driver's position to ``path`` (atomically)."""
    assert driver in DRIVERS, driver
    return checkpoint_io.save_atomic({
        "format": FORMAT, "version": VERSION, "driver": driver, "model_key": model_key,
        "fingerprint": fingerprint, "parts": parts.state_dict(), "tasks_learned": tasks_learned,
        "run_info": dict(run_info or {}), "progress": dict(progress)}, path)


def read(path: str | Path | None, driver: str, model_key: str, fingerprint: str | None = None,
         ) -> dict[str, Any] | None:
    """The checkpoint at ``path`` that ``driver`` may continue (None where there is none), checked
    but not yet loaded. ``fingerprint``: the run it must belong to (None: any run of ``model_key``)."""
    if path is None or not Path(path).is_file():
        return None
    state = checkpoint_io.load(path)
    if state.get("format") != FORMAT or state.get("version") != VERSION:
        raise UserError(f"{path}: not a checkpoint of this version of scl-framework (format "
                        f"{state.get('format', 'unknown')} {state.get('version', '?')}); start without it")
    written_by = state["driver"]
    if written_by not in CONTINUES.get(driver, (driver,)):
        if written_by == "online":
            raise UserError(f"{path}: a checkpoint of the live learner (OnlineLearner) has no task sequence to "
                            "continue; start the run without --resume, or load it with OnlineLearner")
        raise UserError(f"{path}: a checkpoint of the {written_by} driver, not of this {driver} run; "
                        "start without --resume")
    if state["model_key"] != model_key:
        raise UserError(f"{path}: checkpoint of another predictor or strategy; remove it or start without it")
    if fingerprint is not None and state["fingerprint"] != fingerprint:
        another = "pre-training configuration" if driver == "pretrain" else "configuration"
        raise UserError(f"{path}: checkpoint of another {another}; remove it or run without --resume")
    return state
