"""``fixed``: a boundary every ``task_length`` seconds (the default detector)."""
from __future__ import annotations

from typing import Any

from scl_framework.learning.boundary import Observation


class Fixed:
    """A task ends when it has lasted ``task_length`` seconds of stream time (``--task-length``)."""

    def __init__(self, task_length: float = 200.0) -> None:
        if not task_length > 0:
            raise ValueError(f"task_length must be positive, got {task_length}")
        self.task_length = float(task_length)

    def observe(self, observation: Observation) -> bool:
        return observation.task_time >= self.task_length - 1e-6

    def reset(self) -> None:
        """Nothing to forget: the clock is the driver's ``task_time``."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass
