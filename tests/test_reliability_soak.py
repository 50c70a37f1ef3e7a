"""Bounded memory: 50 tasks of online EWC + coreset through the live API keep resident memory flat."""
from __future__ import annotations

import gc
from pathlib import Path

import numpy as np
import pytest

from scl_framework.core.frame import DT
from scl_framework.drivers.online_learner import OnlineLearner
from scl_framework.sources.environment import build_environment
from scl_framework.core.config import RunConfig
from scl_framework.learning.trainer import TrainConfig

pytestmark = pytest.mark.slow  # every test here takes >= ~3 s: deselected by default

TASKS, TASK_S = 50, 8.0
TOLERANCE_MB = 15.0
"""Allowed growth of resident memory from task 10 to task 50 (one task's examples are ~0.1 MB; a leak of
one of them per task would be ~4 MB, a leak of one model copy per task ~2 MB: the tolerance is for the
allocator's noise; measured: +0.1 MB on this machine)."""


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_fifty_tasks_of_online_ewc_and_coreset_keep_memory_flat(tmp_path):
    frames = build_environment("synthetic", agents=3, seed=0).frames(TASKS * TASK_S + 1)
    config = RunConfig(predictor="lstm", strategy="ewc+coreset", predictor_options={"hidden": 8}, task_length=TASK_S,
                       strategy_options={"ewc": {"mode": "online", "lam": 1.0}, "coreset": {"size": 30, "update": 10}},
                       train=TrainConfig(steps=3, eval_every=0), plugins=[])
    learner = OnlineLearner(config, checkpoint=tmp_path / "soak.pt")
    memory = {}
    with learner:
        for index, frame in enumerate(frames):
            learner.observe(frame)
            if index % round(TASK_S / DT) == 0:  # this frame closed a task: its adaptation is on
                learner.wait()  # a robot streams in real time: each adaptation ends within its T
                gc.collect()
                memory[learner.tasks_learned] = rss_mb()
    assert learner.tasks_learned == TASKS and learner.stats["rollbacks"] == 0
    growth = memory[TASKS] - memory[10]
    print(f"resident memory: task 10 {memory[10]:.1f} MB, task {TASKS} {memory[TASKS]:.1f} MB, growth {growth:+.1f} MB")
    assert growth < TOLERANCE_MB, {k: round(v, 1) for k, v in memory.items()}
    late = np.array([memory[k] for k in range(30, TASKS + 1)])
    assert np.polyfit(np.arange(len(late)), late, 1)[0] < 0.2  # MB per task: no steady climb
