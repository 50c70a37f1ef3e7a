"""Reproduction budgets: how much data, training and evaluation each cell gets.

``paper`` is the paper's setting (T = 200 s per task, 100 validation examples
per environment, every example of a track (stride 1), the authors' driver's
250 optimiser steps of batch 20 per task with its optimiser, Adam at lr 1e-3
without weight decay (``TrainConfig``'s defaults), evaluated every 50 on the
validation sets seen so far, as the authors' driver did; the matrix after each
task covers every set).
EWC's importances, the mean of per-example squared gradients over the task's
~5,800 examples, are estimated on 300 of them drawn at random (seeded), and not
after the sequence's last task, which no later task uses: over all examples they
would cost as much as the rest of the cell, and on 1,000 (the budget until
2026-12-20) a third of the cell's training time, for an estimate of a mean over
windows that overlap 29 steps in 30 whose noise 1,000 hardly reduces
(docs/performance.md, "The paper-budget cell").

``quick`` is the smallest budget whose numbers still tell the paper's story:
every learned method ends the first task below the pre-trained model's error
and below constant velocity's, and Vanilla then forgets more than SCL (a
profile exists only if its numbers show learning; 15 steps per task, the
earlier quick profile, did not: the error on the task being learned rose).
Adam steps of the full model dominate a cell (docs/performance.md), so the
training steps per task are the lever: 100 steps of batch 20 on 60 s of each
environment (every third window), 60 validation windows from a separate 60 s
stream, EWC importances on 500 examples; the optimiser is the paper profile's.
``scl demo`` runs it on one order (square -> obstacle -> hall) and one seed. Its cells' budget is
``reproduce-quick`` (:data:`~scl_framework.core.config.BUDGETS`), not ``scl run``'s ``quick`` (50 steps
on 200 s tasks): ``scl run --budget reproduce-quick`` learns one such cell.
"""
from __future__ import annotations

from typing import Any

PROFILES: dict[str, dict[str, Any]] = {
    "paper": {"budget": "paper", "task_length": 200.0, "val_size": 100, "stride": 1,
              "train": {"eval_sets": "seen"},
              "strategy_options": {"ewc": {"fisher_examples": 300, "last_task": False}}},
    "quick": {"budget": "reproduce-quick", "task_length": 60.0, "val_size": 60, "stride": 3,
              "environment_options": {"val_duration": 60.0},
              "train": {"steps": 100, "eval_every": 25}, "strategy_options": {"ewc": {"fisher_examples": 500, "last_task": False}}},
}
"""``environment_options.val_duration``: the validation stream's length (default: T); the quick
profile's short tasks would otherwise leave fewer than ``val_size`` non-overlapping windows."""
