"""Checks a strategy's author runs in their own tests: ``check_strategy(name, **options)``.

Given a registered strategy name (a third-party one, a built-in, or a ``+``
combination), :func:`check_strategy`

- checks that its options are listed (``scl list``): every constructor argument
  but ``seed`` has a default, and what ``scl list`` reads is what the class takes;
- builds it with its defaults (and once with ``options``);
- checks every hook implementation against the hookspecs (a misspelled hook, or
  an argument its hook does not have, fails with the framework's own message);
- round-trips its state through a checkpoint (written and read back as the
  drivers do, ``torch.load(weights_only=True)``) and finds it unchanged;
- learns two small tasks with a tiny predictor without interruption, and again
  with a checkpoint after the first task and a fresh model and strategy built
  and restored from it, and finds the same weights and the same state at the end.

It raises ``AssertionError`` saying what failed, and returns what it checked.
Nothing here is specific to pedestrians: the tiny predictor maps observed
velocities to predicted ones through one hidden layer, on random data.
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any, Mapping

import torch
from tensordict import TensorDict, TensorDictBase

from scl_framework.core import checkpoint_io, registry, schema
from scl_framework.core.config import TrainConfig
from scl_framework.core.types import TaskInfo
from scl_framework.learning.factories import build_strategies, strategy_parts
from scl_framework.learning.plugin_set import PluginSet
from scl_framework.learning.predictor import Predictor
from scl_framework.learning.strategy_options import RUN_ARGUMENTS, options_of, own_options
from scl_framework.learning.trainer import Trainer

__all__ = ["check_strategy", "TinyPredictor", "tiny_task"]


class TinyPredictor(Predictor):
    """pred[b, t] = W2 tanh(W1 vel[b, t]) reshaped to [H, 2]: a small trainable predictor."""

    def __init__(self, horizon: int = 2, hidden: int = 8) -> None:
        super().__init__()
        self.horizon = horizon
        self.net = torch.nn.Sequential(torch.nn.Linear(2, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, 2 * horizon))

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td.set(schema.PRED_VEL, self.net(td.get(schema.OBS_VEL)).unflatten(-1, (self.horizon, 2)))
        return td


def tiny_task(index: int, n: int = 48, steps: int = 3, horizon: int = 2) -> TensorDict:
    """Task ``index``'s examples [n]: random velocities, targets rotated by a task-specific angle."""
    g = torch.Generator().manual_seed(1000 + index)
    vel = torch.randn(n, steps, 2, generator=g)
    angle = torch.tensor(0.7 * index)
    rotation = torch.stack([torch.stack([angle.cos(), -angle.sin()]), torch.stack([angle.sin(), angle.cos()])])
    target = (vel @ rotation.T).unsqueeze(-2).expand(n, steps, horizon, 2).clone()
    return TensorDict({schema.OBS_VEL: vel, schema.TARGET_VEL: target,
                       schema.META_TASK: torch.full((n,), index)}, batch_size=[n])


def check_strategy(name: str, *, seed: int = 0, steps: int = 6, **options: Any) -> dict[str, Any]:
    """Run the checks of the module docstring on strategy ``name`` built with ``options`` (for a
    combination, one dict per part: ``check_strategy("derpp+ewc", ewc={"lam": 10})``)."""
    parts = strategy_parts(name)
    per_part = _per_part(name, parts, options)
    listed = {part: _listed_options(part) for part in parts}
    build_strategies(name, {}, seed)  # with its defaults
    strategies = build_strategies(name, per_part, seed)
    PluginSet(strategies)  # every hook implementation against the hookspecs
    hooks = {part: sorted(a for a in dir(s) if a.startswith("scl_") and callable(getattr(s, a)))
             for part, s in zip(parts, strategies)}
    with tempfile.TemporaryDirectory() as folder:
        uninterrupted = _learn(name, per_part, seed, steps, range(2))
        resumed = _resumed(name, per_part, seed, steps, Path(folder))
    for key, value in uninterrupted["weights"].items():
        assert torch.equal(value, resumed["weights"][key]), (
            f"strategy '{name}': a run resumed from the checkpoint after task 1 ends with other weights "
            f"than the uninterrupted run ('{key}'): its state_dict() misses something it uses")
    for part, before, after in zip(parts, uninterrupted["states"], resumed["states"]):
        assert _same(before, after), f"strategy '{part}': its state after a resumed run differs from the uninterrupted run's"
    return {"name": name, "parts": parts, "options": listed, "hooks": hooks, "resumed_equals_uninterrupted": True}


