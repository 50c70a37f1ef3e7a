"""A-GEM: the projection, the episodic memory, its checkpoint, and `scl run --strategy agem`."""
from __future__ import annotations


import pytest
import torch
from tensordict import TensorDict

from scl_framework.core import checkpoint_io, schema
from scl_framework.core.errors import UserError
from scl_framework.core.types import TaskInfo
from scl_framework.learning.factories import build_strategies, plugin_manager
from scl_framework.learning.metrics import prediction_loss
from scl_framework.learning.trainer import TrainConfig, Trainer
from scl_framework.strategies.agem import AGEM, flatten, project
from scl_framework.strategies.coreset import Coreset


def tagged(linear, n: int, tag: float, seed: int = 0) -> TensorDict:
    """A data set whose examples carry ``tag`` in their first observed velocity (to tell tasks apart)."""
    data = linear.dataset(n=n, seed=seed)
    data[schema.OBS_VEL][:, 0, 0] = tag
    return data


def memory_tags(agem: AGEM) -> list[float]:
    return agem.memory[schema.OBS_VEL][:, 0, 0].tolist()


def reference_gradient(agem: AGEM, model: torch.nn.Module) -> list[torch.Tensor]:
    """g_ref on the whole memory (ref_batch >= the memory)."""
    loss = prediction_loss(model, agem.memory.clone()).mean()
    return list(torch.autograd.grad(loss, list(model.parameters())))


def agem_with_memory(linear, n: int = 6, **options) -> tuple[AGEM, torch.nn.Module]:
    torch.manual_seed(0)
    model = linear.Predictor()
    agem = AGEM(size=10, per_task=n, ref_batch=n, **options)
    agem.scl_after_task(task_data=linear.dataset(n=n, seed=3), loss_fn=prediction_loss)
    return agem, model


# --- the projection ------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(20))
def test_a_projected_gradient_never_disagrees_with_the_reference_and_is_the_closest_that_does_not(seed):
    g = torch.Generator().manual_seed(seed)
    parameters = [torch.nn.Parameter(torch.zeros(3, 2)), torch.nn.Parameter(torch.zeros(4))]
    gradients = [torch.randn(p.shape, generator=g) for p in parameters]
    reference = [torch.randn(p.shape, generator=g) for p in parameters]
    flat_g, flat_ref = flatten(gradients, parameters), flatten(reference, parameters)
    projected = project(gradients, reference, parameters)
    if flat_g @ flat_ref >= 0:
        assert projected is None
        return
    assert [p.shape for p in projected] == [p.shape for p in parameters]
    flat = flatten(projected, parameters)
    assert flat @ flat_ref >= -1e-6 * flat_g.norm() * flat_ref.norm()
    # g - g~ is along g_ref: g~ is g with its component against g_ref removed
    difference = flat_g - flat
    torch.testing.assert_close(difference, (difference @ flat_ref) / (flat_ref @ flat_ref) * flat_ref)


def test_the_step_hook_projects_a_gradient_that_disagrees_with_the_memory(linear):
    agem, model = agem_with_memory(linear)
    g_ref = reference_gradient(agem, model)
    sideways = torch.randn(g_ref[0].shape, generator=torch.Generator().manual_seed(1))
    gradients = [-g_ref[0] + 0.1 * sideways]  # mostly against the memory's gradient
    projected = agem.scl_before_step(model=model, gradients=gradients)
    assert projected is not None and agem.projected_steps == 1
    dot = (projected[0] * g_ref[0]).sum()
    assert dot >= -1e-6 * projected[0].norm() * g_ref[0].norm()
    assert abs(dot) <= 1e-5 * gradients[0].norm() * g_ref[0].norm()  # on the boundary: orthogonal
    assert gradients[0].equal(-g_ref[0] + 0.1 * sideways)  # the trainer's gradients are not modified


def test_a_gradient_that_agrees_with_the_memory_is_left_exactly_as_it_is(linear):
    agem, model = agem_with_memory(linear)
    g_ref = reference_gradient(agem, model)
    assert agem.scl_before_step(model=model, gradients=[g_ref[0] * 2.0]) is None
    assert agem.projected_steps == 0

    # through the trainer: the second task's data is the memory itself, so g . g_ref = |g|^2 > 0
    # and a step with A-GEM is bit for bit a step without it
    config = TrainConfig(steps=3, batch_size=6, eval_every=0)
    task_data, after = agem.memory.clone(), []
    for strategies in ([agem], []):
        torch.manual_seed(0)
        model = linear.Predictor()
        Trainer(model, plugin_manager(strategies).hook, config).adapt(TaskInfo(1, "b", 2, steps=3), task_data.clone())
        after.append(model.linear.weight.detach())
    assert after[0].equal(after[1])
    assert agem.projected_steps == 0


def test_in_training_steps_against_the_memory_are_projected_from_the_second_task_on(linear):
    agem = AGEM(size=20, per_task=10, ref_batch=10)
    first = linear.dataset(n=10, seed=5)
    first[schema.TARGET_VEL] = 3.0 * first[schema.OBS_VEL].unsqueeze(-2).expand_as(first[schema.TARGET_VEL])
    second = first.clone()
    second[schema.TARGET_VEL] = -first[schema.TARGET_VEL]  # the second task's map undoes the first's
    steps = []
    trainer = Trainer(linear.Predictor(), plugin_manager([agem]).hook, TrainConfig(steps=5, batch_size=10, eval_every=0))
    for index, data in enumerate((first, second)):
        trainer.adapt(TaskInfo(index, f"t{index}", 2, steps=5), data)
        steps.append(agem.projected_steps)
    assert steps[0] == 0 and steps[1] > 0


