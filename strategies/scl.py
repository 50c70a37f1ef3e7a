"""SCL: the paper's model adaptation, EWC + coreset rehearsal (its Algorithm 1).

Each task is learned on its data joined with the coreset, under the EWC
penalty of all earlier tasks; at the task boundary EWC stores the task's
Fisher importances and weights, and the coreset takes M of its examples. The
method is exactly the composition of the two parts, so it has no code: the
plugin manager expands ``composed_of`` and registers ``ewc`` and ``coreset``
side by side (options go to the parts: ``{"ewc": {...}, "coreset": {...}}``).
"""
from __future__ import annotations


class SCL:
    """Self-supervised continual learning's adaptation: ``ewc`` + ``coreset``."""

    composed_of = "ewc+coreset"
