"""ER, DER, DER++, LwF, online EWC and GEM, and the kit they are written with: the reservoir memory,
the batch-loss hook (no second forward pass), the frozen copy, the checks of scl_framework.testing."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from scl_framework.core import schema
from scl_framework.core.errors import UserError
from scl_framework.core.types import TaskInfo
from scl_framework.learning.buffers import contents, coreset_buffer
from scl_framework.learning.factories import build_strategies, plugin_manager
from scl_framework.learning.model_tools import RecordedPredictions, frozen_copy, predict, velocity_mse
from scl_framework.learning.replay_memory import ReplayMemory
from scl_framework.learning.trainer import TrainConfig, Trainer
from scl_framework.strategies.gem import project
from scl_framework.strategies.lwf import LwF
from scl_framework.testing import TinyPredictor, check_strategy, tiny_task

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "lwf_strategy"
NEW = ["er", "der", "derpp", "lwf", "ewc-online", "gem"]


@pytest.mark.parametrize("name", [*NEW, "derpp+ewc", "lwf+coreset", "scl"])
def test_every_new_strategy_and_combination_passes_the_authors_checks(name):
    report = check_strategy(name)
    assert report["resumed_equals_uninterrupted"]


def test_the_checks_catch_a_state_that_misses_what_the_strategy_uses(monkeypatch):
    from scl_framework.strategies.lwf import LwF

    monkeypatch.setattr(LwF, "state_dict", lambda self: {"teacher": {}})
    with pytest.raises(AssertionError, match="resumed"):
        check_strategy("lwf")


def test_a_bad_option_lists_the_valid_ones():
    with pytest.raises(UserError, match=r"unexpected keyword argument 'lambda'; its options: lam$"):
        build_strategies("lwf", {"lwf": {"lambda": 3}})
    with pytest.raises(UserError, match=r"its options: alpha, beta, size, batch$"):
        build_strategies("derpp", {"derpp": {"gamma": 3}})


# --- the reservoir memory ---------------------------------------------------------------------------

def numbered(first: int, count: int):
    data = tiny_task(0, n=count)
    data[schema.META_TASK] = torch.arange(first, first + count)
    return data


def test_a_reservoir_keeps_every_example_of_the_stream_with_the_same_probability():
    kept = np.zeros(200)
    for seed in range(400):
        memory = ReplayMemory(20, "reservoir", seed=seed)
        for first in range(0, 200, 8):  # batches of 8, as a trainer offers them
            memory.add(numbered(first, 8))
        assert len(memory) == 20 and memory.seen == 200
        ids = memory.examples()[schema.META_TASK]
        assert len(set(ids.tolist())) == 20
        kept[ids.numpy()] += 1
    share = kept / 400
    assert abs(share.mean() - 0.1) < 1e-12
    assert share[:100].mean() == pytest.approx(0.1, abs=0.015) and share[100:].mean() == pytest.approx(0.1, abs=0.015)


def test_the_random_policy_writes_what_the_coreset_buffer_wrote():
    old_generator, new_generator = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    old, new = coreset_buffer(10, old_generator), ReplayMemory(10, "random", new_generator)
    for first in range(0, 40, 6):
        old.extend(numbered(first, 6))
        new.add(numbered(first, 6))
    assert torch.equal(contents(old)[schema.META_TASK], new.examples()[schema.META_TASK])
    assert torch.equal(old_generator.get_state(), new_generator.get_state())


def test_a_memory_round_trips_its_examples_count_and_generator():
    memory = ReplayMemory(5, "reservoir", seed=1)
    memory.add(numbered(0, 12))
    restored = ReplayMemory(5, "reservoir", seed=99)
    restored.load_state_dict(memory.state_dict())
    assert restored.seen == 12 and torch.equal(restored.examples()[schema.META_TASK], memory.examples()[schema.META_TASK])
    assert torch.equal(restored.sample(3)[schema.META_TASK], memory.sample(3)[schema.META_TASK])


# --- one forward pass of the current batch ------------------------------------------------------------

def trained(name: str, tasks: int = 2, steps: int = 4):
    torch.manual_seed(0)
    model = TinyPredictor()
    strategies = build_strategies(name)
    calls = []
    model.register_forward_hook(lambda module, args, output: calls.append(args[0].batch_size[0]))
    trainer = Trainer(model, plugin_manager(strategies).hook, TrainConfig(steps=steps, batch_size=8, eval_every=0),
                      generator=torch.Generator().manual_seed(0))
    for index in range(tasks):
        before = len(calls)
        trainer.adapt(TaskInfo(index, f"t{index}", tasks, steps), tiny_task(index))
    return model, strategies, calls[before:]


def test_lwf_runs_the_model_once_per_step_and_the_teacher_is_a_frozen_copy():
    model, [lwf], calls = trained("lwf")
    assert calls == [8] * 4  # the student's forward of each batch only; the teacher is another module
    assert lwf.teacher is not model and not any(p.requires_grad for p in lwf.teacher.parameters())
    assert not lwf.teacher.training


def test_recorded_predictions_are_the_models_and_rows_not_recorded_are_predicted():
    torch.manual_seed(0)
    teacher = frozen_copy(TinyPredictor())
    task, other = tiny_task(1), tiny_task(2, n=8)
    task.set(schema.OBS_POS, torch.randn(len(task), 3, 2))
    other.set(schema.OBS_POS, torch.randn(len(other), 3, 2))
    recorded = RecordedPredictions(teacher, task, batch_size=5)
    changed = task[:4].clone()
    changed.set(schema.OBS_POS, changed.get(schema.OBS_POS) + 1.0)  # the same velocities, another input
    mixed = torch.cat([task[torch.tensor([7, 3])], other[:3], changed[1:], task[:1]], 0)
    calls = []
    teacher.register_forward_hook(lambda module, args, output: calls.append(args[0].batch_size[0]))
    with torch.no_grad():
        expected = predict(teacher, mixed)
    assert torch.allclose(recorded(mixed), expected, atol=1e-6, rtol=0)
    assert calls == [9, 6]  # the reference's; then only the 3 + 3 rows not recorded as given
    assert torch.allclose(recorded(task[10:20]), predict(teacher, task[10:20]), atol=1e-6)
    assert calls == [9, 6, 10]  # the reference's again: the recorded rows cost no forward pass
    assert torch.allclose(RecordedPredictions(teacher)(other), predict(teacher, other), atol=1e-6)  # nothing recorded
    unvisited = RecordedPredictions(teacher, task, visits=len(task) - 1)  # a task that trains on fewer: no record
    assert unvisited.predictions is None and calls[-1] == 8
    assert torch.allclose(unvisited(task[:4]), predict(teacher, task[:4]), atol=1e-6)
    assert calls[-2:] == [4, 4]


class _LwFEveryStep(LwF):
    """LwF as it was written first: one teacher forward pass per step (the reference of the next test)."""

    def scl_batch_loss(self, task, model, batch, predictions):
        if self.teacher is None:
            return None
        with torch.no_grad():
            target = predict(self.teacher, batch)
        return self.lam * velocity_mse(predictions, target).mean()


@pytest.mark.parametrize("rehearsal", [[], ["coreset"]])
def test_lwf_with_recorded_teacher_predictions_learns_as_with_a_teacher_pass_per_step(rehearsal):
    weights = []
    for lwf in (LwF(lam=10.0), _LwFEveryStep(lam=10.0)):
        torch.manual_seed(0)
        model = TinyPredictor()
        trainer = Trainer(model, plugin_manager([lwf, *build_strategies("+".join(rehearsal) or "vanilla")]).hook,
                          TrainConfig(steps=12, batch_size=8, eval_every=0), generator=torch.Generator().manual_seed(0))
        for index in range(3):
            trainer.adapt(TaskInfo(index, f"t{index}", 3, 12), tiny_task(index))
        weights.append([p.detach().clone() for p in model.parameters()])
    assert all(torch.allclose(a, b, atol=1e-6, rtol=0) for a, b in zip(*weights))
    assert not torch.equal(weights[0][0], TinyPredictor().net[0].weight)


def test_der_stores_the_predictions_of_the_step_and_replays_one_batch():
    torch.manual_seed(0)
    model = TinyPredictor()
    [der] = build_strategies("der")
    batch = tiny_task(0, n=8)
    predictions = predict(model, batch)
    assert der.scl_batch_loss(model=model, batch=batch, predictions=predictions) is None  # empty memory
    stored = der.memory.examples()
    assert torch.equal(stored[schema.PRED_VEL], predictions.detach()) and schema.PRED_VEL not in batch.keys(True)
    term = der.scl_batch_loss(model=model, batch=batch, predictions=predictions)
    assert term is not None and float(term.detach()) == pytest.approx(0.0, abs=1e-12)  # the model has not changed
    _, _, calls = trained("derpp")
    assert calls == [8, 20, 20] * 4  # the batch, DER's replayed batch, DER++'s second one (20 each)


def test_a_batch_loss_term_changes_a_step_and_none_changes_nothing():
    _, _, calls = trained("vanilla")
    assert calls == [8] * 4
    vanilla, _, _ = trained("vanilla")
    lwf, _, _ = trained("lwf", tasks=1)
    first_task_vanilla, _, _ = trained("vanilla", tasks=1)
    for a, b in zip(lwf.parameters(), first_task_vanilla.parameters()):
        assert torch.equal(a, b)  # no teacher in the first task: the plain step, bit for bit
    assert not all(torch.equal(a, b) for a, b in zip(trained("lwf")[0].parameters(), vanilla.parameters()))


def test_frozen_copy_shares_nothing_with_the_model():
    model = TinyPredictor()
    teacher = frozen_copy(model)
    with torch.no_grad():
        next(model.parameters()).add_(1.0)
    assert not torch.equal(next(model.parameters()), next(teacher.parameters()))
    again = frozen_copy(model, teacher.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(again.parameters(), teacher.parameters()))


# --- GEM's projection ---------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(10))
def test_gem_projection_meets_every_constraint_and_is_the_closest_gradient_that_does(seed):
    g = torch.Generator().manual_seed(seed)
    gradient, memories = torch.randn(40, generator=g, dtype=torch.float64), torch.randn(3, 40, generator=g,
                                                                                       dtype=torch.float64)
    projected = project(gradient, memories, margin=0.0)
    assert (memories @ projected >= -1e-5 * gradient.norm() * memories.norm(dim=1)).all()
    # the KKT conditions of min ||x - g|| s.t. G x >= 0: x - g = G' v with v >= 0, v_k > 0 only where active
    v = torch.linalg.lstsq(memories.T, (projected - gradient).unsqueeze(-1)).solution.squeeze(-1)
    assert torch.allclose(memories.T @ v, projected - gradient, atol=1e-3)
    assert (v >= -1e-3).all() and all(abs(float(memories[k] @ projected)) < 1e-2 for k in range(3) if v[k] > 1e-3)


def test_gem_with_one_memory_and_no_margin_is_agem():
    from scl_framework.strategies.agem import project as agem_project

    g = torch.Generator().manual_seed(0)
    gradient, reference = torch.randn(20, generator=g, dtype=torch.float64), torch.randn(20, generator=g,
                                                                                       dtype=torch.float64)
    gradient = gradient - 2 * (gradient @ reference) / (reference @ reference) * reference  # make them disagree
    parameter = [torch.nn.Parameter(torch.zeros(20, dtype=torch.float64))]
    [expected] = agem_project([gradient], [reference], parameter)
    assert torch.allclose(project(gradient, reference.unsqueeze(0), margin=0.0), expected, atol=1e-3)


# --- the example third-party package ----------------------------------------------------------------------

@pytest.mark.slow
def test_the_example_lwf_package_is_short_installs_and_passes_the_checks(tmp_path):
    import ast

    source_text = (EXAMPLE / "lwf_strategy.py").read_text()
    docstrings = {line for node in ast.walk(ast.parse(source_text))
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef)) and ast.get_docstring(node)
                  for line in range(node.body[0].lineno, node.body[0].end_lineno + 1)}
    code = [line for number, line in enumerate(source_text.splitlines(), 1)
            if line.strip() and not line.strip().startswith("#") and number not in docstrings]
    assert len(code) <= 60
    source, site = tmp_path / "lwf_strategy", tmp_path / "site"
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(site), str(source)], check=True, capture_output=True)
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(source / "tests")],
                          env={**__import__("os").environ, "PYTHONPATH": str(site)}, cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]


# --- scl new strategy ------------------------------------------------------------------------------------

def test_scl_new_strategy_writes_a_package_and_refuses_a_bad_name(tmp_path, capsys):
    from scl_framework.cli.main import main

    assert main(["new", "strategy", "my-lwf", "--out", str(tmp_path / "pkg")]) == 0
    written = sorted(p.relative_to(tmp_path / "pkg").as_posix() for p in (tmp_path / "pkg").rglob("*") if p.is_file())
    assert written == ["my_lwf.py", "pyproject.toml", "tests/test_my_lwf.py"]
    assert 'my-lwf = "my_lwf:MyLwf"' in (tmp_path / "pkg" / "pyproject.toml").read_text()
    assert main(["new", "strategy", "a+b", "--out", str(tmp_path / "other")]) == 2
    assert "no +" in capsys.readouterr().err
    assert main(["new", "strategy", "again", "--out", str(tmp_path / "pkg")]) == 2


@pytest.mark.slow
def test_the_skeleton_installs_and_passes_its_own_test(tmp_path):
    import os

    from scl_framework.cli.commands.new import skeleton

    source, site = tmp_path / "pkg", tmp_path / "site"
    skeleton("my-lwf", source)
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(site), str(source)], check=True, capture_output=True)
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(source / "tests")],
                          env={**os.environ, "PYTHONPATH": str(site)}, cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]


# --- every driver ------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_the_new_strategies_learn_live_and_in_a_task_free_stream(learns_one_task_live, write_stream, tmp_path,
                                                                 tiny_config):
    import json

    from scl_framework.cli.main import main
    from scl_framework.core.config import RunConfig
    from scl_framework.sources.environment import build_environment

    env = build_environment("square", agents=4, seed=3)
    small = {"checkpoint": None, "ego": 4, "grid": 4, "social": 4, "joint": 8, "head": 8}
    for strategy in ("derpp+lwf+ewc-online", "er+gem"):
        config = RunConfig(predictor="lstm_grid", strategy=strategy, predictor_options=small, task_length=8.0,
                           plugins=[], train=TrainConfig(steps=2, eval_every=0))
        learns_one_task_live(config, env)
    write_stream(tmp_path / "a.csv", "straight", 40.0)
    write_stream(tmp_path / "b.csv", "circles", 40.0)
    assert main(["stream", "--tracks", "a.csv,b.csv", "--predictor", "lstm", "--strategy", "der[alpha=0.5]+gem",
                 "--config", str(tiny_config), "--boundaries", "fixed", "--task-length", "32", "--min-task-length",
                 "0", "--adapt-every", "10", "--json", "r.json", "--tracking-uri",
                 f"sqlite:///{tmp_path / 'mlflow.db'}"]) == 2  # options of a combination name their part
    assert main(["stream", "--tracks", "a.csv,b.csv", "--predictor", "lstm", "--strategy", "der+gem[der.alpha=0.5]",
                 "--config", str(tiny_config), "--boundaries", "fixed", "--task-length", "32", "--min-task-length",
                 "0", "--adapt-every", "10", "--json", "r.json", "--tracking-uri",
                 f"sqlite:///{tmp_path / 'mlflow.db'}"]) == 0
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["strategy"] == "der+gem[der.alpha=0.5]" and result["boundaries"] == [32.0]