def test_no_reference_gradient_on_the_first_task(linear):
    agem = AGEM()
    model = linear.Predictor()
    assert agem.scl_before_step(model=model, gradients=[torch.ones(4, 2)]) is None


def test_the_reference_batch_is_ref_batch_random_examples_of_the_memory(linear):
    agem = AGEM(size=50, per_task=40, ref_batch=7, seed=3)
    agem.scl_after_task(task_data=tagged(linear, 40, 1.0), loss_fn=prediction_loss)
    batches = [agem.reference_batch(torch.device("cpu")) for _ in range(2)]
    assert [len(b) for b in batches] == [7, 7]
    assert not batches[0][schema.TARGET_VEL].equal(batches[1][schema.TARGET_VEL])
    memory = {tuple(row.flatten().tolist()) for row in agem.memory[schema.TARGET_VEL]}
    drawn = [tuple(row.flatten().tolist()) for row in batches[0][schema.TARGET_VEL]]
    assert len(set(drawn)) == 7 and set(drawn) <= memory  # without replacement, from the memory


# --- the episodic memory ---------------------------------------------------------------------------

def test_the_memory_takes_per_task_examples_of_each_task_up_to_its_size(linear):
    agem = AGEM(size=50, per_task=20, seed=0)
    sizes, task_counts = [], []
    for index in range(4):
        agem.scl_after_task(task_data=tagged(linear, 30, float(index + 10), seed=index), loss_fn=prediction_loss)
        sizes.append(len(agem.memory))
        tags = memory_tags(agem)
        task_counts.append([tags.count(float(t + 10)) for t in range(index + 1)])
    assert sizes == [20, 40, 50, 50]
    assert task_counts[0] == [20] and task_counts[1] == [20, 20]
    assert task_counts[2][2] == 20 and sum(task_counts[2]) == 50  # 10 free slots, then 10 replaced
    assert task_counts[3][3] == 20 and sum(task_counts[3]) == 50
    # a task smaller than per_task is kept whole
    small = AGEM(size=50, per_task=20)
    small.scl_after_task(task_data=tagged(linear, 5, 1.0), loss_fn=prediction_loss)
    assert len(small.memory) == 5


def test_defaults_match_the_coreset_budget_and_bad_options_are_user_errors():
    agem, coreset = AGEM(), Coreset()
    assert (agem.size, agem.per_task, agem.ref_batch) == (coreset.size, coreset.update, TrainConfig().batch_size)
    for options in ({"size": 0}, {"per_task": 0}, {"size": 10, "per_task": 11}, {"ref_batch": 0}):
        with pytest.raises(UserError, match="agem needs"):
            AGEM(**options)


def test_state_dict_round_trip_through_a_checkpoint(linear, tmp_path):
    agem = AGEM(size=30, per_task=20, ref_batch=5, seed=1)
    for index in range(2):
        agem.scl_after_task(task_data=tagged(linear, 25, float(index), seed=index), loss_fn=prediction_loss)
    agem.reference_batch(torch.device("cpu"))  # the generator moved on since the last task
    agem.projected_steps = 3
    path = checkpoint_io.save_atomic({"strategies": [agem.state_dict()]}, tmp_path / "ckpt.pt")
    restored = AGEM(size=30, per_task=20, ref_batch=5, seed=99)
    restored.load_state_dict(checkpoint_io.load(path)["strategies"][0])
    assert restored.projected_steps == 3
    for key in (schema.OBS_VEL, schema.TARGET_VEL):
        assert restored.memory[key].equal(agem.memory[key])
    # the same generator: the same reference batches and the same memory updates from here on
    for _ in range(3):
        a, b = agem.reference_batch(torch.device("cpu")), restored.reference_batch(torch.device("cpu"))
        assert a[schema.TARGET_VEL].equal(b[schema.TARGET_VEL])
    for strategy in (agem, restored):
        strategy.scl_after_task(task_data=tagged(linear, 25, 7.0, seed=7), loss_fn=prediction_loss)
    assert restored.memory[schema.OBS_VEL].equal(agem.memory[schema.OBS_VEL])
    empty = AGEM()
    empty.load_state_dict(AGEM().state_dict())
    assert len(empty.memory) == 0


def test_agem_and_coreset_combine_side_by_side(linear):
    parts = build_strategies("agem+coreset", {"agem": {"per_task": 5}, "coreset": {"size": 10, "update": 4}})
    assert [type(p) for p in parts] == [AGEM, Coreset]
    torch.manual_seed(0)
    model = linear.Predictor()
    trainer = Trainer(model, plugin_manager(parts).hook, TrainConfig(steps=6, batch_size=8, eval_every=0))
    for index in range(2):
        trainer.adapt(TaskInfo(index, f"t{index}", 2, steps=6), tagged(linear, 16, float(index), seed=index))
    assert len(parts[0].memory) == 10 and len(parts[1].examples()) == 10
    assert torch.isfinite(model.linear.weight).all()


# --- scl run ---------------------------------------------------------------------------------------

@pytest.mark.slow
def test_scl_run_with_agem_and_agem_plus_coreset(run_strategy, tmp_path):
    vanilla, agem, both = (run_strategy(tmp_path, s) for s in ("vanilla", "agem", "agem+coreset"))
    assert agem["strategy"] == "agem" and both["strategy"] == "agem+coreset"
    for result in (agem, both):
        assert result["tasks"] == ["synthetic", "synthetic-2"] and isinstance(result["forgotten_ade"], float)
        # nothing in memory on the first task: it is learned as by vanilla; the second is not
        assert result["ade"][0] == pytest.approx(vanilla["ade"][0])
        assert result["ade"][1] != pytest.approx(vanilla["ade"][1], abs=1e-6)
