"""What a strategy is: the protocol every registered strategy satisfies.

A strategy (EWC, coreset, SI, A-GEM, ...) is a plain object registered in the
run's plugin manager. Its behaviour is the hook methods it implements, the
``scl_*`` methods of :mod:`scl_framework.learning.hookspecs` (only the hooks it
needs, with only the arguments it needs: ``scl_train_data`` for rehearsal,
``scl_loss_penalty`` for a regulariser, ``scl_before_step`` for a gradient
projection, ``scl_after_task`` for consolidation at the task boundary, ...).
Hook methods differ from strategy to strategy, so the protocol does not list
them; what every strategy has in common is its state, which the drivers keep
in checkpoints (:class:`~scl_framework.drivers.session.Session`):

- :meth:`Strategy.state_dict` returns everything the strategy has learned or
  remembered so far (importances, anchors, memories, the state of its random
  generator), as a plain nested structure of tensors, TensorDicts, numbers,
  strings, lists and dicts (what :mod:`scl_framework.core.checkpoint_io` writes and
  reads back without executing code). Its constructor options are not part of it:
  a checkpoint is only loaded into a strategy built with the same options.
- :meth:`Strategy.load_state_dict` puts that state back into a freshly built
  strategy, so that a resumed run goes on exactly as the uninterrupted one.

A strategy that keeps nothing (vanilla) returns ``{}`` and ignores the state.
A named combination (``composed_of = "ewc+coreset"``) is expanded into its
parts before anything is built and needs neither method.
"""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class Strategy(Protocol):
    """Hook methods as in :mod:`scl_framework.learning.hookspecs`, plus its state for checkpoints."""

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint keeps of this strategy: everything it learned or remembered so far."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (into a strategy built with the same options)."""
        ...
