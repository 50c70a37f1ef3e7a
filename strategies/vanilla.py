"""Vanilla: plain gradient descent on the task data, nothing against forgetting.

It implements no hook at all: the trainer's loop alone is the method. It is
the baseline that shows catastrophic forgetting.
"""
from __future__ import annotations


class Vanilla:
    """Fine-tune on each new task's aggregated data."""

    def state_dict(self) -> dict:
        """Vanilla keeps no state."""
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Nothing to restore."""
