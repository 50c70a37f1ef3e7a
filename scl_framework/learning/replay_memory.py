"""A replay memory for strategies: a constant-size store of examples on TorchRL's replay buffer.

``ReplayMemory(size, policy)`` is the memory of the built-in rehearsal
strategies and the one a strategy author uses:

- ``policy="reservoir"`` (ER, DER, DER++): every example offered is kept with
  probability size / seen (reservoir sampling over the whole stream);
- ``policy="random"`` (coreset, A-GEM, GEM): fill the free slots, then each
  ``add`` of M examples overwrites M distinct random slots (the paper's coreset update).

Examples are stored on the CPU with every key they come with (DER stores its
outputs under ``("pred", "vel")`` beside the example). Every random choice
(slots, samples) comes from one ``torch.Generator``, the memory's own or the
caller's; :meth:`ReplayMemory.state_dict` keeps the examples, the count of
examples seen and that generator's state as plain tensors and dicts, so that a
checkpoint round-trips it (``torch.load(weights_only=True)``).
"""
from __future__ import annotations

from typing import Any, Literal

import torch
from tensordict import TensorDict, TensorDictBase

from scl_framework.learning.buffers import contents, coreset_buffer, reservoir_buffer

Policy = Literal["reservoir", "random"]
_BUFFERS = {"reservoir": reservoir_buffer, "random": coreset_buffer}
_BOOKKEEPING = ("index", "_weight")
"""Keys TorchRL's buffers add to the data they hold or hand out: never part of an example."""


class ReplayMemory:
    """``size`` slots of examples, written by reservoir sampling or random replacement."""

    def __init__(self, size: int, policy: Policy = "reservoir", generator: torch.Generator | None = None,
                 seed: int = 0) -> None:
        if size < 1 or policy not in _BUFFERS:
            raise ValueError(f"a replay memory needs size >= 1 and policy in {sorted(_BUFFERS)}, "
                             f"got {size}, {policy!r}")
        self.size, self.policy = int(size), policy
        self.generator = generator if generator is not None else torch.Generator().manual_seed(seed)
        self.buffer = _BUFFERS[policy](self.size, self.generator)
        self._examples: TensorDict | None = None

    def __len__(self) -> int:
        return len(self.buffer)

    @property
    def seen(self) -> int:
        """Examples offered so far (written or, for a full reservoir, dropped)."""
        return self.buffer._writer._write_count

    def add(self, examples: TensorDictBase) -> None:
        """Offer ``examples`` [M] (copied to the CPU; ``random``: M <= size)."""
        if len(examples):
            self.buffer.extend(examples.exclude(*_BOOKKEEPING).detach().to("cpu").clone(recurse=False))
            self._examples = None

    def examples(self) -> TensorDict:
        """Everything stored [<= size], in slot order."""
        if self._examples is None:
            self._examples = contents(self.buffer)
        return self._examples

    def sample(self, count: int, device: torch.device | str | None = None) -> TensorDict:
        """``min(count, len(self))`` distinct stored examples drawn uniformly at random, on ``device``."""
        chosen = torch.randperm(len(self), generator=self.generator)[:count]
        picked = self.buffer.storage[chosen].exclude(*_BOOKKEEPING)
        return picked if device is None else picked.to(device)

    def state_dict(self) -> dict[str, Any]:
        return {"examples": self.examples().to_dict(), "seen": self.seen, "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Put back what :meth:`state_dict` returned (``seen`` may be missing: an older coreset's state)."""
        self.buffer = _BUFFERS[self.policy](self.size, self.generator)
        if state["examples"]:  # extending an empty buffer fills slots in order: the saved layout
            self.buffer.extend(TensorDict.from_dict(state["examples"], batch_dims=1))
        self.buffer._writer._write_count = int(state.get("seen", len(self.buffer)))
        self._examples = None
        if "generator" in state:
            self.generator.set_state(state["generator"])
