"""Reproduction budgets: how much data, training and evaluation each cell gets.

``paper`` is the paper's setting (T = 200 s per task, 100 validation examples
per environment, every example of a track (stride 1), the authors' driver's
250 optimiser steps per task, evaluated every 50). EWC's importances, the mean
of per-example squared gradients over the task's ~5,800 examples, are estimated
on 1,000 of them drawn at random (seeded): over all of them they would cost as
much as the rest of the cell (docs/performance.md), for an estimate of a mean
over windows that overlap 29 steps in 30.

``quick`` is what fits in 10 minutes on 2 cores for 4 orders x 8 methods x 2
seeds (168 adaptations of the learned methods plus 8 CV cells): Adam steps of
the full model dominate (docs/performance.md), so the training steps per task
are the lever; shorter tasks and a larger stride cut simulation, aggregation,
EWC importances and the offline method's joint data, fewer validation examples
cut evaluation; the paper's learning rate is kept. 15 steps per task are
enough for Vanilla to forget and SCL not to, but not for the model to improve
on the task it learns (docs/reproduction.md).
"""
from __future__ import annotations

from typing import Any

PROFILES: dict[str, dict[str, Any]] = {
    "paper": {"budget": "paper", "task_length": 200.0, "val_size": 100, "stride": 1,
              "strategy_options": {"ewc": {"fisher_examples": 1000}}},
    "quick": {"budget": "quick", "task_length": 30.0, "val_size": 30, "stride": 6,
              "environment_options": {"val_duration": 60.0},
              "train": {"steps": 15, "eval_every": 8}},
}
"""``environment_options.val_duration``: the validation stream's length (default: T); the quick
profile's short tasks would otherwise leave fewer than ``val_size`` non-overlapping windows."""
