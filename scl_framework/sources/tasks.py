"""Tasks: a named training stream and a held-out validation stream of frames.

For simulated environments the validation stream is a separate simulation
(another seed), so validation examples are never trained on; the seeds depend
only on the environment name, the run seed and how often the environment
already appeared in the sequence, so every method (and every task order) sees
the same data for the same seed: comparisons are paired.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from scl_framework.core.frame import Frame
from scl_framework.sources.environment import build_environment, describe_environment


@dataclass(frozen=True)
class TaskSpec:
    """One task: where its training and validation frames come from."""

    name: str
    train_frames: Callable[[], Iterable[Frame]]
    val_frames: Callable[[], Iterable[Frame]]
    key: str | None = None
    """What the frames depend on (environment, options, seed, occurrence, durations): the key of
    :class:`~scl_framework.pipeline.example_cache.ExampleCache`; None: not cacheable."""
    val_stride: int | None = None
    """Steps between validation window starts, every window kept (recorded data: a finite held-out
    segment, where every window counts); None: non-overlapping windows drawn down to
    ``RunConfig.val_size`` (simulated data: another simulation is always at hand)."""
    environment: dict[str, Any] | None = None
    """Where the frames come from, for the run result's ``environments``: a simulated task's
    registered environment, the class behind the name and its options
    (:func:`~scl_framework.sources.environment.describe_environment`), a recorded one's files."""


def stream_seed(*parts: Any) -> int:
    """A stable 31-bit seed from any parts (``zlib.crc32``: the same in every process)."""
    return zlib.crc32(":".join(map(str, parts)).encode()) & 0x7FFFFFFF


def simulated_tasks(names: Sequence[str], seed: int, duration: float, agents: int | None = None,
                    val_duration: float | None = None, **env_options: Any) -> list[TaskSpec]:
    """Tasks streamed from registered environments (``--tasks square,obstacle,hall``)."""
    val_duration = duration if val_duration is None else val_duration
    tasks = []
    for index, name in enumerate(names):
        occurrence = list(names[:index]).count(name)
        kwargs = dict(env_options, agents=agents) if agents is not None else dict(env_options)
        described = describe_environment(name, **kwargs)  # fails early on an unknown name or bad option

        def frames(split: str, length: float, name=name, occurrence=occurrence, kwargs=kwargs):
            env = build_environment(name, seed=stream_seed(name, seed, occurrence, split), **kwargs)
            return env.frames(length)

        tasks.append(TaskSpec(
            name=name,
            train_frames=lambda f=frames: f("train", duration),
            val_frames=lambda f=frames: f("val", val_duration),
            key=f"{name}|{described['class']}|{sorted(kwargs.items())}|seed={seed}|occurrence={occurrence}"
                f"|T={duration}|Tv={val_duration}",
            environment=described,
        ))
    return tasks


def task_labels(tasks: Sequence[TaskSpec]) -> list[str]:
    """Unique labels of the tasks of a sequence (``hall``, ``hall-2`` for a repeated one)."""
    labels = []
    for index, task in enumerate(tasks):
        seen = [t.name for t in tasks[:index]].count(task.name)
        labels.append(task.name if seen == 0 else f"{task.name}-{seen + 1}")
    return labels
