"""A cache of aggregated examples, so the same data is not simulated and aggregated twice.

A reproduction runs many methods and task orders on the same (environment,
seed) data; simulating and aggregating it is a large share of a cell's time.
The key names everything the examples depend on (the task's data identity,
the split, the predictor's features, the window, the stride or validation
draw); the task index stored in the examples is not part of it and is set on
retrieval, so one cached task serves every position in every order.

Entries live in memory or, given a ``directory``, on disk (written atomically,
as plain tensors read back with ``weights_only=True``: a cache file never runs
code), so worker processes of one reproduction share them and none holds them all.
"""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict

from scl_framework.core import schema
from scl_framework.core.atomic import save_torch

Examples = tuple[TensorDict, dict[str, int]]


class ExampleCache:
    """``get(key, task_index, build)``: cached ``build()`` (examples, stats), relabelled to ``task_index``."""

    def __init__(self, directory: str | Path | None = None) -> None:
        self.directory = Path(directory) if directory is not None else None
        self._memory: dict[str, Examples] = {}
        self.hits = 0
        self.misses = 0

    def get(self, key: str, task_index: int, build: Callable[[], Examples]) -> Examples:
        digest = hashlib.sha256(key.encode()).hexdigest()[:32]
        entry = self._load(digest)
        if entry is None:
            self.misses += 1
            entry = build()
            self._store(digest, entry)
        else:
            self.hits += 1
        examples, stats = entry
        examples = examples.clone(recurse=False)
        if len(examples):
            examples.set(schema.META_TASK, torch.full((len(examples),), task_index, dtype=torch.int64))
        return examples, dict(stats)

    def _load(self, digest: str) -> Examples | None:
        if self.directory is None:
            return self._memory.get(digest)
        path = self.directory / f"{digest}.pt"
        if not path.is_file():
            return None
        entry = torch.load(path, weights_only=True)
        return TensorDict(entry["examples"], batch_size=[entry["size"]]), entry["stats"]

    def _store(self, digest: str, entry: Examples) -> None:
        if self.directory is None:
            self._memory[digest] = entry
            return
        examples, stats = entry
        save_torch({"examples": examples.to_dict(), "size": len(examples), "stats": dict(stats)},
                   self.directory / f"{digest}.pt")
