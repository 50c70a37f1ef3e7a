"""TensorDict replay buffers for task data and for rehearsal memories.

Both are torchrl ``TensorDictReplayBuffer`` s over a ``LazyTensorStorage``:

- :func:`task_buffer` holds one task's examples (or the task data joined with
  rehearsal data) and yields epochs of shuffled mini-batches;
- :func:`coreset_buffer` is a constant-size memory of N slots written by a
  :class:`RandomReplacementWriter`: it fills up, then each ``extend`` of M
  examples overwrites M distinct slots chosen uniformly at random (the paper's
  coreset update). torchrl ships no such writer;
- :func:`reservoir_buffer` is a constant-size memory written by a
  :class:`ReservoirWriter`: reservoir sampling (Vitter 1985), a uniform sample of
  every example ever offered to it, the memory of ER and DER.

:class:`~scl_framework.learning.replay_memory.ReplayMemory` wraps the last two
for strategies (adding, sampling, ``state_dict``).
"""
from __future__ import annotations

import logging
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.data.replay_buffers.writers import Writer

logging.getLogger("torchrl").setLevel(logging.WARNING)  # torchrl logs every storage allocation at INFO


class RandomReplacementWriter(Writer):
    """Fill the storage in order; once full, overwrite distinct uniformly random slots.

    An ``extend`` of M <= N examples into a full storage of N slots replaces M
    different slots, so every stored example survives one update with
    probability 1 - M / N. One ``extend`` may write at most N examples (draw
    them at random first: a coreset keeps a random subset of a task).
    """

    def __init__(self, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self._generator = generator
        self._write_count = 0

    def _size(self) -> int:
        return len(self._storage)

    def _capacity(self) -> int:
        return self._storage.max_size

    def _slots_for(self, count: int) -> torch.Tensor:
        size, capacity = self._size(), self._capacity()
        free = min(capacity - size, count)
        fill = torch.arange(size, size + free)
        replaced = count - free
        if replaced == 0:
            return fill
        occupied = torch.randperm(size, generator=self._generator)[:replaced]
        return torch.cat([fill, occupied])

    def add(self, data: Any) -> int:
        return int(self.extend(data.unsqueeze(0) if isinstance(data, TensorDictBase) else [data])[0])

    def extend(self, data: TensorDictBase) -> torch.Tensor:
        count = len(data)
        if count == 0:
            return torch.zeros(0, dtype=torch.long)
        if count > self._capacity():
            raise ValueError(f"cannot write {count} examples into a memory of {self._capacity()} slots at once")
        index = self._slots_for(count)
        self._storage.set(index, data)
        self._write_count += count
        return index

    def _empty(self, empty_write_count: bool = True) -> None:
        if empty_write_count:
            self._write_count = 0

    def state_dict(self) -> dict[str, Any]:
        state = {"write_count": self._write_count}
        if self._generator is not None:
            state["generator"] = self._generator.get_state()
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._write_count = int(state_dict["write_count"])
        if self._generator is not None and "generator" in state_dict:
            self._generator.set_state(state_dict["generator"])

    def dumps(self, path):  # pragma: no cover - torchrl's on-disk checkpointing is not used here
        raise NotImplementedError("save the replay buffer's state_dict() instead")

    def loads(self, path):  # pragma: no cover
        raise NotImplementedError("load the replay buffer's state_dict() instead")


class ReservoirWriter(RandomReplacementWriter):
    """Reservoir sampling: the n-th example offered (counting from 0) takes a free slot while there is
    one, else slot j ~ U{0..n} if j < N, else it is dropped. After any number of offers every example
    seen is in the memory with the same probability N / seen.

    ``extend`` returns one index per offered example, -1 for a dropped one; where two examples of one
    ``extend`` draw the same slot, the later one is kept (as if they were offered one at a time)."""

    def extend(self, data: TensorDictBase) -> torch.Tensor:
        count = len(data)
        if count == 0:
            return torch.zeros(0, dtype=torch.long)
        capacity = self._capacity()
        seen = self._write_count + torch.arange(count)
        draw = (torch.rand(count, generator=self._generator, dtype=torch.float64) * (seen + 1)).long()
        slots = torch.where(seen < capacity, seen, draw)
        last: dict[int, int] = {}
        for position, slot in enumerate(slots.tolist()):
            if slot < capacity:
                last[slot] = position
        self._write_count += count
        index = torch.full((count,), -1, dtype=torch.long)
        if last:
            written, positions = torch.tensor(list(last)), torch.tensor(list(last.values()))
            self._storage.set(written, data[positions])
            index[positions] = written
        return index


def task_buffer(examples: TensorDictBase, batch_size: int, generator: torch.Generator | None = None
                ) -> TensorDictReplayBuffer:
    """A buffer holding ``examples`` whose iteration is one epoch of shuffled batches."""
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(max(1, len(examples))),
        sampler=SamplerWithoutReplacement(drop_last=False, shuffle=True),
        batch_size=batch_size,
        generator=generator,
    )
    if len(examples):
        buffer.extend(examples)
    return buffer


def coreset_buffer(size: int, generator: torch.Generator | None = None) -> TensorDictReplayBuffer:
    """A constant-size memory of ``size`` slots updated by random replacement."""
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(size),
        writer=RandomReplacementWriter(generator),
        batch_size=size,
    )


def reservoir_buffer(size: int, generator: torch.Generator | None = None) -> TensorDictReplayBuffer:
    """A constant-size memory of ``size`` slots holding a uniform sample of everything offered to it."""
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(size),
        writer=ReservoirWriter(generator),
        batch_size=size,
    )


def contents(buffer: TensorDictReplayBuffer) -> TensorDict:
    """Every example stored in ``buffer``, without the buffer's bookkeeping keys."""
    n = len(buffer)
    if n == 0:
        return TensorDict({}, batch_size=[0])
    data = buffer.storage[:n]
    return data.exclude("index", "_weight") if isinstance(data, TensorDictBase) else data