def _per_part(name: str, parts: list[str], options: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    if len(parts) == 1 and "+" not in name and not getattr(registry.get("strategies", name), "composed_of", None):
        return {name: dict(options)}
    unknown = sorted(set(options) - set(parts))
    assert not unknown, f"options of a combination are given per part ({', '.join(parts)}), got {unknown}"
    return {part: dict(value) for part, value in options.items()}


def _listed_options(part: str) -> dict[str, Any]:
    factory = registry.get("strategies", part)
    missing = [n for n, p in registry.parameters(factory).items()
               if p.default is p.empty and n not in RUN_ARGUMENTS and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    assert not missing, f"strategy '{part}': options without a default: {', '.join(missing)} (it must build with none)"
    listed = options_of(part)
    assert listed == own_options(factory), (f"strategy '{part}': `scl list` shows options {listed}, "
                                            f"its constructor takes {own_options(factory)}")
    return listed


def _run_parts(name: str, per_part: Mapping[str, Any], seed: int, steps: int):
    torch.manual_seed(seed)
    model = TinyPredictor()
    strategies = build_strategies(name, per_part, seed)
    trainer = Trainer(model, PluginSet(strategies).hooks, TrainConfig(steps=steps, batch_size=8, eval_every=0),
                      generator=torch.Generator().manual_seed(seed))
    return model, strategies, trainer


def _adapt(trainer: Trainer, index: int, steps: int) -> None:
    trainer.adapt(TaskInfo(index=index, name=f"task{index}", n_tasks=2, steps=steps), tiny_task(index))


def _learn(name: str, per_part: Mapping[str, Any], seed: int, steps: int, tasks) -> dict[str, Any]:
    model, strategies, trainer = _run_parts(name, per_part, seed, steps)
    for index in tasks:
        _adapt(trainer, index, steps)
    return {"weights": {k: v.detach().clone() for k, v in model.state_dict().items()},
            "states": [s.state_dict() for s in strategies]}


def _resumed(name: str, per_part: Mapping[str, Any], seed: int, steps: int, folder: Path) -> dict[str, Any]:
    model, strategies, trainer = _run_parts(name, per_part, seed, steps)
    _adapt(trainer, 0, steps)
    path = checkpoint_io.save_atomic({"model": model.state_dict(), "strategies": [s.state_dict() for s in strategies],
                                      "generator": trainer.generator.get_state(), "step": trainer.step},
                                     folder / "after-task-1.pt")
    saved = checkpoint_io.load(path)
    for strategy, state in zip(strategies, saved["strategies"]):
        assert _same(strategy.state_dict(), state), (
            f"strategy {type(strategy).__name__}: its state_dict() does not survive a checkpoint unchanged "
            "(plain tensors, numbers, strings, lists and dicts only)")
    fresh, restored, trainer = _run_parts(name, per_part, seed, steps)
    fresh.load_state_dict(saved["model"])
    for strategy, state in zip(restored, saved["strategies"]):
        strategy.load_state_dict(state)
    for strategy, before in zip(restored, saved["strategies"]):
        assert _same(strategy.state_dict(), before), (
            f"strategy {type(strategy).__name__}: load_state_dict(state) then state_dict() gives another state")
    trainer.generator.set_state(saved["generator"])
    trainer.step = int(saved["step"])
    _adapt(trainer, 1, steps)
    return {"weights": {k: v.detach().clone() for k, v in fresh.state_dict().items()},
            "states": [s.state_dict() for s in restored]}


def _same(a: Any, b: Any) -> bool:
    """Equal nested states: tensors equal in shape, dtype and every element (NaN equal to NaN)."""
    if isinstance(a, TensorDictBase):
        a = a.to_dict()
    if isinstance(b, TensorDictBase):
        b = b.to_dict()
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return (isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and a.shape == b.shape
                and a.dtype == b.dtype and bool(torch.equal(a, b) or (a.is_floating_point() and
                                                                      torch.allclose(a, b, rtol=0, atol=0, equal_nan=True))))
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return set(a) == set(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b or (a != a and b != b)
