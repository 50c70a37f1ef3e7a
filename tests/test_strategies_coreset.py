"""Coreset rehearsal: constant size, every earlier task represented, rehearsed by the trainer, seeded."""
from __future__ import annotations

import torch
from tensordict import TensorDict

from scl_framework.core import schema
from scl_framework.learning.factories import plugin_manager
from scl_framework.core.types import TaskInfo
from scl_framework.strategies.coreset import Coreset
from scl_framework.learning.trainer import Trainer


def task(index: int, n: int) -> TensorDict:
    """n examples of task ``index``; ``("obs", "vel")`` identifies each example uniquely."""
    ids = torch.arange(n, dtype=torch.float32) + 1000 * index
    return TensorDict({schema.OBS_VEL: ids[:, None, None].expand(n, 2, 2).clone(),
                       schema.META_TASK: torch.full((n,), index)}, batch_size=[n])


def test_coreset_never_exceeds_n_and_keeps_every_earlier_task():
    coreset = Coreset(size=100, update=20, seed=3)
    sizes = [30, 500, 40, 25, 60, 80]
    for k, n in enumerate(sizes):
        data = task(k, n)
        coreset.scl_after_task(task_data=data)
        memory = coreset.examples()
        assert len(memory) <= 100
        assert set(memory.get(schema.META_TASK).tolist()) == set(range(k + 1))
        # stored examples are real examples of their task, each at most once
        ids = memory.get(schema.OBS_VEL)[:, 0, 0]
        assert len(set(ids.tolist())) == len(ids)
        assert torch.all(ids - 1000 * memory.get(schema.META_TASK) < torch.tensor(sizes)[memory.get(schema.META_TASK)])
    # fills first (30, then 70 of 500), then exactly M = 20 replaced per task
    counts = torch.bincount(coreset.examples().get(schema.META_TASK), minlength=len(sizes))
    assert counts.sum() == 100 and counts[-1] == 20


def test_first_task_fills_and_later_tasks_write_m_examples():
    coreset = Coreset(size=10, update=3, seed=0)
    coreset.scl_after_task(task_data=task(0, 50))
    assert len(coreset.examples()) == 10
    coreset.scl_after_task(task_data=task(1, 50))
    assert (coreset.examples().get(schema.META_TASK) == 1).sum() == 3


def fill_two_tasks(seed: int) -> torch.Tensor:
    coreset = Coreset(size=8, update=2, seed=seed)
    for k in range(2):
        coreset.scl_after_task(task_data=task(k, 20))
    return coreset.examples().get(schema.OBS_VEL)


def test_coreset_is_rehearsed_with_the_task_data():
    coreset = Coreset(size=8, update=2)
    trainer = Trainer(torch.nn.Linear(1, 1), plugin_manager([coreset]).hook)
    first, second = task(0, 20), task(1, 20)
    assert len(trainer.training_set(TaskInfo(0, "a"), first)) == 20
    coreset.scl_after_task(task_data=first)
    joined = trainer.training_set(TaskInfo(1, "b"), second)
    assert len(joined) == 28 and (joined.get(schema.META_TASK) == 0).sum() == 8


def test_coreset_choices_follow_the_seed():
    torch.testing.assert_close(fill_two_tasks(7), fill_two_tasks(7))
    assert not torch.equal(fill_two_tasks(7), fill_two_tasks(8))
