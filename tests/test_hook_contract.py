"""The hook contract: every ``scl_*`` method is a checked hook, strategies are Strategies,
``scl_task_end`` ends each task, and ``scl_before_step``'s gradients are the ones applied."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from scl_framework.core import registry
from scl_framework.core.errors import UserError
from scl_framework.core.types import TaskInfo
from scl_framework.learning.factories import build_strategies, plugin_manager
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.strategy import Strategy
from scl_framework.learning.trainer import TrainConfig, Trainer


# --- registration: misspelled hooks, wrong arguments, unmarked hooks -----------------------------

class MarkedTypo:
    @hookimpl
    def scl_after_tsk(self, task):
        pass


class UnmarkedTypo:
    def scl_after_tsk(self, task):
        pass


class WrongArgument:
    def scl_after_task(self, task, modle):
        pass


@pytest.mark.parametrize("plugin", [MarkedTypo, UnmarkedTypo])
def test_a_misspelled_hook_is_a_one_line_error_naming_the_plugin_and_the_hook(plugin):
    with pytest.raises(UserError) as error:
        plugin_manager([plugin()])
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith(f"plugin {plugin.__name__}: unknown hook 'scl_after_tsk' (hooks are listed in docs/hooks.md)")
    assert "scl_after_task" in message  # the hook it was probably meant to be


def test_a_misspelled_hook_is_found_whatever_is_registered_before_or_after_it():
    with pytest.raises(UserError, match="plugin UnmarkedTypo: unknown hook 'scl_after_tsk'"):
        plugin_manager([WrongArgumentFree(), UnmarkedTypo(), WrongArgumentFree()])


class WrongArgumentFree:
    """A well-formed plugin (unmarked hooks are hooks too)."""

    def __init__(self) -> None:
        self.tasks: list[int] = []

    def scl_after_task(self, task):
        self.tasks.append(task.index)

    def helper(self):  # not scl_*: no hook
        return None

    scl_version = "1.0"  # not callable: no hook


def test_a_hook_asking_for_an_argument_its_spec_lacks_is_a_one_line_error():
    with pytest.raises(UserError) as error:
        plugin_manager([WrongArgument()])
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith("plugin WrongArgument: hook 'scl_after_task' has no argument 'modle'")


def test_unmarked_scl_methods_are_hook_implementations(linear):
    plugin = WrongArgumentFree()
    trainer = Trainer(linear.Predictor(), plugin_manager([plugin]).hook, TrainConfig(steps=1, batch_size=4, eval_every=0))
    trainer.adapt(TaskInfo(0, "a", 2, steps=1), linear.dataset(n=4))
    trainer.adapt(TaskInfo(1, "b", 2, steps=1), linear.dataset(n=4))
    assert plugin.tasks == [0, 1]


# --- strategies satisfy the Strategy protocol --------------------------------------------------

@pytest.mark.parametrize("name", registry.names("strategies"))
def test_every_registered_strategy_is_a_strategy(name):
    assert all(isinstance(part, Strategy) for part in build_strategies(name))


class Stateless:
    """A strategy that forgot its checkpoint methods."""

    def scl_after_task(self):
        pass


def test_a_strategy_without_state_dict_is_a_one_line_error_naming_it(monkeypatch):
    original = registry.get
    monkeypatch.setattr(registry, "get", lambda kind, name: Stateless if name == "stateless" else original(kind, name))
    monkeypatch.setattr(registry, "names", lambda kind: ["stateless"])
    with pytest.raises(UserError) as error:
        build_strategies("stateless")
    message = str(error.value)
    assert "\n" not in message and "Stateless" in message and "state_dict" in message


# --- scl_task_end -----------------------------------------------------------------------------

class TaskEnds:
    def __init__(self) -> None:
        self.ends: list[tuple[int, dict]] = []
        self.after_task: list[int] = []

    def scl_after_task(self, task):
        self.after_task.append(task.index)

    def scl_task_end(self, task, results):
        assert self.after_task[-1] == task.index  # consolidated before it ends
        self.ends.append((task.index, dict(results)))


@pytest.mark.parametrize("steps", [2, 0])
def test_task_end_fires_once_per_task_with_the_results(linear, steps):
    plugin = TaskEnds()
    trainer = Trainer(linear.Predictor(), plugin_manager([plugin]).hook, TrainConfig(batch_size=4, eval_every=1))
    validation = {"a": linear.dataset(n=3, seed=1), "b": linear.dataset(n=5, seed=2)}
    returned = [trainer.adapt(TaskInfo(i, f"t{i}", 2, steps=steps), linear.dataset(n=8), validation) for i in range(2)]
    assert [index for index, _ in plugin.ends] == [0, 1]
    for (_, results), expected in zip(plugin.ends, returned):
        assert set(results) == {"a", "b"} and all(results[k] is expected[k] for k in results)
        assert results["b"].n == 5


def test_task_end_fires_without_validation_with_no_results(linear):
    plugin = TaskEnds()
    Trainer(linear.Predictor(), plugin_manager([plugin]).hook, TrainConfig(steps=1, batch_size=4)).adapt(
        TaskInfo(0, "t", steps=1), linear.dataset(n=4))
    assert plugin.ends == [(0, {})]


# --- scl_before_step ----------------------------------------------------------------------------

class Replace:
    """Returns ``make(gradients)`` as replacement gradients; records what it was given."""

    def __init__(self, make) -> None:
        self.make = make
        self.seen: list[list[torch.Tensor]] = []

    def scl_before_step(self, model, gradients):
        self.seen.append([g.clone() for g in gradients])
        return self.make(gradients)


NO_DECAY = TrainConfig(steps=1, batch_size=8, lr=0.1, weight_decay=0.0, grad_clip=0.0, eval_every=0)


def one_step(linear, *plugins, config: TrainConfig = NO_DECAY) -> tuple[torch.nn.Module, torch.Tensor, Trainer]:
    torch.manual_seed(0)
    model = linear.Predictor()
    start = model.linear.weight.detach().clone()
    trainer = Trainer(model, plugin_manager(list(plugins)).hook, config)
    trainer.adapt(TaskInfo(0, "t", 1, steps=config.steps), linear.dataset(n=8))
    return model, start, trainer


def test_zero_replacement_gradients_leave_the_parameters_unchanged(linear):
    model, start, _ = one_step(linear, Replace(lambda gradients: [torch.zeros_like(g) for g in gradients]))
    torch.testing.assert_close(model.linear.weight.detach(), start, atol=0, rtol=0)


def test_the_optimiser_uses_the_returned_gradients(linear):
    replace = Replace(lambda gradients: [-g for g in gradients])
    model, start, _ = one_step(linear, replace)
    # Adam's first step moves each weight by lr * sign(gradient): here against the task gradient's sign
    torch.testing.assert_close(model.linear.weight.detach(), start + 0.1 * torch.sign(replace.seen[0][0]),
                               atol=1e-6, rtol=0)


class Penalty:
    def scl_loss_penalty(self, model):
        return model.linear.weight.pow(2).sum()


def test_before_step_sees_the_task_and_penalty_gradients_and_none_is_left_unchanged(linear):
    replace = Replace(lambda gradients: None)
    model, start, _ = one_step(linear, replace, Penalty())
    reference, _, _ = one_step(linear, Penalty())
    torch.testing.assert_close(model.linear.weight, reference.linear.weight, atol=0, rtol=0)
    plain = Replace(lambda gradients: None)
    one_step(linear, plain)
    torch.testing.assert_close(replace.seen[0][0], plain.seen[0][0] + 2 * start)


def test_the_first_plugin_returning_gradients_wins_and_the_later_ones_are_not_asked(linear):
    zeros = lambda gradients: [torch.zeros_like(g) for g in gradients]  # noqa: E731
    first_asked, asked_later = Replace(zeros), Replace(zeros)  # pluggy asks the last registered first
    model, start, _ = one_step(linear, asked_later, first_asked)
    torch.testing.assert_close(model.linear.weight.detach(), start, atol=0, rtol=0)
    assert len(first_asked.seen) == 1 and asked_later.seen == []  # firstresult: one answer
    silent, answering = Replace(lambda gradients: None), Replace(zeros)
    model, start, _ = one_step(linear, answering, silent)  # None is no answer: the next one is asked
    torch.testing.assert_close(model.linear.weight.detach(), start, atol=0, rtol=0)
    assert len(silent.seen) == len(answering.seen) == 1


def test_replacement_gradients_of_the_wrong_shape_are_a_clear_error(linear):
    with pytest.raises(UserError, match=r"shape \(3,\) for parameter 'linear.weight' of shape \(4, 2\)"):
        one_step(linear, Replace(lambda gradients: [torch.zeros(3)]))
    with pytest.raises(UserError, match="returned 2 gradients for 1 trainable parameters"):
        one_step(linear, Replace(lambda gradients: [gradients[0], gradients[0]]))


def test_a_non_finite_replacement_gradient_is_caught_by_the_divergence_guard(linear):
    model, start, trainer = one_step(linear, Replace(lambda gradients: [torch.full_like(g, float("nan")) for g in gradients]))
    assert trainer.skipped_steps == 1
    torch.testing.assert_close(model.linear.weight.detach(), start, atol=0, rtol=0)


def test_without_an_implementation_the_step_hook_is_not_called(linear, monkeypatch):
    calls = []
    original = Trainer._replace_gradients
    monkeypatch.setattr(Trainer, "_replace_gradients", lambda self, *a: calls.append(1) or original(self, *a))
    one_step(linear, Penalty())
    assert calls == []
    one_step(linear, Replace(lambda gradients: None))
    assert calls == [1]


# --- the command line: a broken installed plugin fails before training, in one line --------------

@pytest.mark.slow
def test_scl_run_with_a_misspelled_hook_in_an_installed_plugin_fails_in_one_line(tiny_toml, tmp_path):
    (tmp_path / "badplugin.py").write_text("class BadPlugin:\n    def scl_after_tsk(self, task):\n        pass\n")
    info = tmp_path / "badplugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: badplugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[scl_framework.plugins]\nbad = badplugin:BadPlugin\n")
    config = tmp_path / "tiny.toml"
    config.write_text(tiny_toml)
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "MLFLOW_DISABLE_TELEMETRY": "true"}
    done = subprocess.run([sys.executable, "-m", "scl_framework.cli.main", "run", "--predictor", "cv",
                           "--strategy", "vanilla", "--tasks", "synthetic", "--config", str(config),
                           "--json", str(tmp_path / "out.json")],
                          env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr[-2000:]
    assert "BadPlugin" in lines[0] and "scl_after_tsk" in lines[0]
    assert not (tmp_path / "out.json").exists() and not (tmp_path / "mlflow.db").exists()
