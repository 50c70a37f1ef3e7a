"""TensorDict buffers: the coreset's random-replacement writer and epoch iteration."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from scl_framework.learning.buffers import contents, coreset_buffer, task_buffer


def examples(values) -> TensorDict:
    values = torch.as_tensor(values, dtype=torch.float32)
    return TensorDict({"x": values}, batch_size=[len(values)])


def test_coreset_fills_then_replaces_exactly_m_distinct_slots():
    buffer = coreset_buffer(10, torch.Generator().manual_seed(0))
    buffer.extend(examples(range(6)))
    assert sorted(contents(buffer)["x"].tolist()) == list(range(6))
    buffer.extend(examples(range(100, 107)))  # 4 fill free slots, 3 replace old ones
    stored = contents(buffer)["x"].tolist()
    assert len(buffer) == 10 and set(range(100, 107)) <= set(stored)
    assert len([v for v in stored if v < 100]) == 3
    before = contents(buffer)["x"].clone()
    buffer.extend(examples(range(200, 203)))
    after = contents(buffer)["x"]
    assert len(buffer) == 10 and int((before != after).sum()) == 3


def test_coreset_refuses_more_than_n_examples_at_once():
    buffer = coreset_buffer(5, torch.Generator().manual_seed(1))
    with pytest.raises(ValueError, match="50 examples into a memory of 5"):
        buffer.extend(examples(range(50)))
    assert len(buffer) == 0


def test_replacement_is_uniform_over_slots():
    """Each of N slots is overwritten with probability M/N per update (binomial check)."""
    n, m, trials = 20, 5, 2000
    hits = np.zeros(n)
    generator = torch.Generator().manual_seed(2)
    buffer = coreset_buffer(n, generator)
    buffer.extend(examples(np.zeros(n)))
    for t in range(trials):
        before = contents(buffer)["x"].clone()
        buffer.extend(examples(np.full(m, t + 1.0)))
        hits += (contents(buffer)["x"] != before).numpy()
    expected = trials * m / n  # 500
    sd = np.sqrt(trials * (m / n) * (1 - m / n))
    assert np.all(np.abs(hits - expected) < 5 * sd)
    assert hits.sum() == trials * m


@pytest.mark.slow
def test_survival_of_an_old_example_decays_like_one_minus_m_over_n():
    n, m, updates, runs = 10, 2, 3, 3000
    survived = 0
    generator = torch.Generator().manual_seed(3)
    for _ in range(runs):
        buffer = coreset_buffer(n, generator)
        buffer.extend(examples(range(n)))
        for _ in range(updates):
            buffer.extend(examples(np.full(m, -1.0)))
        survived += int((contents(buffer)["x"] == 0).sum())
    p = (1 - m / n) ** updates  # 0.512
    assert abs(survived / runs - p) < 4 * np.sqrt(p * (1 - p) / runs)


def test_coreset_state_is_reproducible_from_the_generator():
    def fill(seed):
        buffer = coreset_buffer(8, torch.Generator().manual_seed(seed))
        for start in range(0, 40, 4):
            buffer.extend(examples(range(start, start + 4)))
        return contents(buffer)["x"].tolist()

    assert fill(5) == fill(5)
    assert fill(5) != fill(6)


def test_task_buffer_epoch_visits_every_example_once():
    buffer = task_buffer(examples(range(45)), batch_size=20, generator=torch.Generator().manual_seed(0))
    for _ in range(2):
        batches = [b["x"] for b in buffer]
        assert [len(b) for b in batches] == [20, 20, 5]
        assert sorted(torch.cat(batches).tolist()) == list(range(45))
